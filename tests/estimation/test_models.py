"""A method fitted and saved as ``nistbench fit`` does it (``nistbench.estimation.models``): the default method,
its name read in any case, the default backbone and file; the fitting itself is ``fitting.fit_method``'s
(stubbed here)."""

from __future__ import annotations

from pathlib import Path

import pytest

from nistbench.estimation import models
from nistbench.estimation.defaults import DEFAULT_BACKBONE
from nistbench.estimation.errors import EstimatorError
from nistbench.estimation.registry import DEFAULT_METHOD, methods


def test_the_default_method_is_a_registered_one():
    assert DEFAULT_METHOD == "Pred" and DEFAULT_METHOD in methods()
    assert models.default_path("nist-sim-v1", "Pred-MF") == Path("models/nist-sim-v1/Pred-MF.nbm")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from nistbench.sim.scripted import record_dataset

    root = tmp_path_factory.mktemp("models") / "d"
    record_dataset(root, runs=2)
    return root


def test_fit_to_file_resolves_fits_and_saves(dataset, tmp_path, monkeypatch):
    from nistbench.estimation.fitting import FitResult

    seen = {}

    class Fitted:
        def save(self, path):
            seen["saved"] = path
            return path

    def fit_method(ds, name, **kwargs):
        seen.update(name=name, dataset=ds.name, **kwargs)
        return FitResult(Fitted(), ["a"], ["b"], {"accuracy": 1.0, "mean_f1": 1.0}, 0.1)

    monkeypatch.setattr("nistbench.estimation.fitting.fit_method", fit_method)
    monkeypatch.chdir(tmp_path)
    saved = models.fit_to_file(dataset, "state-mf", seed=4)
    assert (saved.method, saved.path) == ("State-MF", Path("models/d/State-MF.nbm")) and seen["saved"] == saved.path
    assert (seen["dataset"], seen["backbone"], seen["seed"], seen["labels"]) == ("d", DEFAULT_BACKBONE, 4, "truth")
    saved = models.fit_to_file(dataset, out=tmp_path / "m.nbm", backbone="imagenet-mobilenetv2")
    assert (saved.method, saved.path, seen["backbone"]) == ("Pred", tmp_path / "m.nbm", "imagenet-mobilenetv2")
    with pytest.raises(EstimatorError, match="unknown method 'nope'"):
        models.fit_to_file(dataset, "nope")
