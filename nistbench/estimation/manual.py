"""Manual: the open-loop policy's own motion and force thresholds, mapped to states. No training.

The contact and drop thresholds are the policy's (``nistbench.thresholds``: one source of truth). The
robot-side signals are those of the frames table; the tare is the first frame's force, taken in free space as the
policy does. Per frame, in this order:

* no contact yet (the tared axial force has not exceeded ``contact_force_n`` since Prepare): FREE;
* the tip has dropped, below the height where contact was first made, by more than the nominal insertion
  depth plus ``fallen_margin_m``: FALLEN (deeper than the hole is: off the mount);
* by at least the depth minus ``full_margin_m``: FULLYINSERTED;
* by more than ``inserted_drop_m``: INSERTED;
* by more than the policy's ``drop_threshold_m``: ALIGNED;
* a tared axial force above half the contact threshold: ONSURFACE under MakeContact, SEARCHING otherwise;
* else FREE.

The belief puts ``1 - epsilon`` on that state, so log-likelihoods stay finite. A missing sample (NaN) holds the
signal's last value.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import numpy as np

from nistbench.estimation.base import (
    NON_NEGATIVE,
    POSITIVE,
    Estimator,
    EstimatorError,
    Number,
    Tracker,
    smoothed_one_hot,
)
from nistbench.estimation.registry import register
from nistbench.tasks import TASKS
from nistbench.thresholds import CONTACT_FORCE_N, DROP_THRESHOLD_M

FRAME_COLUMNS = ("fz_n_mean", "z_m", "action", "task")  # what a tracker's step reads of a frame


@register
class Manual(Estimator):
    name = "Manual"
    PARAMETERS: ClassVar[dict] = {  # thresholds None: the policy's
        "contact_force_n": Number(0, open_low=True, optional=True),
        "drop_threshold_m": Number(0, open_low=True, optional=True), "inserted_drop_m": NON_NEGATIVE,
        "full_margin_m": NON_NEGATIVE, "fallen_margin_m": NON_NEGATIVE, "default_depth_m": POSITIVE,
        "epsilon": Number(0, 1, open_low=True, open_high=True)}

    def __init__(self, *, domain: str = "insertion", target: str = "label", random_state: int | None = 0,
                 contact_force_n: float | None = None, drop_threshold_m: float | None = None,
                 inserted_drop_m: float = 0.002, full_margin_m: float = 0.001, fallen_margin_m: float = 0.004,
                 default_depth_m: float = 0.009, epsilon: float = 0.02):
        super().__init__(domain=domain, target=target, random_state=random_state)
        self.contact_force_n = contact_force_n
        self.drop_threshold_m = drop_threshold_m
        self.inserted_drop_m = inserted_drop_m
        self.full_margin_m = full_margin_m
        self.fallen_margin_m = fallen_margin_m
        self.default_depth_m = default_depth_m
        self.epsilon = epsilon

    def fit(self, train_frames=None, val_frames=None) -> Manual:
        """Nothing to learn; resolves the thresholds (the policy's where not given) and the domain."""
        self._validate_params()
        self.contact_force_n_ = CONTACT_FORCE_N if self.contact_force_n is None else self.contact_force_n
        self.drop_threshold_m_ = DROP_THRESHOLD_M if self.drop_threshold_m is None else self.drop_threshold_m
        domain = self._domain()
        self.states_ = domain.state_names
        missing = {"FREE", "ONSURFACE", "SEARCHING", "ALIGNED", "INSERTED", "FULLYINSERTED", "FALLEN"} - \
            set(self.states_)
        if missing:
            raise EstimatorError(f"Manual maps to the insertion domain's states; {domain.name!r} lacks "
                                 f"{', '.join(sorted(missing))}")
        return self

    def online(self) -> Tracker:
        if not hasattr(self, "states_"):
            self.fit()
        return _ManualTracker(self)

    def predict_proba(self, run_frames) -> np.ndarray:
        """Beliefs of one run: the online tracker stepped over its frames, each given the values it reads
        (``FRAME_COLUMNS``), not the table's hundreds of image columns."""
        run = self._one_run(run_frames)
        tracker = self.online()
        rows = run[[c for c in FRAME_COLUMNS if c in run]].to_dict("records")
        return np.array([tracker.step(row) for row in rows])


class _ManualTracker(Tracker):
    def __init__(self, m: Manual) -> None:
        self.m = m
        self.index = {s: i for i, s in enumerate(m.states_)}
        self.reset()

    def restart(self) -> None:
        """A new attempt in the same run: the tare is kept, the contact is found again (``Tracker.restart``)."""
        tare = self.tare
        self.reset()
        self.tare = tare

    def reset(self) -> None:
        self.tare: float | None = None
        self.contact_z: float | None = None
        self.last_fz: float | None = None
        self.last_z: float | None = None

    def step(self, frame: Mapping) -> np.ndarray:
        m = self.m
        try:
            fz, z, action = float(frame["fz_n_mean"]), float(frame["z_m"]), frame["action"]
        except KeyError as exc:
            raise EstimatorError(f"Manual needs the frames table's {exc.args[0]!r} column") from None
        # A missing sample (NaN) holds the signal's last value; the tare is the first force sample (free space).
        fz = fz if np.isfinite(fz) else self.last_fz
        z = z if np.isfinite(z) else self.last_z
        self.last_fz, self.last_z = fz, z
        if self.tare is None and fz is not None:
            self.tare = fz
        force = fz - self.tare if fz is not None else 0.0
        if z is None:
            return smoothed_one_hot(self.index["FREE"], len(m.states_), m.epsilon)
        task = TASKS.get(str(frame.get("task")))
        depth = task.depth if task is not None else m.default_depth_m
        if self.contact_z is None and action not in (None, "Prepare") and force > m.contact_force_n_:
            self.contact_z = z
        if self.contact_z is None:
            state = "FREE"
        else:
            drop = self.contact_z - z
            if drop > depth + m.fallen_margin_m:
                state = "FALLEN"
            elif drop >= depth - m.full_margin_m:
                state = "FULLYINSERTED"
            elif drop > m.inserted_drop_m:
                state = "INSERTED"
            elif drop > m.drop_threshold_m_:
                state = "ALIGNED"
            elif force > m.contact_force_n_ / 2:
                state = "ONSURFACE" if action == "MakeContact" else "SEARCHING"
            else:
                state = "FREE"
        return smoothed_one_hot(self.index[state], len(m.states_), m.epsilon)
