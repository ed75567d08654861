"""State: a direct classifier of the symbolic state (the paper's baseline), and its ablations.

Each modality's input — the raw motion/force window (``features.run_raw_windows``: the last ``history`` frames
of every pose, twist and wrench component, untared) and the frozen backbone's image embedding — is
standardized and goes through its own small MLP encoder (``encoder_dim`` outputs, ReLU): the paper's learned
features per modality. The encodings are
concatenated and an MLP gives logits over the domain's states. Training: cross-entropy, frames drawn with
replacement so that every state is equally likely (frame-level balancing), ``TRAINING``'s Adam settings
(10 epochs of as many draws as training frames, batch 64). Where the frames table holds augmented image views
(``aug<v>:*``), each drawn frame reads one view at random, the clean one included. After each epoch the
validation frames are scored and the epoch with the best mean F1 is kept (``training``'s loop). The belief of a
frame is the softmax of its logits; the estimate is its argmax. ``State-MF`` and ``State-Image`` use one
modality's encoder.
``State-HF`` reads Pred's handcrafted motion/force features (``contact_force_n``, ``window``) instead of the raw
window: not a paper row, the measure of what those features are worth to a learned classifier.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import numpy as np
import pandas as pd

from nistbench.estimation.defaults import DEFAULT_BACKBONE
from nistbench.estimation.base import COUNT, NON_NEGATIVE, POSITIVE, Text, Tracker
from nistbench.estimation.encoders import TRAINING, NumpyMLP, balanced_draw, log_softmax, mlp, torch_module
from nistbench.estimation.features import HISTORY, MODALITIES
from nistbench.estimation.pred import FrameInputs
from nistbench.estimation.registry import register
from nistbench.estimation.training import FrameSet, LearnedBaseline, modality_inputs, module_key


@register
class State(LearnedBaseline):
    name = "State"
    modalities: tuple[str, ...] = MODALITIES
    mf_input = "raw"  # the paper's State: a learned encoder over the raw motion/force window
    PARAMETERS: ClassVar[dict] = {
        "backbone": Text(), "encoder_dim": COUNT, "hidden": COUNT, "epochs": COUNT, "batch_size": COUNT,
        "lr": POSITIVE, "weight_decay": NON_NEGATIVE, "history": COUNT, "contact_force_n": POSITIVE, "window": COUNT}
    EXPORTED: ClassVar[tuple[str, ...]] = ("encoders_", "head_")

    def __init__(self, *, domain: str = "insertion", target: str = "label", random_state: int | None = 0,
                 backbone: str = DEFAULT_BACKBONE, encoder_dim: int = 32, hidden: int = 64,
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

    # --- training (the hooks of ``LearnedBaseline``) ------------------------------------------------------------

    def _encoding_dim(self) -> int:
        return self.encoder_dim

    def _model(self, encoders, train: FrameSet, init: dict | None):
        head = mlp([self.encoder_dim * len(encoders), self.hidden, len(self.states_)])
        return torch_module().nn.ModuleDict({"encoders": encoders, "head": head})

    def _sampler(self, train: FrameSet):
        """As many frames as there are, drawn with replacement so that every state is equally likely: (N,)."""
        return lambda rng: balanced_draw(train.y, len(train.y), rng)

    def _loss(self, model, train: FrameSet, idx: np.ndarray, rng: np.random.Generator):
        """Cross-entropy of the frames ``idx`` (B,), each reading one image view."""
        torch = torch_module()
        x = self._batch(train.x, idx, rng)
        encoded = [model["encoders"][module_key(m)](x[m]) for m in self.modalities]
        return torch.nn.functional.cross_entropy(model["head"](torch.cat(encoded, dim=1)),
                                                 torch.as_tensor(train.y[idx], dtype=torch.long))

    def _export(self, model) -> None:
        self.encoders_ = {m: NumpyMLP(model["encoders"][module_key(m)]) for m in self.modalities}
        self.head_ = NumpyMLP(model["head"])

    def _val_states(self, val: FrameSet) -> np.ndarray:
        return np.argmax(self._logits(val.x), axis=1)

    # --- inference --------------------------------------------------------------------------------------------

    def _logits(self, z: dict[str, np.ndarray]) -> np.ndarray:
        return self.head_(np.concatenate([self.encoders_[m](z[m]) for m in self.modalities], axis=1))

    def predict_proba(self, run_frames: pd.DataFrame) -> np.ndarray:
        self._check_fitted()
        x, _ = modality_inputs(self, self._one_run(run_frames))
        return np.exp(log_softmax(self._logits(self._standardized(x))))

    def online(self) -> Tracker:
        self._check_fitted()
        return _StateTracker(self)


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

    def restart(self) -> None:
        self.inputs.restart()

    def step(self, frame: Mapping) -> np.ndarray:
        x = {m: (v if m != "visual" else [v]) for m, v in self.inputs(frame).items()}
        return np.exp(log_softmax(self.est._logits(self.est._standardized(x))))[0]
