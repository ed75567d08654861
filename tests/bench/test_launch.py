"""The benchmark's commands as the library starts them (``nistbench.bench.launch``): the split files of a dataset,
and the defaults, results folder and engine of ``eval`` and ``efficiency``, with the harness itself stubbed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nistbench.bench import launch
from nistbench.bench.efficiency import CURVE_METHODS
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


def _capture(monkeypatch, module: str, name: str) -> dict:
    seen = {}

    def stub(config, *args, **kwargs):
        seen.update(config=config, args=args, **kwargs)
        out = kwargs.get("out") or kwargs.get("results")
        return Path(out)

    monkeypatch.setattr(f"{module}.{name}", stub)
    return seen


def test_run_eval_settles_the_defaults_the_folder_and_the_engine(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    seen = _capture(monkeypatch, "nistbench.bench.evaluate", "evaluate")
    r = launch.run_eval(tmp_path / "ds", "loto", jobs=3, rerun=True)
    assert r.path == Path("results/ds/loto") == seen["out"]
    assert r.config.methods == BENCHMARK_METHODS and r.config.backbone == BENCHMARK_BACKBONE
    assert r.config.seeds == 3 and r.config.labels == "truth" and r.config.splits is None
    assert seen["engine"].kind == "local" and seen["jobs"] == 3 and seen["rerun"] is True
    r = launch.run_eval(tmp_path / "ds", "kfold", methods=("pred", "Pred", "filter"), publish=True,
                        executor="ray", ray_address="auto")
    assert r.path == Path("benchmarks/results/ds/kfold") and r.config.methods == ("Pred", "Filter")
    assert (seen["engine"].kind, seen["engine"].address) == ("ray", "auto")


def test_run_eval_refuses_before_it_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    seen = _capture(monkeypatch, "nistbench.bench.evaluate", "evaluate")
    with pytest.raises(EvalError, match="give --out or --publish, not both"):
        launch.run_eval(tmp_path / "ds", "kfold", out=tmp_path / "r", publish=True)
    with pytest.raises(EvalError, match="unknown protocol 'lofo'"):
        launch.run_eval(tmp_path / "ds", "lofo")
    with pytest.raises(ExecutorError, match="--ray-address needs --executor ray"):
        launch.run_eval(tmp_path / "ds", "kfold", ray_address="auto")
    assert not seen and not (tmp_path / "results").exists()


def test_run_efficiency_defaults_to_the_curve_methods_and_the_results_root(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    seen = _capture(monkeypatch, "nistbench.bench.efficiency", "efficiency")
    launch.run_efficiency(tmp_path / "ds", "kfold", "1,2,all")
    assert seen["config"].methods == CURVE_METHODS and seen["args"] == ((1, 2, None),)
    assert seen["results"] == Path("results/ds") and seen["engine"].kind == "local"
    launch.run_efficiency(tmp_path / "ds", "kfold", "4", methods=("state",), publish=True)
    assert seen["config"].methods == ("State",) and seen["results"] == Path("benchmarks/results/ds")
    with pytest.raises(EvalError, match="give --results or --publish, not both"):
        launch.run_efficiency(tmp_path / "ds", "kfold", "4", results=tmp_path / "r", publish=True)
    with pytest.raises(EvalError, match="got 'lots'"):
        launch.run_efficiency(tmp_path / "ds", "kfold", "1,lots")
