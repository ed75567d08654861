"""The frames table: one row per camera frame, everything an estimator may know at that frame.

No look-ahead: every value in a row comes from samples with log time at or before the frame's log time ``t_ns``.
For each motion/force signal a row holds the latest sample (``<signal>``) and the mean, min and max over the
frame's interval — the samples after the previous frame up to this one (``<signal>_mean|_min|_max``), so no
sample is dropped between frames and longer trailing windows are rolling operations over rows of one run.
``n_samples`` counts the interval's motion/force samples (0: the last value is held). A run that records no twist
(optional in format v1.1) gets the backward differences of its poses (``nistbench.kinematics``) at their log times.

Columns: ``run_id``, ``task``, ``frame`` (index of the camera frame in its run, also the image index),
``t_ns``, ``stamp_ns``, ``t_s`` (seconds since the run's first message), ``action`` and ``primitive_index``
(the primitive active at the frame; None and -1 before the run's first primitive, and at every frame of a run
whose primitive channel has no messages, such as a bag imported with ``primitive: none``: the action-conditioned
estimators read such a frame as the domain's first action, ``nistbench.estimation.pred.action_index``, and
Manual's contact rule, which waits for a primitive after Prepare, stays at FREE), the signals, ``truth_state`` and ``truth:<predicate>`` where the run has
ground truth, and ``label`` where labels were given.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.atomic import write_parquet_atomic
from nistbench.cache import code_digest
from nistbench.cache import key as content_key
from nistbench.dataset.manifest import Dataset
from nistbench.progress import track
from nistbench.recording import Run, read_run
from nistbench.workers import process_pool

SIGNALS: dict[str, tuple[str, ...]] = {
    "pose": ("x_m", "y_m", "z_m"),
    "twist": ("vx_mps", "vy_mps", "vz_mps", "wx_radps", "wy_radps", "wz_radps"),
    "wrench": ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm"),
}
def _norm(c, *names):
    return np.linalg.norm(np.column_stack([np.asarray(c[n], dtype=float) for n in names]), axis=1)


DERIVED = {  # derived per sample, before aggregation, so their min/max are exact; ``c`` maps columns to arrays
    "force_norm_n": ("wrench", lambda c: _norm(c, "fx_n", "fy_n", "fz_n")),
    "torque_norm_nm": ("wrench", lambda c: _norm(c, "tx_nm", "ty_nm", "tz_nm")),
    "lateral_speed_mps": ("twist", lambda c: np.hypot(np.asarray(c["vx_mps"], dtype=float),
                                                      np.asarray(c["vy_mps"], dtype=float))),
}
STREAMS_READ = ("pose", "twist", "wrench", "image", "primitive", "truth")


def signal_names() -> list[str]:
    return [c for cols in SIGNALS.values() for c in cols] + list(DERIVED)


def _latest(sample_t: pd.Series | np.ndarray, frame_t: np.ndarray) -> np.ndarray:
    """Index of the last sample at or before each frame time; -1 where there is none (no look-ahead)."""
    return np.searchsorted(np.asarray(sample_t, dtype=np.int64), frame_t, side="right") - 1


def _interval_stats(sample_t: np.ndarray, values: np.ndarray, frame_t: np.ndarray) -> dict[str, np.ndarray]:
    """Latest value and mean/min/max over each frame's interval; ``values`` is (N, K), result rows per frame."""
    end = _latest(sample_t, frame_t) + 1  # samples [0, end) are at or before the frame
    start = np.concatenate([[0], end[:-1]])
    count = end - start
    n_frames, k = len(frame_t), values.shape[1]
    last = np.full((n_frames, k), np.nan)
    has = end > 0
    last[has] = values[end[has] - 1]
    mean, lo, hi = last.copy(), last.copy(), last.copy()
    nonempty = count > 0
    if nonempty.any() and len(values):
        starts = start[nonempty]
        sums = np.add.reduceat(values, starts, axis=0)
        mins = np.minimum.reduceat(values, starts, axis=0)
        maxs = np.maximum.reduceat(values, starts, axis=0)
        # reduceat reduces up to the next start; intervals are contiguous, so only the last one can overrun
        tail = end[nonempty][-1]
        if tail < len(values):
            idx = starts[-1]
            sums[-1] = values[idx:tail].sum(axis=0)
            mins[-1] = values[idx:tail].min(axis=0)
            maxs[-1] = values[idx:tail].max(axis=0)
        mean[nonempty] = sums / count[nonempty, None]
        lo[nonempty], hi[nonempty] = mins, maxs
    return {"last": last, "mean": mean, "min": lo, "max": hi, "count": count}


def _twist_of(pose: pd.DataFrame) -> pd.DataFrame:
    """The twist table of a run that records none: backward differences of its poses (``nistbench.kinematics``),
    at their log times."""
    from nistbench.kinematics import backward_twist

    kept, twist = backward_twist(pose["t_ns"].to_numpy(np.int64),
                                 pose[["x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"]].to_numpy(float))
    df = pd.DataFrame(twist, columns=list(SIGNALS["twist"]))
    df.insert(0, "t_ns", pose["t_ns"].to_numpy(np.int64)[kept])
    return df


def run_frames(run: Run, *, labels: pd.DataFrame | None = None) -> pd.DataFrame:
    """The frames table of one run. ``labels``: segments with ``start_ns``, ``end_ns``, ``state``."""
    images = run.images
    frame_t = images["t_ns"].to_numpy(np.int64)
    out: dict[str, object] = {
        "run_id": run.run_id,
        "task": run.info.task,
        "frame": np.arange(len(images), dtype=np.int64),
        "t_ns": frame_t,
        "stamp_ns": images["stamp_ns"].to_numpy(np.int64),
        "t_s": (frame_t - run.start_ns) / 1e9,
    }
    prim = run.primitive
    if len(prim):
        k = _latest(prim["t_ns"], frame_t)
        out["action"] = np.where(k >= 0, prim["name"].to_numpy(object)[np.maximum(k, 0)], None)
        out["primitive_index"] = np.where(k >= 0, prim["index"].to_numpy(np.int64)[np.maximum(k, 0)], -1)
    else:  # a run without primitive messages: no frame has a primitive
        out["action"] = np.full(len(frame_t), None, dtype=object)
        out["primitive_index"] = np.full(len(frame_t), -1, dtype=np.int64)

    counts = []
    for stream, columns in SIGNALS.items():
        df = run.streams[stream]
        if stream == "twist" and not len(df) and len(run.pose) > 1:  # v1.1: a run may record no twist
            df = _twist_of(run.pose)
        derived = [name for name, (src, _) in DERIVED.items() if src == stream]
        values = np.column_stack([df[c].to_numpy(float) for c in columns]
                                 + [DERIVED[name][1](df) for name in derived]) if len(df) else \
            np.empty((0, len(columns) + len(derived)))
        stats = _interval_stats(df["t_ns"].to_numpy(np.int64), values, frame_t)
        for j, name in enumerate((*columns, *derived)):
            out[name] = stats["last"][:, j]
            for agg in ("mean", "min", "max"):
                out[f"{name}_{agg}"] = stats[agg][:, j]
        counts.append(stats["count"])
    out["n_samples"] = np.min(counts, axis=0).astype(np.int64)

    table = pd.DataFrame(out)
    truth = run.truth
    if truth is not None and len(truth):
        idx = _latest(truth["t_ns"], frame_t)
        before_truth = idx < 0  # frames before the first truth message have none
        table["truth_state"] = np.where(before_truth, None, truth["state"].to_numpy(object)[np.maximum(idx, 0)])
        predicates = run.domain.predicate_names if run.domain is not None else \
            [c for c in truth.columns if isinstance(truth[c].dtype, pd.BooleanDtype)]
        for name in predicates:
            values = truth[name].to_numpy(dtype=object, na_value=pd.NA)[np.maximum(idx, 0)]
            values[before_truth] = pd.NA
            table[f"truth:{name}"] = pd.array(values, dtype="boolean")
    if labels is not None:
        table["label"] = expand_segments(labels, frame_t)
    return table


def expand_segments(segments: pd.DataFrame, t_ns: np.ndarray) -> np.ndarray:
    """Per-time state of segments [start_ns, end_ns) (the last segment includes its end); None where uncovered."""
    seg = segments.sort_values("start_ns")
    if seg.empty:
        return np.full(len(t_ns), None, dtype=object)
    starts, ends = seg["start_ns"].to_numpy(np.int64), seg["end_ns"].to_numpy(np.int64)
    i = np.searchsorted(starts, t_ns, side="right") - 1
    inside = (i >= 0) & ((t_ns < ends[np.maximum(i, 0)]) | ((i == len(seg) - 1) & (t_ns == ends[-1])))
    return np.where(inside, seg["state"].to_numpy(object)[np.maximum(i, 0)], None)


def _one(path: str, cache_path: str | None = None) -> pd.DataFrame:
    """The frames of one run, through its per-run cache file when given (a changed run rebuilds alone)."""
    if cache_path is not None and Path(cache_path).exists():
        return pd.read_parquet(cache_path)
    table = run_frames(read_run(path, streams=STREAMS_READ))
    if cache_path is not None:
        write_parquet_atomic(table, Path(cache_path))
    return table


def _cache_key(dataset: Dataset, labels: Mapping[str, pd.DataFrame] | None) -> str:
    return content_key({
        "code": code_digest(__name__),  # the table's definition: a change rebuilds every cache
        "runs": sorted(zip(dataset.manifest["run_id"], dataset.manifest["content_key"])),
        "labels": None if labels is None else dict(labels),
    }, length=24)


def frames(dataset: Dataset | str | Path, *, labels: Mapping[str, pd.DataFrame] | None = None, cache: bool = True,
           jobs: int = 1, progress: bool = False) -> pd.DataFrame:
    """The frames table of every run of ``dataset``, cached as Parquet keyed by the runs' content.

    ``labels`` maps run ids to label segments (``start_ns``, ``end_ns``, ``state``); it fills the ``label``
    column. A second call on unchanged runs reads one cached table; after a run changes, only that run is read
    again (every run's frames are also cached on their own, keyed by its content).
    """
    if not isinstance(dataset, Dataset):
        dataset = Dataset.open(dataset, progress=progress)
    key = _cache_key(dataset, labels)
    cache_path = dataset.cache_dir() / f"frames-{key}.parquet"
    if cache and cache_path.exists():
        return pd.read_parquet(cache_path)
    paths = [str(dataset.root / rel) for rel in dataset.manifest["path"]]
    runs_dir = cache_path.parent / "runs"
    code = code_digest(__name__)
    run_caches = [str(runs_dir / f"{run_id}-{content_key(content, code)}.parquet") if cache else None
                  for run_id, content in zip(dataset.run_ids, dataset.manifest["content_key"])]
    if jobs > 1:
        with process_pool(jobs) as pool:
            parts = list(track(pool.map(_one, paths, run_caches), "frames table", total=len(paths),
                               enabled=progress))
    else:
        parts = list(track(map(_one, paths, run_caches), "frames table", total=len(paths), enabled=progress))
    if labels is not None:
        parts = [p.assign(label=expand_segments(labels[run_id], p["t_ns"].to_numpy()) if run_id in labels else None)
                 for run_id, p in zip(dataset.run_ids, parts)]
    table = pd.concat(parts, ignore_index=True)
    table["run_id"] = table["run_id"].astype("category")
    table["task"] = table["task"].astype("category")
    if cache:
        write_parquet_atomic(table, cache_path)
    return table


class FrameBuilder:
    """The frames table built online, one row per camera frame, from samples as they arrive: the streaming twin
    of ``run_frames`` (a closed loop feeds its estimator these rows). Feed ``sample``/``primitive`` in time
    order and call ``frame`` at each camera frame, after every sample at or before it; the row has the same
    values as ``run_frames`` gives for the recorded run (``tests/dataset/test_frames.py`` checks it)."""

    def __init__(self, *, run_id: str, task: str, start_ns: int) -> None:
        self.run_id, self.task, self.start_ns = run_id, task, int(start_ns)
        self.index = 0
        self.action: str | None = None
        self.primitive_index = -1
        names = {stream: list(cols) + [n for n, (src, _) in DERIVED.items() if src == stream]
                 for stream, cols in SIGNALS.items()}
        self.names = names
        self.pending: dict[str, list[np.ndarray]] = {s: [] for s in SIGNALS}
        self.last: dict[str, np.ndarray] = {s: np.full(len(n), np.nan) for s, n in names.items()}

    def sample(self, stream: str, values: Mapping[str, float]) -> None:
        """One sample of ``pose``, ``twist`` or ``wrench`` (its signal columns, e.g. ``fx_n``)."""
        raw = [float(values[c]) for c in SIGNALS[stream]]
        columns = {c: np.array([v]) for c, v in zip(SIGNALS[stream], raw)}
        derived = [DERIVED[n][1](columns)[0] for n, (src, _) in DERIVED.items() if src == stream]
        self.pending[stream].append(np.array([*raw, *derived]))

    def primitive(self, name: str, index: int) -> None:
        self.action, self.primitive_index = name, int(index)

    def frame(self, t_ns: int, stamp_ns: int | None = None) -> dict:
        out: dict[str, object] = {"run_id": self.run_id, "task": self.task, "frame": self.index, "t_ns": int(t_ns),
                                  "stamp_ns": int(t_ns if stamp_ns is None else stamp_ns),
                                  "t_s": (int(t_ns) - self.start_ns) / 1e9, "action": self.action,
                                  "primitive_index": self.primitive_index}
        counts = []
        for stream, names in self.names.items():
            samples = self.pending[stream]
            counts.append(len(samples))
            if samples:
                values = np.array(samples)
                self.last[stream] = values[-1]
                mean, lo, hi = values.mean(axis=0), values.min(axis=0), values.max(axis=0)
            else:  # no sample in the interval: the last value is held
                mean = lo = hi = self.last[stream]
            for j, name in enumerate(names):
                out[name] = self.last[stream][j]
                out[f"{name}_mean"], out[f"{name}_min"], out[f"{name}_max"] = mean[j], lo[j], hi[j]
            self.pending[stream] = []
        out["n_samples"] = int(min(counts))
        self.index += 1
        return out
