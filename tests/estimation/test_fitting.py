"""One method fitted on a labelled dataset and saved, as ``nistbench fit`` does it
(``nistbench.estimation.fitting.fit_to_file``): the method's name in any case, its default file, the backbone
passed on; the saved file loads as the fitted estimator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nistbench.dataset import Dataset
from nistbench.estimation.base import Estimator
from nistbench.estimation.defaults import DEFAULT_BACKBONE
from nistbench.estimation.errors import EstimatorError
from nistbench.estimation.fitting import default_path, fit_to_file
from nistbench.estimation.registry import DEFAULT_METHOD, methods
from nistbench.labels import from_truth


def test_the_default_method_is_a_registered_one():
    assert DEFAULT_METHOD == "Pred" and DEFAULT_METHOD in methods()
    assert default_path("nist-sim-v1", "Pred-MF") == Path("models/nist-sim-v1/Pred-MF.nbm")


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    """A scripted dataset of four runs and its truth labels under ``<tmp>/labels``."""
    from nistbench.sim.scripted import record_dataset

    tmp = tmp_path_factory.mktemp("fit")
    record_dataset(tmp / "d", runs=4)
    from_truth(Dataset.open(tmp / "d"), tmp / "labels" / "d" / "truth")
    return tmp


def test_fit_to_file_resolves_the_name_fits_and_saves_where_fit_says(labelled, monkeypatch):
    monkeypatch.chdir(labelled)
    saved = fit_to_file("d", "pred-mf", seed=4, val_fraction=0.5)  # 2 of the 4 runs choose the observation model
    assert (saved.method, saved.path) == ("Pred-MF", Path("models/d/Pred-MF.nbm")) and saved.path.exists()
    est = saved.result.estimator
    assert (est.name, est.random_state, est.backbone) == ("Pred-MF", 4, DEFAULT_BACKBONE)
    assert sorted(saved.result.train_runs + saved.result.val_runs) == Dataset.open("d").run_ids
    loaded = Estimator.load(saved.path)
    run = Dataset.open("d").run_ids[0]
    from nistbench.dataset import run_frames

    frames = run_frames(Dataset.open("d").read(run))
    assert np.array_equal(loaded.predict_proba(frames), est.predict_proba(frames))


def test_fit_to_file_takes_a_file_and_refuses_an_unknown_method(labelled, monkeypatch):
    monkeypatch.chdir(labelled)
    saved = fit_to_file("d", "manual", out=labelled / "m.nbm")
    assert (saved.method, saved.path) == ("Manual", labelled / "m.nbm") and saved.path.exists()
    with pytest.raises(EstimatorError, match="unknown method 'nope'"):
        fit_to_file("d", "nope")
