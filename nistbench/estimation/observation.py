"""The GMM observation model: p(g(h_p) | s, a) for each predicate p, state s and action a.

Each density is a scikit-learn ``GaussianMixture`` over a transform g of the predicate classifier's output,
fitted on the **validation** frames of (s, a): K = min(n_components, n / min_samples) components, ``reg_covar``
added to the variances. The predicates are independent given the state, so the frame's log-likelihood is

    log O(o | s, a) = Σ_p log p(g(ℓ_p(o)) | s, a),     ℓ_p the classifier's logit, σ(ℓ_p) its output h_p.

The transforms (``TRANSFORMS``): ``"logit"`` g = ℓ (unbounded); ``"log"`` g = log h = log σ(ℓ) = -softplus(-ℓ)
(bounded above by 0: the paper's O(h_φ(o) | s, a) on a log scale); ``"prob"`` g = h = σ(ℓ) in (0, 1), the
paper's literal h_φ(o). Each density may be mixed with a uniform outlier component of weight ``outlier`` over
``outlier_range`` units of g: (1 - ε) GMM + ε / range, which bounds one predicate's veto of a state. A
``temperature`` τ scales the sum, log O = τ Σ_p log p(·): τ = 1 is the product of independent predicates; τ < 1
tempers it where the predicates are correlated given the state (several predicates reading the same evidence
would otherwise count it several times).

**Fallback** for pairs with too few frames: with fewer than ``min_samples`` validation frames of (s, a), the
density is fitted on all of s's validation frames under any action; with fewer than ``min_samples`` of s, on
all validation frames, which makes p uninformative about s. ``fallbacks_`` counts each case. When fine-tuning
(``prior``: the model fitted on the other tasks), a pair with too few frames keeps the prior's density.

The fitted mixtures are flattened into (A, P, S, K) arrays, so a frame costs a few vector operations.
"""

from __future__ import annotations

import numpy as np
from sklearn.mixture import GaussianMixture

from nistbench import cache

MIXTURES = cache.Memo(20_000)  # fitted 1-d mixtures by the content of their data and settings
OUTLIER_RANGE = 100.0  # logits: the width of the outlier component's uniform density
TRANSFORMS = ("logit", "log", "prob")


def transform(logits: np.ndarray, name: str) -> np.ndarray:
    """g(ℓ) of an array of classifier logits: ``"logit"`` ℓ, ``"log"`` log σ(ℓ), ``"prob"`` σ(ℓ)."""
    logits = np.asarray(logits, dtype=float)
    if name == "logit":
        return logits
    if name == "log":
        return -np.logaddexp(0.0, -logits)
    if name == "prob":
        return np.exp(-np.logaddexp(0.0, -logits))
    raise ValueError(f"unknown transform {name!r}; transforms are {', '.join(TRANSFORMS)}")


class Gaussian1D:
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


class GMMObservationModel:
    """Fitted: ``models_[p, s, a]`` (Gaussian1D), ``state_models_[p, s]`` (or None), ``predicate_models_[p]``,
    ``fallbacks_`` ({"state": n, "predicate": n}), and the compiled arrays."""

    def __init__(self, *, n_components: int = 2, min_samples: int = 20, reg_covar: float = 1e-2,
                 random_state: int | None = 0, outlier: float = 0.0, outlier_range: float = OUTLIER_RANGE,
                 transform: str = "logit", temperature: float = 1.0) -> None:
        if transform not in TRANSFORMS:
            raise ValueError(f"unknown transform {transform!r}; transforms are {', '.join(TRANSFORMS)}")
        self.transform = transform
        self.temperature = temperature
        self.n_components = n_components
        self.min_samples = min_samples
        self.reg_covar = reg_covar
        self.random_state = random_state
        self.outlier = outlier
        self.outlier_range = outlier_range

    def _gmm(self, h: np.ndarray) -> Gaussian1D:
        """One mixture, as its own object (fallbacks are told apart by identity). Pred and its ablations fit the
        same mixtures on the same validation frames in a benchmark fold: a fit is reused within a process
        (``MIXTURES``, keyed by the data's content and the settings), as a private copy."""
        h = np.ascontiguousarray(h, dtype=float)
        k = int(max(1, min(self.n_components, len(h) // self.min_samples)))
        if np.ptp(h) < 1e-9:  # a constant logit (a predicate seen with one value only): one component
            k = 1

        def fit() -> Gaussian1D:
            gmm = GaussianMixture(n_components=k, reg_covar=self.reg_covar, random_state=self.random_state)
            return Gaussian1D(gmm.fit(h.reshape(-1, 1)))

        return MIXTURES(cache.key(h, k, self.reg_covar, self.random_state), fit)

    def fit(self, logits: np.ndarray, states: np.ndarray, actions: np.ndarray, n_states: int,
            n_actions: int, *, prior: GMMObservationModel | None = None) -> GMMObservationModel:
        """``logits`` (T, P) of the validation frames (the classifiers' ℓ; the model applies its transform), their
        ``states`` and ``actions`` (T,) indices.

        ``prior`` (fine-tuning): a model fitted before on more data; a pair with too few frames here keeps the
        prior's density for it instead of falling back to the state's or the predicate's (``fallbacks_``
        counts these as ``trained``)."""
        self.models_, self.state_models_, self.predicate_models_ = {}, {}, {}
        self.fallbacks_ = {"state": 0, "predicate": 0, **({"trained": 0} if prior is not None else {})}
        if prior is not None and getattr(prior, "transform", "logit") != self.transform:
            raise ValueError(f"the prior model's transform is {prior.transform!r}, this one's {self.transform!r}")
        logits = transform(logits, self.transform)
        for p in range(logits.shape[1]):
            broad = self.predicate_models_[p] = self._gmm(logits[:, p])
            for s in range(n_states):
                by_state = logits[states == s, p]
                state_model = self._gmm(by_state) if len(by_state) >= self.min_samples else None
                self.state_models_[p, s] = state_model
                for a in range(n_actions):
                    h = logits[(states == s) & (actions == a), p]
                    if len(h) >= self.min_samples:
                        model = self._gmm(h)
                    elif prior is not None:
                        model, self.fallbacks_["trained"] = prior.models_[p, s, a], self.fallbacks_["trained"] + 1
                    elif state_model is not None:
                        model, self.fallbacks_["state"] = state_model, self.fallbacks_["state"] + 1
                    else:
                        model, self.fallbacks_["predicate"] = broad, self.fallbacks_["predicate"] + 1
                    self.models_[p, s, a] = model
        self._compile(logits.shape[1], n_states, n_actions)
        return self

    def _compile(self, n_predicates: int, n_states: int, n_actions: int) -> None:
        """(A, P, S, K) arrays of log weights, means and variances (unused components: weight -inf)."""
        k = max(len(m.mu) for m in self.models_.values())
        shape = (n_actions, n_predicates, n_states, k)
        self.log_w_, self.mu_, self.var_ = np.full(shape, -np.inf), np.zeros(shape), np.ones(shape)
        for (p, s, a), m in self.models_.items():
            n = len(m.mu)
            self.log_w_[a, p, s, :n], self.mu_[a, p, s, :n], self.var_[a, p, s, :n] = m.log_w, m.mu, m.var
        self.log_norm_ = -0.5 * np.log(2 * np.pi * self.var_)

    def log_likelihood(self, logits: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(T, S): τ Σ_p log p(g(ℓ_p) | s, a_t) of logits ℓ (T, P), each p a mixture's log density (log-sum-exp
        over its components)."""
        with np.errstate(over="ignore", divide="ignore"):  # an absurd logit: -inf below, never NaN
            return self._log_likelihood(logits, actions)

    def _log_likelihood(self, logits: np.ndarray, actions: np.ndarray) -> np.ndarray:
        h = transform(logits, getattr(self, "transform", "logit"))[:, :, None, None]  # (T, P, 1, 1)
        comp = self.log_w_[actions] + self.log_norm_[actions] - 0.5 * (h - self.mu_[actions]) ** 2 \
            / self.var_[actions]  # (T, P, S, K)
        m = comp.max(axis=-1, keepdims=True)
        m = np.where(np.isfinite(m), m, 0.0)  # every component -inf (an absurd logit): log density -inf, not NaN
        per_predicate = (m + np.log(np.exp(comp - m).sum(axis=-1, keepdims=True)))[..., 0]
        eps = getattr(self, "outlier", 0.0)  # models saved before the setting existed: none
        if eps > 0:  # (1 - eps) GMM + eps uniform over outlier_range logits: a bounded veto
            per_predicate = np.logaddexp(np.log1p(-eps) + per_predicate, np.log(eps / self.outlier_range))
        return getattr(self, "temperature", 1.0) * per_predicate.sum(axis=1)
