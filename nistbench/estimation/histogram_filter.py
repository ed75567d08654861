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

import copy
from typing import ClassVar

import numpy as np
import pandas as pd
from sklearn.metrics import f1_score

from nistbench.estimation.base import (
    COUNT,
    NON_NEGATIVE,
    POSITIVE,
    Estimator,
    EstimatorError,
    Number,
    Text,
    Tracker,
    register,
)
from nistbench.estimation.encoders import TRAINING, NumpyMLP, log_softmax, seed_torch, torch_threads
from nistbench.estimation.features import HISTORY, MODALITIES
from nistbench.estimation.filter import forward_filter
from nistbench.estimation.pred import BayesTracker, action_indices, backbone_fingerprint, counted_filter
from nistbench.estimation.state import _Encoded, _state, modality_inputs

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
class HistogramFilter(Estimator):
    name = "Filter"
    modalities: tuple[str, ...] = MODALITIES
    mf_input = "raw"  # the paper's Filter: learned encoders over the raw motion/force window, as State's
    PARAMETERS: ClassVar[dict] = {
        "backbone": Text(), "n_observations": COUNT, "hidden": COUNT, "sequence_length": COUNT,
        "sequences_per_epoch": Number(1, integer=True, optional=True), "epochs": COUNT, "batch_size": COUNT,
        "lr": POSITIVE, "weight_decay": NON_NEGATIVE, "smoothing": NON_NEGATIVE, "history": COUNT,
        "contact_force_n": POSITIVE, "window": COUNT}

    def __init__(self, *, domain: str = "insertion", target: str = "label", random_state: int | None = 0,
                 backbone: str = "nist-simclr", n_observations: int = 16, hidden: int = 64,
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

    # --- training ---------------------------------------------------------------------------------------------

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

    def fit(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None) -> HistogramFilter:
        self._validate_params()
        with torch_threads(1):
            return self._fit(train_frames, val_frames)

    def fine_tune(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None) -> HistogramFilter:
        """A copy trained further on new frames (``epochs`` more, from these weights, tables and
        standardizers; the transitions held at zero stay so); the epoch with the best validation mean F1 is
        kept, the starting weights included."""
        self._check_fitted()
        tuned = copy.deepcopy(self)
        with torch_threads(1):
            return tuned._fit(train_frames, val_frames, init=self.model_state_)

    def _fit(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None,
             init: dict | None = None) -> HistogramFilter:
        self._training(train_frames, "training")
        domain = self._domain()
        S, L, K = len(domain.states), self.sequence_length, self.n_observations
        self.states_, self.actions_ = domain.state_names, domain.actions
        self.fingerprint_ = backbone_fingerprint(self.backbone) if "visual" in self.modalities else None
        x, tr = modality_inputs(self, train_frames, views=True)
        y, a = self._targets(tr, domain), action_indices(tr, domain.actions)
        self.image_dim_ = x["visual"][0].shape[1] if "visual" in x else 0
        runs = tr["run_id"].astype(str).to_numpy()
        first = np.r_[True, runs[1:] != runs[:-1]]  # a run's first frame
        starts, by_state = self._windows(runs, y)

        torch = seed_torch(self.random_state)
        rng = np.random.default_rng(self.random_state)
        enc = _Encoded(self, x, self.hidden, self.hidden, self.standardizers_ if init else None)
        self.standardizers_ = enc.standardizers
        heads = torch.nn.ModuleDict({k: torch.nn.Linear(self.hidden, K) for k in enc.encoders})
        if init is None:
            log_t0, log_p0 = counted_filter(self, tr, domain, self.smoothing)
        else:  # fine-tuning keeps the tables' support (their values come from the starting weights)
            log_t0, log_p0 = self.log_transition_, self.log_prior_
        blocked = torch.as_tensor(~np.isfinite(log_t0))
        blocked_prior = torch.as_tensor(~np.isfinite(log_p0))  # states that never start a run
        params = torch.nn.ParameterDict({
            **{f"W_{k}": torch.nn.Parameter(0.01 * torch.randn(K, S)) for k in enc.encoders},
            "T": torch.nn.Parameter(torch.as_tensor(np.where(np.isfinite(log_t0), log_t0, 0.0), dtype=torch.float32)),
            "prior": torch.nn.Parameter(torch.as_tensor(np.where(np.isfinite(log_p0), log_p0, 0.0),
                                                        dtype=torch.float32)),
        })
        model = torch.nn.ModuleDict({"encoders": enc.encoders, "heads": heads, "params": params})
        if init is not None:
            model.load_state_dict(init)
        opt = torch.optim.Adam(model.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        z = {m: np.stack([self.standardizers_[m](v) for v in x[m]]) if m == "visual" else self.standardizers_[m](x[m])
             for m in self.modalities}
        val = None
        if val_frames is not None and len(val_frames):
            xv, va = modality_inputs(self, val_frames)
            rv = va["run_id"].astype(str).to_numpy()
            val = (self._standardized(xv), self._targets(va, domain), action_indices(va, domain.actions),
                   np.flatnonzero(np.r_[True, rv[1:] != rv[:-1]]))

        n_seq = self.sequences_per_epoch or max(self.batch_size, len(starts))  # default: as many as windows
        self.history_, best = [], (-np.inf, None, -1)  # (score, weights, epoch; -1: the starting weights)
        if init is not None and val is not None:  # fine-tuning: the starting weights are a candidate too
            self._export(model, blocked, blocked_prior)
            best = (self._val_score(val), (*self._exported(), _state(model)), -1)
        for epoch in range(self.epochs):
            model.train()
            seq = draw_sequences(by_state, n_seq, rng)
            losses = []
            for i in range(0, n_seq, self.batch_size):
                win = starts[seq[i:i + self.batch_size]][:, None] + np.arange(L)  # (B, L) frame indices
                B = len(win)
                loglik = 0.0
                for m in self.modalities:
                    key = m.replace("-", "_")
                    if m == "visual":
                        views = rng.integers(0, len(z[m]), size=B)  # one view per sequence
                        arr = z[m][views[:, None], win]
                    else:
                        arr = z[m][win]
                    q = heads[key](enc.encoders[key](torch.as_tensor(arr, dtype=torch.float32)))  # (B, L, K)
                    log_o = torch.log_softmax(params[f"W_{key}"], dim=0)  # (K, S): normalized over o
                    loglik = loglik + torch.logsumexp(torch.log_softmax(q, -1)[..., None] + log_o, dim=-2)
                log_t = torch.log_softmax(params["T"].masked_fill(blocked, _BLOCKED), dim=-1)  # (A, S, S)
                log_prior = torch.log_softmax(params["prior"].masked_fill(blocked_prior, _BLOCKED), dim=0)
                at, yt = torch.as_tensor(a[win]), torch.as_tensor(y[win])
                start_prior = torch.as_tensor(first[win[:, 0]])[:, None]
                b = torch.log_softmax(torch.where(start_prior, log_prior, 0.0) + loglik[:, 0], dim=-1)
                nll = -b.gather(1, yt[:, :1])
                for t in range(1, L):
                    pred = torch.logsumexp(b[:, :, None] + log_t[at[:, t]], dim=1)  # (B, S)
                    b = torch.log_softmax(pred + loglik[:, t], dim=-1)
                    nll = nll - b.gather(1, yt[:, t:t + 1])
                loss = nll.mean() / L
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(loss.item())
            self._export(model, blocked, blocked_prior)
            score = None
            if val is not None:
                score = self._val_score(val)
                if score > best[0]:
                    best = (score, (*self._exported(), _state(model)), epoch)
            self.history_.append({"epoch": epoch, "loss": float(np.mean(losses)), "val_mean_f1": score})
        if best[1] is not None:
            *exported, self.model_state_ = best[1]
            self._restore(exported)
            self.best_epoch_ = best[2]
        else:
            self.model_state_ = _state(model)
            self.best_epoch_ = self.epochs - 1
        return self

    def _val_score(self, val) -> float:
        zv, yv, av, cuts = val
        ll = self._loglik(zv)
        pred = np.concatenate([np.argmax(forward_filter(self.log_prior_, self.log_transition_, ll[i:j], av[i:j]),
                                         axis=1)
                               for i, j in zip(cuts, np.r_[cuts[1:], len(yv)])])
        return float(f1_score(yv, pred, average="macro"))

    def _export(self, model, blocked, blocked_prior) -> None:
        """The learned networks and tables as float64 numpy (inference)."""
        enc, heads, params = model["encoders"], model["heads"], model["params"]
        self.encoders_ = {}
        for m in self.modalities:
            key = m.replace("-", "_")
            self.encoders_[m] = (NumpyMLP(list(enc[key]) + [heads[key]]),
                                 log_softmax(params[f"W_{key}"].detach().double().numpy(), axis=0))
        t = params["T"].detach().double().numpy()
        self.log_transition_ = log_softmax(np.where(blocked.numpy(), _BLOCKED, t), axis=-1)
        self.log_transition_[blocked.numpy()] = -np.inf
        blocked_prior = blocked_prior.numpy()
        self.log_prior_ = log_softmax(np.where(blocked_prior, _BLOCKED, params["prior"].detach().double().numpy()))
        self.log_prior_[blocked_prior] = -np.inf

    def _exported(self):
        return self.encoders_, self.log_transition_, self.log_prior_

    def _restore(self, state) -> None:
        self.encoders_, self.log_transition_, self.log_prior_ = state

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

    def _standardized(self, x: dict) -> dict:
        return {m: self.standardizers_[m](v[0] if m == "visual" else v) for m, v in x.items()}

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
