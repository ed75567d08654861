"""Scores of state estimates: frame accuracy and mean F1 (the paper's), per-state precision/recall/F1 and the
confusion matrix, transition-detection latency, the negative log-likelihood of the true state, the expected
calibration error with its reliability bins, and the bootstrap over test runs (or tasks, then runs) behind every
published interval and paired difference.

Frame scores use scikit-learn's own metrics, so ``accuracy`` equals ``accuracy_score`` and ``mean_f1`` equals
``f1_score(average="macro")`` over the states present in the truth or the estimate.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.metrics import accuracy_score, confusion_matrix, f1_score, precision_recall_fscore_support

__all__ = ["Latency", "bootstrap_resamples", "calibration", "confusion_counts", "frame_scores", "nll_of_log_probs",
           "paired_p_value", "percentile_interval", "pooled_scores", "transition_latencies", "true_state_nll"]


def frame_scores(y_true: Sequence[str], y_pred: Sequence[str], *, order: Sequence[str] | None = None) -> dict:
    """Frame accuracy, mean F1 over states, per-state precision/recall/F1/support and the confusion matrix.

    The states scored are those present in ``y_true`` or ``y_pred``; ``order`` (e.g. the domain's states) only
    orders them (default: sorted). The confusion matrix has true states as rows, estimates as columns.
    """
    y_true, y_pred = np.asarray(y_true, dtype=object), np.asarray(y_pred, dtype=object)
    if y_true.shape != y_pred.shape or y_true.ndim != 1:
        raise ValueError(f"y_true and y_pred must be 1-d and the same length, got {y_true.shape} and "
                         f"{y_pred.shape}")
    if len(y_true) == 0:
        raise ValueError("no frames to score")
    present = set(y_true) | set(y_pred)
    labels = [s for s in order if s in present] if order is not None else sorted(present)
    labels += sorted(present - set(labels))  # states outside ``order`` still count
    precision, recall, f1, support = precision_recall_fscore_support(y_true, y_pred, labels=labels,
                                                                     zero_division=0)
    return {
        "accuracy": float(accuracy_score(y_true, y_pred)),
        "mean_f1": float(f1_score(y_true, y_pred, labels=labels, average="macro", zero_division=0)),
        "states": labels,
        "per_state": {s: {"precision": float(p), "recall": float(r), "f1": float(f), "support": int(n)}
                      for s, p, r, f, n in zip(labels, precision, recall, f1, support)},
        "confusion": confusion_matrix(y_true, y_pred, labels=labels),
    }


@dataclass(frozen=True)
class Latency:
    """One true entry into ``state`` at frame ``frame``: the estimate entered it ``delay_s`` later, or never
    while the true state lasted (``delay_s`` None: a miss)."""

    state: str
    frame: int
    delay_s: float | None

    @property
    def missed(self) -> bool:
        return self.delay_s is None


def transition_latencies(true_states: Sequence[str], estimated: Sequence[str],
                         t_s: Sequence[float] | None = None) -> list[Latency]:
    """For each true entry into a state (a change of the true state, after the first frame) of one run, the delay
    until the estimate is in that state: 0 if it already is, a miss if it never is before the true state changes
    again. ``t_s``: frame times in seconds (default: frame indices)."""
    true_states, estimated = list(true_states), list(estimated)
    if len(true_states) != len(estimated):
        raise ValueError("true and estimated state sequences differ in length")
    t = np.arange(len(true_states), dtype=float) if t_s is None else np.asarray(t_s, dtype=float)
    out = []
    n = len(true_states)
    for i in range(1, n):
        if true_states[i] == true_states[i - 1]:
            continue
        state, end = true_states[i], i
        while end < n and true_states[end] == state:
            end += 1
        hit = next((j for j in range(i, end) if estimated[j] == state), None)
        out.append(Latency(state, i, None if hit is None else float(t[hit] - t[i])))
    return out


def nll_of_log_probs(log_p_true: Sequence[float], *, floor: float = 1e-12) -> float:
    """Mean over frames of -log b_t(true state), from the log beliefs of the true state, each floored at
    log(``floor``) so a confident miss costs -log(floor) instead of infinity."""
    return float(-np.mean(np.maximum(np.asarray(log_p_true, dtype=float), np.log(floor))))


def true_state_nll(beliefs: np.ndarray, true_index: Sequence[int], *, floor: float = 1e-12) -> float:
    """Mean over frames of -log b_t(true state); beliefs (T, S), each row a distribution (``nll_of_log_probs``
    of their true-state entries)."""
    beliefs = np.asarray(beliefs, dtype=float)
    idx = np.asarray(true_index, dtype=int)
    if beliefs.ndim != 2 or beliefs.shape[0] != len(idx):
        raise ValueError(f"beliefs must be (T, S) with T = {len(idx)}, got {beliefs.shape}")
    if not np.allclose(beliefs.sum(axis=1), 1.0, atol=1e-6) or np.isnan(beliefs).any():
        raise ValueError("every belief must be a distribution (rows summing to 1, no NaN)")
    with np.errstate(divide="ignore"):
        return nll_of_log_probs(np.log(beliefs[np.arange(len(idx)), idx]), floor=floor)


def confusion_counts(y_true: Sequence[int], y_pred: Sequence[int], n_states: int) -> np.ndarray:
    """(S, S) counts of (true, estimated) state indices: row = truth, column = estimate."""
    y_true, y_pred = np.asarray(y_true, dtype=int), np.asarray(y_pred, dtype=int)
    if y_true.shape != y_pred.shape:
        raise ValueError(f"true and estimated indices differ in shape: {y_true.shape} and {y_pred.shape}")
    return np.bincount(y_true * n_states + y_pred, minlength=n_states * n_states).reshape(n_states, n_states)


def pooled_scores(confusions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Accuracy and mean F1 of each of a stack of confusions (B, S, S), as ``frame_scores`` gives them on the
    frames behind each: F1_s = 2 TP_s / (row_s + column_s), averaged over the states present (in the truth or the
    estimate)."""
    c = np.asarray(confusions)
    if c.ndim != 3 or c.shape[1] != c.shape[2]:
        raise ValueError(f"confusions must be (B, S, S), got {c.shape}")
    tp = np.diagonal(c, axis1=1, axis2=2).astype(float)
    rows, cols = c.sum(axis=2), c.sum(axis=1)
    acc = tp.sum(axis=1) / np.maximum(c.sum(axis=(1, 2)), 1)
    f1 = np.where(rows + cols > 0, 2 * tp / np.maximum(rows + cols, 1), 0.0)
    present = (rows + cols) > 0
    return acc, (f1 * present).sum(axis=1) / np.maximum(present.sum(axis=1), 1)


def bootstrap_resamples(unit_groups: Mapping[str, str], *, by_group: bool, n_boot: int = 1000,
                        seed: int = 0) -> list[list[str]]:
    """``n_boot`` resamples of the units (test runs), each a list of unit ids with repeats. ``by_group``: draw
    the groups (tasks) with replacement, then within each drawn group its units with replacement (the group is the
    unit of generalization); otherwise draw the units. Units are sorted first, so the draws depend only on the
    ids and ``seed``."""
    rng = np.random.default_rng(seed)
    units = sorted(unit_groups)
    if not units:
        raise ValueError("no units to resample")
    if not by_group:
        return [[units[i] for i in rng.integers(0, len(units), len(units))] for _ in range(n_boot)]
    groups = sorted(set(unit_groups.values()))
    members = {g: [u for u in units if unit_groups[u] == g] for g in groups}
    out = []
    for _ in range(n_boot):
        drawn = []
        for g in (groups[i] for i in rng.integers(0, len(groups), len(groups))):
            drawn += [members[g][i] for i in rng.integers(0, len(members[g]), len(members[g]))]
        out.append(drawn)
    return out


def percentile_interval(values: Sequence[float], *, level: float = 0.95) -> tuple[float, float]:
    """The percentile bootstrap interval: the (1 - level)/2 and (1 + level)/2 quantiles of the resampled
    statistic (numpy's linear interpolation)."""
    tail = round(50 * (1 - level), 12)  # percent in each tail: 2.5 exactly for 0.95
    lo, hi = np.percentile(np.asarray(values, dtype=float), [tail, 100 - tail])
    return float(lo), float(hi)


def paired_p_value(differences: Sequence[float]) -> float:
    """Two-sided bootstrap p-value of resampled differences: twice the smaller share on either side of 0, at
    most 1."""
    d = np.asarray(differences, dtype=float)
    return float(min(1.0, 2 * min(np.mean(d <= 0), np.mean(d >= 0))))


def calibration(confidence: Sequence[float], correct: Sequence[bool], *, n_bins: int = 10) -> dict:
    """Expected calibration error (Guo et al. 2017) of estimates with belief ``confidence`` in the estimated
    state and whether each was ``correct``: the frames are binned by confidence into ``n_bins`` equal-width bins
    of [0, 1] (a bin holds (low, high], the first one [0, high]), and

        ECE = Σ_b (n_b / N) · |accuracy_b - mean confidence_b|.

    Returns {"ece": float, "bins": [{"low", "high", "count", "confidence", "accuracy"} per bin]} (empty bins:
    count 0, confidence and accuracy NaN)."""
    conf = np.asarray(confidence, dtype=float)
    hit = np.asarray(correct, dtype=bool)
    if conf.shape != hit.shape or conf.ndim != 1:
        raise ValueError(f"confidence and correct must be 1-d and the same length, got {conf.shape} and {hit.shape}")
    if not len(conf):
        raise ValueError("no frames to score")
    if np.isnan(conf).any() or (conf < 0).any() or (conf > 1 + 1e-9).any():
        raise ValueError("confidences must be probabilities in [0, 1]")
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    which = np.clip(np.searchsorted(edges, conf, side="left") - 1, 0, n_bins - 1)
    bins, ece = [], 0.0
    for b in range(n_bins):
        m = which == b
        n = int(m.sum())
        c, a = (float(conf[m].mean()), float(hit[m].mean())) if n else (float("nan"), float("nan"))
        if n:
            ece += n / len(conf) * abs(a - c)
        bins.append({"low": float(edges[b]), "high": float(edges[b + 1]), "count": n, "confidence": c, "accuracy": a})
    return {"ece": float(ece), "bins": bins}
