"""The methods nistbench knows: each registers its class under its paper name (``@register``), ``create(name,
**params)`` builds one, ``resolve_method`` reads any spelling of a name. This is the one module that imports a
method's module by name (``METHOD_MODULES``).

A class here is any ``nistbench.estimation.base.Estimator``; the registry itself imports none, so the contract
(``base``), the save format (``persist``) and every method can read it.
"""

from __future__ import annotations

import importlib

from nistbench.estimation.errors import EstimatorError

REGISTRY: dict[str, type] = {}  # paper name -> Estimator subclass


def register(cls: type) -> type:
    REGISTRY[cls.name] = cls
    return cls


METHOD_MODULES = ("nistbench.estimation.manual", "nistbench.estimation.pred",  # each registers its methods
                  "nistbench.estimation.state_classifier", "nistbench.estimation.histogram_filter")


PAPER_METHODS = ("Pred", "State", "Filter", "Manual", "Pred-Image", "Pred-MF", "State-Image", "State-MF")
# the paper's eight and the learned baselines on Pred's handcrafted motion/force features (what the features buy)
BENCHMARK_METHODS = (*PAPER_METHODS, "State-HF", "Filter-HF")
DEFAULT_METHOD = "Pred"  # the method `nistbench fit` fits unless asked: the paper's own


def methods() -> list[str]:
    """Every registered method name, the paper's eight first, in the paper's order."""
    for module in METHOD_MODULES:
        importlib.import_module(module)
    return [m for m in PAPER_METHODS if m in REGISTRY] + sorted(set(REGISTRY) - set(PAPER_METHODS))


def resolve_method(name: str) -> str:
    """A method's registered name from any spelling of its case (``pred`` -> ``Pred``)."""
    known = methods()
    by_lower = {m.lower(): m for m in known}
    if name.lower() not in by_lower:
        raise EstimatorError(f"unknown method {name!r}; methods are {', '.join(known)}")
    return by_lower[name.lower()]


def create(name: str, **params):
    """An estimator by its registered (paper) name, any case, with these constructor parameters."""
    return REGISTRY[resolve_method(name)](**params)
