"""The configuration of one closed-loop experiment (``nistbench online``): the training dataset, the tasks,
trials and methods, the state machine's settings and the models' seeds. Unknown methods and tasks are refused
when it is made."""

from __future__ import annotations

from dataclasses import dataclass, field

from nistbench.errors import NistbenchError
from nistbench.estimation.backbone import DEFAULT_BACKBONE
from nistbench.estimation.registry import resolve_method
from nistbench.online.trial import MANUAL_RETRY, ORACLE, UNTRAINED
from nistbench.tasks import task as get_task

PAPER_TASKS = ("dsub", "usb", "rj45")
PAPER_METHODS = ("Pred", "State", "Filter", "Manual")
TRIAL_SEED = 700_000  # disjoint from the datasets' seeds (nist-sim-v1 0+, CI 100000+, backbone 500000+)
class OnlineError(NistbenchError):
    """The closed-loop experiment cannot run with these settings or on this dataset."""


@dataclass(frozen=True)
class OnlineConfig:
    dataset: str  # the labelled training dataset (its definition gives the trials' simulation settings)
    tasks: tuple[str, ...] = PAPER_TASKS
    trials: int = 20
    methods: tuple[str, ...] = PAPER_METHODS
    labels: str = "truth"
    labels_root: str = "labels"
    backbone: str = DEFAULT_BACKBONE
    views: int = 2  # augmented image views for the learned baselines' training
    seed: int = TRIAL_SEED
    time_limit_s: float = 60.0
    confirm_frames: int = 2  # the state machine acts on an estimate held this many frames in a row
    max_resets: int = 3  # resets after a FALLEN estimate before the machine gives up
    drop_trigger: bool = False  # the search's own drop threshold also switches to Insert
    val_fraction: float = 0.25
    quick: bool = False  # trials at the test scale of the dataset's settings (64 px images, a 10 s search)
    params: dict = field(default_factory=dict)  # method name -> constructor parameters (tests: epochs)
    train_trials: str | None = None  # an earlier experiment's folder: its recorded trials join the training runs
    model_seeds: int = 1  # training seeds per learned model (random_state seed, seed + 1, ...): each drives the trials

    def __post_init__(self) -> None:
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
        return tuple(m for m in self.methods if m not in UNTRAINED)
