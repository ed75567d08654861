"""Scores of state estimates: frame accuracy and mean F1 (the paper's), per-state precision/recall/F1 and the
confusion matrix, transition-detection latency, the negative log-likelihood of the true state, and bootstrap
intervals over runs, and the expected calibration error with its reliability bins.

Frame scores use scikit-learn's own metrics, so ``accuracy`` equals ``accuracy_score`` and ``mean_f1`` equals
``f1_score(average="macro")`` over the states present in the truth or the estimate.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.metrics import accuracy_score, confusion_matrix, f1_score, precision_recall_fscore_support

__all__ = ["frame_scores", "transition_latencies", "Latency", "true_state_nll", "bootstrap_interval", "calibration"]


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


def true_state_nll(beliefs: np.ndarray, true_index: Sequence[int], *, floor: float = 1e-12) -> float:
    """Mean over frames of -log b_t(true state); beliefs (T, S), each row a distribution. Probabilities are
    floored at ``floor`` so a confident miss costs -log(floor) instead of infinity."""
    beliefs = np.asarray(beliefs, dtype=float)
    idx = np.asarray(true_index, dtype=int)
    if beliefs.ndim != 2 or beliefs.shape[0] != len(idx):
        raise ValueError(f"beliefs must be (T, S) with T = {len(idx)}, got {beliefs.shape}")
    if not np.allclose(beliefs.sum(axis=1), 1.0, atol=1e-6) or np.isnan(beliefs).any():
        raise ValueError("every belief must be a distribution (rows summing to 1, no NaN)")
    return float(-np.mean(np.log(np.maximum(beliefs[np.arange(len(idx)), idx], floor))))


def bootstrap_interval(runs: Sequence, statistic: Callable[[list], float], *, n_boot: int = 1000,
                       level: float = 0.95, random_state: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of ``statistic`` over runs: resample the runs with replacement (runs are the
    unit: frames of one run are never split), recompute the statistic on each resample."""
    runs = list(runs)
    if not runs:
        raise ValueError("no runs to resample")
    rng = np.random.default_rng(random_state)
    values = np.array([statistic([runs[i] for i in rng.integers(0, len(runs), len(runs))])
                       for _ in range(n_boot)])
    tail = (1 - level) / 2 * 100
    lo, hi = np.percentile(values, [tail, 100 - tail])
    return float(lo), float(hi)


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
