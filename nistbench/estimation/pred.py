"""Pred: predicate classifiers, GMM observation models, and the Bayes filter (the paper's method).

This module has the motion/force half, registered as ``Pred-MF``; the image predicates (a SimCLR backbone with
linear heads) come next. Steps, with the choices docs/methods.md records:

1. **Targets.** Each predicate's target comes from the frame's state through the domain's table. Frames of
   states that leave a predicate unspecified are left out of its training set: the masked binary cross-entropy
   of the paper.
2. **Classifiers.** One logistic regression per motion/force predicate, on standardized causal features
   (``nistbench.estimation.features``). Training frames are weighted so that every state counts the same (the
   paper's frame-level balancing).
3. **Observation model.** For each predicate and each (state, action), a GaussianMixture over the classifier's
   logit on the **validation** frames: up to ``gmm_components`` components, at least ``min_samples`` frames per
   component, covariance regularized by ``reg_covar``. Fallbacks for pairs with too few frames: first the
   state's frames under every action, then all validation frames of the predicate (an uninformative model:
   the predicate then does not discriminate that state).
4. **Filter.** T(s | s', a) and b_0 come from visit counts in the training runs, with ``smoothing`` added to the
   transitions the domain allows (and self-loops). The filter is ``nistbench.estimation.filter``. The
   log-likelihood of a frame is the sum over predicates of log p(logit | s, a).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
from sklearn.linear_model import LogisticRegression
from sklearn.mixture import GaussianMixture
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from nistbench.estimation.base import Estimator, EstimatorError, Tracker, register
from nistbench.estimation.features import MFFeatures, table_features
from nistbench.estimation.filter import OnlineFilter, forward_filter, prior_from_counts, transition_from_counts


class _Gaussian1D:
    """A fitted 1-d GaussianMixture's parameters and log density."""

    def __init__(self, gmm: GaussianMixture) -> None:
        self.log_w = np.log(gmm.weights_)
        self.mu = gmm.means_[:, 0]
        self.var = gmm.covariances_.reshape(-1)

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)[..., None]
        comp = self.log_w - 0.5 * (np.log(2 * np.pi * self.var) + (x - self.mu) ** 2 / self.var)
        m = comp.max(axis=-1, keepdims=True)
        return (m + np.log(np.exp(comp - m).sum(axis=-1, keepdims=True)))[..., 0]


@register
class PredMF(Estimator):
    name = "Pred-MF"
    kind = "motion-force"

    def __init__(self, *, domain: str = "insertion", target: str = "label", random_state: int | None = 0,
                 C: float = 1.0, gmm_components: int = 2, min_samples: int = 20, reg_covar: float = 1e-2,
                 smoothing: float = 1.0, contact_force_n: float = 1.5, window: int = 5):
        super().__init__(domain=domain, target=target, random_state=random_state)
        self.C = C
        self.gmm_components = gmm_components
        self.min_samples = min_samples
        self.reg_covar = reg_covar
        self.smoothing = smoothing
        self.contact_force_n = contact_force_n
        self.window = window

    def _features(self, frames: pd.DataFrame) -> tuple[np.ndarray, pd.DataFrame]:
        return table_features(frames, contact_force_n=self.contact_force_n, window=self.window)

    def _actions(self, frames: pd.DataFrame, domain) -> np.ndarray:
        return np.array([_action_index(a, domain.actions) for a in frames["action"]], dtype=int)

    def fit(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None) -> PredMF:
        if val_frames is None:
            raise EstimatorError("Pred fits its observation models on validation frames: pass val_frames")
        domain = self._domain()
        self.states_, self.actions_ = domain.state_names, domain.actions
        table = domain.value_table()
        self.predicates_ = [i for i, p in enumerate(domain.predicates) if p.kind == self.kind]
        x_tr, tr = self._features(train_frames)
        y_tr = self._targets(tr, domain)
        counts = np.bincount(y_tr, minlength=len(self.states_)).astype(float)
        weight = (len(y_tr) / (np.count_nonzero(counts) * np.maximum(counts, 1)))[y_tr]
        self.classifiers_, self.n_train_ = {}, {}
        for p in self.predicates_:
            name = domain.predicates[p].name
            self.classifiers_[p], self.n_train_[name] = self._fit_predicate(x_tr, table[y_tr, p], weight, name)

        self._compile_classifiers()
        x_va, va = self._features(val_frames)
        y_va, a_va = self._targets(va, domain), self._actions(va, domain)
        logits = self._logits(x_va)
        self.observation_, self.state_models_, self.predicate_models_ = {}, {}, {}
        self.fallbacks_ = {"state": 0, "predicate": 0}
        for j, p in enumerate(self.predicates_):
            broad = self.predicate_models_[p] = self._gmm(logits[:, j])
            for s in range(len(self.states_)):
                by_state = logits[y_va == s, j]
                state_model = self._gmm(by_state) if len(by_state) >= self.min_samples else None
                self.state_models_[p, s] = state_model
                for a in range(len(self.actions_)):
                    h = logits[(y_va == s) & (a_va == a), j]
                    if len(h) >= self.min_samples:
                        model = self._gmm(h)
                    elif state_model is not None:
                        model, self.fallbacks_["state"] = state_model, self.fallbacks_["state"] + 1
                    else:
                        model, self.fallbacks_["predicate"] = broad, self.fallbacks_["predicate"] + 1
                    self.observation_[p, s, a] = model

        runs = [(self._targets(g, domain), self._actions(g, domain)) for _, g in tr.groupby("run_id", sort=False)]
        allowed = np.eye(len(self.states_), dtype=bool)
        for i, s in enumerate(domain.states):
            for n in s.next:
                allowed[i, domain.state_index(n)] = True
        self.log_transition_ = transition_from_counts([s for s, _ in runs], [a for _, a in runs],
                                                      len(self.states_), len(self.actions_),
                                                      smoothing=self.smoothing, allowed=allowed)
        self.log_prior_ = prior_from_counts([s for s, _ in runs], len(self.states_), smoothing=self.smoothing)
        self._compile()
        return self

    # The fitted models are flattened into arrays, so a frame costs a few vector operations (online <= 1 ms).

    def _compile_classifiers(self) -> None:
        """Each classifier's scaler and logistic regression as one affine map of the features."""
        w, b = [], []
        for p in self.predicates_:
            scaler, lr = self.classifiers_[p].named_steps.values()
            coef = lr.coef_[0] / scaler.scale_
            w.append(coef)
            b.append(lr.intercept_[0] - coef @ scaler.mean_)
        self.w_, self.b_ = np.array(w), np.array(b)

    def _compile(self) -> None:
        """The GMMs as (A, P, S, K) arrays of log weights, means and variances (unused components: -inf)."""
        k = max(len(m.mu) for m in self.observation_.values())
        shape = (len(self.actions_), len(self.predicates_), len(self.states_), k)
        self.obs_lw_, self.obs_mu_, self.obs_var_ = np.full(shape, -np.inf), np.zeros(shape), np.ones(shape)
        for (p, s, a), m in self.observation_.items():
            j, n = self.predicates_.index(p), len(m.mu)
            self.obs_lw_[a, j, s, :n], self.obs_mu_[a, j, s, :n], self.obs_var_[a, j, s, :n] = m.log_w, m.mu, m.var
        self.obs_lognorm_ = -0.5 * np.log(2 * np.pi * self.obs_var_)

    def _fit_predicate(self, x: np.ndarray, target: np.ndarray, weight: np.ndarray, name: str):
        """One predicate's classifier on the frames where its target is specified (NaN: left out, the masked
        loss); returns it and the number of frames it saw."""
        mask = ~np.isnan(target)
        if len(np.unique(target[mask])) < 2:
            raise EstimatorError(f"predicate {name!r} has one value on every training frame where it is "
                                 f"specified; the training runs need more states")
        clf = make_pipeline(StandardScaler(), LogisticRegression(C=self.C, max_iter=2000))
        clf.fit(x[mask], target[mask].astype(int), logisticregression__sample_weight=weight[mask])
        return clf, int(mask.sum())

    def _gmm(self, h: np.ndarray) -> _Gaussian1D:
        k = int(max(1, min(self.gmm_components, len(h) // self.min_samples)))
        gmm = GaussianMixture(n_components=k, reg_covar=self.reg_covar, random_state=self.random_state)
        return _Gaussian1D(gmm.fit(np.asarray(h, dtype=float).reshape(-1, 1)))

    def _logits(self, x: np.ndarray) -> np.ndarray:
        """(T, P) classifier logits (the scaler and logistic regression as one affine map)."""
        return x @ self.w_.T + self.b_

    def _loglik(self, logits: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(T, S): Σ_p log p(h_p | s, a_t), each p a GMM's log density (log-sum-exp over its components)."""
        h = logits[:, :, None, None]  # (T, P, 1, 1)
        comp = self.obs_lw_[actions] + self.obs_lognorm_[actions] - 0.5 * (h - self.obs_mu_[actions]) ** 2 \
            / self.obs_var_[actions]  # (T, P, S, K)
        m = comp.max(axis=-1, keepdims=True)
        per_predicate = (m + np.log(np.exp(comp - m).sum(axis=-1, keepdims=True)))[..., 0]
        return per_predicate.sum(axis=1)

    def predict_proba(self, run_frames: pd.DataFrame) -> np.ndarray:
        run = self._one_run(run_frames)
        x, ordered = self._features(run)
        actions = self._actions(ordered, self._domain())
        return forward_filter(self.log_prior_, self.log_transition_, self._loglik(self._logits(x), actions),
                              actions)

    def online(self) -> Tracker:
        return _PredTracker(self)


def _action_index(action, actions: tuple[str, ...]) -> int:
    """The primitive's index in the domain. A frame before the first primitive (no action) counts as the domain's
    first action (Prepare: the robot has not started); an action the domain does not know is refused."""
    if action is None or (isinstance(action, float) and np.isnan(action)):
        return 0
    try:
        return actions.index(action)
    except ValueError:
        raise EstimatorError(f"action {action!r} is not one of the domain's ({', '.join(actions)})") from None


class _PredTracker(Tracker):
    def __init__(self, est: PredMF) -> None:
        self.est = est
        self.features = MFFeatures(contact_force_n=est.contact_force_n, window=est.window)
        self.filter = OnlineFilter(est.log_prior_, est.log_transition_)

    def reset(self) -> None:
        self.features.reset()
        self.filter.reset()

    def step(self, frame: Mapping) -> np.ndarray:
        x = self.features.step(frame)[None, :]
        a = _action_index(frame.get("action"), self.est.actions_)
        loglik = self.est._loglik(self.est._logits(x), np.array([a]))[0]
        return self.filter.step(loglik, a)
