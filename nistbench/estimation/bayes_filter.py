"""The discrete Bayes filter over symbolic states, in log space.

    b_0(s) ∝ prior(s) · O(o_0 | s)
    b_t(s) ∝ O(o_t | s, a_t) · Σ_s' T(s | s', a_t) · b_{t-1}(s')        (t >= 1)

``forward_filter`` runs it over a whole sequence, and ``OnlineFilter`` one step at a time. Both give the same
beliefs for the same inputs. Beliefs and likelihoods stay in log space; each prediction shifts the log belief by
its maximum and takes one matrix product with the transition probabilities (the scaled forward algorithm), so
nothing overflows.

When an observation has zero likelihood under every state the prediction allows, the product is all zero and
the belief would be NaN. Such a step restarts from the observation alone (b_t ∝ O(o_t | s)). If no state
explains the observation at all, the step keeps the prediction, and as a last resort the belief is uniform.
The number of these fallbacks is reported, so the belief always sums to 1 and is never silently NaN.

The recursion (``_predict``, ``_update`` and the loop over frames, ``_forward``) is compiled with numba and cached
on disk (``cache=True``: in ``__pycache__`` beside this file, or where ``NUMBA_CACHE_DIR`` says). The first call
after an install or an edit of this file compiles it (4-7 s on the 2-core VM); every later process loads it (about
0.5 s, nearly all of it numba's own start-up, once per process). ``OnlineFilter`` does that at construction, not
on its first frame. Both entry points run the same compiled functions.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["forward_filter", "OnlineFilter", "transition_from_counts", "prior_from_counts"]


@numba.njit(cache=True)
def _lse(x: np.ndarray) -> float:
    """log Σ exp(x) of a vector; -inf if every entry is -inf, or if one is NaN or +inf (its maximum is not
    finite)."""
    m = -np.inf
    for v in x:
        if not v < np.inf:  # NaN or +inf
            return -np.inf
        m = max(m, v)
    if m == -np.inf:
        return -np.inf
    total = 0.0
    for v in x:
        total += np.exp(v - m)
    return m + np.log(total)


@numba.njit(cache=True)
def _predict(log_b: np.ndarray, transition: np.ndarray, out: np.ndarray) -> None:
    """out(s) = log Σ_s' T(s | s') b(s') for every s: the belief is shifted by its maximum, so the product with
    the (probability-space) transition matrix (S, S) cannot overflow; log 0 = -inf."""
    s = log_b.shape[0]
    m = log_b.max()
    w = np.exp(log_b - m)
    for j in range(s):
        acc = 0.0
        for i in range(s):
            acc += w[i] * transition[i, j]
        out[j] = np.log(acc) + m


@numba.njit(cache=True)
def _update(predicted: np.ndarray, log_likelihood: np.ndarray, out: np.ndarray) -> bool:
    """out = the normalized log posterior; True if it had to fall back: to the likelihood alone (the prediction
    rules the observation out), then to the prediction alone (no state explains the observation), then to
    uniform."""
    s = predicted.shape[0]
    for i in range(3):
        for j in range(s):
            if i == 0:
                out[j] = predicted[j] + log_likelihood[j]
            elif i == 1:
                out[j] = log_likelihood[j]
            else:
                out[j] = predicted[j]
        z = _lse(out)
        if z > -np.inf:
            for j in range(s):
                out[j] -= z
            return i > 0
    out[:] = -np.log(s)
    return True


@numba.njit(cache=True)
def _forward(log_prior: np.ndarray, transition: np.ndarray, log_likelihood: np.ndarray, actions: np.ndarray,
             out: np.ndarray) -> int:
    """The log beliefs of every frame into out (T, S); returns the number of steps that fell back.
    ``transition`` (A, S, S) is in probability space."""
    predicted = np.empty(log_prior.shape[0])
    restarts = 0
    for t in range(log_likelihood.shape[0]):
        if t == 0:
            predicted[:] = log_prior
        else:
            _predict(out[t - 1], transition[actions[t]], predicted)
        restarts += _update(predicted, log_likelihood[t], out[t])
    return restarts


def _check(log_prior, log_transition, log_likelihood, actions):
    log_prior = np.asarray(log_prior, dtype=float)
    log_transition = np.asarray(log_transition, dtype=float)
    log_likelihood = np.asarray(log_likelihood, dtype=float)
    actions = np.asarray(actions)
    if log_prior.ndim != 1:
        raise ValueError(f"log_prior must have shape (S,), got {log_prior.shape}")
    s = log_prior.shape[0]
    if log_transition.ndim != 3 or log_transition.shape[1:] != (s, s):
        raise ValueError(f"log_transition must have shape (A, {s}, {s}), got {log_transition.shape}")
    if log_likelihood.ndim != 2 or log_likelihood.shape[1] != s:
        raise ValueError(f"log_likelihood must have shape (T, {s}), got {log_likelihood.shape}")
    if actions.shape != (log_likelihood.shape[0],) or not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"actions must be {log_likelihood.shape[0]} integers, got shape {actions.shape} "
                         f"of {actions.dtype}")
    if actions.size and (actions.min() < 0 or actions.max() >= log_transition.shape[0]):
        raise ValueError(f"actions must index the {log_transition.shape[0]} transition matrices")
    if np.isnan(log_prior).any() or np.isnan(log_transition).any() or np.isnan(log_likelihood).any():
        raise ValueError("NaN in the filter's inputs")
    return log_prior, log_transition, log_likelihood, actions


def forward_filter(log_prior, log_transition, log_likelihood, actions, *, return_restarts: bool = False):
    """Filtered beliefs (T, S), each row summing to 1.

    ``log_prior`` (S,), ``log_transition`` (A, S, S) indexed ``[a, s_prev, s]``, ``log_likelihood`` (T, S),
    ``actions`` (T,) ints. b_0 ∝ prior · O(o_0); each later step applies T under ``actions[t]``, then the
    likelihood. With ``return_restarts``, it also returns how many steps fell back (see the module docstring).
    """
    log_prior, log_transition, log_likelihood, actions = _check(log_prior, log_transition, log_likelihood,
                                                                actions)
    transition = np.ascontiguousarray(np.exp(log_transition))
    out = np.empty(log_likelihood.shape)
    restarts = int(_forward(np.ascontiguousarray(log_prior), transition, np.ascontiguousarray(log_likelihood),
                            np.ascontiguousarray(actions, dtype=np.intp), out))
    out = np.exp(out)
    out /= out.sum(axis=1, keepdims=True)  # exact normalization after exp
    return (out, restarts) if return_restarts else out


class OnlineFilter:
    """The same recursion, one frame at a time: ``step(log_likelihood_t, action_t) -> belief_t``."""

    def __init__(self, log_prior, log_transition) -> None:
        self.log_prior = np.asarray(log_prior, dtype=float)
        self.log_transition = np.asarray(log_transition, dtype=float)
        _check(self.log_prior, self.log_transition, np.zeros((0, self.log_prior.shape[0])), np.zeros(0, int))
        self._transition = np.ascontiguousarray(np.exp(self.log_transition))
        # the compiled step functions are loaded (or compiled) here, not on the first frame
        _update(np.zeros(1), np.zeros(1), np.empty(1))
        _predict(np.zeros(1), np.ones((1, 1)), np.empty(1))
        self.log_belief: np.ndarray | None = None
        self.restarts = 0

    def reset(self) -> None:
        self.log_belief = None
        self.restarts = 0

    def step(self, log_likelihood, action: int) -> np.ndarray:
        """The belief after this frame. Only the frame is checked here; the model was checked once, at
        construction (a per-step check of the whole transition array would be O(A·S²) on the hot path)."""
        log_likelihood = np.asarray(log_likelihood, dtype=float)
        if log_likelihood.shape != self.log_prior.shape or np.isnan(log_likelihood).any():
            raise ValueError(f"log_likelihood must be {self.log_prior.shape[0]} numbers without NaN, got "
                             f"shape {log_likelihood.shape}")
        if not 0 <= action < self._transition.shape[0]:
            raise ValueError(f"actions must index the {self._transition.shape[0]} transition matrices")
        log_likelihood = np.ascontiguousarray(log_likelihood)
        log_belief = np.empty(log_likelihood.shape)
        if self.log_belief is None:
            predicted = np.ascontiguousarray(self.log_prior)
        else:
            predicted = np.empty(log_likelihood.shape)
            _predict(self.log_belief, self._transition[action], predicted)
        fell_back = _update(predicted, log_likelihood, log_belief)
        self.log_belief = log_belief
        self.restarts += fell_back
        belief = np.exp(self.log_belief)
        return belief / belief.sum()


def transition_from_counts(states: list[np.ndarray], actions: list[np.ndarray], n_states: int, n_actions: int,
                           *, smoothing: float = 1.0, allowed: np.ndarray | None = None) -> np.ndarray:
    """log T (A, S, S) from visit counts in training sequences: count (a_t, s_{t-1}, s_t) over every t >= 1 of
    every sequence, add ``smoothing`` to each allowed cell (``allowed`` (S, S) bool, e.g. the domain's
    transitions plus self-loops; default all), and normalize each row. A row never visited (no counts, nothing
    allowed) becomes the identity (the state persists)."""
    counts = np.zeros((n_actions, n_states, n_states))
    for s_seq, a_seq in zip(states, actions):
        s_seq, a_seq = np.asarray(s_seq), np.asarray(a_seq)
        if len(s_seq) != len(a_seq):
            raise ValueError("each state sequence needs an action sequence of the same length")
        if len(s_seq) > 1:
            np.add.at(counts, (a_seq[1:], s_seq[:-1], s_seq[1:]), 1.0)
    mask = np.ones((n_states, n_states), bool) if allowed is None else np.asarray(allowed, bool)
    counts = counts + smoothing * mask[None]
    totals = counts.sum(axis=2, keepdims=True)
    eye = np.broadcast_to(np.eye(n_states), counts.shape)
    probs = np.where(totals > 0, counts / np.where(totals > 0, totals, 1.0), eye)
    with np.errstate(divide="ignore"):
        return np.log(probs)


def prior_from_counts(states: list[np.ndarray], n_states: int, *, smoothing: float = 1.0,
                      allowed: np.ndarray | None = None) -> np.ndarray:
    """log b_0 (S,) from the first state of each training sequence, with additive smoothing on the ``allowed``
    (S,) bool states (e.g. the domain's initial states; default every state). Other states keep their counts
    (zero if never first)."""
    counts = np.where(np.ones(n_states, bool) if allowed is None else np.asarray(allowed, bool),
                      float(smoothing), 0.0)
    for s_seq in states:
        if len(s_seq):
            counts[int(np.asarray(s_seq)[0])] += 1.0
    if counts.sum() == 0:
        counts[:] = 1.0
    with np.errstate(divide="ignore"):
        return np.log(counts / counts.sum())
