"""Evaluation splits: runs are the unit, stratified by task; the published files are the definition's. The
family protocol's groups are checked against the issue's definition written out here (pegs: the round and
rectangular pegs; connectors: the rest), not against ``splits.FAMILY_GROUPS``."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from nistbench.bench import splits
from nistbench.errors import DatasetError
from nistbench.sim.dataset import DatasetDefinition
from nistbench.tasks import TASKS

REPO = Path(__file__).resolve().parents[2]
RUNS = DatasetDefinition().runs()
IDS, TASK_OF = [r for r, _, _ in RUNS], {r: t for r, t, _ in RUNS}
FAMILIES = {name: spec.family for name, spec in TASKS.items()}  # what the simulator's recordings record
PEGS = {"round-12mm", "round-16mm", "rect-8x7mm", "rect-12x8mm"}
GROUP_OF = {r: "peg" if t in PEGS else "connector" for r, t in TASK_OF.items()}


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


def test_family_holds_out_each_group_in_three_folds_stratified_by_task():
    folds = splits.make("family", IDS, [TASK_OF[r] for r in IDS], families=FAMILIES)
    assert [(f["group"], f["fold"]) for f in folds] == [(g, j) for g in ("connector", "peg") for j in range(3)]
    for f in folds:
        train, val, test = set(f["train"]), set(f["val"]), set(f["test"])
        assert not (train & val or train & test or val & test)
        assert test == {r for r in IDS if GROUP_OF[r] == f["group"]}  # every run of the held-out group
        assert train | val == set(IDS) - test
        tested = {TASK_OF[r] for r in test}
        assert len(tested) == 4 and not tested & {TASK_OF[r] for r in train | val}
        # 15 runs of each of the other group's 4 tasks: 5 validate and 10 train in every fold
        assert Counter(TASK_OF[r] for r in val) == {t: 5 for t in set(TASKS) - tested}
        assert Counter(TASK_OF[r] for r in train) == {t: 10 for t in set(TASKS) - tested}
    for group in ("peg", "connector"):
        mine = [f for f in folds if f["group"] == group]
        for r in IDS:  # each run is tested in each of its group's folds, and validated once in the other's
            n_test = sum(r in f["test"] for f in mine)
            n_val = sum(r in f["val"] for f in mine)
            assert (n_test, n_val) == ((3, 0) if GROUP_OF[r] == group else (0, 1))


@pytest.mark.parametrize("protocol", splits.PROTOCOLS)
def test_published_splits_are_the_definitions(protocol):
    published = splits.read(REPO / "labels" / "splits" / "nist-sim-v1" / f"{protocol}.json")
    assert published["dataset"] == "nist-sim-v1" and published["seed"] == 0
    assert published["folds"] == splits.make(protocol, IDS, [TASK_OF[r] for r in IDS], seed=0, families=FAMILIES)
    splits.check_matches(published, IDS)


def test_a_dataset_that_does_not_match_is_refused_with_the_ids():
    published = splits.read(REPO / "labels" / "splits" / "nist-sim-v1" / "kfold.json")
    with pytest.raises(DatasetError, match=r"1 run\(s\) of the split are missing \(usb-014\); 1 run\(s\) are not "
                                           r"in the split \(usb-015\)"):
        splits.check_matches(published, [r for r in IDS if r != "usb-014"] + ["usb-015"])


def test_splits_do_not_depend_on_the_order_of_the_runs():
    tasks = [TASK_OF[r] for r in IDS]
    for protocol in splits.PROTOCOLS:
        assert splits.make(protocol, IDS, tasks, families=FAMILIES) == \
            splits.make(protocol, IDS[::-1], tasks[::-1], families=FAMILIES)


def test_family_refuses_one_group_and_tasks_without_a_known_family_in_one_line():
    tasks = [TASK_OF[r] for r in IDS]
    pegs = [r for r in IDS if TASK_OF[r] in PEGS]
    with pytest.raises(DatasetError, match=r"^family needs runs of at least 2 groups \(peg, connector\); every "
                                           r"task here is in group peg$"):
        splits.make("family", pegs, [TASK_OF[r] for r in pegs], families=FAMILIES)
    with pytest.raises(DatasetError, match=r"^family needs a known family for every task; usb \(gear\), "
                                           r"waterproof have none \(known: round-peg, rect-peg -> peg; "
                                           r"connector -> connector;"):
        splits.make("family", IDS, tasks, families={**FAMILIES, "usb": "gear", "waterproof": None})
    with pytest.raises(DatasetError, match="family needs a known family for every task; dsub, rect-12x8mm, "
                                           "rect-8x7mm, rj45, round-12mm and 3 more have none"):
        splits.make("family", IDS, tasks)  # no families given
    with pytest.raises(DatasetError, match="family needs at least 3 runs of every task; usb has fewer"):
        few = [r for r in IDS if not (TASK_OF[r] == "usb" and r != "usb-000")]
        splits.make("family", few, [TASK_OF[r] for r in few], families=FAMILIES)


def _recording(root: Path, run_id: str, task: str, family: str | None) -> None:
    """A minimal run of ``task`` in ``root/runs``, recording ``TaskInfo.family`` = ``family`` (None: no task
    record, as an imported bag)."""
    from nistbench.recording import Recorder, RunInfo, TaskInfo

    info = None if family is None else TaskInfo(name=task, family=family, part_dims_m=(0.01,), hole_dims_m=(0.0101,),
                                                clearance_m=1e-4, part_length_m=0.05, insertion_depth_m=0.01)
    (root / "runs").mkdir(parents=True, exist_ok=True)
    with Recorder(root / "runs" / f"{run_id}.mcap", run=RunInfo(run_id=run_id, task=task, source="sim", seed=0,
                                                                start_time_ns=1), task=info, clock="stamp") as rec:
        rec.pose(1, (0, 0, 0), (0, 0, 0, 1))
        rec.set_outcome("success")


def test_a_tasks_family_is_the_recorded_one_else_the_simulators_task_of_its_name(tmp_path):
    from nistbench.dataset import Dataset

    _recording(tmp_path / "d", "gear-000", "gear", "connector")  # recorded: an arbitrary name is fine
    _recording(tmp_path / "d", "usb-000", "usb", "rect-peg")  # the recorded family wins over the simulator's
    _recording(tmp_path / "d", "dsub-000", "dsub", None)  # not recorded: the simulator's dsub
    _recording(tmp_path / "d", "mystery-000", "mystery", None)  # neither
    families = splits.task_families(Dataset.open(tmp_path / "d"))
    assert families == {"gear": "connector", "usb": "rect-peg", "dsub": "connector", "mystery": None}
    _recording(tmp_path / "d", "usb-001", "usb", "connector")
    with pytest.raises(DatasetError, match=r"the runs of task usb record different families \(connector, "
                                           r"rect-peg\)"):
        splits.task_families(Dataset.open(tmp_path / "d"))


def test_check_groups_refuses_a_family_split_that_does_not_test_its_group():
    folds = splits.make("family", IDS, [TASK_OF[r] for r in IDS], families=FAMILIES)
    split = {"protocol": "family", "folds": folds}
    splits.check_groups(split, TASK_OF, FAMILIES)
    moved = [dict(f) for f in folds]
    moved[0] = {**moved[0], "test": moved[0]["test"][1:], "train": moved[0]["train"] + moved[0]["test"][:1]}
    with pytest.raises(DatasetError, match=r"fold 0 \(held-out group connector\) of the family split does not test "
                                           r"the runs of its group by the dataset's task families \(1 missing, 0 of "
                                           r"another group\)"):
        splits.check_groups({"protocol": "family", "folds": moved}, TASK_OF, FAMILIES)
    with pytest.raises(DatasetError, match=r"rj45 \(gear\) has none"):
        splits.check_groups(split, TASK_OF, {**FAMILIES, "rj45": "gear"})


def test_splits_cli_writes_refuses_to_replace_and_names_short_tasks(tmp_path):
    from typer.testing import CliRunner

    from nistbench.cli import app
    from nistbench.sim.scripted import record_dataset

    runner = CliRunner()
    record_dataset(tmp_path / "d", runs=10)  # 5 runs of each of the 2 scripted tasks
    out = tmp_path / "splits"
    result = runner.invoke(app, ["splits", str(tmp_path / "d"), "--out", str(out)])
    assert result.exit_code == 0 and (out / "kfold.json").exists() and (out / "loto.json").exists()
    # both scripted tasks are pegs: no family split, and one line that says why
    assert not (out / "family.json").exists()
    assert "no family split: family needs runs of at least 2 groups" in result.output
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
