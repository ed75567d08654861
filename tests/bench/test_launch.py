"""The benchmark's commands as the library starts them (``nistbench.bench.launch``): the split files of a dataset,
and the defaults and results folder of ``eval`` and ``efficiency``, each run for real with Manual (nothing to
train) and one seed on a scripted dataset with its truth labels and splits (``--executor ray``: tests/test_ray.py)."""

from __future__ import annotations

import inspect
import json
import shutil
from pathlib import Path

import pytest

from nistbench.bench import launch
from nistbench.bench.config import EvalConfig
from nistbench.errors import EvalError, NistbenchError
from nistbench.estimation.defaults import BENCHMARK_BACKBONE
from nistbench.estimation.registry import BENCHMARK_METHODS
from nistbench.executors import ExecutorError


@pytest.fixture(scope="module")
def scripted(tmp_path_factory):
    from nistbench.sim.scripted import record_dataset

    root = tmp_path_factory.mktemp("launch")
    record_dataset(root / "d", runs=10)  # 5 runs of each of the 2 scripted tasks, both pegs
    return root / "d"


@pytest.fixture(scope="module")
def labels(scripted, tmp_path_factory):
    """A ``labels`` folder for the scripted dataset: its truth label set and its kfold and loto splits."""
    from nistbench.dataset import Dataset
    from nistbench.labels import from_truth

    root = tmp_path_factory.mktemp("launch-labels") / "labels"
    from_truth(Dataset.open(scripted), root / "d" / "truth")
    launch.write_splits(scripted, out=root / "splits" / "d", say=lambda line: None)
    return root


@pytest.fixture
def workdir(labels, tmp_path, monkeypatch):
    """The working directory of a command: ``labels/`` as the defaults read it, no results yet."""
    monkeypatch.chdir(tmp_path)
    shutil.copytree(labels, tmp_path / "labels")
    return tmp_path


def test_write_splits_says_what_it_skips_refuses_to_replace_and_removes_a_stale_protocol(scripted, tmp_path):
    lines = []
    made = launch.write_splits(scripted, out=tmp_path / "s", seed=3, say=lines.append)
    assert set(made) == {"kfold", "loto"} and len(made["kfold"]) == 5
    assert lines == [("no family split: family needs runs of at least 2 groups (peg, connector); every task here "
                      "is in group peg"),
                     f"wrote {tmp_path / 's' / 'kfold.json'} (5 folds)",
                     f"wrote {tmp_path / 's' / 'loto.json'} ({len(made['loto'])} folds)"]
    assert json.loads((tmp_path / "s" / "kfold.json").read_text())["seed"] == 3
    with pytest.raises(NistbenchError, match=r"kfold.json exists \(published splits are not replaced silently\); "
                                             r"pass --overwrite"):
        launch.write_splits(scripted, out=tmp_path / "s", say=lines.append)
    (tmp_path / "s" / "family.json").write_text("{}")  # an earlier dataset's family split
    lines.clear()
    launch.write_splits(scripted, out=tmp_path / "s", overwrite=True, say=lines.append)
    assert not (tmp_path / "s" / "family.json").exists()
    assert lines[-1] == f"removed {tmp_path / 's' / 'family.json'} (no family split of this dataset)"


def test_write_splits_defaults_to_the_published_folder(scripted, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    launch.write_splits(scripted, say=lambda line: None)
    assert launch.default_splits_folder("d") == Path("labels/splits/d")
    assert sorted(p.name for p in (tmp_path / "labels" / "splits" / "d").iterdir()) == ["kfold.json", "loto.json"]


def test_run_eval_defaults_are_the_published_benchmarks():
    defaults = {k: v.default for k, v in inspect.signature(launch.run_eval).parameters.items()}
    assert (defaults["methods"], defaults["backbone"], defaults["seeds"]) == ((), BENCHMARK_BACKBONE, 3)
    assert (defaults["labels"], defaults["labels_root"], defaults["splits"]) == ("truth", "labels", None)
    assert EvalConfig(dataset="d", protocol="kfold", methods=defaults["methods"]).methods == BENCHMARK_METHODS


def test_run_eval_settles_the_methods_and_the_folder_and_reruns_on_request(scripted, workdir):
    lines = []
    r = launch.run_eval(scripted, "kfold", methods=("manual", "MANUAL"), seeds=1, log=lines.append)
    assert r.path == Path("results/d/kfold") and not lines  # nothing to keep on a first run
    assert (r.config.methods, r.config.backbone, r.config.seeds) == (("Manual",), BENCHMARK_BACKBONE, 1)
    out = workdir / "results" / "d" / "kfold"
    stored = json.loads((out / "config.json").read_text())
    assert (stored["methods"], stored["backbone"], stored["labels"]) == (["Manual"], BENCHMARK_BACKBONE, "truth")
    assert stored["splits_file"] == str(Path("labels/splits/d/kfold.json")) and len(stored["runs"]) == 10
    cells = sorted(p.name for p in (out / "cells").iterdir())
    assert cells == [f"Manual__fold{k:02d}__seed0.json.gz" for k in range(5)] and (out / "summary.csv").exists()
    launch.run_eval(scripted, "kfold", methods=("manual",), seeds=1, log=lines.append)
    assert lines == ["5 finished cell(s) kept (--rerun to redo them)"]
    lines.clear()
    before = {p.name: p.stat().st_mtime_ns for p in (out / "cells").iterdir()}
    launch.run_eval(scripted, "kfold", methods=("manual",), seeds=1, rerun=True, log=lines.append)
    assert not lines and all(p.stat().st_mtime_ns != before[p.name] for p in (out / "cells").iterdir())
    r = launch.run_eval(scripted, "kfold", methods=("manual",), seeds=1, publish=True)
    assert r.path == Path("benchmarks/results/d/kfold") and (workdir / r.path / "summary.csv").exists()


def test_run_eval_refuses_before_it_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(EvalError, match="give --out or --publish, not both"):
        launch.run_eval(tmp_path / "ds", "kfold", out=tmp_path / "r", publish=True)
    with pytest.raises(EvalError, match="unknown protocol 'lofo'"):
        launch.run_eval(tmp_path / "ds", "lofo")
    with pytest.raises(ExecutorError, match="--ray-address needs --executor ray"):
        launch.run_eval(tmp_path / "ds", "kfold", ray_address="auto")
    assert not list(tmp_path.iterdir())


def test_run_efficiency_writes_the_curves_under_the_results_root(scripted, workdir):
    import pandas as pd

    path = launch.run_efficiency(scripted, "kfold", "1,all", methods=("manual",), seeds=1)
    assert path == Path("results/d/efficiency")
    curve = pd.read_csv(workdir / path / "kfold.csv", dtype={"train_runs": str})
    assert curve[["method", "train_runs"]].values.tolist() == [["Manual", "1"], ["Manual", "all"]]
    assert {"kfold-train1", "kfold-trainall", "efficiency"} <= {p.name for p in (workdir / "results" / "d").iterdir()}
    path = launch.run_efficiency(scripted, "kfold", "1", methods=("manual",), seeds=1, publish=True)
    assert path == Path("benchmarks/results/d/efficiency") and (workdir / path / "kfold.csv").exists()


def test_run_efficiency_refuses_before_it_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(EvalError, match="give --results or --publish, not both"):
        launch.run_efficiency(tmp_path / "ds", "kfold", "4", results=tmp_path / "r", publish=True)
    with pytest.raises(EvalError, match="got 'lots'"):
        launch.run_efficiency(tmp_path / "ds", "kfold", "1,lots")
    assert not list(tmp_path.iterdir())
