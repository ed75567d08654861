"""Agreement between two label sets of one dataset (two annotators, or an annotator and the ground truth)."""

from __future__ import annotations

import numpy as np
from sklearn.metrics import cohen_kappa_score

from nistbench.bench.metrics import frame_scores
from nistbench.domain import Domain
from nistbench.labels.labelset import LabelError, LabelProblems, LabelSet, frame_times, validate


def _boundaries(states: np.ndarray, t_ns: np.ndarray) -> list[tuple[int, str]]:
    change = np.flatnonzero(states[1:] != states[:-1]) + 1
    return [(int(t_ns[i]), str(states[i])) for i in change]


def agreement(dataset, a: LabelSet, b: LabelSet, domain: Domain) -> dict:
    """Frame agreement, Cohen's kappa, per-state F1 of ``b`` against ``a`` over the runs both label, and the
    offsets of the boundaries: for each change of state in ``a``, the nearest change into the same state in
    ``b`` of the same run (b minus a, in seconds: the median of the signed offsets says whether ``b`` is early
    or late; the others are of their absolute values); a change with none in ``b`` is unmatched.

    Both sets' files of those runs get the checks of ``labels check`` first (readable, contiguous segments
    covering every frame, ``domain``'s states and transitions): any problem is a :class:`LabelProblems`, one
    ``path: problem`` line each, and nothing is scored."""
    a, b = LabelSet.open(a.folder), LabelSet.open(b.folder)
    runs = sorted(set(a.run_ids()) & set(b.run_ids()) & set(dataset.run_ids))
    if not runs:
        raise LabelError(f"{a.folder} and {b.folder} label no common run of {dataset.root}")
    frames, labels, problems = {}, {}, []
    sets = {a.folder: a, b.folder: b}  # one set given twice is checked once
    for run_id in runs:
        for folder, labelset in sets.items():
            try:
                labels[folder, run_id] = run = labelset.read(run_id)
            except LabelError as exc:
                problems.append(str(exc))  # "path: problem"
                continue
            if run_id not in frames:
                frames[run_id] = frame_times(dataset, run_id)
            problems += [f"{labelset.path(run_id)}: {p}" for p in validate(run, domain, frame_t=frames[run_id])]
    if problems:
        raise LabelProblems(problems)
    ya, yb, offsets, unmatched = [], [], [], 0
    for run_id in runs:
        t = frames[run_id]
        sa, sb = labels[a.folder, run_id].states_at(t), labels[b.folder, run_id].states_at(t)
        ya.append(sa)
        yb.append(sb)
        ends_b = _boundaries(sb, t)
        for t_a, state in _boundaries(sa, t):
            candidates = [t_b for t_b, s in ends_b if s == state]
            if candidates:
                offsets.append((min(candidates, key=lambda t_b: abs(t_b - t_a)) - t_a) / 1e9)
            else:
                unmatched += 1
    ya, yb = np.concatenate(ya).astype(object), np.concatenate(yb).astype(object)
    scores = frame_scores(ya, yb, order=domain.state_names)
    signed = np.array(offsets) if offsets else np.array([np.nan])
    off = np.abs(signed)
    return {"runs": len(runs), "frames": len(ya), "agreement": scores["accuracy"],
            "kappa": float(cohen_kappa_score(ya, yb)), "mean_f1": scores["mean_f1"],
            "per_state": scores["per_state"], "boundaries": len(offsets) + unmatched, "unmatched": unmatched,
            "offset_median_s": float(np.median(off)), "offset_mean_s": float(np.mean(off)),
            "offset_max_s": float(np.max(off)), "offset_signed_median_s": float(np.median(signed))}
