"""The configuration of one closed-loop experiment (``nistbench online``): the training dataset, the tasks,
trials and methods, the state machine's settings and the models' seeds. Unknown methods and tasks are refused
when it is made. :func:`online_config` makes it from the command's options (the test scale ``quick`` and its
defaults), :func:`results_folder` says where its results go.

Light at import (the trial and the task catalogue are imported when a configuration is made), so that the
command line can read the defaults (``PAPER_TASKS``, ``PAPER_METHODS``) for its help.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from nistbench.errors import NistbenchError
from nistbench.estimation.defaults import DEFAULT_BACKBONE
from nistbench.estimation.registry import resolve_method

PAPER_TASKS = ("dsub", "usb", "rj45")
PAPER_METHODS = ("Pred", "State", "Filter", "Manual")
TRIAL_SEED = 700_000  # disjoint from the datasets' seeds (nist-sim-v1 0+, CI 100000+, backbone 500000+)
TRIALS = 20  # trials per task and method
TIME_LIMIT_S = 60.0  # a trial fails past this
QUICK_TRIALS = 2  # the test scale (quick): trials per task and method,
QUICK_TIME_LIMIT_S = 30.0  # its time limit (unless one other than TIME_LIMIT_S is asked)
QUICK_PARAMS = {"State": {"epochs": 3}, "Filter": {"epochs": 3}}  # and the learned baselines' training epochs


class OnlineError(NistbenchError):
    """The closed-loop experiment cannot run with these settings or on this dataset."""


@dataclass(frozen=True)
class OnlineConfig:
    dataset: str  # the labelled training dataset (its definition gives the trials' simulation settings)
    tasks: tuple[str, ...] = PAPER_TASKS
    trials: int = TRIALS
    methods: tuple[str, ...] = PAPER_METHODS
    labels: str = "truth"
    labels_root: str = "labels"
    backbone: str = DEFAULT_BACKBONE
    views: int = 2  # augmented image views for the learned baselines' training
    seed: int = TRIAL_SEED
    time_limit_s: float = TIME_LIMIT_S
    confirm_frames: int = 2  # the state machine acts on an estimate held this many frames in a row
    max_resets: int = 3  # resets after a FALLEN estimate before the machine gives up
    drop_trigger: bool = False  # the search's own drop threshold also switches to Insert
    val_fraction: float = 0.25
    quick: bool = False  # trials at the test scale of the dataset's settings (64 px images, a 10 s search)
    params: dict = field(default_factory=dict)  # method name -> constructor parameters (tests: epochs)
    train_trials: str | None = None  # an earlier experiment's folder: its recorded trials join the training runs
    model_seeds: int = 1  # training seeds per learned model (random_state seed, seed + 1, ...): each drives the trials

    def __post_init__(self) -> None:
        from nistbench.online.trial import MANUAL_RETRY, ORACLE
        from nistbench.tasks import task as get_task

        try:
            named = {ORACLE.lower(): ORACLE, MANUAL_RETRY.lower(): MANUAL_RETRY}
            methods = tuple(dict.fromkeys(named.get(m.lower()) or resolve_method(m) for m in self.methods))
            tasks = tuple(dict.fromkeys(get_task(t).name for t in self.tasks))
        except NistbenchError as exc:
            raise OnlineError(str(exc)) from None
        if not methods or not tasks:
            raise OnlineError("give at least one task and one method")
        if self.trials < 1:
            raise OnlineError(f"--trials must be at least 1, got {self.trials}")
        if self.model_seeds < 1:
            raise OnlineError(f"--model-seeds must be at least 1, got {self.model_seeds}")
        if self.confirm_frames < 1 or self.max_resets < 0:
            raise OnlineError(f"--confirm-frames must be at least 1 and --max-resets at least 0, got "
                              f"{self.confirm_frames} and {self.max_resets}")
        if not 0.0 < self.val_fraction < 1.0:
            raise OnlineError(f"the validation fraction must be in (0, 1), got {self.val_fraction}")
        object.__setattr__(self, "methods", methods)
        object.__setattr__(self, "tasks", tasks)

    @property
    def learned(self) -> tuple[str, ...]:
        from nistbench.online.trial import UNTRAINED

        return tuple(m for m in self.methods if m not in UNTRAINED)


def online_config(dataset: str | Path, *, tasks=PAPER_TASKS, trials: int | None = None, methods=PAPER_METHODS,
                  quick: bool = False, time_limit_s: float = TIME_LIMIT_S, seed: int | None = None,
                  train_trials: str | Path | None = None, **settings) -> OnlineConfig:
    """The configuration ``nistbench online`` runs: at the test scale with ``quick`` (``QUICK_TRIALS`` trials
    unless ``trials`` says, a ``QUICK_TIME_LIMIT_S`` limit unless one other than ``TIME_LIMIT_S`` is asked, and
    the training of ``QUICK_PARAMS``), else ``TRIALS`` trials unless ``trials`` says; seeds from ``TRIAL_SEED``
    unless ``seed`` says. ``settings``: the other fields of :class:`OnlineConfig`."""
    if quick and "params" not in settings:
        settings["params"] = {m: dict(p) for m, p in QUICK_PARAMS.items()}
    return OnlineConfig(dataset=str(dataset), tasks=tuple(tasks), methods=tuple(methods), quick=quick,
                        trials=trials or (QUICK_TRIALS if quick else TRIALS),
                        time_limit_s=QUICK_TIME_LIMIT_S if quick and time_limit_s == TIME_LIMIT_S else time_limit_s,
                        train_trials=str(train_trials) if train_trials is not None else None,
                        seed=TRIAL_SEED if seed is None else seed, **settings)


def results_folder(config: OnlineConfig, *, publish: bool = False) -> Path:
    """``results/<dataset>/online`` (``online-quick`` at the test scale; ``-with-trials`` when an earlier
    experiment's trials join the training runs), or under the published ``benchmarks/results`` with ``publish``."""
    from nistbench.bench.evaluate import results_root

    name = ("online-quick" if config.quick else "online") + ("-with-trials" if config.train_trials is not None else "")
    return results_root(Path(config.dataset).resolve().name, publish=publish) / name


def check_replay(config: OnlineConfig) -> None:
    """Refuse a replay (scoring the models on the Oracle's trials) of an experiment without the Oracle."""
    from nistbench.online.trial import ORACLE

    if ORACLE not in config.methods:
        raise OnlineError("--replay scores the models on the Oracle's trials: add oracle to --methods")

