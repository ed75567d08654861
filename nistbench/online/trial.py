"""One closed-loop trial in the simulator: the estimator runs online inside the simulation loop, one ``step``
per camera frame with the frame's row (built online by ``FrameBuilder``, the same values the frames table
would hold) and its wrist image as the recording stores it (JPEG at the run's quality, so replaying a recorded
trial reproduces the estimator's inputs exactly); the state machine (``EstimatedPolicy``) switches primitives on
its belief.

``method="Manual"`` is the open-loop policy with its own thresholds (the paper's Manual: it cannot retry).
``method="Manual-Retry"`` drives the same state machine as the estimators, with the Manual estimator's
thresholds as the estimate (``nistbench.estimation.manual``): the same resets and limits, so its row against the
learned methods compares estimates, not the ability to retry. ``estimator=None`` with ``method="Oracle"`` uses
the simulator's ground truth as the belief (an upper bound, for tests).
Trials with the same seed get the same hole displacement, friction and noise whatever the method (paired).

With ``path`` the trial is recorded as a format-v1 run with the closed-loop channels: ``/estimator/belief`` at
every camera frame (not for Manual, which estimates nothing) and ``/controller/decision`` at every switch.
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
from nistbench.recording import jpeg
from nistbench.sim.config import SimConfig
from nistbench.sim.policy import OpenLoopPolicy
from nistbench.sim.run import T0_NS, setup_for, simulate_run
from nistbench.tasks import task as get_task

TIME_LIMIT_S = 60.0
ORACLE = "Oracle"
MANUAL = "Manual"
MANUAL_RETRY = "Manual-Retry"
UNTRAINED = (MANUAL, MANUAL_RETRY, ORACLE)  # the methods of a trial that need no trained model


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
    path: Path | None = None
    wall_s: float = 0.0


def trial_config(config: SimConfig = SimConfig(), *, time_limit_s: float = TIME_LIMIT_S) -> SimConfig:
    """The simulation settings of a trial: room for the time limit and the hold after it."""
    return dataclasses.replace(config, max_duration_s=max(config.max_duration_s, time_limit_s + 4.0))


class _Log:
    """Writes the closed-loop channels as the trial goes: decisions not yet written, and beliefs."""

    def __init__(self) -> None:
        self.recorder = None
        self.written = 0

    def attach(self, recorder) -> None:
        self.recorder = recorder

    def decisions(self, decisions: list[Decision]) -> None:
        if self.recorder is None:
            return
        for d in decisions[self.written:]:
            self.recorder.decision(T0_NS + int(round(d.t_s * 1e9)), d.source, d.target, d.reason)
        self.written = len(decisions)


def run_trial(task: str, seed: int, *, method: str, estimator=None, config: SimConfig = SimConfig(),
              path: str | Path | None = None, time_limit_s: float = TIME_LIMIT_S,
              run_id: str | None = None, confirm_frames: int = 2, max_resets: int = 3,
              drop_trigger: bool = False) -> TrialResult:
    """One trial of ``method`` on ``task`` with this seed; the state machine's settings ``confirm_frames``,
    ``max_resets`` and ``drop_trigger`` (``EstimatedPolicy``) do not apply to Manual (the open loop)."""
    domain = load_domain()
    config = trial_config(config, time_limit_s=time_limit_s)
    spec = get_task(task)
    setup = setup_for(seed, config, task)  # the same draw simulate_run would make: trials are paired by seed
    run_id = run_id or f"{task}-{method.lower()}-{seed}"
    log = _Log()
    described = {"method": method, "time_limit_s": time_limit_s, "confirm_frames": confirm_frames,
                 "max_resets": max_resets, "drop_trigger": drop_trigger,
                 "estimator": None if estimator is None else {"name": estimator.name, **_params(estimator)}}
    common = dict(run_id=run_id, task=task, seed=seed, config=config, domain=domain, overwrite=True, setup=setup,
                  closed_loop=described if path is not None else None, on_recorder=log.attach)
    if method == MANUAL:
        return _open_loop(path, task, seed, setup, spec, log, common, time_limit_s)

    policy = EstimatedPolicy(setup.policy, depth_m=spec.depth, states=domain.state_names,
                             rng=np.random.default_rng([seed, 7]), time_limit_s=time_limit_s,
                             confirm_frames=confirm_frames, max_resets=max_resets, drop_trigger=drop_trigger)
    builder = FrameBuilder(run_id=run_id, task=task, start_ns=T0_NS)
    if method == MANUAL_RETRY and estimator is None:
        from nistbench.estimation.registry import create

        estimator = create("Manual").fit()  # nothing to learn: the open-loop policy's thresholds
    tracker = estimator.online() if estimator is not None else None
    if tracker is None and method != ORACLE:
        raise ValueError(f"method {method!r} needs an estimator (only {', '.join(UNTRAINED)} run without one)")
    estimates: list[str] = []
    quality = config.jpeg_quality

    def on_sample(stream, t_ns, values):
        if stream == "primitive":
            builder.primitive(values["name"], values["index"])
        else:
            builder.sample(stream, values)

    resets_seen = 0

    def on_frame(t_ns, image, truth_state):
        nonlocal resets_seen
        row = builder.frame(t_ns)
        if policy.resets > resets_seen:  # a reset starts a new attempt: the belief starts again from the prior,
            resets_seen = policy.resets  # the force tare of the run's start (free space) is kept
            if tracker is not None:
                tracker.restart()
        if tracker is None:  # the oracle
            belief = smoothed_one_hot(domain.state_index(truth_state), len(domain.states), 1e-3)
        else:  # the image as the recording holds it: replaying the run reproduces the estimator's inputs
            belief = tracker.step({**row, "image": None if image is None else jpeg.roundtrip(image, quality)})
        estimates.append(policy.observe((t_ns - T0_NS) / 1e9, belief))
        if log.recorder is not None:
            log.recorder.belief(t_ns, belief / belief.sum(), estimator=method)
        log.decisions(policy.decisions)

    r = simulate_run(path, controller=policy, on_frame=on_frame, on_sample=on_sample, **common)
    end = next((d.t_s for d in policy.decisions if d.target in ("success", "time-out", "gave up")), r.duration_s)
    return TrialResult(task, seed, method, r.outcome == "success", "success" if r.outcome == "success" else r.reason,
                       end, policy.resets, list(policy.decisions), estimates, r.states,
                       tuple(map(float, setup.hole)), r.path, r.wall_s)


def _open_loop(path, task, seed, setup, spec, log: _Log, common: dict, time_limit_s: float) -> TrialResult:
    """Manual: the open-loop policy; its primitive switches are the decisions (by its own thresholds)."""
    policy = OpenLoopPolicy(setup.policy, depth_m=spec.depth)
    decisions: list[Decision] = []  # the last one's target is the active primitive

    def on_sample(stream, t_ns, values):
        if stream == "primitive":
            why = policy.endings[-1][1] if policy.endings else "start"
            source = decisions[-1].target if decisions else ""
            decisions.append(Decision((t_ns - T0_NS) / 1e9, source, values["name"], why))

    def on_frame(t_ns, image, truth_state):
        if policy.done and decisions[-1].target != "stop":
            decisions.append(Decision((t_ns - T0_NS) / 1e9, decisions[-1].target, "stop", policy.endings[-1][1]))
        log.decisions(decisions)

    r = simulate_run(path, controller=policy, on_frame=on_frame if path is not None else None,
                     on_sample=on_sample, render=path is not None, **common)
    success = r.outcome == "success"
    done_s = r.duration_s - setup.policy.hold_s  # the policy's last primitive ended here
    return TrialResult(task, seed, MANUAL, success, "success" if success else _open_loop_failure(r),
                       done_s if success else min(r.duration_s, time_limit_s), 0, decisions, [], r.states,
                       tuple(map(float, setup.hole)), r.path, r.wall_s)


def _params(estimator) -> dict:
    return {k: v for k, v in estimator.get_params().items() if isinstance(v, (str, int, float, bool, type(None)))}


def _open_loop_failure(r) -> str:
    return {"search time-out": "time-out while searching", "fell off the mount": "fell (no retry)",
            "false alignment": "false insert"}.get(r.reason, r.reason)
