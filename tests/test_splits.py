"""Evaluation splits: runs are the unit, stratified by task; the published files are the definition's."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from nistbench.bench import splits
from nistbench.errors import DatasetError
from nistbench.sim.dataset import DatasetDefinition
from nistbench.sim.tasks import TASKS

REPO = Path(__file__).resolve().parents[1]
RUNS = DatasetDefinition().runs()
IDS, TASK_OF = [r for r, _, _ in RUNS], {r: t for r, t, _ in RUNS}


def test_kfold_roles_are_disjoint_stratified_and_rotate():
    folds = splits.kfold(IDS, [TASK_OF[r] for r in IDS])
    assert len(folds) == 5
    for f in folds:
        train, val, test = set(f["train"]), set(f["val"]), set(f["test"])
        assert not (train & val or train & test or val & test) and train | val | test == set(IDS)
        assert (len(train), len(val), len(test)) == (72, 24, 24)  # 0.6 / 0.2 / 0.2
        assert Counter(TASK_OF[r] for r in test) == {t: 3 for t in TASKS}  # 3 runs of every task
    assert {r for f in folds for r in f["test"]} == set(IDS)  # every run is tested once
    assert all(folds[k]["val"] == folds[(k + 1) % 5]["test"] for k in range(5))


def test_loto_holds_out_each_task_in_three_folds():
    folds = splits.loto(IDS, [TASK_OF[r] for r in IDS])
    assert len(folds) == 24
    for f in folds:
        assert {TASK_OF[r] for r in f["test"]} == {f["task"]} and len(f["test"]) == 15
        assert f["task"] not in {TASK_OF[r] for r in f["train"] + f["val"]}
        assert (len(f["train"]), len(f["val"])) == (70, 35)
        assert not set(f["train"]) & set(f["val"])
        assert set(f["train"]) | set(f["val"]) == {r for r in IDS if TASK_OF[r] != f["task"]}


@pytest.mark.parametrize("protocol", splits.PROTOCOLS)
def test_published_splits_are_the_definitions(protocol):
    published = splits.read(REPO / "labels" / "splits" / "nist-sim-v1" / f"{protocol}.json")
    assert published["dataset"] == "nist-sim-v1" and published["seed"] == 0
    assert published["folds"] == splits.make(protocol, IDS, [TASK_OF[r] for r in IDS], seed=0)
    splits.check_matches(published, IDS)


def test_a_dataset_that_does_not_match_is_refused_with_the_ids():
    published = splits.read(REPO / "labels" / "splits" / "nist-sim-v1" / "kfold.json")
    with pytest.raises(DatasetError, match=r"1 run\(s\) of the split are missing \(usb-014\); 1 run\(s\) are not "
                                           r"in the split \(usb-015\)"):
        splits.check_matches(published, [r for r in IDS if r != "usb-014"] + ["usb-015"])


def test_splits_do_not_depend_on_the_order_of_the_runs():
    tasks = [TASK_OF[r] for r in IDS]
    for protocol in splits.PROTOCOLS:
        assert splits.make(protocol, IDS, tasks) == splits.make(protocol, IDS[::-1], tasks[::-1])


def test_splits_cli_writes_refuses_to_replace_and_names_short_tasks(tmp_path):
    from typer.testing import CliRunner

    from nistbench.cli import app
    from nistbench.sources.scripted import record_dataset

    runner = CliRunner()
    record_dataset(tmp_path / "d", runs=10)  # 5 runs of each of the 2 scripted tasks
    out = tmp_path / "splits"
    result = runner.invoke(app, ["splits", str(tmp_path / "d"), "--out", str(out)])
    assert result.exit_code == 0 and (out / "kfold.json").exists() and (out / "loto.json").exists()
    result = runner.invoke(app, ["splits", str(tmp_path / "d"), "--out", str(out)])
    assert result.exit_code == 2 and result.output.count("\n") == 1 and "exists" in result.output
    record_dataset(tmp_path / "small", runs=6)
    result = runner.invoke(app, ["splits", str(tmp_path / "small"), "--out", str(tmp_path / "s2")])
    assert result.exit_code == 2 and "kfold needs at least 5 runs of every task" in result.output
    assert not (tmp_path / "s2").exists()


def test_a_split_file_with_a_run_in_two_roles_is_refused(tmp_path):
    folds = splits.make("kfold", IDS, [TASK_OF[r] for r in IDS])
    folds[2]["train"].append(folds[2]["test"][0])
    path = splits.write(tmp_path / "kfold.json", "x", "kfold", folds, seed=0)
    with pytest.raises(DatasetError, match="fold 2 puts a run in two roles"):
        splits.read(path)
