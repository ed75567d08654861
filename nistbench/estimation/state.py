"""State: a direct classifier of the symbolic state (the paper's baseline), and its ablations.

Each modality's input — the raw motion/force window (``features.run_raw_windows``: the last ``history`` frames
of every pose, twist and wrench component, untared) and the frozen backbone's image embedding — is
standardized and goes through its own small MLP encoder (``encoder_dim`` outputs, ReLU): the paper's learned
features per modality. The encodings are
concatenated and an MLP gives logits over the domain's states. Training: cross-entropy, frames drawn with
replacement so that every state is equally likely (frame-level balancing), ``TRAINING``'s Adam settings
(10 epochs of as many draws as training frames, batch 64). Where the frames table holds augmented image views
(``aug<v>:*``), each drawn frame reads one view at random, the clean one included. After each epoch the
validation frames are scored and the epoch with the best mean F1 is kept. The belief of a frame is the softmax
of its logits; the estimate is its argmax. ``State-MF`` and ``State-Image`` use one modality's encoder.
``State-HF`` reads Pred's handcrafted motion/force features (``contact_force_n``, ``window``) instead of the raw
window: not a paper row, the measure of what those features are worth to a learned classifier.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import ClassVar

import numpy as np
import pandas as pd
from sklearn.metrics import f1_score

from nistbench.estimation.base import COUNT, NON_NEGATIVE, POSITIVE, Estimator, Text, Tracker, register
from nistbench.estimation.embeddings import image_views
from nistbench.estimation.encoders import (
    TRAINING,
    NumpyMLP,
    Standardizer,
    balanced_draw,
    log_softmax,
    mlp,
    seed_torch,
    torch_threads,
)
from nistbench.estimation.features import HISTORY, MODALITIES, image_features, table_inputs
from nistbench.estimation.pred import FrameInputs, backbone_fingerprint


def modality_inputs(est: Estimator, frames: pd.DataFrame, *, views: bool = False):
    """Each modality's features of a frames table (and, with ``views``, a list of the image's views: the clean
    embedding first), in (run, frame) order, with the ordered table."""
    x, ordered = table_inputs(frames, est.modalities, fingerprint=est.fingerprint_, mf_input=est.mf_input,
                              history=est.history, contact_force_n=est.contact_force_n, window=est.window)
    if "visual" in est.modalities:
        x["visual"] = [x["visual"]] + ([image_features(ordered, view=v)
                                        for v in range(1, image_views(ordered) + 1)] if views else [])
    return x, ordered


class _Encoded:
    """Standardizers and encoders of the modalities (the part State and Filter share)."""

    def __init__(self, est, x: dict, out_dim: int, hidden: int, standardizers: dict | None = None) -> None:
        torch = seed_torch(est.random_state)
        self.modalities = est.modalities
        self.standardizers = standardizers or {m: Standardizer.fit(v[0] if m == "visual" else v)
                                               for m, v in x.items()}
        self.encoders = torch.nn.ModuleDict({
            m.replace("-", "_"): mlp([(v[0] if m == "visual" else v).shape[1], hidden, out_dim], final_relu=True)
            for m, v in x.items()})


@register
class State(Estimator):
    name = "State"
    modalities: tuple[str, ...] = MODALITIES
    mf_input = "raw"  # the paper's State: a learned encoder over the raw motion/force window
    PARAMETERS: ClassVar[dict] = {
        "backbone": Text(), "encoder_dim": COUNT, "hidden": COUNT, "epochs": COUNT, "batch_size": COUNT,
        "lr": POSITIVE, "weight_decay": NON_NEGATIVE, "history": COUNT, "contact_force_n": POSITIVE, "window": COUNT}

    def __init__(self, *, domain: str = "insertion", target: str = "label", random_state: int | None = 0,
                 backbone: str = "nist-simclr", encoder_dim: int = 32, hidden: int = 64,
                 epochs: int = TRAINING["epochs"], batch_size: int = TRAINING["batch_size"], lr: float = TRAINING["lr"],
                 weight_decay: float = TRAINING["weight_decay"], history: int = HISTORY,
                 contact_force_n: float = 1.5, window: int = 5):
        super().__init__(domain=domain, target=target, random_state=random_state)
        self.backbone = backbone
        self.encoder_dim = encoder_dim
        self.hidden = hidden
        self.epochs = epochs
        self.batch_size = batch_size
        self.lr = lr
        self.weight_decay = weight_decay
        self.history = history
        self.contact_force_n = contact_force_n
        self.window = window

    def fit(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None) -> State:
        self._validate_params()
        with torch_threads(1):
            return self._fit(train_frames, val_frames)

    def fine_tune(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None) -> State:
        """A copy trained further on new frames (``epochs`` more, from these weights and standardizers); the
        epoch with the best validation mean F1 is kept, the starting weights included."""
        self._check_fitted()
        tuned = copy.deepcopy(self)
        with torch_threads(1):
            return tuned._fit(train_frames, val_frames, init=self.model_state_)

    def _fit(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None, init: dict | None = None) -> State:
        self._training(train_frames, "training")
        domain = self._domain()
        self.states_, self.actions_ = domain.state_names, domain.actions
        self.fingerprint_ = backbone_fingerprint(self.backbone) if "visual" in self.modalities else None
        x, tr = modality_inputs(self, train_frames, views=True)
        y = self._targets(tr, domain)
        self.image_dim_ = x["visual"][0].shape[1] if "visual" in x else 0
        torch = seed_torch(self.random_state)
        rng = np.random.default_rng(self.random_state)
        enc = _Encoded(self, x, self.encoder_dim, self.hidden, self.standardizers_ if init else None)
        self.standardizers_ = enc.standardizers
        head = mlp([self.encoder_dim * len(x), self.hidden, len(self.states_)])
        model = torch.nn.ModuleDict({"encoders": enc.encoders, "head": head})
        if init is not None:
            model.load_state_dict(init)
        opt = torch.optim.Adam(model.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        z = {m: np.stack([self.standardizers_[m](a) for a in v]) if m == "visual" else self.standardizers_[m](v)
             for m, v in x.items()}  # visual: (views, N, D)
        val = None
        if val_frames is not None and len(val_frames):
            xv, va = modality_inputs(self, val_frames)
            val = ({m: self.standardizers_[m](v[0] if m == "visual" else v) for m, v in xv.items()},
                   self._targets(va, domain))
        self.history_, best = [], (-np.inf, None, -1)  # (score, weights, epoch; -1: the starting weights)
        if init is not None and val is not None:  # fine-tuning: the starting weights are a candidate too
            self._export(model)
            best = (self._val_score(val), (self.encoders_, self.head_, _state(model)), -1)
        for epoch in range(self.epochs):
            model.train()
            order, losses = balanced_draw(y, len(y), rng), []
            for i in range(0, len(order), self.batch_size):
                idx = order[i:i + self.batch_size]
                parts = []
                for m in self.modalities:
                    if m == "visual":
                        arr = z[m][rng.integers(0, len(z[m]), size=len(idx)), idx]
                    else:
                        arr = z[m][idx]
                    parts.append(enc.encoders[m.replace("-", "_")](torch.as_tensor(arr, dtype=torch.float32)))
                loss = torch.nn.functional.cross_entropy(head(torch.cat(parts, dim=1)),
                                                         torch.as_tensor(y[idx], dtype=torch.long))
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(loss.item())
            self._export(model)
            score = None
            if val is not None:
                score = self._val_score(val)
                if score > best[0]:
                    best = (score, (self.encoders_, self.head_, _state(model)), epoch)
            self.history_.append({"epoch": epoch, "loss": float(np.mean(losses)), "val_mean_f1": score})
        if best[1] is not None:
            self.encoders_, self.head_, self.model_state_ = best[1]
            self.best_epoch_ = best[2]
        else:
            self.model_state_ = _state(model)
            self.best_epoch_ = self.epochs - 1
        return self

    def _val_score(self, val) -> float:
        return float(f1_score(val[1], np.argmax(self._logits(val[0]), axis=1), average="macro"))

    def _export(self, model) -> None:
        self.encoders_ = {m: NumpyMLP(model["encoders"][m.replace("-", "_")]) for m in self.modalities}
        self.head_ = NumpyMLP(model["head"])

    def _logits(self, z: dict[str, np.ndarray]) -> np.ndarray:
        return self.head_(np.concatenate([self.encoders_[m](z[m]) for m in self.modalities], axis=1))

    def _standardized(self, x: dict) -> dict:
        return {m: self.standardizers_[m](v[0] if m == "visual" else v) for m, v in x.items()}

    def predict_proba(self, run_frames: pd.DataFrame) -> np.ndarray:
        self._check_fitted()
        x, _ = modality_inputs(self, self._one_run(run_frames))
        return np.exp(log_softmax(self._logits(self._standardized(x))))

    def online(self) -> Tracker:
        self._check_fitted()
        return _StateTracker(self)


def _state(model) -> dict:
    """A copy of a torch model's weights (what fine-tuning starts from)."""
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


@register
class StateMF(State):
    name = "State-MF"
    modalities = ("motion-force",)


@register
class StateImage(State):
    name = "State-Image"
    modalities = ("visual",)


@register
class StateHF(State):
    """State on Pred's handcrafted motion/force features instead of the raw window (what the features buy)."""

    name = "State-HF"
    mf_input = "features"


class _StateTracker(Tracker):
    def __init__(self, est: State) -> None:
        self.est = est
        self.inputs = FrameInputs.of(est)

    def reset(self) -> None:
        self.inputs.reset()

    def step(self, frame: Mapping) -> np.ndarray:
        x = {m: (v if m != "visual" else [v]) for m, v in self.inputs(frame).items()}
        return np.exp(log_softmax(self.est._logits(self.est._standardized(x))))[0]
