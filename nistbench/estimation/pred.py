"""Pred: predicate classifiers, GMM observation models and the Bayes filter (the paper's method).

1. **Predicate classifiers** (``nistbench.estimation.predicates``): a masked, state-balanced logistic regression
   per predicate, on its modality's features: the causal motion/force features
   (``nistbench.estimation.features``) for the ``motion-force`` predicates, the frozen image backbone's embedding
   (``nistbench.estimation.embeddings``) for the ``visual`` ones (a linear head per visual predicate, trained on
   the clean embedding and every augmented view the frames hold: ``augment``).
2. **Observation model** (``nistbench.estimation.observation``): a GaussianMixture per (state, action) over a
   transform of each classifier's output (``transform``: the logit ℓ, log h = log σ(ℓ), or h = σ(ℓ)), fitted on
   the **validation** frames, with documented fallbacks, mixed with a uniform outlier component of weight
   ``outlier`` (so that no single predicate can veto a state by hundreds of nats on a frame unlike any
   validation frame), and the sum over predicates tempered by ``temperature`` τ (log O = τ Σ_p log p: the
   predicates are not independent given the state). With ``transform="auto"``, ``outlier=None`` and
   ``temperature=None`` (the defaults) all three are chosen inside ``fit`` on the validation runs alone
   (``select_observation``: fit on half of them, score the filtered estimates of the other half, both ways),
   never on test runs.
3. **Filter** (``nistbench.estimation.bayes_filter``): T(s | s', a) and b_0 from visit counts in the training runs,
   with ``smoothing`` added to the transitions the domain allows (and self-loops); the log-likelihood of a frame
   is the sum over predicates of log p(g(ℓ_p) | s, a).

``Pred`` uses every predicate; the ablations ``Pred-MF`` and ``Pred-Image`` only one modality's.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import ClassVar

import numpy as np
import pandas as pd
from sklearn.metrics import f1_score

from nistbench.estimation.defaults import DEFAULT_BACKBONE
from nistbench.estimation.base import (
    COUNT,
    NON_NEGATIVE,
    POSITIVE,
    Estimator,
    EstimatorError,
    Number,
    OneOf,
    Text,
    Tracker,
)
from nistbench.estimation.bayes_filter import OnlineFilter, forward_filter, prior_from_counts, transition_from_counts
from nistbench.estimation.features import HISTORY, MODALITIES, MFFeatures, RawWindow, image_features, table_inputs
from nistbench.estimation.image_embedding import image_views
from nistbench.estimation.observation import TRANSFORMS, GMMObservationModel
from nistbench.estimation.predicates import PredicateClassifiers
from nistbench.estimation.registry import register


class ImageInput:
    """The image half of a frame for online use: its ``emb:*`` values, or its raw ``image`` (H, W, 3) uint8
    embedded here with the estimator's backbone (loaded on first use and checked against the fingerprint)."""

    def __init__(self, backbone: str, fingerprint: str, dim: int) -> None:
        self.spec, self.fingerprint, self.dim = backbone, fingerprint, dim
        self.columns = [f"emb:{i}" for i in range(dim)]
        self._backbone = None

    def __call__(self, frame: Mapping) -> np.ndarray:
        image = frame.get("image")
        if image is None:
            try:
                x = np.array([frame[c] for c in self.columns], dtype=float)
            except KeyError:
                raise EstimatorError("an image method's online step needs the frame's 'image' or its emb:* "
                                     "columns") from None
            if not np.isfinite(x).all():
                raise EstimatorError("the frame has non-finite image embeddings")
            return x
        if self._backbone is None:
            from nistbench.estimation.backbone import load_backbone

            b = load_backbone(self.spec)
            if b.fingerprint != self.fingerprint:
                raise EstimatorError(f"backbone {self.spec!r} has changed since fitting ({b.fingerprint} != "
                                     f"{self.fingerprint})")
            self._backbone = b
        return self._backbone.embed(np.asarray(image)[None])[0].astype(float)


OUTLIERS = (0.0, 0.001, 0.01)  # candidate outlier weights, chosen on validation runs (``select_observation``)
TEMPERATURES = (1.0, 0.5, 0.25)  # candidate temperatures of the predicates' product, chosen the same way


def backbone_fingerprint(spec: str) -> str:
    from nistbench.estimation.backbone import load_backbone

    return load_backbone(spec).fingerprint


def action_indices(frames: pd.DataFrame, actions: tuple[str, ...]) -> np.ndarray:
    if "action" not in frames:
        raise EstimatorError("the frames table has no 'action' column (the active primitive)")
    return np.array([action_index(a, actions) for a in frames["action"]], dtype=int)


def frame_action(frame: Mapping, actions: tuple[str, ...]) -> int:
    """The action index of one online frame (the key must be there; its value may be None: Prepare)."""
    if "action" not in frame:
        raise EstimatorError("the frame has no 'action' (the active primitive; None before the first one)")
    return action_index(frame["action"], actions)


def action_index(action, actions: tuple[str, ...]) -> int:
    """The primitive's index in the domain. A frame before the first primitive (no action) counts as the domain's
    first action (Prepare: the robot has not started); an action the domain does not know is refused."""
    if action is None or (isinstance(action, float) and np.isnan(action)):
        return 0
    try:
        return actions.index(action)
    except ValueError:
        raise EstimatorError(f"action {action!r} is not one of the domain's ({', '.join(actions)})") from None


def allowed_transitions(domain) -> np.ndarray:
    """(S, S) the domain's transitions plus self-loops."""
    allowed = np.eye(len(domain.states), dtype=bool)
    for i, s in enumerate(domain.states):
        for n in s.next:
            allowed[i, domain.state_index(n)] = True
    return allowed


def counted_filter(est: Estimator, frames: pd.DataFrame, domain, smoothing: float) -> tuple[np.ndarray, np.ndarray]:
    """log T (A, S, S) and log b_0 (S,) from the visit counts of the training runs."""
    runs = [(est._targets(g, domain), action_indices(g, domain.actions))
            for _, g in frames.groupby("run_id", sort=False, observed=True)]
    states, actions = [s for s, _ in runs], [a for _, a in runs]
    log_t = transition_from_counts(states, actions, len(domain.states), len(domain.actions), smoothing=smoothing,
                                   allowed=allowed_transitions(domain))
    initial = np.isin(domain.state_names, list(domain.initial))
    return log_t, prior_from_counts(states, len(domain.states), smoothing=smoothing, allowed=initial)


@register
class Pred(Estimator):
    name = "Pred"
    modalities: tuple[str, ...] = MODALITIES
    mf_input = "features"  # the motion/force predicates' logistic regressions read the engineered features
    PARAMETERS: ClassVar[dict] = {  # outlier and temperature None: chosen on validation runs
        "backbone": Text(), "C": POSITIVE, "gmm_components": COUNT, "min_samples": COUNT, "reg_covar": NON_NEGATIVE,
        "smoothing": NON_NEGATIVE, "contact_force_n": POSITIVE, "window": COUNT,
        "transform": OneOf(("auto", *TRANSFORMS)), "outlier": Number(0, 1, open_high=True, optional=True),
        "temperature": Number(0, 1, open_low=True, optional=True), "augment": OneOf((True, False))}

    def __init__(self, *, domain: str = "insertion", target: str = "label", random_state: int | None = 0,
                 backbone: str = DEFAULT_BACKBONE, C: float = 1.0, gmm_components: int = 2, min_samples: int = 20,
                 reg_covar: float = 1e-2, smoothing: float = 1.0, contact_force_n: float = 1.5, window: int = 5,
                 transform: str = "auto", outlier: float | None = None, temperature: float | None = None,
                 augment: bool = True):
        super().__init__(domain=domain, target=target, random_state=random_state)
        self.backbone = backbone
        self.C = C
        self.gmm_components = gmm_components
        self.min_samples = min_samples
        self.reg_covar = reg_covar
        self.smoothing = smoothing
        self.contact_force_n = contact_force_n
        self.window = window
        self.transform = transform
        self.outlier = outlier
        self.temperature = temperature
        self.augment = augment

    def _inputs(self, frames: pd.DataFrame, fingerprint: str | None):
        return table_inputs(frames, self.modalities, fingerprint=fingerprint,
                            contact_force_n=self.contact_force_n, window=self.window)

    def fit(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None) -> Pred:
        self._validate_params()
        if val_frames is None:
            raise EstimatorError("Pred fits its observation models on validation frames: pass val_frames")
        self._training(train_frames, "training")
        self._training(val_frames, "validation")
        domain = self._domain()
        self.states_, self.actions_ = domain.state_names, domain.actions
        self.fingerprint_ = backbone_fingerprint(self.backbone) if "visual" in self.modalities else None
        table = domain.value_table()
        x_tr, tr = self._inputs(train_frames, self.fingerprint_)
        y_tr = self._targets(tr, domain)
        self.image_dim_ = x_tr["visual"].shape[1] if "visual" in x_tr else 0
        self.predicates_, self.classifiers_ = {}, {}
        for modality in self.modalities:
            idx = [i for i, p in enumerate(domain.predicates) if p.kind == modality]
            if not idx:
                raise EstimatorError(f"domain {domain.name!r} has no {modality} predicates")
            self.predicates_[modality] = idx
            x, y = self._head_inputs(modality, x_tr, tr, y_tr)
            self.classifiers_[modality] = PredicateClassifiers(C=self.C).fit(
                x, y, table[:, idx], [domain.predicates[i].name for i in idx])
        self.n_train_ = {k: v for c in self.classifiers_.values() for k, v in c.n_train_.items()}
        self._fit_filter(tr, val_frames, domain)
        return self

    def fine_tune(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None) -> Pred:
        """A copy adapted to new frames (the closed loop's per-task fine-tuning): the predicate classifiers are
        refitted on ``train_frames`` from these weights (``PredicateClassifiers.fine_tune``: L2 towards them),
        then the observation models are fitted on ``val_frames`` (a (state, action) pair with too few of them
        keeps the trained model's density) and the transitions counted on the training runs, as in ``fit``."""
        if val_frames is None:
            raise EstimatorError("Pred fits its observation models on validation frames: pass val_frames")
        self._check_fitted()
        self._training(train_frames, "training")
        self._training(val_frames, "validation")
        domain = self._domain()
        table = domain.value_table()
        tuned = copy.deepcopy(self)
        x_tr, tr = self._inputs(train_frames, self.fingerprint_)
        y_tr = self._targets(tr, domain)
        for modality, idx in self.predicates_.items():
            x, y = self._head_inputs(modality, x_tr, tr, y_tr)
            tuned.classifiers_[modality] = self.classifiers_[modality].fine_tune(
                x, y, table[:, idx], [domain.predicates[i].name for i in idx])
        tuned._fit_filter(tr, val_frames, domain, prior=self.observation_)
        return tuned

    def _head_inputs(self, modality: str, x: dict, ordered: pd.DataFrame, y: np.ndarray):
        """A modality's training features and states for its predicate classifiers. The visual heads train on the
        clean embedding and every augmented view the frames hold (random crop and colour distortion, the
        paper's augmentation), each view a copy of the frames with the same states."""
        if modality != "visual" or not self.augment:
            return x[modality], y
        views = [x["visual"]] + [image_features(ordered, view=v, fingerprint=self.fingerprint_)
                                 for v in range(1, image_views(ordered) + 1)]
        return np.concatenate(views), np.tile(y, len(views))

    def _fit_filter(self, train: pd.DataFrame, val_frames: pd.DataFrame, domain, prior=None) -> None:
        """The transitions from the training runs; the observation models on the validation frames' logits, with
        the transform and outlier weight chosen on the validation runs (``select_observation``) unless both are
        given; fine-tuning (``prior``) keeps the trained model's choice."""
        x_va, va = self._inputs(val_frames, self.fingerprint_)
        logits, states, actions = self._logits(x_va), self._targets(va, domain), action_indices(va, domain.actions)
        self.log_transition_, self.log_prior_ = counted_filter(self, train, domain, self.smoothing)
        if prior is None:
            self.transform_, self.outlier_, self.temperature_, self.selection_ = self.select_observation(
                logits, states, actions, va["run_id"].astype(str).to_numpy())
        self.observation_ = self._observation(self.transform_, self.outlier_, self.temperature_).fit(
            logits, states, actions, len(self.states_), len(self.actions_), prior=prior)
        self.fallbacks_ = self.observation_.fallbacks_

    def _observation(self, transform: str, outlier: float, temperature: float = 1.0) -> GMMObservationModel:
        return GMMObservationModel(n_components=self.gmm_components, min_samples=self.min_samples,
                                   reg_covar=self.reg_covar, random_state=self.random_state, outlier=outlier,
                                   transform=transform, temperature=temperature)

    def select_observation(self, logits: np.ndarray, states: np.ndarray, actions: np.ndarray,
                           runs: np.ndarray) -> tuple[str, float, float, list[dict]]:
        """The observation model's transform, outlier weight and temperature, chosen on the validation runs only:
        they are split into two halves (alternate runs in id order); each candidate's mixtures are fitted on one
        half and the filtered estimates of the other half's runs scored, both ways; the candidate with the best
        mean F1 over all validation frames wins (ties: the earlier candidate, in ``TRANSFORMS`` x ``OUTLIERS`` x
        ``TEMPERATURES`` order). Returns (transform, outlier, temperature, one row per candidate: transform,
        outlier, temperature, val_mean_f1)."""
        transforms = TRANSFORMS if self.transform == "auto" else (self.transform,)
        outliers = OUTLIERS if self.outlier is None else (self.outlier,)
        temperatures = TEMPERATURES if self.temperature is None else (self.temperature,)
        candidates = [(t, e, k) for t in transforms for e in outliers for k in temperatures]
        if len(candidates) == 1:
            return (*candidates[0], [])
        ids = list(dict.fromkeys(runs))
        if len(ids) < 2:
            raise EstimatorError("choosing the observation model on validation needs at least 2 validation runs; "
                                 "pass transform=, outlier= and temperature= to fix them")
        halves = [np.isin(runs, ids[0::2]), np.isin(runs, ids[1::2])]
        S, A = len(self.states_), len(self.actions_)
        pred = {c: np.zeros(len(states), dtype=int) for c in candidates}
        for fit_on, score_on in (halves, halves[::-1]):
            rows = np.flatnonzero(score_on)
            cuts = np.flatnonzero(np.r_[True, runs[rows][1:] != runs[rows][:-1]])
            for t in transforms:
                model = self._observation(t, 0.0).fit(logits[fit_on], states[fit_on], actions[fit_on], S, A)
                for e in outliers:  # the outlier weight and the temperature only enter the density, not the fit
                    for k in temperatures:
                        model.outlier, model.temperature = e, k
                        ll = model.log_likelihood(logits[rows], actions[rows])
                        pred[t, e, k][rows] = np.concatenate([
                            np.argmax(forward_filter(self.log_prior_, self.log_transition_, ll[i:j],
                                                     actions[rows][i:j]), axis=1)
                            for i, j in zip(cuts, np.r_[cuts[1:], len(rows)])])
        table = [{"transform": t, "outlier": e, "temperature": k,
                  "val_mean_f1": float(f1_score(states, p, average="macro"))} for (t, e, k), p in pred.items()]
        best = max(table, key=lambda r: r["val_mean_f1"])  # max keeps the first of equal scores
        return best["transform"], best["outlier"], best["temperature"], table

    def _logits(self, x: dict[str, np.ndarray]) -> np.ndarray:
        """(T, P) logits of every predicate, modality by modality (the observation model's column order)."""
        return np.concatenate([self.classifiers_[m].logits(x[m]) for m in self.modalities], axis=1)

    @property
    def predicate_names_(self) -> list[str]:
        """The predicates in the order of ``predicate_logits``' columns (modality by modality)."""
        self._check_fitted()
        names = self._domain().predicate_names
        return [names[i] for m in self.modalities for i in self.predicates_[m]]

    def predicate_logits(self, run_frames: pd.DataFrame) -> np.ndarray:
        """(T, P) logits of the predicate classifiers on one run's frames, in frame order; σ of a logit is the
        classifier's probability that the predicate holds."""
        self._check_fitted()
        x, _ = self._inputs(self._one_run(run_frames), self.fingerprint_)
        return self._logits(x)

    def predict_proba(self, run_frames: pd.DataFrame) -> np.ndarray:
        self._check_fitted()
        x, ordered = self._inputs(self._one_run(run_frames), self.fingerprint_)
        actions = action_indices(ordered, self.actions_)
        return forward_filter(self.log_prior_, self.log_transition_,
                              self.observation_.log_likelihood(self._logits(x), actions), actions)

    def frame_log_likelihood(self, x: dict[str, np.ndarray], action: int) -> np.ndarray:
        return self.observation_.log_likelihood(self._logits(x), np.array([action]))[0]

    def online(self) -> Tracker:
        self._check_fitted()
        return BayesTracker(self)


@register
class PredMF(Pred):
    """Pred on the motion/force predicates only (the paper's ablation)."""

    name = "Pred-MF"
    modalities = ("motion-force",)


@register
class PredImage(Pred):
    """Pred on the visual predicates only (the paper's ablation)."""

    name = "Pred-Image"
    modalities = ("visual",)


class FrameInputs:
    """One frame's features per modality, causally (the online twin of ``table_inputs``)."""

    def __init__(self, modalities, *, contact_force_n: float, window: int, backbone: str | None = None,
                 fingerprint: str | None = None, image_dim: int = 0, mf_input: str = "features",
                 history: int = HISTORY) -> None:
        self.modalities = modalities
        self.mf = None
        if "motion-force" in modalities:
            self.mf = RawWindow(history=history) if mf_input == "raw" else \
                MFFeatures(contact_force_n=contact_force_n, window=window)
        self.image = ImageInput(backbone, fingerprint, image_dim) if "visual" in modalities else None

    @classmethod
    def of(cls, est) -> FrameInputs:
        """The inputs of a fitted estimator (its modalities, motion/force input and backbone)."""
        return cls(est.modalities, contact_force_n=est.contact_force_n, window=est.window, backbone=est.backbone,
                   fingerprint=est.fingerprint_, image_dim=est.image_dim_, mf_input=est.mf_input,
                   history=getattr(est, "history", HISTORY))

    def reset(self) -> None:
        if self.mf is not None:
            self.mf.reset()

    def restart(self) -> None:
        """A new attempt in the same run: the motion/force input keeps its tare (``Tracker.restart``)."""
        if self.mf is not None:
            getattr(self.mf, "restart", self.mf.reset)()

    def __call__(self, frame: Mapping) -> dict[str, np.ndarray]:
        x = {}
        if self.mf is not None:
            x["motion-force"] = self.mf.step(frame)[None, :]
        if self.image is not None:
            x["visual"] = self.image(frame)[None, :]
        return x


class BayesTracker(Tracker):
    """The online form of a filtering method (Pred, Filter): each frame's features, the method's
    ``frame_log_likelihood(inputs, action)`` (S,), then one step of the Bayes filter."""

    def __init__(self, est) -> None:
        self.est = est
        self.inputs = FrameInputs.of(est)
        self.filter = OnlineFilter(est.log_prior_, est.log_transition_)

    def reset(self) -> None:
        self.inputs.reset()
        self.filter.reset()

    def restart(self) -> None:
        self.inputs.restart()
        self.filter.reset()

    def step(self, frame: Mapping) -> np.ndarray:
        a = frame_action(frame, self.est.actions_)
        return self.filter.step(self.est.frame_log_likelihood(self.inputs(frame), a), a)
