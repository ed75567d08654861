"""The estimator API shared by every method (scikit-learn style).

* Constructors take keyword-only arguments and only store them; fitted attributes end in ``_``.
* ``fit(train_frames, val_frames=None)`` learns from frames tables (``nistbench.dataset.frames``) whose
  ``target`` column (``label`` by default, or ``truth_state``) holds each frame's state.
* ``predict_proba(run_frames)`` gives beliefs (T, |S|) over the domain's states for one run's frames, in frame
  order; each row sums to 1. ``predict`` gives the most likely state's name.
* ``online()`` gives a tracker whose ``step(frame)`` (one row of the frames table) returns the belief at that
  frame from it and the earlier ones only. Fed the same frames, it gives exactly the offline beliefs.
* ``fine_tune(train_frames, val_frames)`` gives a copy adapted to new frames (Pred, State, Filter).
* ``save(path)`` / ``load(path)`` round-trip a fitted estimator, saved as data (``nistbench.estimation.persist``: a
  JSON document and numpy arrays, conventionally ``<name>.nbm``; loading never runs code from the file, and an old
  pickled estimator is refused with how to refit it); ``load`` refuses a file of a newer format and warns on one
  saved by another nistbench version.
* The scikit-learn contract: every estimator is a ``sklearn.base.BaseEstimator``, so ``get_params`` /
  ``set_params`` read the constructor's signature and ``sklearn.base.clone`` gives an unfitted copy. Each class
  states its parameters' allowed values in ``PARAMETERS`` (merged along the class hierarchy), checked at the
  start of ``fit`` with one ``EstimatorError`` line; using an unfitted estimator raises ``NotFittedError``, which
  is also scikit-learn's (a ``ValueError`` and an ``AttributeError``).

Methods register under their paper name with ``nistbench.estimation.registry.register``; ``registry.create(name,
**params)`` builds one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pandas as pd
import sklearn.exceptions
from sklearn.base import BaseEstimator

from nistbench.atomic import write_atomic
from nistbench.domain import Domain, load_domain
from nistbench.estimation import persist
from nistbench.estimation.errors import EstimatorError


class NotFittedError(EstimatorError, sklearn.exceptions.NotFittedError):
    """An estimator used before ``fit``."""


# --- parameter constraints ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Number:
    """A real (``integer``: whole) number in [low, high]; ``open_low``/``open_high`` exclude the bound."""

    low: float = -math.inf
    high: float = math.inf
    integer: bool = False
    open_low: bool = False
    open_high: bool = False
    optional: bool = False  # None allowed

    def ok(self, v: Any) -> bool:
        if v is None:
            return self.optional
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            return False
        if self.integer and not float(v).is_integer():
            return False
        if not math.isfinite(v) and not (v == self.high == math.inf):
            return False
        above = v > self.low if self.open_low else v >= self.low
        below = v < self.high if self.open_high else v <= self.high
        return above and below

    def describe(self) -> str:
        kind = "a whole number" if self.integer else "a number"
        lo, hi = "(" if self.open_low else "[", ")" if self.open_high else "]"
        bounds = f" in {lo}{_fmt(self.low)}, {_fmt(self.high)}{hi}" if (self.low, self.high) != (-math.inf, math.inf) \
            else ""
        return kind + bounds + (" or None" if self.optional else "")


@dataclass(frozen=True)
class OneOf:
    """One of ``values``."""

    values: tuple

    def ok(self, v: Any) -> bool:
        return any(v == x and type(v) is type(x) for x in self.values)

    def describe(self) -> str:
        return "one of " + ", ".join(map(repr, self.values))


@dataclass(frozen=True)
class Text:
    """A non-empty string."""

    def ok(self, v: Any) -> bool:
        return isinstance(v, str) and bool(v)

    def describe(self) -> str:
        return "a non-empty string"


def _fmt(x: float) -> str:
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


POSITIVE = Number(0, open_low=True)
NON_NEGATIVE = Number(0)
COUNT = Number(1, integer=True)
SEED = Number(0, 2**32 - 1, integer=True, optional=True)


class Tracker:
    """Online form: ``step(frame) -> belief``; ``reset()`` starts a new run; ``restart()`` a new attempt within
    the same run (the closed loop's reset after a fall): the belief starts again from the prior and what belongs
    to one attempt (the contact height, recent history) is forgotten, while what belongs to the run, the force
    tare taken in free space at its start, is kept. A tracker without run-level state restarts as it resets."""

    def step(self, frame: Mapping) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def reset(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def restart(self) -> None:
        self.reset()


class Estimator(BaseEstimator):
    name: ClassVar[str] = ""
    modalities: ClassVar[tuple[str, ...]] = ()  # what it reads: "motion-force" features, "visual" image embeddings
    learns_from_views: ClassVar[bool] = False  # it learns from augmented views of the training images (State, Filter)
    PARAMETERS: ClassVar[dict] = {"domain": Text(), "target": Text(), "random_state": SEED}

    def __init__(self, *, domain: str = "insertion", target: str = "label", random_state: int | None = 0):
        self.domain = domain
        self.target = target
        self.random_state = random_state

    # --- helpers shared by the methods ---------------------------------------------------------------------

    def _domain(self) -> Domain:
        return _domain(self.domain)

    @classmethod
    def parameter_constraints(cls) -> dict:
        """Every constructor parameter's constraint, the most derived class's first."""
        merged: dict = {}
        for klass in reversed(cls.__mro__):
            merged.update(vars(klass).get("PARAMETERS", {}))
        return merged

    def _validate_params(self) -> None:
        """Refuse a parameter outside its allowed values (the start of every ``fit``)."""
        constraints = self.parameter_constraints()
        for name, value in self.get_params(deep=False).items():
            c = constraints.get(name)
            if c is None:
                raise EstimatorError(f"{self.name}: parameter {name!r} has no declared constraint")  # a bug
            if not c.ok(value):
                raise EstimatorError(f"{self.name}: {name}={value!r} is not allowed; it must be {c.describe()}")

    def _targets(self, frames: pd.DataFrame, domain: Domain) -> np.ndarray:
        """The target state index of every frame; refuses missing labels and states the domain does not know."""
        if self.target not in frames:
            raise EstimatorError(f"the frames have no {self.target!r} column (labels); join a label set with "
                                 f"frames(dataset, labels=...) or use target='truth_state'")
        states = frames[self.target]
        if states.isna().any():
            raise EstimatorError(f"{int(states.isna().sum())} frame(s) have no {self.target!r}")
        unknown = sorted(set(states) - set(domain.state_names))
        if unknown:
            raise EstimatorError(f"state(s) {', '.join(map(repr, unknown))} in {self.target!r} are not states of "
                                 f"domain {domain.name!r}")
        return np.array([domain.state_index(s) for s in states])

    @staticmethod
    def _training(frames: pd.DataFrame | None, role: str, *, min_frames: int = 2) -> pd.DataFrame:
        """Refuse an empty (or too small) training or validation table with one line."""
        if frames is None or len(frames) < min_frames:
            n = 0 if frames is None else len(frames)
            raise EstimatorError(f"the {role} frames are {n}; fitting needs at least {min_frames}")
        return frames

    def _check_fitted(self) -> None:
        if not hasattr(self, "states_"):
            raise NotFittedError(f"{self.name} is not fitted: call fit(train_frames, val_frames) first")

    def __sklearn_is_fitted__(self) -> bool:
        return hasattr(self, "states_")

    @staticmethod
    def _one_run(frames: pd.DataFrame) -> pd.DataFrame:
        if frames.empty:
            raise EstimatorError("no frames to estimate")
        if "run_id" in frames and frames["run_id"].nunique() > 1:
            raise EstimatorError("predict_proba takes the frames of one run; group the table by run_id")
        return frames.sort_values("frame") if "frame" in frames else frames

    # --- the API --------------------------------------------------------------------------------------------

    def fit(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None) -> Estimator:
        raise NotImplementedError  # pragma: no cover - interface

    def online(self) -> Tracker:
        raise NotImplementedError  # pragma: no cover - interface

    def fine_tune(self, train_frames: pd.DataFrame, val_frames: pd.DataFrame | None = None) -> Estimator:
        """A copy of this fitted estimator adapted to new frames (e.g. one task's runs after training on the
        others); the learned methods override it. The estimator itself is left as it was."""
        raise EstimatorError(f"{self.name} has nothing to fine-tune")

    def predict_proba(self, run_frames: pd.DataFrame) -> np.ndarray:
        """Beliefs of one run, by stepping the online tracker over its frames (so the two agree by definition
        where a method has no faster offline form)."""
        tracker = self.online()
        return np.array([tracker.step(row) for row in self._one_run(run_frames).to_dict("records")])

    def predict(self, run_frames: pd.DataFrame) -> np.ndarray:
        names = np.array(self._domain().state_names, dtype=object)
        return names[np.argmax(self.predict_proba(run_frames), axis=1)]

    def save(self, path: str | Path) -> Path:
        """Write this estimator to ``path`` as data (``nistbench.estimation.persist``; ``MODEL_SUFFIX`` names it)."""
        return write_atomic(path, persist.dumps(self))

    @staticmethod
    def load(path: str | Path) -> Estimator:
        """Load a saved estimator. Its file is data only (JSON and numpy arrays), rebuilt by this package's code:
        nothing in it is run, and an old pickled estimator is refused."""
        return persist.load(Path(path))


def smoothed_one_hot(index: int, n: int, epsilon: float) -> np.ndarray:
    """A belief with 1 - epsilon on ``index`` and the rest spread evenly (finite log-likelihoods)."""
    b = np.full(n, epsilon / (n - 1))
    b[index] = 1.0 - epsilon
    return b


@cache
def _domain(source: str) -> Domain:
    """A domain, parsed once per process (``Domain`` is frozen)."""
    return load_domain(source)
