"""The configuration of one benchmark (``nistbench eval``): the dataset, protocol, methods, labels, splits, backbone,
views, seeds and the methods' parameters. Unknown methods and protocols are refused when it is made. Also where a
command's results go: a folder it is given, or the published reference (:func:`check_publish`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from nistbench.bench import splits as sp
from nistbench.errors import EvalError, NistbenchError
from nistbench.estimation.defaults import BENCHMARK_BACKBONE
from nistbench.estimation.registry import BENCHMARK_METHODS, resolve_method


@dataclass(frozen=True)
class EvalConfig:
    dataset: str
    protocol: str
    methods: tuple[str, ...] = ()
    labels: str = "truth"
    labels_root: str = "labels"
    splits: str | None = None  # default labels/splits/<dataset>/<protocol>.json
    backbone: str = BENCHMARK_BACKBONE  # the paper's choice: pretrained on ImageNet, no task's images
    views: int = 2  # augmented image views for the learned baselines' training
    seed: int = 0  # the first training seed (random_state); seeds seed .. seed + seeds - 1
    seeds: int = 3  # training seeds per (method, fold)
    train_runs: int | None = None  # training runs kept per task in each fold (data efficiency); None: all
    params: dict = field(default_factory=dict)  # method name -> constructor parameters (e.g. epochs)

    def __post_init__(self) -> None:
        if not isinstance(self.seeds, int) or self.seeds < 1:
            raise EvalError(f"seeds must be a whole number of at least 1, got {self.seeds!r}")
        if self.train_runs is not None and (not isinstance(self.train_runs, int) or self.train_runs < 1):
            raise EvalError(f"training runs per task must be a whole number of at least 1, got {self.train_runs!r}")
        if self.protocol not in sp.PROTOCOLS:
            raise EvalError(f"unknown protocol {self.protocol!r}; protocols are {', '.join(sp.PROTOCOLS)}")
        try:
            methods = tuple(resolve_method(m) for m in (self.methods or BENCHMARK_METHODS))
        except NistbenchError as exc:
            raise EvalError(str(exc)) from None
        object.__setattr__(self, "methods", tuple(dict.fromkeys(methods)))

    @property
    def seed_values(self) -> range:
        return range(self.seed, self.seed + self.seeds)

    @property
    def dataset_name(self) -> str:
        return Path(self.dataset).resolve().name

    def splits_path(self) -> Path:
        return Path(self.splits) if self.splits else Path(self.labels_root) / "splits" / self.dataset_name / \
            f"{self.protocol}.json"


def check_publish(out: str | Path | None, publish: bool, *, flag: str = "--out") -> None:
    """Refuse a results folder given (by ``flag``) together with ``publish``: the published reference has its
    own place, ``benchmarks/results/<dataset>`` (``bench.evaluate.results_root``)."""
    if out is not None and publish:
        raise EvalError(f"give {flag} or --publish, not both (--publish writes benchmarks/results/<dataset>)")
