"""Closed-loop trials as training data (``OnlineConfig.train_trials``, ``nistbench online --train-trials``): an
earlier experiment's recorded trials join the training runs of a separate experiment, never one that shares
their seeds."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from nistbench.online.config import TRIAL_SEED, OnlineConfig, OnlineError
from nistbench.online.experiment import run_online


@pytest.fixture(scope="module")
def collected(estimation_split, tmp_path_factory):
    """A labelled dataset and an experiment whose Oracle drove 2 usb and 2 dsub trials (the training trials)."""
    from nistbench.labels import from_truth

    ds = estimation_split[0]
    root = tmp_path_factory.mktemp("labels")
    from_truth(ds, root / ds.name / "truth")
    config = OnlineConfig(dataset=str(ds.root), tasks=("usb", "dsub"), trials=2, methods=("Oracle",),
                          labels_root=str(root), quick=True, time_limit_s=20.0)
    out = tmp_path_factory.mktemp("online") / "collect"
    run_online(config, out, jobs=2)
    return config, out


def test_trials_join_the_training_runs_of_their_task_and_the_others(collected, estimation_split, tmp_path):
    from nistbench.dataset import Dataset

    base, collect = collected
    config = OnlineConfig(dataset=base.dataset, tasks=("usb",), trials=1, methods=("Pred-MF",),
                          labels_root=base.labels_root, quick=True, time_limit_s=20.0, train_trials=str(collect),
                          seed=TRIAL_SEED + 10)
    result = run_online(config, tmp_path / "with", jobs=1)
    info = result.models[0]
    trials = Dataset.open(collect).manifest
    by_task = {t: sorted(trials.loc[trials["task"] == t, "run_id"]) for t in ("usb", "dsub")}
    assert info["finetune_trials"] == by_task["usb"] and info["pretrain_trials"] == by_task["dsub"]
    plain = run_online(OnlineConfig(**{**config.__dict__, "train_trials": None}), tmp_path / "without", jobs=1)
    assert "finetune_trials" not in plain.models[0]
    for name in ("finetune_runs", "finetune_val_runs", "pretrain_runs", "pretrain_val_runs"):
        assert info[name] == plain.models[0][name]  # the dataset's runs and validation are the same ...
    from nistbench.estimation.base import Estimator

    test = estimation_split[3]
    test = test[test["task"] == "usb"]
    with_trials, without = (Estimator.load(tmp_path / f / "models/usb/Pred-MF.nbm") for f in ("with", "without"))
    apart = [not np.allclose(with_trials.predict_proba(run), without.predict_proba(run))
             for _, run in test.groupby("run_id", observed=True)]
    assert any(apart)  # ... but the trials moved the model
    key = lambda folder: json.loads((tmp_path / folder / "models/usb/Pred-MF.json").read_text())["key"]  # noqa: E731
    assert key("with") != key("without")  # the trials are part of the model's key
    assert len(result.trials) == 1 and (tmp_path / "with/summary.csv").exists()


def test_trials_sharing_a_seed_with_the_experiment_are_refused(collected, tmp_path):
    base, collect = collected
    same = OnlineConfig(dataset=base.dataset, tasks=("usb",), trials=1, methods=("Pred-MF",),
                        labels_root=base.labels_root, quick=True, train_trials=str(collect))
    with pytest.raises(OnlineError, match=r"share 1 seed\(s\) with this experiment's trials .*another --seed"):
        run_online(same, tmp_path / "o", jobs=1)
    with pytest.raises(OnlineError, match="this experiment's own folder"):
        run_online(OnlineConfig(**{**same.__dict__, "seed": TRIAL_SEED + 10}), collect, jobs=1)
    with pytest.raises(OnlineError, match="not the folder of a `nistbench online` experiment"):
        run_online(OnlineConfig(**{**same.__dict__, "train_trials": base.dataset}), tmp_path / "o", jobs=1)
    with pytest.raises(OnlineError, match="give a learned method"):
        run_online(OnlineConfig(**{**same.__dict__, "methods": ("Oracle",)}), tmp_path / "o", jobs=1)
    other = tmp_path / "other-settings"
    shutil.copytree(collect, other)
    config = json.loads((other / "config.json").read_text())
    config["sim"]["image_px"] = 32
    (other / "config.json").write_text(json.dumps(config))
    with pytest.raises(OnlineError, match="simulated with other settings"):
        run_online(OnlineConfig(**{**same.__dict__, "train_trials": str(other), "seed": TRIAL_SEED + 10}),
                   tmp_path / "o", jobs=1)
    assert not (tmp_path / "o" / "models").exists()


def test_trial_seeds_of_the_training_dataset_are_refused(collected, tmp_path):
    """A --seed whose trials replay the training dataset's runs (same seeds) is refused, trials or not."""
    from nistbench.dataset import Dataset

    base, _ = collected
    seeds = Dataset.open(base.dataset).manifest["seed"]
    usb = int(seeds[Dataset.open(base.dataset).manifest["task"] == "usb"].min())
    from nistbench.tasks import TASKS

    replaying = OnlineConfig(**{**base.__dict__, "tasks": ("usb",), "trials": 1,
                                "seed": usb - 1000 * list(TASKS).index("usb")})
    with pytest.raises(OnlineError, match=r"training dataset .* share 1 seed\(s\) with this experiment's trials"):
        run_online(replaying, tmp_path / "o", jobs=1)


def test_the_cli_refuses_shared_seeds_in_one_line(collected, tmp_path):
    from typer.testing import CliRunner

    from nistbench.cli import app

    base, collect = collected
    result = CliRunner().invoke(app, ["online", "--dataset", base.dataset, "--root", base.labels_root, "--tasks",
                                      "usb", "--methods", "pred-mf", "--quick", "--train-trials", str(collect),
                                      "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "share 2 seed(s)" in result.output and "--seed" in result.output, result.output
    assert "Traceback" not in result.output
