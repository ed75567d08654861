"""Small learned encoders and the training settings shared by the learned baselines (State, Filter).

Each modality (motion/force features, image embedding) is standardized on the training frames and goes through
its own MLP encoder; the baselines put their heads on top. They are trained with torch (Adam, the same settings
for every learned baseline: ``TRAINING``, the paper's 10 epochs and batch 64) and predict with a float64 numpy
copy of the weights, so offline and online beliefs are the same numbers and a closed loop needs no torch.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from nistbench.estimation.errors import EstimatorError

TRAINING = {"epochs": 10, "batch_size": 64, "lr": 1e-3, "weight_decay": 1e-4}


def torch_module():
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        raise EstimatorError("the learned baselines need torch: pip install -c constraints.txt torch") from None
    return torch


@dataclass
class Standardizer:
    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray) -> Standardizer:
        scale = x.std(axis=0)
        return cls(x.mean(axis=0), np.where(scale > 1e-12, scale, 1.0))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.scale


def mlp(sizes: list[int], *, final_relu: bool = False):
    """Linear layers with ReLU between them (and after the last with ``final_relu``)."""
    nn = torch_module().nn
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or final_relu:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class NumpyMLP:
    """A float64 copy of an ``mlp`` for inference: the same layers, no torch."""

    def __init__(self, module) -> None:
        torch = torch_module()
        self.layers, self.relu = [], []
        mods = list(module)
        for i, m in enumerate(mods):
            if isinstance(m, torch.nn.Linear):
                self.layers.append((m.weight.detach().double().numpy().T.copy(),
                                    m.bias.detach().double().numpy().copy()))
                self.relu.append(i + 1 < len(mods) and isinstance(mods[i + 1], torch.nn.ReLU))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for (w, b), relu in zip(self.layers, self.relu):
            x = x @ w + b
            if relu:
                x = np.maximum(x, 0.0)
        return x


def log_softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    m = x.max(axis=axis, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(axis=axis, keepdims=True))


def balanced_draw(states: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n frame indices drawn with replacement so that every state present is equally likely (frame-level
    balancing)."""
    counts = np.bincount(states)
    p = 1.0 / counts[states]
    return rng.choice(len(states), size=n, p=p / p.sum())


@contextmanager
def torch_threads(n: int = 1):
    """Run torch on ``n`` threads inside the block (restored after). The baselines' networks are tiny, so a
    second thread buys little and oversubscribes the cores when another process (a parallel benchmark cell)
    runs: on this 2-core machine, with another process busy, State's fold-0 fit took 6.3 s on one thread and
    30 s on two."""
    torch = torch_module()
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def seed_torch(random_state: int | None):
    torch = torch_module()
    torch.manual_seed(0 if random_state is None else random_state)
    return torch
