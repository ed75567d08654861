"""One closed-loop trial in the simulator: the estimator runs online inside the simulation loop, one ``step``
per camera frame with the frame's row (built online by ``FrameBuilder``, the same values the frames table
would hold) and its wrist image; the state machine (``EstimatedPolicy``) switches primitives on its belief.

``method="Manual"`` is the open-loop policy with its own thresholds (the paper's Manual). ``estimator=None``
with ``method="Oracle"`` uses the simulator's ground truth as the belief (an upper bound, for tests).
Trials with the same seed get the same hole displacement, friction and noise whatever the method (paired).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nistbench.dataset.frames import FrameBuilder
from nistbench.domain import load_domain
from nistbench.estimation.base import smoothed_one_hot
from nistbench.online.state_machine import Decision, EstimatedPolicy
from nistbench.sim.config import SimConfig
from nistbench.sim.run import T0_NS, setup_for, simulate_run
from nistbench.sim.tasks import task as get_task

TIME_LIMIT_S = 60.0


@dataclass
class TrialResult:
    task: str
    seed: int
    method: str
    success: bool  # the part ended fully inserted (ground truth), and the machine stopped on it
    outcome: str  # "success" or the failure category
    time_s: float  # time to the machine's success decision, or to the end
    resets: int
    decisions: list[Decision] = field(default_factory=list)
    estimates: list[str] = field(default_factory=list)
    truth: list[str] = field(default_factory=list)
    hole_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the trial's hole displacement (paired across methods)


def trial_config(config: SimConfig = SimConfig(), *, time_limit_s: float = TIME_LIMIT_S) -> SimConfig:
    """The simulation settings of a trial: room for the time limit and the hold after it."""
    return dataclasses.replace(config, max_duration_s=max(config.max_duration_s, time_limit_s + 4.0))


def run_trial(task: str, seed: int, *, method: str, estimator=None, config: SimConfig = SimConfig(),
              path: str | Path | None = None, time_limit_s: float = TIME_LIMIT_S) -> TrialResult:
    domain = load_domain()
    config = trial_config(config, time_limit_s=time_limit_s)
    spec = get_task(task)
    estimates: list[str] = []
    if method == "Manual":
        r = simulate_run(path, run_id=f"{task}-{method}-{seed}", task=task, seed=seed, config=config,
                         domain=domain, overwrite=True)
        success = r.outcome == "success"
        done_s = r.duration_s - r.setup.policy.hold_s  # the policy's last primitive ended here
        return TrialResult(task, seed, method, success, "success" if success else _open_loop_failure(r),
                           done_s if success else min(r.duration_s, time_limit_s), 0, [], [], r.states,
                           tuple(map(float, r.setup.hole)))

    setup = setup_for(seed, config)
    policy = EstimatedPolicy(setup.policy, depth_m=spec.depth, states=domain.state_names,
                             rng=np.random.default_rng([seed, 7]), time_limit_s=time_limit_s)
    builder = FrameBuilder(run_id=f"{task}-{method}-{seed}", task=task, start_ns=T0_NS)
    tracker = estimator.online() if estimator is not None else None

    def on_sample(stream, t_ns, values):
        if stream == "primitive":
            builder.primitive(values["name"], values["index"])
        else:
            builder.sample(stream, values)

    def on_frame(t_ns, image, truth_state):
        row = builder.frame(t_ns)
        if tracker is None:  # the oracle
            belief = smoothed_one_hot(domain.state_index(truth_state), len(domain.states), 1e-3)
        else:
            belief = tracker.step({**row, "image": image})
        estimates.append(policy.observe((t_ns - T0_NS) / 1e9, belief))

    r = simulate_run(path, run_id=f"{task}-{method}-{seed}", task=task, seed=seed, config=config, domain=domain,
                     overwrite=True, setup=setup, controller=policy, on_frame=on_frame, on_sample=on_sample)
    truth_done = bool(r.states) and r.states[-1] == "FULLYINSERTED"
    success = policy.outcome == "success" and truth_done
    end = next((d.t_s for d in policy.decisions if d.target in ("success", "time-out")), r.duration_s)
    return TrialResult(task, seed, method, success,
                       "success" if success else _closed_loop_failure(policy, r.states, truth_done), end,
                       policy.resets, list(policy.decisions), estimates, r.states, tuple(map(float, setup.hole)))


def _closed_loop_failure(policy: EstimatedPolicy, truth: list[str], truth_done: bool) -> str:
    """The failure breakdown of the closed loop."""
    if policy.outcome == "success" and not truth_done:
        return "false insert"
    if policy.resets >= 2:
        return "repeated falls"
    last = policy.decisions[-2].target if len(policy.decisions) >= 2 else ""
    if last == "Search" and any(s in ("ALIGNED", "INSERTED") for s in truth):
        return "missed ALIGNED"
    if last == "Search":
        return "time-out while searching"
    return "other"


def _open_loop_failure(r) -> str:
    return {"search time-out": "time-out while searching", "fell off the mount": "fell (no retry)",
            "false alignment": "false insert"}.get(r.reason, r.reason)
