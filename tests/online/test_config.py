"""The closed loop's configuration as the library settles it from ``nistbench online``'s options: the test
scale's defaults, the results folder, the replay's need of the Oracle, a real run and re-render as
``nistbench online`` and ``nistbench report`` start them; and its light import."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from nistbench.errors import EvalError
from nistbench.estimation.defaults import DEFAULT_BACKBONE
from nistbench.online.config import (
    PAPER_METHODS,
    PAPER_TASKS,
    TRIAL_SEED,
    OnlineError,
    check_replay,
    online_config,
    results_folder,
)


def test_the_paper_scale_by_default():
    c = online_config("data/nist-sim-v1")
    assert (c.tasks, c.methods) == (PAPER_TASKS, PAPER_METHODS) == (("dsub", "usb", "rj45"),
                                                                     ("Pred", "State", "Filter", "Manual"))
    assert (c.trials, c.time_limit_s, c.seed, c.params, c.quick) == (20, 60.0, TRIAL_SEED, {}, False)
    assert c.backbone == DEFAULT_BACKBONE == "nist-simclr" and c.train_trials is None


def test_the_test_scale_and_what_is_asked_over_it():
    c = online_config("d", quick=True)
    assert (c.trials, c.time_limit_s) == (2, 30.0)
    assert c.params == {"State": {"epochs": 3}, "Filter": {"epochs": 3}}
    c = online_config("d", quick=True, trials=5, time_limit_s=45.0, seed=0, params={"State": {"epochs": 1}})
    assert (c.trials, c.time_limit_s, c.seed, c.params) == (5, 45.0, 0, {"State": {"epochs": 1}})
    c = online_config("d", trials=7, time_limit_s=90.0, methods=("pred", "oracle", "manual-retry"), tasks=("usb",),
                      train_trials=Path("results/d/online"), confirm_frames=3, model_seeds=2)
    assert (c.trials, c.time_limit_s, c.methods, c.tasks) == (7, 90.0, ("Pred", "Oracle", "Manual-Retry"), ("usb",))
    assert (c.train_trials, c.confirm_frames, c.model_seeds) == ("results/d/online", 3, 2)
    with pytest.raises(OnlineError, match="unknown method 'nope'"):
        online_config("d", methods=("nope",))


def test_the_results_folder_names_the_scale_and_the_training_trials():
    assert results_folder(online_config("data/nist-sim-v1")) == Path("results/nist-sim-v1/online")
    assert results_folder(online_config("data/nist-sim-v1", quick=True)) == Path("results/nist-sim-v1/online-quick")
    assert results_folder(online_config("data/x", train_trials="t"), publish=True) == \
        Path("benchmarks/results/x/online-with-trials")
    assert results_folder(online_config("x", quick=True, train_trials="t")).name == "online-quick-with-trials"


def test_a_replay_needs_the_oracle():
    check_replay(online_config("d", methods=("pred", "oracle")))
    with pytest.raises(OnlineError, match=r"^--replay scores the models on the Oracle's trials: add oracle to "
                                          r"--methods$"):
        check_replay(online_config("d"))


def test_run_refuses_before_anything_runs(tmp_path, monkeypatch):
    from nistbench.online import launch

    monkeypatch.chdir(tmp_path)
    with pytest.raises(EvalError, match="give --out or --publish, not both"):
        launch.run("d", out=tmp_path / "o", publish=True)
    with pytest.raises(OnlineError, match="add oracle to --methods"):
        launch.run("d", replay=True, methods=("pred",))
    with pytest.raises(OnlineError, match="--trials must be at least 1"):
        launch.run("d", trials=-1)
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_run_runs_then_replays_in_the_settled_folder(tmp_path, monkeypatch):
    """One real trial each of Manual and the Oracle (neither trains) on a one-run simulated dataset: into ``--out``,
    then into the settled folder with ``replay``, where the real replay runs and refuses, as there is no learned
    model to score (a learned model to replay costs a real training: tests/online/test_replay.py)."""
    from nistbench.online import launch
    from nistbench.online.plan import FORMAT
    from nistbench.online.replay import ReplayError
    from nistbench.sim.dataset import DatasetDefinition, quick, record_dataset

    record_dataset(tmp_path / "ds", quick(DatasetDefinition()).replace(tasks=("usb",)))
    monkeypatch.chdir(tmp_path)
    options = dict(quick=True, methods=("manual", "oracle"), tasks=("usb",), trials=1, time_limit_s=10.0)
    r = launch.run(tmp_path / "ds", out=tmp_path / "o", **options)
    assert (r.path, r.scores, r.config.methods, r.config.trials) == (tmp_path / "o", None, ("Manual", "Oracle"), 1)
    assert r.result.ran == 2 and sorted(r.result.trials["method"]) == ["Manual", "Oracle"]
    stored = json.loads((tmp_path / "o" / "config.json").read_text())
    assert (stored["format"], stored["methods"], stored["quick"]) == (FORMAT, ["Manual", "Oracle"], True)
    assert (tmp_path / "o" / "trials.csv").is_file() and not (tmp_path / "results").exists()
    with pytest.raises(ReplayError, match=r"^results/ds/online-quick has no trained models"):
        launch.run(tmp_path / "ds", replay=True, **options)
    assert len(pd.read_csv(tmp_path / "results" / "ds" / "online-quick" / "trials.csv")) == 2  # the run came first


PUBLISHED = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / "nist-sim-v2"


def test_rerender_tells_a_closed_loop_from_a_benchmark(tmp_path):
    """Copies of what two published folders keep (a closed loop's configuration and trials, a benchmark's
    configuration, splits and cells), re-rendered: each by its own report, to the published tables."""
    import shutil

    from nistbench.online import launch

    online = tmp_path / "online"
    online.mkdir()
    for name in ("config.json", "trials.csv", "decisions.csv", "models.json"):
        shutil.copy2(PUBLISHED / "online-oracle-drop-trigger" / name, online / name)
    assert launch.rerender(online) == "online"
    for name in ("summary.md", "summary.csv", "failures.csv", "paired.csv"):
        assert (online / name).read_bytes() == (PUBLISHED / "online-oracle-drop-trigger" / name).read_bytes(), name
    kfold = tmp_path / "v2" / "kfold"  # the protocol's name: the eval report puts summary.png beside it
    shutil.copytree(PUBLISHED / "kfold" / "cells", kfold / "cells")
    for name in ("config.json", "splits.json"):
        shutil.copy2(PUBLISHED / "kfold" / name, kfold / name)
    assert launch.rerender(kfold) == "eval"
    for name in ("summary.md", "summary.csv", "results.csv", "per_state_f1.csv"):
        assert (kfold / name).read_bytes() == (PUBLISHED / "kfold" / name).read_bytes(), name
    assert (tmp_path / "v2" / "summary.png").is_file()
    with pytest.raises(EvalError, match="no config.json"):  # neither: the benchmark's re-render names what is wrong
        launch.rerender(tmp_path / "nothing")


def test_the_configuration_imports_light():
    """The command line reads the defaults for its help: no trial, simulator or task catalogue comes with them."""
    code = ("import sys, nistbench.online.config; "
            "print(' '.join(m for m in ('nistbench.online.trial', 'nistbench.tasks', 'nistbench.sim.run', 'mujoco') "
            "if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == ""
