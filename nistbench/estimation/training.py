"""The training loop of the learned baselines (State, Filter), with their inputs and per-modality encoders.

A fit reads each modality's input (``modality_inputs``: the raw motion/force window or Pred's handcrafted
features, and the image embedding with its augmented views), standardizes it on the training frames
(fine-tuning keeps the fitted standardizers) and builds one MLP encoder per modality (F → ``hidden`` → the
method's encoding size, ReLU after each layer). The method puts its own model on top (``_model``). Then, with
torch seeded by ``random_state`` and a numpy generator seeded by it too:

    for epoch e = 0 .. epochs - 1:
        samples = the method's draw for the epoch                  (rows of frame indices, from the generator)
        for each batch of batch_size rows:  Adam step on the method's loss of the batch
        export the weights to float64 numpy;  F1_e = the validation frames' mean F1 (macro over states)

and the exported weights of the epoch with the best F1_e are kept (the first such epoch on ties, ``best_epoch_``),
with their torch weights (``model_state_``, what fine-tuning starts from). Fine-tuning scores the starting
weights too (``best_epoch_ == -1`` when no epoch beats them). Without validation frames the last epoch is kept.
``history_`` holds each epoch's mean batch loss and validation score.

The methods fill in the hooks of ``LearnedBaseline``: the model on the encoders, the epoch's draw, the loss of a
batch, the predicted state of every validation frame and the export of the fitted state; the attributes the
export writes are named in ``EXPORTED``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np
import pandas as pd
from sklearn.metrics import f1_score

from nistbench.domain import Domain
from nistbench.estimation.base import Estimator
from nistbench.estimation.encoders import Standardizer, mlp, seed_torch, torch_module, torch_threads
from nistbench.estimation.features import image_features, table_inputs
from nistbench.estimation.image_embedding import image_views
from nistbench.estimation.pred import action_indices, backbone_fingerprint


def modality_inputs(est: Estimator, frames: pd.DataFrame, *, views: bool = False):
    """Each modality's features of a frames table (and, with ``views``, a list of the image's views: the clean
    embedding first), in (run, frame) order, with the ordered table."""
    x, ordered = table_inputs(frames, est.modalities, fingerprint=est.fingerprint_, mf_input=est.mf_input,
                              history=est.history, contact_force_n=est.contact_force_n, window=est.window)
    if "visual" in est.modalities:
        x["visual"] = [x["visual"]] + ([image_features(ordered, view=v)
                                        for v in range(1, image_views(ordered) + 1)] if views else [])
    return x, ordered


def module_key(modality: str) -> str:
    """A modality's key in a torch ``ModuleDict`` (no ``-``)."""
    return modality.replace("-", "_")


def model_weights(model) -> dict:
    """A copy of a torch model's weights (what fine-tuning starts from)."""
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


@dataclass
class FrameSet:
    """The training or validation frames as the hooks read them: N frames in (run, frame) order."""

    table: pd.DataFrame
    # standardized inputs, (N, F); the training frames' are float32 and their visual (views, N, D), clean first
    x: dict[str, np.ndarray]
    y: np.ndarray  # (N,) target state indices
    domain: Domain

    @cached_property
    def actions(self) -> np.ndarray:
        """(N,) each frame's action index."""
        return action_indices(self.table, self.domain.actions)

    @cached_property
    def first(self) -> np.ndarray:
        """(N,) whether the frame is its run's first."""
        runs = self.table["run_id"].astype(str).to_numpy()
        return np.r_[True, runs[1:] != runs[:-1]]


class LearnedBaseline(Estimator):
    """What State and Filter share: ``fit``, ``fine_tune``, the inputs, standardizers and encoders, the loop.

    A subclass has the parameters ``backbone``, ``hidden``, ``epochs``, ``batch_size``, ``lr``, ``weight_decay``,
    ``history``, ``contact_force_n`` and ``window``, the class attributes ``modalities`` and ``mf_input``, and
    the hooks below."""

    EXPORTED: ClassVar[tuple[str, ...]] = ()  # the fitted attributes ``_export`` writes (the kept epoch's)
    learns_from_views = True  # each training image's augmented views are drawn in training (``fit``)

    # --- the hooks --------------------------------------------------------------------------------------------

    def _encoding_dim(self) -> int:
        """The size of each modality's encoding."""
        raise NotImplementedError  # pragma: no cover - interface

    def _model(self, encoders, train: FrameSet, init: dict | None):
        """The torch ``ModuleDict`` to train: ``encoders`` (a ``ModuleDict`` by ``module_key``) under
        ``"encoders"``, and the method's parts; ``init`` (fine-tuning) is loaded into it afterwards."""
        raise NotImplementedError  # pragma: no cover - interface

    def _sampler(self, train: FrameSet) -> Callable[[np.random.Generator], np.ndarray]:
        """The epoch's draw: a function of the generator giving (n, ...) frame indices, one row per sample.
        Built once per fit, before anything is seeded or drawn (where the method refuses training frames)."""
        raise NotImplementedError  # pragma: no cover - interface

    def _loss(self, model, train: FrameSet, idx: np.ndarray, rng: np.random.Generator):
        """The scalar torch loss of a batch of samples ``idx`` (B, ...), drawn by ``_sampler``."""
        raise NotImplementedError  # pragma: no cover - interface

    def _export(self, model) -> None:
        """Write the ``EXPORTED`` attributes (float64 numpy) from the torch model."""
        raise NotImplementedError  # pragma: no cover - interface

    def _val_states(self, val: FrameSet) -> np.ndarray:
        """(N,) the estimated state index of every validation frame, from the exported attributes."""
        raise NotImplementedError  # pragma: no cover - interface

    # --- the API ----------------------------------------------------------------------------------------------

    def fit(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None):
        self._validate_params()
        with torch_threads(1):
            return self._fit(train_frames, val_frames)

    def fine_tune(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None):
        """A copy trained further on new frames (``epochs`` more, from these weights and standardizers; Filter's
        transitions held at zero stay so); the epoch with the best validation mean F1 is kept, the starting
        weights included."""
        self._check_fitted()
        tuned = copy.deepcopy(self)
        with torch_threads(1):
            return tuned._fit(train_frames, val_frames, init=self.model_state_)

    # --- the loop ---------------------------------------------------------------------------------------------

    def _standardized(self, x: dict) -> dict:
        """Each modality's standardized input (visual: the clean view)."""
        return {m: self.standardizers_[m](v[0] if m == "visual" else v) for m, v in x.items()}

    def _training_inputs(self, modality: str, x) -> np.ndarray:
        """A modality's standardized training inputs as the batches read them: float32, each value the float64
        standardization rounded once, (N, F), or the visual views stacked (views, N, D)."""
        standardize = self.standardizers_[modality]
        if modality != "visual":
            return standardize(x).astype(np.float32)
        out = np.empty((len(x), *x[0].shape), np.float32)
        for i, view in enumerate(x):
            out[i] = standardize(view)
        return out

    def _batch(self, x: dict[str, np.ndarray], idx: np.ndarray, rng: np.random.Generator) -> dict:
        """Each modality's float32 tensor of the training inputs at frame indices ``idx`` (B, ...): (B, ..., F).
        The visual input reads one view per sample (a row of ``idx``), drawn from ``rng``, the clean one
        included."""
        torch = torch_module()
        out = {}
        for m in self.modalities:
            if m == "visual":
                views = rng.integers(0, len(x[m]), size=len(idx))
                arr = x[m][views.reshape(len(idx), *(1,) * (idx.ndim - 1)), idx]
            else:
                arr = x[m][idx]
            out[m] = torch.as_tensor(arr, dtype=torch.float32)
        return out

    def _val_score(self, val: FrameSet) -> float:
        return float(f1_score(val.y, self._val_states(val), average="macro"))

    def _fit(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None, init: dict | None = None):
        self._training(train_frames, "training")
        domain = self._domain()
        self.states_, self.actions_ = domain.state_names, domain.actions
        self.fingerprint_ = backbone_fingerprint(self.backbone) if "visual" in self.modalities else None
        x, ordered = modality_inputs(self, train_frames, views=True)
        y = self._targets(ordered, domain)
        self.image_dim_ = x["visual"][0].shape[1] if "visual" in x else 0
        if init is None:  # fine-tuning keeps the fitted standardizers
            self.standardizers_ = {m: Standardizer.fit(v[0] if m == "visual" else v) for m, v in x.items()}
        train = FrameSet(ordered, {m: self._training_inputs(m, v) for m, v in x.items()}, y, domain)
        sample = self._sampler(train)

        torch = seed_torch(self.random_state)
        rng = np.random.default_rng(self.random_state)
        encoders = torch.nn.ModuleDict({
            module_key(m): mlp([v.shape[-1], self.hidden, self._encoding_dim()], final_relu=True)
            for m, v in train.x.items()})
        model = self._model(encoders, train, init)
        if init is not None:
            model.load_state_dict(init)
        opt = torch.optim.Adam(model.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        val = None
        if val_frames is not None and len(val_frames):
            xv, va = modality_inputs(self, val_frames)
            val = FrameSet(va, self._standardized(xv), self._targets(va, domain), domain)

        self.history_, best = [], (-np.inf, None, -1)  # (score, (exported, weights), epoch; -1: the start)
        if init is not None and val is not None:  # fine-tuning: the starting weights are a candidate too
            self._export(model)
            best = (self._val_score(val), (self._exported(), model_weights(model)), -1)
        for epoch in range(self.epochs):
            model.train()
            samples, losses = sample(rng), []
            for i in range(0, len(samples), self.batch_size):
                loss = self._loss(model, train, samples[i:i + self.batch_size], rng)
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(loss.item())
            self._export(model)
            score = None
            if val is not None:
                score = self._val_score(val)
                if score > best[0]:
                    best = (score, (self._exported(), model_weights(model)), epoch)
            self.history_.append({"epoch": epoch, "loss": float(np.mean(losses)), "val_mean_f1": score})
        if best[1] is not None:
            exported, self.model_state_ = best[1]
            for name, value in zip(self.EXPORTED, exported):
                setattr(self, name, value)
            self.best_epoch_ = best[2]
        else:
            self.model_state_ = model_weights(model)
            self.best_epoch_ = self.epochs - 1
        return self

    def _exported(self) -> tuple:
        return tuple(getattr(self, name) for name in self.EXPORTED)
