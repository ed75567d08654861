"""The review queue: the runs of a dataset, and their frames, in the order a person should look at them.

Two orderings, each a score in [0, 1] per frame and its mean per run:

* **by a model's uncertainty** (``by_model``): a saved estimator (``nistbench fit``) estimates every run;
  frame t scores u_t = 1 - max_s b_t(s), one minus its belief in its most likely state. A frame is flagged
  where max_s b_t(s) < ``UNCERTAIN`` (the labeler's "uncertain").
* **by disagreement between annotators** (``by_disagreement``): over the runs every label set labels, frame t
  with labels l_1..l_k scores d_t = 1 - max_s |{i : l_i = s}| / k, the share of annotators outside its
  majority (0 where all agree; 1/2 for two that differ). A frame is flagged where d_t > 0.

Runs come in decreasing run score (the mean over its frames), ties by run id; a run's flagged frames in time
order, each with a note of why (the model's state and belief, or what each annotator says).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nistbench.labeler.app import UNCERTAIN
from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import LabelSet
from nistbench.progress import track


@dataclass(frozen=True)
class ReviewRun:
    """One run of the queue: its score, the frames flagged (time order) and a note per flagged frame."""

    run_id: str
    score: float
    frames: np.ndarray  # (k,) int frame indices
    notes: tuple[str, ...] = field(default=())
    n_frames: int = 0

    def __post_init__(self) -> None:
        if len(self.notes) != len(self.frames):
            raise ValueError(f"{len(self.frames)} flagged frames but {len(self.notes)} notes")

    def note(self, frame: int) -> str:
        i = np.flatnonzero(self.frames == frame)
        return self.notes[int(i[0])] if i.size else ""


def _ordered(items: list[ReviewRun]) -> list[ReviewRun]:
    return sorted(items, key=lambda r: (-r.score, r.run_id))


def uncertainty(beliefs: np.ndarray) -> np.ndarray:
    """u_t = 1 - max_s b_t(s) of beliefs (T, S), each row a distribution."""
    beliefs = np.asarray(beliefs, dtype=float)
    if beliefs.ndim != 2:
        raise ValueError(f"beliefs must be (frames, states), got shape {beliefs.shape}")
    return 1.0 - beliefs.max(axis=1)


def disagreement(labels: np.ndarray) -> np.ndarray:
    """d_t = 1 - (votes of the majority state) / k for labels (k, T) of k annotators."""
    labels = np.asarray(labels, dtype=object)
    if labels.ndim != 2 or labels.shape[0] < 2:
        raise ValueError(f"labels must be (annotators >= 2, frames), got shape {labels.shape}")
    k = labels.shape[0]
    majority = np.zeros(labels.shape[1], dtype=int)
    for state in np.unique(labels.astype(str)):
        majority = np.maximum(majority, (labels == state).sum(axis=0))
    return 1.0 - majority / k


def by_model(dataset, model_path: str | Path, run_ids: Sequence[str] | None = None, *,
             progress: bool = False) -> list[ReviewRun]:
    """The queue by the uncertainty of the estimator saved at ``model_path`` (module docstring)."""
    from nistbench.dataset.frames import run_frames
    from nistbench.estimation.base import Estimator
    from nistbench.estimation.inputs import model_frames

    model = Estimator.load(model_path)
    names = np.array(model._domain().state_names, dtype=object)
    items = []
    for run_id in track(list(run_ids or dataset.run_ids), "estimating runs", enabled=progress):
        table = run_frames(dataset.read(run_id))
        if table.empty:
            continue
        beliefs = np.asarray(model.predict_proba(model_frames(model, table, dataset)), dtype=float)
        u = uncertainty(beliefs)
        flagged = np.flatnonzero(beliefs.max(axis=1) < UNCERTAIN)
        best = beliefs.argmax(axis=1)
        notes = tuple(f"the model says {names[best[t]]} at {beliefs[t, best[t]]:.2f}" for t in flagged)
        items.append(ReviewRun(run_id, float(u.mean()), flagged, notes, len(u)))
    return _ordered(items)


def by_disagreement(dataset, labelsets: Sequence[LabelSet], *, progress: bool = False) -> list[ReviewRun]:
    """The queue by the disagreement of ``labelsets`` (two or more) over the runs all of them label."""
    if len(labelsets) < 2:
        raise LabelError(f"a disagreement review needs two or more label sets, got {len(labelsets)}")
    sets = [LabelSet.open(s.folder) for s in labelsets]
    names = [s.annotator for s in sets]
    if len(set(names)) < len(names):
        raise LabelError(f"the label sets must differ, got {', '.join(names)}")
    runs = set(dataset.run_ids)
    for s in sets:
        runs &= set(s.run_ids())
    if not runs:
        raise LabelError(f"no run of {dataset.root} is labelled by all of {', '.join(names)}")
    from nistbench.dataset import frames

    table = frames(dataset)  # the cached frames table: every run's camera frame times, read once
    times = {run_id: g.sort_values("frame")["t_ns"].to_numpy(np.int64)
             for run_id, g in table.groupby("run_id", observed=True)}
    items = []
    for run_id in track(sorted(runs), "comparing labels", enabled=progress):
        t = times[str(run_id)]
        labels = np.array([s.read(run_id).states_at(t) for s in sets], dtype=object)
        d = disagreement(labels)
        flagged = np.flatnonzero(d > 0)
        notes = tuple(", ".join(f"{n} {labels[i, f]}" for i, n in enumerate(names)) for f in flagged)
        items.append(ReviewRun(run_id, float(d.mean()), flagged, notes, len(t)))
    return _ordered(items)


def spans(frames: np.ndarray) -> list[list[int]]:
    """Sorted frame indices as [first, last] spans of consecutive frames."""
    frames = np.asarray(frames, dtype=int)
    if not frames.size:
        return []
    cut = np.flatnonzero(np.diff(frames) != 1) + 1
    return [[int(g[0]), int(g[-1])] for g in np.split(frames, cut)]


def to_dict(items: Sequence[ReviewRun], *, kind: str, source: str) -> dict:
    """The queue as JSON-ready data (``labels review --out``): per run its score, frame count and flagged
    frames as [first, last] spans."""
    return {"format": "nistbench-review/1", "kind": kind, "source": source,
            "runs": [{"run_id": r.run_id, "score": round(r.score, 6), "frames": r.n_frames,
                      "flagged": spans(r.frames)} for r in items]}


def to_json(items: Sequence[ReviewRun], *, kind: str, source: str) -> str:
    """:func:`to_dict` as JSON text, one run per line."""
    data = to_dict(items, kind=kind, source=source)
    runs = ",\n".join(json.dumps(r) for r in data.pop("runs"))
    return json.dumps(data)[:-1] + f', "runs": [\n{runs}\n]}}\n'
