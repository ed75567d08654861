"""Predicate classifiers: one masked, state-balanced logistic regression per binary predicate.

For predicate p and a training frame of state s, the target is the domain's value v(s, p). Frames where v(s, p)
is unspecified are left out of p's training set, which is the paper's masked binary cross-entropy:
Σ over frames with v specified of BCE(σ(h_p(o)), v). Each frame is weighted by N / (S_present · n_state), so
every state counts the same (the paper's frame-level balancing). The classifier's output is its logit h_p(o).

The standardization and the regression are folded into one affine map h(o) = W x + b, so one frame costs one
small matrix product (online) and a test checks it equals scikit-learn's ``decision_function``.
"""

from __future__ import annotations

import copy

import numpy as np
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from nistbench import cache
from nistbench.estimation.errors import EstimatorError

FITS = cache.Memo(64)  # fitted classifiers by the content of their inputs and settings
CONSTANT_LOGIT = 5.0  # logit of a predicate seen with one value only (probability 0.993)


def state_balanced_weights(states: np.ndarray, n_states: int) -> np.ndarray:
    """Per-frame weights N / (S_present · n_state): every state present weighs the same in total."""
    counts = np.bincount(states, minlength=n_states).astype(float)
    return (len(states) / (np.count_nonzero(counts) * np.maximum(counts, 1)))[states]


class PredicateClassifiers:
    """Logistic regressions of some predicates (columns of the domain's value table) on one feature matrix.

    Fitted: ``pipelines_`` (scikit-learn, per predicate), ``w_`` (P, F), ``b_`` (P,), ``n_train_`` (frames each
    predicate was trained on: the mask), ``constant_`` (predicates with one value on every training frame where
    they are specified, e.g. no FALLEN run in training: their logit is the constant ±``CONSTANT_LOGIT``, so
    their observation model cannot tell states apart; ``pipelines_`` holds None for them)."""

    def __init__(self, *, C: float = 1.0, max_iter: int = 2000) -> None:
        self.C = C
        self.max_iter = max_iter

    def fit(self, x: np.ndarray, states: np.ndarray, table: np.ndarray, names: list[str]) -> PredicateClassifiers:
        """``table``: (S, P) domain values (1, 0, NaN unspecified) of these predicates; ``states``: (T,) indices.

        Pred and its ablations fit the same classifiers on the same frames in a benchmark fold: a fit is
        reused within a process (``FITS``, keyed by the inputs' content and the settings), as a private copy."""
        key = cache.key(x, states, table, list(names), {"C": self.C, "max_iter": self.max_iter})
        fitted = FITS(key, lambda: self._fit(x, states, table, names))
        vars(self).update(fitted)
        return self

    def _fit(self, x: np.ndarray, states: np.ndarray, table: np.ndarray, names: list[str]) -> dict:
        weight = state_balanced_weights(states, table.shape[0])
        self.pipelines_, self.n_train_, self.constant_ = [], {}, []
        w, b = [], []
        # the last mask's fitted scaler and standardized frames: consecutive predicates specified on the same frames
        # (e.g. visual-inserted, -fully-inserted, -fallen) share them
        standardized: tuple[bytes, StandardScaler, np.ndarray] | None = None
        for j, name in enumerate(names):
            target = table[states, j]
            mask = ~np.isnan(target)
            values = np.unique(target[mask])
            if len(values) < 2:  # e.g. no FALLEN run in training: the predicate cannot be learned
                if not len(values):
                    raise EstimatorError(f"predicate {name!r} is unspecified on every training frame")
                w.append(np.zeros(x.shape[1]))
                b.append(CONSTANT_LOGIT if values[0] else -CONSTANT_LOGIT)
                self.pipelines_.append(None)
                self.n_train_[name] = int(mask.sum())
                self.constant_.append(name)
                continue
            if standardized is None or standardized[0] != mask.tobytes():
                standardized = None  # frees the last one first
                scaler = StandardScaler()
                standardized = mask.tobytes(), scaler, scaler.fit_transform(x[mask])
            _, scaler, z = standardized
            lr = LogisticRegression(C=self.C, max_iter=self.max_iter)
            lr.fit(z, target[mask].astype(int), sample_weight=weight[mask])  # as make_pipeline(scaler, lr).fit
            clf = make_pipeline(copy.deepcopy(scaler), lr)
            scale = np.where(scaler.scale_ > 0, scaler.scale_, 1.0)
            coef = lr.coef_[0] / scale
            w.append(coef)
            b.append(lr.intercept_[0] - coef @ scaler.mean_)
            self.pipelines_.append(clf)
            self.n_train_[name] = int(mask.sum())
        self.w_, self.b_ = np.array(w).reshape(len(names), x.shape[1]), np.array(b)
        return {k: v for k, v in vars(self).items() if k.endswith("_")}

    def fine_tune(self, x: np.ndarray, states: np.ndarray, table: np.ndarray, names: list[str]) -> PredicateClassifiers:
        """A copy adapted to new frames. Each predicate's regression is refitted on them with its L2 penalty
        centred on these weights instead of zero (L2-SP, Li et al. 2018: the convex form of fine-tuning from a
        starting point), in the standardized space of the first fit:

            min_(c, b)  C · Σ_i w_i · log(1 + exp(-y_i (c · z_i + b)))  +  ½ ‖c - c_0‖²

        with the same masking and state balancing. A predicate with one value on the new frames keeps its
        weights; one that was constant before and has both values now is fitted as in ``fit``."""
        from scipy.optimize import minimize

        tuned = copy.copy(self)
        tuned.w_, tuned.b_, tuned.pipelines_ = self.w_.copy(), self.b_.copy(), list(self.pipelines_)
        tuned.constant_, tuned.n_tuned_ = list(self.constant_), {}
        weight = state_balanced_weights(states, table.shape[0])
        for j, name in enumerate(names):
            target = table[states, j]
            mask = ~np.isnan(target)
            if len(np.unique(target[mask])) < 2:
                continue  # nothing to learn about this predicate from these frames
            tuned.n_tuned_[name] = int(mask.sum())
            if self.pipelines_[j] is None:  # constant before: fit it afresh
                clf = make_pipeline(StandardScaler(), LogisticRegression(C=self.C, max_iter=self.max_iter))
                clf.fit(x[mask], target[mask].astype(int), logisticregression__sample_weight=weight[mask])
                tuned.pipelines_[j] = clf
                tuned.constant_.remove(name)
                scaler, lr = clf.named_steps.values()
                coef, intercept = lr.coef_[0], lr.intercept_[0]
            else:
                scaler, lr = self.pipelines_[j].named_steps.values()
                z = scaler.transform(x[mask])
                sign = np.where(target[mask] > 0.5, 1.0, -1.0)
                sw, c0 = weight[mask] * self.C, np.r_[lr.coef_[0], lr.intercept_[0]]

                def objective(theta, z=z, sign=sign, sw=sw, c0=c0):
                    margin = sign * (z @ theta[:-1] + theta[-1])
                    loss = sw @ np.logaddexp(0.0, -margin)
                    g = -sw * sign * 0.5 * (1.0 - np.tanh(0.5 * margin))  # d loss / d (c·z + b)
                    d = theta[:-1] - c0[:-1]
                    return loss + 0.5 * d @ d, np.r_[z.T @ g + d, g.sum()]

                theta = minimize(objective, c0, jac=True, method="L-BFGS-B",
                                 options={"maxiter": self.max_iter}).x
                coef, intercept = theta[:-1], theta[-1]
            scale = np.where(scaler.scale_ > 0, scaler.scale_, 1.0)
            tuned.w_[j] = coef / scale
            tuned.b_[j] = intercept - (coef / scale) @ scaler.mean_
        return tuned

    def logits(self, x: np.ndarray) -> np.ndarray:
        """(T, P) logits h_p(o)."""
        return x @ self.w_.T + self.b_
