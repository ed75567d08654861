"""The insertion state machine of the closed loop: the primitives' chaining follows a state estimate.

The open-loop policy (``nistbench.sim.policy.OpenLoopPolicy``) chains Prepare -> MakeContact -> Search -> Insert
by each primitive's own duration limit and motion/force thresholds. Here the primitives are the same, but the
switches that need to know the symbolic state follow the estimator's belief, read at each camera frame:

* Prepare ends by its own criterion (the approach pose reached) or its time limit, then MakeContact starts;
  MakeContact ends by its contact threshold (or limit), then Search starts;
* an estimate of ALIGNED during MakeContact or Search switches to Insert (the search's own drop threshold is
  not used);
* an estimate of FULLYINSERTED stops the trial with success;
* an estimate of FALLEN resets: back to Prepare, approaching a start perturbed by up to ``reset_offset_m`` in x-y
  (FALLEN is not acted on during Prepare itself: lifting a part off the board's edge takes a few frames);
* an estimate of SEARCHING or ONSURFACE during Insert (the part was not in the hole) goes back to Search;
* the trial fails once it runs past ``time_limit_s``.

``decisions`` records every switch (time, from, to, why), for the trial's recording and the failure breakdown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nistbench.sim.policy import PRIMITIVES, Command, Context, Observation, PolicyConfig, Primitive


@dataclass(frozen=True)
class Decision:
    t_s: float
    source: str  # the primitive that ended ("" at the start)
    target: str  # the primitive that starts, or "success" / "time-out"
    reason: str  # e.g. "estimate ALIGNED", "reached", "contact"


class EstimatedPolicy:
    """``step(obs)`` each control tick (the command, and the primitive if one started); ``observe(t, belief)``
    at each camera frame with the estimator's belief over ``states``."""

    def __init__(self, config: PolicyConfig, *, depth_m: float, states: tuple[str, ...],
                 rng: np.random.Generator, time_limit_s: float = 60.0, reset_offset_m: float = 0.002) -> None:
        self.config, self.states, self.rng = config, tuple(states), rng
        self.time_limit_s, self.reset_offset_m = time_limit_s, reset_offset_m
        self.context = Context(depth_m=depth_m)
        self.active: Primitive | None = None
        self.pending: tuple[str, str] | None = None  # (primitive, reason) to start at the next tick
        self.decisions: list[Decision] = []
        self.resets = 0
        self.done = False
        self.outcome: str | None = None  # "success" or "time-out" once done
        self.estimate: str | None = None
        self.last_command: Command | None = None

    # --- camera frames: the estimate ------------------------------------------------------------------------

    def observe(self, t_s: float, belief: np.ndarray) -> str:
        """Read the belief of this frame; schedules a switch if the estimate calls for one. Returns the estimate."""
        state = self.states[int(np.argmax(belief))]
        self.estimate = state
        if self.done or self.active is None:
            return state
        name = self.active.name
        if state == "FULLYINSERTED" and name in ("Insert", "Search", "MakeContact"):
            self._finish(t_s, "success", f"estimate {state}")
        elif state == "FALLEN" and name != "Prepare":  # during Prepare's lift the part may still read fallen
            self.resets += 1
            self.pending = ("Prepare", f"estimate {state}")
        elif state == "ALIGNED" and name in ("MakeContact", "Search"):
            self.pending = ("Insert", f"estimate {state}")
        elif state in ("SEARCHING", "ONSURFACE") and name == "Insert":
            self.pending = ("Search", f"estimate {state}")
        return state

    # --- control ticks --------------------------------------------------------------------------------------

    def step(self, obs: Observation) -> tuple[Command, Primitive | None]:
        if not self.done and obs.t >= self.time_limit_s:
            self._finish(obs.t, "time-out", f"past {self.time_limit_s:.0f} s")
        if self.done:
            return self.last_command, None
        started = None
        if self.active is None:
            started = self._start("Prepare", obs, "start")
        elif self.pending is not None:
            target, reason = self.pending
            self.pending = None
            started = self._start(target, obs, reason)
        else:
            why = self.active.finished(obs)
            follow = {"Prepare": "MakeContact", "MakeContact": "Search"}.get(self.active.name)
            if why is not None and follow is not None:
                started = self._start(follow, obs, why)
        self.last_command = self.active.command(obs)
        return self.last_command, started

    def _start(self, name: str, obs: Observation, reason: str) -> Primitive:
        source = self.active.name if self.active is not None else ""
        if name == "Prepare" and source:  # a reset: approach a perturbed start, learn the contact again
            self.context.approach_offset_m = self.rng.uniform(-self.reset_offset_m, self.reset_offset_m, 2)
            self.context.contact_z = None
        self.active = PRIMITIVES[name](self.config, self.context)
        self.active.start(obs)
        self.decisions.append(Decision(float(obs.t), source, name, reason))
        return self.active

    def _finish(self, t_s: float, outcome: str, reason: str) -> None:
        self.done, self.outcome = True, outcome
        self.decisions.append(Decision(float(t_s), self.active.name if self.active else "", outcome, reason))
