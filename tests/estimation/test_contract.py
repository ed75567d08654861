"""The estimator contract, for every registered method: scikit-learn's parameter API (signature-based
``get_params``/``set_params``, ``clone``), parameter constraints checked at ``fit`` with one line, the not-fitted
error, ``fit`` returning self without touching the parameters, fitted attributes ending in ``_``, determinism for
a seed, and the saved file's format check (the applicable parts of ``sklearn.utils.estimator_checks``: its own
checks need ``fit(X, y)`` on arrays, these estimators fit frames tables)."""

from __future__ import annotations

import inspect
import json
import logging
import math
import zipfile

import numpy as np
import pytest
import sklearn.base
import sklearn.exceptions

from nistbench.estimation.base import EstimatorError, NotFittedError, Number, OneOf, Text
from nistbench.estimation.registry import REGISTRY, create, methods

METHODS = methods()
SMALL = {"epochs": 1}  # the learned baselines: one epoch is enough for the contract


def _small(method: str) -> dict:
    params = REGISTRY[method]().get_params()
    return {"target": "truth_state", **{k: v for k, v in SMALL.items() if k in params}}


def _bad_values(constraint) -> list:
    """Values the constraint must refuse."""
    if isinstance(constraint, Number):
        bad = ["x", float("nan"), True]
        if constraint.low > -math.inf:
            bad.append(constraint.low - 1)
            if constraint.open_low:
                bad.append(constraint.low)
        if constraint.high < math.inf:
            bad.append(constraint.high + 1)
            if constraint.open_high:
                bad.append(constraint.high)
        if constraint.integer:
            bad.append(max(constraint.low, 0) + 1.5)
        if not constraint.optional:
            bad.append(None)
        return bad
    if isinstance(constraint, OneOf):
        return ["no such option", None]
    if isinstance(constraint, Text):
        return ["", None, 3]
    raise AssertionError(f"no bad values for {constraint!r}")


def test_there_are_ten_methods():
    assert len(METHODS) == 10


@pytest.mark.parametrize("method", METHODS)
def test_parameters_follow_the_constructor_signature(method):
    cls = REGISTRY[method]
    est = cls()
    signature = {name: p.default for name, p in inspect.signature(cls.__init__).parameters.items() if name != "self"}
    assert est.get_params() == signature  # every constructor argument, stored unchanged
    assert isinstance(est, sklearn.base.BaseEstimator)
    assert set(cls.parameter_constraints()) == set(signature)  # every parameter has its allowed values
    for name, default in signature.items():
        assert cls.parameter_constraints()[name].ok(default), f"{method}: the default {name}={default!r} is refused"
    changed = est.set_params(random_state=7)
    assert changed is est and est.get_params()["random_state"] == 7
    with pytest.raises(ValueError, match="Invalid parameter 'no_such'"):
        est.set_params(no_such=1)
    copy = sklearn.base.clone(est)
    assert copy is not est and type(copy) is cls and copy.get_params() == est.get_params()


@pytest.mark.parametrize("method", METHODS)
def test_every_parameter_outside_its_range_is_refused_at_fit_with_one_line(method):
    cls = REGISTRY[method]
    for name, constraint in cls.parameter_constraints().items():
        for value in _bad_values(constraint):
            est = cls(**{name: value})  # constructors only store
            with pytest.raises(EstimatorError) as info:
                est.fit(None, None)  # refused before any frame is read
            line = str(info.value)
            assert "\n" not in line and line.startswith(f"{method}: {name}={value!r} is not allowed; it must be ")


@pytest.mark.parametrize("method", [m for m in METHODS if m != "Manual"])  # Manual has nothing to fit
def test_an_unfitted_estimator_raises_not_fitted_error(method, estimation_split):
    run = estimation_split[3].query("run_id == run_id.iloc[0]")
    for use in (lambda e: e.predict_proba(run), lambda e: e.online()):
        with pytest.raises(NotFittedError, match=f"{method} is not fitted") as info:
            use(create(method))
        assert isinstance(info.value, (ValueError, AttributeError, sklearn.exceptions.NotFittedError))


@pytest.mark.parametrize("method", METHODS)
def test_fit_returns_self_keeps_the_parameters_and_is_deterministic(method, estimation_split):
    _, train, val, test = estimation_split
    est = create(method, **_small(method))
    before = est.get_params()
    attrs = set(vars(est))
    assert est.fit(train, val) is est
    assert est.get_params() == before
    added = set(vars(est)) - attrs
    assert added and all(a.endswith("_") for a in added), sorted(a for a in added if not a.endswith("_"))
    unfitted = sklearn.base.clone(est)
    assert not any(a.endswith("_") for a in vars(unfitted))
    run = test[test.run_id == test.run_id.iloc[0]]
    np.testing.assert_array_equal(unfitted.fit(train, val).predict_proba(run), est.predict_proba(run))


def test_load_refuses_a_newer_format_and_warns_on_another_version(tmp_path, caplog):
    from nistbench import __version__
    from nistbench.estimation.base import Estimator
    from nistbench.estimation.persist import DOCUMENT, MAGIC, SAVE_FORMAT

    est = create("Manual").fit()
    path = est.save(tmp_path / "m.nbm")
    with caplog.at_level(logging.WARNING, logger="nistbench"):
        assert isinstance(Estimator.load(path), REGISTRY["Manual"])
    assert not caplog.records
    with zipfile.ZipFile(path) as zf:
        data = json.loads(zf.read(DOCUMENT))

    def with_document(name: str, doc: dict):
        with zipfile.ZipFile(tmp_path / name, "w") as zf:
            zf.writestr(DOCUMENT, json.dumps(doc))
        return tmp_path / name

    with pytest.raises(EstimatorError, match=rf"saved in format {SAVE_FORMAT + 1} by nistbench 99.0; this "
                                             rf"nistbench \({__version__}\) reads format {SAVE_FORMAT} at most"):
        Estimator.load(with_document("new.nbm", {**data, "format": SAVE_FORMAT + 1, "nistbench": "99.0"}))
    with caplog.at_level(logging.WARNING, logger="nistbench"):
        Estimator.load(with_document("old.nbm", {**data, "nistbench": "0.0.1"}))
    assert "saved by nistbench 0.0.1" in caplog.text and data["magic"] == MAGIC and data["format"] == SAVE_FORMAT
