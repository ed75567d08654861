"""Motion/force features of each frame, from that frame and the earlier ones of its run only (no look-ahead).

``MFFeatures`` is causal and stateful. Offline, ``run_features`` steps it over a run's rows; online, a tracker
steps it one frame at a time. Both give the same numbers. Features (SI units):

* the force tared on the run's first frame with a force sample (free space, as the policy tares): mean fx, fy,
  fz over the frame's interval, and the tared force norm (0 until that frame);
* the torque norm, mean over the interval;
* the mean z velocity and lateral speed over the interval;
* the displacement since contact: the tip's height below the height where the tared axial force first passed
  ``contact_force_n`` (0 before contact), and its lateral distance from there;
* over the last ``window`` frames: the standard deviation of the tared fz, and the change of height;
* whether contact has been made (0/1).

A NaN input (a stream with no sample yet) is replaced by the last finite value of that signal, or 0.

The learned baselines (State, Filter: the paper's rows) read the motion/force signals **raw** instead
(``RawWindow``, ``run_raw_windows``): for each frame, the last ``history`` frames' interval mean, min and max of
every recorded pose, twist and wrench component (the frames table's summaries of the 500 Hz samples, as recorded:
untared, in the recording's frame), oldest first, a run's first frame repeated before its start. No tare, no
contact height, no derived quantity: what to compute from them is the encoder's to learn.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping

import numpy as np
import pandas as pd

from nistbench import cache
from nistbench.dataset.frames import SIGNALS
from nistbench.estimation.base import EstimatorError

NAMES = ("fx", "fy", "fz", "force_norm", "torque_norm", "vz", "lateral_speed", "drop_since_contact",
         "lateral_since_contact", "fz_std_window", "dz_window", "in_contact")
_INPUTS = ("fx_n_mean", "fy_n_mean", "fz_n_mean", "torque_norm_nm_mean", "vz_mps_mean",
           "lateral_speed_mps_mean", "x_m", "y_m", "z_m")


class MFFeatures:
    def __init__(self, *, contact_force_n: float = 1.5, window: int = 5) -> None:
        self.contact_force_n = contact_force_n
        self.window = window
        self.reset()

    def restart(self) -> None:
        """A new attempt in the same run: everything but the tare starts again (``Tracker.restart``)."""
        tare = self.tare
        self.reset()
        self.tare = tare

    def reset(self) -> None:
        self.tare: np.ndarray | None = None
        self.contact: np.ndarray | None = None
        self.last = dict.fromkeys(_INPUTS, 0.0)
        self.fz_hist: deque = deque(maxlen=self.window)
        self.z_hist: deque = deque(maxlen=self.window)

    def step(self, frame: Mapping) -> np.ndarray:
        v, finite = {}, {}
        for key in _INPUTS:
            try:
                x = float(frame[key])
            except KeyError:
                raise EstimatorError(f"motion/force features need the frames table's {key!r} column") from None
            finite[key] = bool(np.isfinite(x))
            if finite[key]:
                self.last[key] = x
            v[key] = self.last[key]
        f = np.array([v["fx_n_mean"], v["fy_n_mean"], v["fz_n_mean"]])
        if self.tare is None and all(finite[k] for k in ("fx_n_mean", "fy_n_mean", "fz_n_mean")):
            self.tare = f.copy()  # the first frame with a force sample: free space at the run's start
        f = f - self.tare if self.tare is not None else np.zeros(3)
        pos = np.array([v["x_m"], v["y_m"], v["z_m"]])
        if self.contact is None and f[2] > self.contact_force_n:
            self.contact = pos.copy()
        self.fz_hist.append(f[2])
        self.z_hist.append(pos[2])
        if self.contact is None:
            drop = lateral = 0.0
        else:
            drop = float(self.contact[2] - pos[2])
            lateral = float(np.hypot(*(pos[:2] - self.contact[:2])))
        return np.array([f[0], f[1], f[2], float(np.linalg.norm(f)), v["torque_norm_nm_mean"], v["vz_mps_mean"],
                         v["lateral_speed_mps_mean"], drop, lateral, float(np.std(self.fz_hist)),
                         float(self.z_hist[-1] - self.z_hist[0]), float(self.contact is not None)])


FEATURES = cache.Memo(4096)  # features of runs seen in this process, by their inputs' content and the settings


def run_features(run_frames: pd.DataFrame, **params) -> np.ndarray:
    """(T, len(NAMES)) features of one run's frames, in frame order. A benchmark computes the same runs'
    features for every method and fold: they are reused within a process (``FEATURES``), as a private copy."""
    missing = [c for c in _INPUTS if c not in run_frames]
    if missing:
        raise EstimatorError(f"motion/force features need the frames table's {missing[0]!r} column")
    run = run_frames.sort_values("frame") if "frame" in run_frames else run_frames
    x = run[list(_INPUTS)].to_numpy(np.float64)  # only the inputs: a table may hold hundreds of image columns

    def compute() -> np.ndarray:
        f = MFFeatures(**params)
        return np.array([f.step(dict(zip(_INPUTS, row))) for row in x]).reshape(len(x), len(NAMES))

    return FEATURES(cache.key(x, params), compute)


def table_features(frames: pd.DataFrame, **params) -> tuple[np.ndarray, pd.DataFrame]:
    """Features of every run of a frames table, and the table in the same (run, frame) order."""
    ordered = frames.sort_values(["run_id", "frame"], kind="stable")
    parts = [run_features(g, **params) for _, g in ordered.groupby("run_id", sort=False)]
    return (np.concatenate(parts) if parts else np.zeros((0, len(NAMES)))), ordered


# --- raw motion/force windows: the learned baselines' input ------------------------------------------------------

RAW_SIGNALS = SIGNALS["pose"] + SIGNALS["twist"] + SIGNALS["wrench"]  # every recorded component, as the table has it
RAW_INPUTS = tuple(f"{s}_{stat}" for s in RAW_SIGNALS for stat in ("mean", "min", "max"))
HISTORY = 16  # frames in a raw window: 1.6 s at the camera's 10 Hz, half a Lissajous search period (0.3 Hz)


class RawWindow:
    """The causal raw window of one run, a frame at a time: ``step(frame)`` -> (history · C,) values, the
    oldest frame first, C = len(RAW_INPUTS). Equal to ``run_raw_windows`` row by row."""

    def __init__(self, *, history: int = HISTORY) -> None:
        if history < 1:
            raise EstimatorError(f"a raw window needs at least 1 frame, got history={history}")
        self.history = history
        self.reset()

    def reset(self) -> None:
        self.last = np.zeros(len(RAW_INPUTS))
        self.rows: deque = deque(maxlen=self.history)

    def step(self, frame: Mapping) -> np.ndarray:
        try:
            x = np.array([float(frame[k]) for k in RAW_INPUTS])
        except KeyError as exc:
            raise EstimatorError(f"raw motion/force inputs need the frames table's {exc.args[0]!r} column") from None
        self.last = np.where(np.isfinite(x), x, self.last)
        if not self.rows:  # the run's first frame stands for the frames before it
            self.rows.extend([self.last] * (self.history - 1))
        self.rows.append(self.last)
        return np.concatenate(self.rows)


def run_raw_windows(run_frames: pd.DataFrame, *, history: int = HISTORY) -> np.ndarray:
    """(T, history · C) raw windows of one run's frames in frame order (``RawWindow``, vectorized)."""
    if history < 1:
        raise EstimatorError(f"a raw window needs at least 1 frame, got history={history}")
    missing = [c for c in RAW_INPUTS if c not in run_frames]
    if missing:
        raise EstimatorError(f"raw motion/force inputs need the frames table's {missing[0]!r} column")
    run = run_frames.sort_values("frame") if "frame" in run_frames else run_frames
    x = run[list(RAW_INPUTS)].astype(float).ffill().fillna(0.0).to_numpy()  # hold the last value, 0 before any
    lag = np.arange(len(x))[:, None] + np.arange(1 - history, 1)[None, :]  # (T, history): oldest first
    return x[np.maximum(lag, 0)].reshape(len(x), history * len(RAW_INPUTS))


# --- image features: the frozen backbone's embedding (nistbench.estimation.image_embedding) ---------------------

MODALITIES = ("motion-force", "visual")  # the domain's predicate kinds, and the estimators' inputs


def image_features(frames: pd.DataFrame, *, view: int = 0, fingerprint: str | None = None) -> np.ndarray:
    """(T, D) embeddings of the frames' images (``emb:*`` columns, or augmented view ``aug<view>:*``)."""
    from nistbench.estimation.image_embedding import embedding_columns, image_dim

    dim = image_dim(frames)
    if dim == 0:
        raise EstimatorError("the frames have no image embeddings (emb:* columns); add them with "
                             "nistbench.estimation.embeddings.with_embeddings(frames, dataset)")
    got = frames.attrs.get("backbone")
    if fingerprint is not None and got is not None and got != fingerprint:
        raise EstimatorError(f"the frames' embeddings come from backbone {got}, the estimator's is {fingerprint}")
    cols = embedding_columns(dim, view)
    if cols[0] not in frames:
        raise EstimatorError(f"the frames have no augmented view {view} (aug{view}:* columns)")
    x = frames[cols].to_numpy(np.float64)
    if not np.isfinite(x).all():
        raise EstimatorError(f"{int((~np.isfinite(x)).any(axis=1).sum())} frame(s) have non-finite image "
                             f"embeddings")
    return x


MF_INPUTS = ("features", "raw")  # the motion/force modality as engineered features, or as raw windows


def table_inputs(frames: pd.DataFrame, modalities: tuple[str, ...], *, fingerprint: str | None = None,
                 mf_input: str = "features", history: int = HISTORY,
                 **mf_params) -> tuple[dict[str, np.ndarray], pd.DataFrame]:
    """Each modality's (T, F) features of a frames table, and the table in the same (run, frame) order. The
    motion/force modality is the engineered features (``mf_input="features"``, with ``mf_params``) or the raw
    windows of ``history`` frames (``"raw"``)."""
    if mf_input not in MF_INPUTS:
        raise EstimatorError(f"unknown motion/force input {mf_input!r}; inputs are {', '.join(MF_INPUTS)}")
    if "frame" not in frames:
        raise EstimatorError("the frames table has no 'frame' column (the frame index in its run)")
    ordered = frames.sort_values(["run_id", "frame"], kind="stable") if "run_id" in frames else \
        frames.sort_values("frame", kind="stable")
    x = {}
    if "motion-force" in modalities and mf_input == "raw":
        parts = [run_raw_windows(g, history=history) for _, g in ordered.groupby("run_id", sort=False, observed=True)] \
            if "run_id" in ordered else [run_raw_windows(ordered, history=history)]
        x["motion-force"] = np.concatenate(parts) if parts else np.zeros((0, history * len(RAW_INPUTS)))
    elif "motion-force" in modalities:
        x["motion-force"] = table_features(ordered, **mf_params)[0]
    if "visual" in modalities:
        x["visual"] = image_features(ordered, fingerprint=fingerprint)
    return x, ordered
