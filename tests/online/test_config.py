"""The closed loop's configuration as the library settles it from ``nistbench online``'s options: the test
scale's defaults, the results folder, the replay's need of the Oracle; and its light import."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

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
    monkeypatch.setattr("nistbench.online.experiment.run_online", lambda *a, **k: pytest.fail("it ran"))
    with pytest.raises(EvalError, match="give --out or --publish, not both"):
        launch.run("d", out=tmp_path / "o", publish=True)
    with pytest.raises(OnlineError, match="add oracle to --methods"):
        launch.run("d", replay=True, methods=("pred",))
    with pytest.raises(OnlineError, match="--trials must be at least 1"):
        launch.run("d", trials=-1)
    assert not list(tmp_path.iterdir())


def test_run_runs_then_replays_in_the_settled_folder(tmp_path, monkeypatch):
    from nistbench.online import launch

    monkeypatch.chdir(tmp_path)
    seen = {}
    monkeypatch.setattr("nistbench.online.experiment.run_online",
                        lambda config, path, **k: seen.update(config=config, path=path, **k) or "result")
    monkeypatch.setattr("nistbench.online.replay.replay", lambda path, **k: ("scores", "confusions"))
    r = launch.run("data/ds", quick=True, replay=True, methods=("pred", "oracle"), jobs=2)
    assert r.path == seen["path"] == Path("results/ds/online-quick") and r.config is seen["config"]
    assert (r.result, r.scores, seen["jobs"], seen["engine"].kind) == ("result", "scores", 2, "local")
    r = launch.run("data/ds", out=tmp_path / "o")
    assert r.path == tmp_path / "o" and r.scores is None


def test_rerender_tells_a_closed_loop_from_a_benchmark(tmp_path, monkeypatch):
    from nistbench.online import launch
    from nistbench.online.plan import FORMAT

    done = []
    monkeypatch.setattr("nistbench.online.report.rerender", lambda folder: done.append(("online", folder)))
    monkeypatch.setattr("nistbench.bench.report.rerender", lambda folder: done.append(("eval", folder)))
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "config.json").write_text(f'{{"format": "{FORMAT}"}}')
    assert launch.rerender(tmp_path / "o") == "online"
    assert launch.rerender(tmp_path / "nothing") == "eval"  # the benchmark's re-render names what is wrong
    assert done == [("online", tmp_path / "o"), ("eval", tmp_path / "nothing")]


def test_the_configuration_imports_light():
    """The command line reads the defaults for its help: no trial, simulator or task catalogue comes with them."""
    code = ("import sys, nistbench.online.config; "
            "print(' '.join(m for m in ('nistbench.online.trial', 'nistbench.tasks', 'nistbench.sim.run', 'mujoco') "
            "if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == ""
