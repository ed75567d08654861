"""Filter: a differentiable histogram filter with categorical normalization (Zachares et al. 2020), the
paper's filtering baseline.

Per modality m, an encoder (MLP on the standardized input: the raw motion/force window of ``history`` frames,
as State's, or the image embedding) gives logits q_m over ``n_observations``
observation classes o, and a learned table W_m (O, S) gives the observation model O_m(o | s) = softmax_o
W_m[:, s] (normalized over observations: the "categorical normalization"). The likelihood of a state is

    L_m(s) = Σ_o O_m(o | s) · softmax(q_m)(o),        log L(s) = Σ_m log L_m(s)   (the paper's fusion)

and the belief update is b_t = softmax_s(log Σ_s' T(s | s', a_t) b_{t-1}(s') + log L_t(s)), with
b_0 = softmax(log b_0^prior + log L_0). T (per action) and the prior are learned too: softmax rows of logits
initialized from the training runs' visit counts (as Pred's), with transitions that are neither allowed by
the domain nor seen in training held at zero.

**Training** is end to end on sequences of ``sequence_length`` (10) frames with the NLL of the true state at
every step. Sequences are drawn so that each state present in training is the anchor of an equal share of
them (a window that contains a frame of that state): every state is present in at least 1/|S| of the
sequences, the paper's sampling. A window that starts at a run's first frame starts from the prior; a later
one from the uniform belief. Each sequence reads one image view (clean or one augmented ``aug<v>``) for all
its frames: the same image augmentation within one sequence. ``TRAINING``'s Adam settings, 10 epochs of
as many sequences as there are windows, batch 64; the epoch with the best validation mean F1 is kept. Inference runs
``forward_filter`` with the learned tables on a float64 copy of the encoders. ``Filter-HF`` reads Pred's
handcrafted motion/force features instead of the raw window (not a paper row: what the features buy).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pandas as pd

from nistbench.estimation.defaults import DEFAULT_BACKBONE
from nistbench.estimation.base import COUNT, NON_NEGATIVE, POSITIVE, EstimatorError, Number, Text, Tracker
from nistbench.estimation.bayes_filter import forward_filter
from nistbench.estimation.encoders import TRAINING, NumpyMLP, log_softmax, torch_module
from nistbench.estimation.features import HISTORY, MODALITIES
from nistbench.estimation.pred import BayesTracker, action_indices, counted_filter
from nistbench.estimation.registry import register
from nistbench.estimation.training import FrameSet, LearnedBaseline, modality_inputs, module_key

_BLOCKED = -1e4  # logit of a transition held at zero (finite: no NaN gradients)


def draw_sequences(by_state: dict[int, np.ndarray], n: int, rng: np.random.Generator) -> np.ndarray:
    """n window indices: the states present take turns as anchors (a shuffled round robin), and each anchor
    draws a window that holds it, so every state is in at least floor(n / |S|) of the sequences."""
    present = np.array(sorted(by_state))
    anchors = np.resize(rng.permutation(present), n)
    seq = np.array([by_state[s][rng.integers(len(by_state[s]))] for s in anchors])
    rng.shuffle(seq)
    return seq


@register
class HistogramFilter(LearnedBaseline):
    name = "Filter"
    modalities: tuple[str, ...] = MODALITIES
    mf_input = "raw"  # the paper's Filter: learned encoders over the raw motion/force window, as State's
    PARAMETERS: ClassVar[dict] = {
        "backbone": Text(), "n_observations": COUNT, "hidden": COUNT, "sequence_length": COUNT,
        "sequences_per_epoch": Number(1, integer=True, optional=True), "epochs": COUNT, "batch_size": COUNT,
        "lr": POSITIVE, "weight_decay": NON_NEGATIVE, "smoothing": NON_NEGATIVE, "history": COUNT,
        "contact_force_n": POSITIVE, "window": COUNT}
    EXPORTED: ClassVar[tuple[str, ...]] = ("encoders_", "log_transition_", "log_prior_")

    def __init__(self, *, domain: str = "insertion", target: str = "label", random_state: int | None = 0,
                 backbone: str = DEFAULT_BACKBONE, n_observations: int = 16, hidden: int = 64,
                 sequence_length: int = 10, sequences_per_epoch: int | None = None, epochs: int = TRAINING["epochs"],
                 batch_size: int = TRAINING["batch_size"], lr: float = TRAINING["lr"],
                 weight_decay: float = TRAINING["weight_decay"], smoothing: float = 1.0, history: int = HISTORY,
                 contact_force_n: float = 1.5, window: int = 5):
        super().__init__(domain=domain, target=target, random_state=random_state)
        self.backbone = backbone
        self.n_observations = n_observations
        self.hidden = hidden
        self.sequence_length = sequence_length
        self.sequences_per_epoch = sequences_per_epoch
        self.epochs = epochs
        self.batch_size = batch_size
        self.lr = lr
        self.weight_decay = weight_decay
        self.smoothing = smoothing
        self.history = history
        self.contact_force_n = contact_force_n
        self.window = window

    # --- training (the hooks of ``LearnedBaseline``) ------------------------------------------------------------

    def _windows(self, runs: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        """Start indices of every window of L frames inside one run, and for each state the windows holding it."""
        L = self.sequence_length
        starts = []
        for r in np.unique(runs):
            idx = np.flatnonzero(runs == r)
            starts.extend(range(idx[0], idx[-1] - L + 2))
        starts = np.array(starts, dtype=int)
        if not len(starts):
            raise EstimatorError(f"the Filter trains on sequences of {L} frames; no training run is that long")
        windows = y[starts[:, None] + np.arange(L)]  # (W, L)
        return starts, {s: np.flatnonzero((windows == s).any(axis=1)) for s in np.unique(y)}

    def _encoding_dim(self) -> int:
        return self.hidden

    def _sampler(self, train: FrameSet):
        """``sequences_per_epoch`` windows (default: as many as there are) drawn by ``draw_sequences``: the
        (n, L) frame indices of each."""
        starts, by_state = self._windows(train.table["run_id"].astype(str).to_numpy(), train.y)
        n_seq = self.sequences_per_epoch or max(self.batch_size, len(starts))
        steps = np.arange(self.sequence_length)
        return lambda rng: starts[draw_sequences(by_state, n_seq, rng)][:, None] + steps

    def _model(self, encoders, train: FrameSet, init: dict | None):
        """The encoders, a linear head to K observation logits per modality, W_m (K, S), and the logits of T
        (A, S, S) and of the prior (S,); the masks of what is held at zero are buffers, not weights
        (``model_state_`` leaves them out)."""
        torch = torch_module()
        S, K = len(train.domain.states), self.n_observations
        heads = torch.nn.ModuleDict({k: torch.nn.Linear(self.hidden, K) for k in encoders})
        if init is None:
            log_t0, log_p0 = counted_filter(self, train.table, train.domain, self.smoothing)
        else:  # fine-tuning keeps the tables' support (their values come from the starting weights)
            log_t0, log_p0 = self.log_transition_, self.log_prior_
        params = torch.nn.ParameterDict({
            **{f"W_{k}": torch.nn.Parameter(0.01 * torch.randn(K, S)) for k in encoders},
            "T": torch.nn.Parameter(torch.as_tensor(np.where(np.isfinite(log_t0), log_t0, 0.0), dtype=torch.float32)),
            "prior": torch.nn.Parameter(torch.as_tensor(np.where(np.isfinite(log_p0), log_p0, 0.0),
                                                        dtype=torch.float32)),
        })
        model = torch.nn.ModuleDict({"encoders": encoders, "heads": heads, "params": params})
        model.register_buffer("blocked", torch.as_tensor(~np.isfinite(log_t0)), persistent=False)
        model.register_buffer("blocked_prior", torch.as_tensor(~np.isfinite(log_p0)), persistent=False)  # no start
        return model

    def _loss(self, model, train: FrameSet, win: np.ndarray, rng: np.random.Generator):
        """The NLL of the true state at every step of the windows ``win`` (B, L), divided by L; each window
        reads one image view."""
        torch = torch_module()
        L = self.sequence_length
        x = self._batch(train.x, win, rng)
        heads, params = model["heads"], model["params"]
        loglik = 0.0
        for m in self.modalities:
            key = module_key(m)
            q = heads[key](model["encoders"][key](x[m]))  # (B, L, K)
            log_o = torch.log_softmax(params[f"W_{key}"], dim=0)  # (K, S): normalized over o
            loglik = loglik + torch.logsumexp(torch.log_softmax(q, -1)[..., None] + log_o, dim=-2)
        log_t = torch.log_softmax(params["T"].masked_fill(model.blocked, _BLOCKED), dim=-1)  # (A, S, S)
        log_prior = torch.log_softmax(params["prior"].masked_fill(model.blocked_prior, _BLOCKED), dim=0)
        at, yt = torch.as_tensor(train.actions[win]), torch.as_tensor(train.y[win])
        start_prior = torch.as_tensor(train.first[win[:, 0]])[:, None]
        b = torch.log_softmax(torch.where(start_prior, log_prior, 0.0) + loglik[:, 0], dim=-1)
        nll = -b.gather(1, yt[:, :1])
        for t in range(1, L):
            pred = torch.logsumexp(b[:, :, None] + log_t[at[:, t]], dim=1)  # (B, S)
            b = torch.log_softmax(pred + loglik[:, t], dim=-1)
            nll = nll - b.gather(1, yt[:, t:t + 1])
        return nll.mean() / L

    def _export(self, model) -> None:
        """The learned networks and tables as float64 numpy (inference)."""
        enc, heads, params = model["encoders"], model["heads"], model["params"]
        self.encoders_ = {}
        for m in self.modalities:
            key = module_key(m)
            self.encoders_[m] = (NumpyMLP(list(enc[key]) + [heads[key]]),
                                 log_softmax(params[f"W_{key}"].detach().double().numpy(), axis=0))
        blocked, blocked_prior = model.blocked.numpy(), model.blocked_prior.numpy()
        t = params["T"].detach().double().numpy()
        self.log_transition_ = log_softmax(np.where(blocked, _BLOCKED, t), axis=-1)
        self.log_transition_[blocked] = -np.inf
        self.log_prior_ = log_softmax(np.where(blocked_prior, _BLOCKED, params["prior"].detach().double().numpy()))
        self.log_prior_[blocked_prior] = -np.inf

    def _val_states(self, val: FrameSet) -> np.ndarray:
        """The filtered estimate of every validation frame, run by run."""
        ll = self._loglik(val.x)
        cuts = np.flatnonzero(val.first)
        return np.concatenate([np.argmax(forward_filter(self.log_prior_, self.log_transition_, ll[i:j],
                                                        val.actions[i:j]), axis=1)
                               for i, j in zip(cuts, np.r_[cuts[1:], len(val.y)])])

    # --- inference --------------------------------------------------------------------------------------------

    def _loglik(self, z: dict[str, np.ndarray]) -> np.ndarray:
        """(T, S) Σ_m log Σ_o O_m(o | s) softmax(q_m)(o)."""
        total = 0.0
        for m in self.modalities:
            net, log_o = self.encoders_[m]
            lq = log_softmax(net(z[m]))[:, :, None] + log_o[None]  # (T, O, S)
            mx = lq.max(axis=1, keepdims=True)
            total = total + (mx + np.log(np.exp(lq - mx).sum(axis=1, keepdims=True)))[:, 0]
        return total

    def predict_proba(self, run_frames: pd.DataFrame) -> np.ndarray:
        self._check_fitted()
        x, ordered = modality_inputs(self, self._one_run(run_frames))
        actions = action_indices(ordered, self.actions_)
        return forward_filter(self.log_prior_, self.log_transition_, self._loglik(self._standardized(x)), actions)

    def frame_log_likelihood(self, x: dict[str, np.ndarray], action: int) -> np.ndarray:
        return self._loglik(self._standardized({m: (v if m != "visual" else [v]) for m, v in x.items()}))[0]

    def online(self) -> Tracker:
        self._check_fitted()
        return BayesTracker(self)


@register
class FilterHF(HistogramFilter):
    """Filter on Pred's handcrafted motion/force features instead of the raw window (what the features buy)."""

    name = "Filter-HF"
    mf_input = "features"
