"""The closed-loop experiment end to end at the test scale: train on other tasks, fine-tune, paired trials
recorded as MCAP runs with belief and decisions, tables and plots, resuming, the labeler reading a trial."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.online.config import OnlineConfig, OnlineError
from nistbench.online.experiment import run_online
from nistbench.recording import read_run

METHODS = ("Pred", "State", "Filter", "Manual")


@pytest.fixture(scope="module")
def experiment(estimation_split, tmp_path_factory):
    from nistbench.labels import from_truth

    ds = estimation_split[0]
    root = tmp_path_factory.mktemp("labels")
    from_truth(ds, root / ds.name / "truth")
    config = OnlineConfig(dataset=str(ds.root), tasks=("usb",), trials=2, methods=METHODS, labels_root=str(root),
                          quick=True, time_limit_s=20.0, params={"State": {"epochs": 2}, "Filter": {"epochs": 2}})
    out = tmp_path_factory.mktemp("online") / "out"
    return config, out, run_online(config, out, jobs=2)


@pytest.mark.slow
def test_every_trial_is_a_recorded_run_with_its_belief_and_decisions(experiment, domain):
    config, out, result = experiment
    trials = result.trials
    assert len(trials) == len(METHODS) * config.trials and result.ran == len(trials)
    assert set(trials["method"]) == set(METHODS)
    # paired: trial k has the same seed and hole displacement under every method
    for _, g in trials.groupby("trial"):
        assert g["seed"].nunique() == 1 and g["hole_x_m"].nunique() == 1 and g["hole_y_m"].nunique() == 1
    for r in trials.itertuples():
        run = read_run(out / "runs" / f"{r.run_id}.mcap")
        assert run.info.run_id == r.run_id and run.info.outcome == ("success" if r.success else "failure")
        decisions = run.decisions
        assert decisions["target"].iloc[0] == "Prepare" and decisions["reason"].iloc[0] == "start"
        assert (np.diff(decisions["t_ns"].to_numpy()) >= 0).all()
        source = json.loads(run.attachments["source_config.json"])
        assert source["closed_loop"]["method"] == r.method
        if r.method == "Manual":
            assert run.belief.empty  # the open loop estimates nothing
            continue
        belief = run.belief
        assert len(belief) == len(run.images)  # one belief per camera frame
        assert (belief["estimator"] == r.method).all()
        p = belief[list(domain.state_names)].to_numpy()
        np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-9)
        assert (belief["estimate"].to_numpy() == np.array(domain.state_names)[p.argmax(axis=1)]).all()
        if r.success:
            assert decisions["target"].iloc[-1] == "success" and run.truth["state"].iloc[-1] == "FULLYINSERTED"


@pytest.mark.slow
def test_tables_plots_models_and_resuming(experiment, domain):
    config, out, result = experiment
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["task"]) == {"usb", "mean"} and set(summary["method"]) == set(METHODS)
    usb = summary[summary["task"] == "usb"].set_index("method")
    for m in METHODS:
        k = int(result.trials.query("method == @m")["success"].sum())
        assert usb.at[m, "successes"] == k and usb.at[m, "success_rate"] == k / config.trials
        assert usb.at[m, "ci_low"] <= usb.at[m, "success_rate"] <= usb.at[m, "ci_high"]
    failures = pd.read_csv(out / "failures.csv")
    assert failures["count"].sum() == int((~result.trials["success"]).sum())
    assert len(pd.read_csv(out / "paired.csv")) == len(METHODS) * (len(METHODS) - 1) // 2  # every pair
    decisions = pd.read_csv(out / "decisions.csv")
    assert len(decisions) == result.trials["switches"].sum()
    assert set(decisions["truth"]) <= set(domain.state_names)
    for r in result.trials.itertuples():  # the recorded decisions are the table's
        recorded = read_run(out / "runs" / f"{r.run_id}.mcap").decisions
        assert decisions.query("run_id == @r.run_id")["target"].tolist() == recorded["target"].tolist()
    if decisions["reason"].str.startswith("estimate ").any():
        assert "## Switches on the estimate" in (out / "summary.md").read_text()
    text = (out / "summary.md").read_text()
    assert f"{config.trials} trials per task and method" in text and f"fails past {config.time_limit_s:.0f} s" in text
    # the success table holds each method's measured successes, rate and mean time to success, from the trials
    section = text.split("## Success\n", 1)[1].split("\n## ", 1)[0]
    rows = {cells[0]: cells[1:] for cells in ([c.strip() for c in line.strip("|").split("|")]
                                              for line in section.splitlines() if line.startswith("| "))}
    assert rows.pop("method") == ["usb", "mean", "mean time to success (s)"]
    assert set(rows) == set(METHODS)
    for m in METHODS:
        g = result.trials.query("method == @m")
        k, times = int(g["success"].sum()), g.loc[g["success"], "time_s"]
        rate = k / config.trials
        assert rows[m] == [f"{k}/{config.trials} ({rate:.2f})", f"{rate:.2f}",
                           f"{times.mean():.1f}" if len(times) else "-"]
    for png in ("success.png", "failures.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    models = json.loads((out / "models.json").read_text())
    assert {(m["task"], m["method"]) for m in models} == {("usb", m) for m in METHODS if m != "Manual"}
    for m in models:
        assert not set(m["pretrain_runs"]) & set(m["finetune_runs"] + m["finetune_val_runs"])
        assert all(r.startswith("usb") for r in m["finetune_runs"] + m["finetune_val_runs"])
        assert not any(r.startswith("usb") for r in m["pretrain_runs"] + m["pretrain_val_runs"])
    again = run_online(config, out, jobs=1)  # everything is finished: nothing runs again
    assert again.ran == 0
    pd.testing.assert_frame_equal(again.trials, result.trials)


@pytest.mark.slow
def test_rerender_from_the_kept_tables_writes_what_the_experiment_wrote(experiment, tmp_path):
    """``report.rerender`` on a copy of the files a published folder keeps (configuration, trials, decisions,
    models' record; no recordings, models or per-trial files) writes every table and plot again, byte for
    byte."""
    import shutil

    from nistbench.online.report import rerender

    _, out, _ = experiment
    kept = ("config.json", "trials.csv", "decisions.csv", "models.json")
    for name in kept:
        shutil.copy2(out / name, tmp_path / name)
    rerender(tmp_path)
    for name in (*kept[1:], "summary.csv", "summary.md", "failures.csv", "paired.csv", "success.png",
                 "failures.png"):
        assert (tmp_path / name).read_bytes() == (out / name).read_bytes(), name


@pytest.mark.slow
def test_the_labeler_shows_a_trials_recorded_belief(experiment, tmp_path, domain):
    from nistbench.dataset import Dataset
    from nistbench.dataset.frames import run_frames
    from nistbench.labeler.app import Labeler
    from nistbench.labels import LabelError, LabelSet

    _, out, result = experiment
    ds = Dataset.open(out)  # the trials' folder is a dataset
    labeler = Labeler(ds, LabelSet(tmp_path / "a"), domain, viewer=None, run_ids=ds.run_ids, prelabel="recorded")
    learned = result.trials[result.trials["method"] != "Manual"]["run_id"].iloc[0]
    run = ds.read(learned)
    pre = labeler._prelabel(run_frames(run), run)
    assert list(pre.states) == run.belief["estimate"].tolist()
    manual = ds.read(result.trials[result.trials["method"] == "Manual"]["run_id"].iloc[0])
    with pytest.raises(LabelError, match="has no /estimator/belief"):
        labeler._prelabel(run_frames(manual), manual)


def test_bad_settings_get_one_line(tmp_path):
    with pytest.raises(OnlineError, match="unknown task"):
        OnlineConfig(dataset="d", tasks=("usb-c",))
    with pytest.raises(OnlineError, match="unknown method 'Magic'"):
        OnlineConfig(dataset="d", methods=("Magic",))
    with pytest.raises(OnlineError, match="--trials must be at least 1"):
        OnlineConfig(dataset="d", trials=0)
    result = CliRunner().invoke(app, ["online", "--dataset", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "cannot open the training dataset" in result.output and "nistbench record" in result.output
    assert "Traceback" not in result.output


@pytest.mark.slow
def test_rerun_reads_every_channel_of_a_trial(experiment):
    """An independent reader (rerun-sdk's MCAP check) decodes the closed-loop channels too."""
    from tests.recording.test_rerun_check import check

    _, out, result = experiment
    learned = result.trials[result.trials["method"] != "Manual"]["run_id"].iloc[0]
    report = check(out / "runs" / f"{learned}.mcap")
    assert report.returncode == 0, report.stdout + report.stderr
    import re

    rows = {m.group(2): m.group(1) for m in re.finditer(r"^(\w+)\s+\d+\s+\d+\s+(/\S+)", report.stdout, re.M)}
    assert rows.get("/estimator/belief") == "ok" and rows.get("/controller/decision") == "ok", report.stdout


@pytest.mark.slow
def test_replaying_a_recorded_trial_reproduces_its_beliefs(experiment):
    """The estimator saw each frame's row and the image the recording stores: the offline estimate of the
    recorded run equals the recorded belief, up to the first reset (where the loop restarts the belief)."""
    from nistbench.dataset import Dataset
    from nistbench.dataset.frames import run_frames
    from nistbench.estimation.base import Estimator
    from nistbench.estimation.embeddings import with_embeddings

    _, out, result = experiment
    ds = Dataset.open(out)
    for r in result.trials[~result.trials["method"].isin(["Manual"])].itertuples():
        run = ds.read(r.run_id)
        model = Estimator.load(out / "models" / r.task / f"{r.method}.nbm")
        replay = model.predict_proba(with_embeddings(run_frames(run), ds))
        recorded = run.belief[list(model.states_)].to_numpy()
        resets = run.decisions.query("target == 'Prepare' and source != ''")["t_ns"]
        n = len(recorded) if resets.empty else int(np.searchsorted(run.belief["t_ns"], resets.iloc[0]))
        assert n > 20
        np.testing.assert_allclose(replay[:n], recorded[:n], atol=1e-5, err_msg=r.run_id)  # float32 cache


def test_paired_table_of_every_method_pair_against_a_count_by_hand():
    """The paired table on trials whose outcomes are set by hand: the discordant counts per pair, and the sign
    test's p-value against the binomial sum written out (two-sided: twice the smaller tail, at most 1)."""
    from math import comb

    from nistbench.online.report import paired

    outcomes = {"Pred": [1, 1, 1, 1, 1, 1, 1, 0, 1, 1, 0, 0], "Manual": [0, 0, 0, 0, 0, 1, 1, 0, 0, 1, 1, 0],
                "Oracle": [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0]}
    rows = [{"task": ("usb", "dsub")[k % 2], "seed": 700000 + k, "method": m, "success": bool(v)}
            for m, values in outcomes.items() for k, v in enumerate(values)]
    trials = pd.DataFrame(rows).sample(frac=1.0, random_state=0)  # order does not matter: pairs are by seed
    table = paired(trials, ["Pred", "Manual", "Oracle"]).set_index(["method", "versus"])
    assert list(table.index) == [("Pred", "Manual"), ("Pred", "Oracle"), ("Manual", "Oracle")]

    def sign_p(k: int, n: int) -> float:
        tail = sum(comb(n, i) for i in range(min(k, n - k) + 1)) / 2 ** n
        return min(1.0, 2 * tail)

    for (a, b), r in table.iterrows():
        x, y = np.array(outcomes[a], bool), np.array(outcomes[b], bool)
        assert (r.pairs, r.only_method, r.only_versus, r.both, r.neither) == (
            12, (x & ~y).sum(), (~x & y).sum(), (x & y).sum(), (~x & ~y).sum())
        assert r.sign_test_p == pytest.approx(sign_p(int((x & ~y).sum()), int((x ^ y).sum())), rel=1e-12)
    assert table.loc[("Pred", "Manual"), "only_method"] == 6 and table.loc[("Pred", "Manual"), "only_versus"] == 1



def test_model_seeds_pool_in_the_summary_and_score_shares_in_the_paired_table():
    """Trials by hand, Pred with 3 model seeds and Manual with one: the summary pools Pred's 3 x 4 trials per
    task and gives the std over seeds of the mean success; the paired table scores a trial by the share of
    Pred's seeds that succeeded on it."""
    from nistbench.online.report import paired, summarize

    pred = {0: [1, 1, 0, 0, 1, 0, 1, 1], 1: [1, 0, 0, 0, 1, 1, 1, 1], 2: [1, 1, 1, 0, 1, 0, 0, 1]}  # 2 tasks x 4
    manual = [0, 1, 0, 0, 1, 0, 1, 0]
    rows = [{"task": ("usb", "dsub")[k // 4], "seed": 700000 + k, "method": "Pred", "model_seed": s,
             "success": bool(v), "time_s": 10.0} for s, values in pred.items() for k, v in enumerate(values)]
    rows += [{"task": ("usb", "dsub")[k // 4], "seed": 700000 + k, "method": "Manual", "model_seed": 0,
              "success": bool(v), "time_s": 10.0} for k, v in enumerate(manual)]
    trials = pd.DataFrame(rows)
    summ = summarize(trials, ["Pred", "Manual"], ["usb", "dsub"]).set_index(["method", "task"])
    usb = [v for s in pred.values() for v in s[:4]]
    assert summ.at[("Pred", "usb"), "successes"] == sum(usb) and summ.at[("Pred", "usb"), "trials"] == 12
    per_seed = [np.mean([np.mean(v[:4]), np.mean(v[4:])]) for v in pred.values()]
    assert summ.at[("Pred", "mean"), "model_seeds"] == 3
    assert summ.at[("Pred", "mean"), "seed_std"] == pytest.approx(np.std(per_seed, ddof=1))
    assert summ.at[("Pred", "mean"), "success_rate"] == pytest.approx(np.mean(per_seed))
    assert np.isnan(summ.at[("Manual", "mean"), "seed_std"]) and summ.at[("Manual", "mean"), "model_seeds"] == 1

    share = np.mean(list(pred.values()), axis=0)  # per trial: the share of Pred's seeds that succeeded
    r = paired(trials, ["Pred", "Manual"]).iloc[0]
    assert (r.pairs, r.only_method, r.only_versus) == (8, (share > manual).sum(), (share < manual).sum())
    assert (r.both, r.neither) == (((share == 1) & (np.array(manual) == 1)).sum(),
                                   ((share == 0) & (np.array(manual) == 0)).sum())

    # two methods with seeds: equal shares strictly between 0 and 1 are ties, in no column
    state = {0: [1, 0, 0, 0, 1, 0, 1, 1], 1: [1, 1, 0, 0, 1, 1, 0, 1], 2: [1, 1, 1, 0, 0, 0, 1, 1]}
    rows2 = rows + [{"task": ("usb", "dsub")[k // 4], "seed": 700000 + k, "method": "State", "model_seed": s,
                     "success": bool(v), "time_s": 10.0} for s, values in state.items() for k, v in enumerate(values)]
    r = paired(pd.DataFrame(rows2), ["Pred", "State"]).iloc[0]
    other = np.mean(list(state.values()), axis=0)
    ties = int(((share == other) & (share > 0) & (share < 1)).sum())
    assert ties == 4 and (r.only_method, r.only_versus) == ((share > other).sum(), (share < other).sum())
    assert r.only_method + r.only_versus + r.both + r.neither + ties == r.pairs == 8


@pytest.mark.slow
def test_an_experiment_with_two_model_seeds_end_to_end(estimation_split, tmp_path):
    """`nistbench online --model-seeds 2 --replay` at the test scale: a model per seed (trained with
    random_state SEED and SEED + 1 on the same runs), the same trial seeds for both, both in the tables and the
    replay; rerun, nothing is redone."""
    import json

    from nistbench.labels import from_truth

    ds = estimation_split[0]
    from_truth(ds, tmp_path / "labels" / ds.name / "truth")
    out = tmp_path / "out"
    args = ["online", "--dataset", str(ds.root), "--tasks", "usb", "--trials", "1", "--methods",
            "pred-mf,manual,oracle", "--quick", "--model-seeds", "2", "--replay", "--root",
            str(tmp_path / "labels"), "--out", str(out), "--jobs", "2"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    infos = [json.loads((out / "models" / "usb" / name).read_text()) for name in ("Pred-MF.json", "Pred-MF-seed1.json")]
    assert [i["model_seed"] for i in infos] == [0, 1]
    from nistbench.estimation.base import Estimator

    seeds = [Estimator.load(out / "models" / "usb" / name).get_params()["random_state"]
             for name in ("Pred-MF.nbm", "Pred-MF-seed1.nbm")]
    assert seeds == [700000, 700001]
    assert infos[0]["pretrain_runs"] == infos[1]["pretrain_runs"] and infos[0]["key"] != infos[1]["key"]
    trials = pd.read_csv(out / "trials.csv")
    pred = trials[trials["method"] == "Pred-MF"]
    assert pred["model_seed"].tolist() == [0, 1] and pred["run_id"].tolist() == ["usb-pred-mf-00", "usb-pred-mf-s1-00"]
    assert pred["seed"].nunique() == 1 and set(trials["seed"]) == set(pred["seed"])  # one trial seed, every method
    summary = pd.read_csv(out / "summary.csv").set_index(["method", "task"])
    assert summary.at[("Pred-MF", "usb"), "trials"] == 2 and summary.at[("Manual", "usb"), "trials"] == 1
    assert "model seeds" in (out / "summary.md").read_text()
    replay = pd.read_csv(out / "replay.csv")
    assert sorted(set(zip(replay["method"], replay["model_seed"]))) == [("Pred-MF", 0), ("Pred-MF", 1)]
    own = replay[replay["source"] == "own"].set_index("model_seed")["trials"]
    assert own.to_dict() == {0: 1, 1: 1}  # each seed's own trial
    again = CliRunner().invoke(app, [a for a in args if a != "--replay"])
    assert again.exit_code == 0 and "0 trial(s) run, 4 kept" in again.output, again.output


PUBLISHED = Path(__file__).resolve().parents[2] / "benchmarks" / "results"


@pytest.mark.parametrize("published", ["nist-sim-v1/online", "nist-sim-v1/online-collect",
                                       "nist-sim-v1/online-with-trials", "nist-sim-v2/online",
                                       "nist-sim-v2/online-oracle-drop-trigger"])
def test_the_published_closed_loop_folders_rerender_to_their_own_tables(tmp_path, published):
    """Each published closed-loop folder, re-rendered from its stored trials in a clone: the tables it holds,
    to the byte (the published numbers are the ones its trials give)."""
    import shutil

    from nistbench.online.report import rerender

    folder = tmp_path / "online"
    shutil.copytree(PUBLISHED / published, folder)
    rerender(folder)
    for name in ("summary.md", "summary.csv", "failures.csv", "paired.csv"):
        assert (folder / name).read_text() == (PUBLISHED / published / name).read_text(), name


def test_a_folder_from_before_model_seeds_rerenders_with_its_counts(tmp_path):
    """A closed-loop folder as written before model seeds (trials.csv and models.json without a model_seed,
    config.json without model_seeds), made from the published v1 folder's first seed: one model seed, the same
    successes per method and task as its trials, and the pairs against Manual as counted by hand."""
    import shutil

    from nistbench.online.report import rerender

    folder = tmp_path / "online"
    shutil.copytree(PUBLISHED / "nist-sim-v1" / "online", folder)
    trials = pd.read_csv(folder / "trials.csv")
    trials = trials[trials["model_seed"] == 0].drop(columns="model_seed")
    trials.to_csv(folder / "trials.csv", index=False)
    decisions = pd.read_csv(folder / "decisions.csv")
    decisions[decisions["run_id"].isin(trials["run_id"])].to_csv(folder / "decisions.csv", index=False)
    models = [{k: v for k, v in m.items() if k != "model_seed"}
              for m in json.loads((folder / "models.json").read_text()) if m["model_seed"] == 0]
    (folder / "models.json").write_text(json.dumps(models))
    config = json.loads((folder / "config.json").read_text())
    del config["model_seeds"]
    (folder / "config.json").write_text(json.dumps(config))

    tables = rerender(folder)
    summary = tables["summary"].set_index(["method", "task"])
    for (method, task), g in trials.groupby(["method", "task"]):
        assert summary.at[(method, task), "successes"] == g["success"].sum()
        assert summary.at[(method, task), "trials"] == 20
    assert (summary.xs("mean", level="task")["model_seeds"] == 1).all()
    pairs = tables["paired"].set_index(["method", "versus"])
    manual = trials[trials["method"] == "Manual"].set_index(["task", "seed"])["success"]
    pred = trials[trials["method"] == "Pred"].set_index(["task", "seed"])["success"]
    assert pairs.at[("Pred", "Manual"), "only_method"] == int((pred & ~manual.reindex(pred.index)).sum())



def test_the_published_sensitivity_grid_is_its_trials():
    """benchmarks/results/nist-sim-v1/online-sensitivity: each setting's success (sensitivity.csv) is the mean
    over tasks of its trials' successes, with the Wilson interval of the pooled trials; its trials are on the
    table's seeds, and the published setting's are the published table's model seed 0 trials."""
    from nistbench.online.report import wilson

    folder = PUBLISHED / "nist-sim-v1" / "online-sensitivity"
    grid = pd.read_csv(folder / "sensitivity.csv")
    table = pd.read_csv(PUBLISHED / "nist-sim-v1" / "online" / "trials.csv")
    for (setting, method), row in grid.set_index(["setting", "method"]).iterrows():
        trials = pd.read_csv(folder / setting.replace(" ", "-") / "trials.csv")
        mine = trials[trials["method"] == method]
        assert len(mine) == row["trials"] == 60
        assert row["success"] == pytest.approx(mine.groupby("task")["success"].mean().mean())
        assert (row["ci_low"], row["ci_high"]) == pytest.approx(wilson(int(mine["success"].sum()), len(mine)))
        published = table[(table["method"] == method) & (table["model_seed"] == 0)]
        assert set(zip(mine["task"], mine["seed"])) == set(zip(published["task"], published["seed"]))
        if setting == "published":
            assert mine.set_index("run_id")["success"].sort_index().equals(
                published.set_index("run_id")["success"].sort_index())
