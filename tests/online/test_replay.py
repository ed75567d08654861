"""The closed loop's shift (nistbench.online.replay): held confusions against their definition by brute force,
and each model of a small online experiment scored on the Oracle's trials and on its own, from the recordings."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.online.replay import ReplayError, held_confusions, replay

STATES = np.array(["FREE", "ONSURFACE", "SEARCHING", "ALIGNED"], dtype=object)


def _brute_force(truth, estimate, min_frames):
    """Every span [i, j) that is wrong with one truth and one estimate throughout and cannot be extended."""
    out, n = [], len(truth)
    for i in range(n):
        for j in range(i + min_frames, n + 1):
            block = slice(i, j)
            one = len(set(truth[block])) == 1 and len(set(estimate[block])) == 1
            if not one or truth[i] == estimate[i]:
                continue
            left = i == 0 or (truth[i - 1], estimate[i - 1]) != (truth[i], estimate[i])
            right = j == n or (truth[j], estimate[j]) != (truth[i], estimate[i])
            if left and right:
                out.append((truth[i], estimate[i], j - i))
    return out


@pytest.mark.parametrize("seed", range(20))
def test_held_confusions_are_the_maximal_wrong_spans(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 40))
    truth = STATES[np.repeat(rng.integers(0, 4, n // 3 + 1), 3)[:n]]
    estimate = np.where(rng.random(n) < 0.6, truth, STATES[rng.integers(0, 4, n)])
    for k in (1, 2, 3):
        assert sorted(held_confusions(truth, estimate, k)) == sorted(_brute_force(truth, estimate, k))


@pytest.fixture(scope="module")
def experiment(estimation_split, tmp_path_factory):
    """A small online experiment with --replay, through the CLI: (its folder, the command's output)."""
    from nistbench.labels import from_truth

    ds = estimation_split[0]
    root = tmp_path_factory.mktemp("labels")
    from_truth(ds, root / ds.name / "truth")
    out = tmp_path_factory.mktemp("online") / "out"
    result = CliRunner().invoke(app, ["online", "--dataset", str(ds.root), "--tasks", "usb", "--trials", "1",
                                      "--methods", "pred-mf,oracle", "--quick", "--time-limit", "20",
                                      "--root", str(root), "--out", str(out), "--jobs", "2", "--replay"])
    assert result.exit_code == 0, result.output
    return out, result.output


@pytest.mark.slow
def test_each_model_is_scored_on_the_oracles_trials_and_on_its_own(experiment, domain):
    from nistbench.dataset import Dataset
    from nistbench.dataset.frames import run_frames

    experiment, _ = experiment
    scores, confusions = replay(experiment)
    assert set(zip(scores.method, scores.source)) == {("Pred-MF", "replay"), ("Pred-MF", "own")}
    trials = pd.read_csv(experiment / "trials.csv")
    ds = Dataset.open(experiment)
    for source, method in (("replay", "Oracle"), ("own", "Pred-MF")):
        row = scores[scores.source == source].iloc[0]
        runs = trials[trials.method == method]["run_id"]
        truth = np.concatenate([run_frames(ds.read(r))["truth_state"].to_numpy() for r in runs])
        assert row.frames == len(truth) and row.trials == len(runs)
        assert 0.0 <= row.accuracy <= 1.0 and 0.0 <= row.mean_f1 <= 1.0
        if source == "own":  # the estimate the trials recorded, against their truth
            recorded = np.concatenate([ds.read(r).belief["estimate"].to_numpy() for r in runs])
            assert row.accuracy == pytest.approx(float(np.mean(recorded == truth)))
        wrong_spans = confusions[confusions.source == source]
        assert (wrong_spans.truth != wrong_spans.estimate).all()
        assert wrong_spans.frames.sum() <= round((1 - row.accuracy) * row.frames)
    confirm = json.loads((experiment / "config.json").read_text())["confirm_frames"]
    assert (confusions.frames >= confusions.spans * confirm).all()
    assert (experiment / "replay.csv").exists() and (experiment / "replay_confusions.csv").exists()


@pytest.mark.slow
def test_the_support_counts_each_sources_frames_per_state_and_primitive(experiment):
    """support.csv against counts by hand from the recordings: the training dataset's runs, the Oracle's trials
    and the method's own, each pair's frames and its share of the source's frames."""
    from collections import Counter

    from nistbench.dataset import Dataset
    from nistbench.dataset.frames import run_frames

    experiment, _ = experiment
    support = pd.read_csv(experiment / "support.csv")
    config = json.loads((experiment / "config.json").read_text())
    trials = pd.read_csv(experiment / "trials.csv")
    out, training = Dataset.open(experiment), Dataset.open(config["dataset"])
    sources = {"dataset": [training.read(r) for r in training.run_ids],
               "Oracle": [out.read(r) for r in trials[trials.method == "Oracle"]["run_id"]],
               "Pred-MF": [out.read(r) for r in trials[trials.method == "Pred-MF"]["run_id"]]}
    assert list(dict.fromkeys(support.source)) == list(sources)
    for source, runs in sources.items():
        by_hand = Counter()
        for run in runs:
            frames = run_frames(run)
            by_hand.update(zip(frames["truth_state"], frames["action"]))
        got = support[support.source == source]
        assert dict(zip(zip(got.truth, got.action), got.frames)) == dict(by_hand)
        assert (got.runs == len(runs)).all()
        assert got.share.to_numpy() == pytest.approx(got.frames.to_numpy() / sum(by_hand.values()))


@pytest.mark.slow
def test_the_cli_prints_both_scores_and_writes_the_tables(experiment):
    out, output = experiment
    assert "Pred-MF" in output and "wrote" in output and "replay_confusions.csv" in output
    written = pd.read_csv(out / "replay.csv")
    assert set(written.source) == {"replay", "own"} and (written.method == "Pred-MF").all()


def test_bad_input_is_one_line(tmp_path, estimation_split):
    with pytest.raises(ReplayError, match="not a finished online results folder"):
        replay(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"confirm_frames": 2, "backbone": "nist-simclr"}))
    (tmp_path / "trials.csv").write_text("run_id,task,method\nusb-manual-00,usb,Manual\n")
    with pytest.raises(ReplayError, match="no Oracle trials"):
        replay(tmp_path)
    result = CliRunner().invoke(app, ["online", "--dataset", str(estimation_split[0].root), "--methods", "manual",
                                      "--replay", "--out", str(tmp_path / "x")])
    assert result.exit_code == 2 and "add oracle to --methods" in result.output
