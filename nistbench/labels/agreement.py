"""Agreement between two label sets of one dataset (two annotators, or an annotator and the ground truth).

Beside frame agreement, kappa, per-state F1 and the offsets of the boundaries, a boundary F1 at a time tolerance,
as Kinetics-GEBD scores event boundaries (docs/simulator-v2-references.md §6, L5): the changes of state of both
sets, whatever the states, are matched one to one within ``tolerance_s`` in each run, as many as can be
(:func:`match_boundaries`); precision = matched / boundaries of B, recall = matched / boundaries of A, and
F1 = 2 · matched / (boundaries of A + boundaries of B), their harmonic mean.
"""

from __future__ import annotations

import numpy as np
from sklearn.metrics import cohen_kappa_score

from nistbench.domain import Domain
from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import LabelProblems, LabelSet, frame_times, validate
from nistbench.metrics import frame_scores


def _boundaries(states: np.ndarray, t_ns: np.ndarray) -> list[tuple[int, str]]:
    change = np.flatnonzero(states[1:] != states[:-1]) + 1
    return [(int(t_ns[i]), str(states[i])) for i in change]


def match_boundaries(t_a_ns: np.ndarray, t_b_ns: np.ndarray, tolerance_ns: int) -> int:
    """How many boundaries of ``t_a_ns`` (n,) and ``t_b_ns`` (m,) pair up, each used at most once, when a pair
    may be at most ``tolerance_ns`` apart: the largest such matching. Taking both in time order and pairing
    each boundary of A with the earliest free one of B within reach finds it: a later boundary of A reaches
    nothing earlier than this one does, so that one of B is the one the others could least use."""
    a, b = np.sort(np.asarray(t_a_ns, dtype=np.int64)), np.sort(np.asarray(t_b_ns, dtype=np.int64))
    if a.ndim != 1 or b.ndim != 1:
        raise ValueError(f"boundary times must be (n,) and (m,), got {a.shape} and {b.shape}")
    i = j = matched = 0
    while i < len(a) and j < len(b):
        if b[j] < a[i] - tolerance_ns:  # too early for this boundary of A and every later one
            j += 1
        elif b[j] > a[i] + tolerance_ns:  # none of B left within reach of this one
            i += 1
        else:
            matched, i, j = matched + 1, i + 1, j + 1
    return matched


def agreement(dataset, a: LabelSet, b: LabelSet, domain: Domain, *, tolerance_s: float = 0.5) -> dict:
    """Frame agreement, Cohen's kappa, per-state F1 of ``b`` against ``a`` over the runs both label, and the
    offsets of the boundaries: for each change of state in ``a``, the nearest change into the same state in
    ``b`` of the same run (b minus a, in seconds: the median of the signed offsets says whether ``b`` is early
    or late; the others are of their absolute values); a change with none in ``b`` is unmatched. And the
    boundary precision, recall and F1 of ``b`` against ``a`` at ``tolerance_s`` (module docstring).

    Both sets' files of those runs get the checks of ``labels check`` first (readable, contiguous segments
    covering every frame, ``domain``'s states and transitions): any problem is a :class:`LabelProblems`, one
    ``path: problem`` line each, and nothing is scored."""
    if not (isinstance(tolerance_s, (int, float)) and np.isfinite(tolerance_s) and tolerance_s >= 0):
        raise LabelError(f"the boundary tolerance must be in [0, inf) s, got {tolerance_s!r}")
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
    n_a = n_b = matched = 0
    for run_id in runs:
        t = frames[run_id]
        sa, sb = labels[a.folder, run_id].states_at(t), labels[b.folder, run_id].states_at(t)
        ya.append(sa)
        yb.append(sb)
        ends_a, ends_b = _boundaries(sa, t), _boundaries(sb, t)
        n_a, n_b = n_a + len(ends_a), n_b + len(ends_b)
        matched += match_boundaries([t_a for t_a, _ in ends_a], [t_b for t_b, _ in ends_b],
                                    round(tolerance_s * 1e9))
        for t_a, state in ends_a:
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
            "offset_max_s": float(np.max(off)), "offset_signed_median_s": float(np.median(signed)),
            "boundary_tolerance_s": float(tolerance_s), "boundaries_b": n_b, "boundaries_matched": matched,
            "boundary_precision": matched / n_b if n_b else float("nan"),
            "boundary_recall": matched / n_a if n_a else float("nan"),
            "boundary_f1": 2 * matched / (n_a + n_b) if n_a + n_b else float("nan")}
