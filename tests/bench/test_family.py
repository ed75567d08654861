"""`nistbench eval --protocol family`: train on the pegs and test on the connectors, and the reverse, on the quick
dataset (2 peg and 2 connector tasks x 3 runs). The groups, per-group tables and intervals are checked against
the cells and against the issue's definition of the groups written out here, not against the harness's code."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from nistbench.bench import splits as sp
from nistbench.bench.cells import read_cell
from nistbench.bench.config import EvalConfig
from nistbench.bench.evaluate import EvalError, evaluate, prepare
from nistbench.cli import app
from nistbench.labels import from_truth

PEGS = {"round-12mm", "round-16mm", "rect-8x7mm", "rect-12x8mm"}
METHODS = ("Manual", "Pred-MF")


@pytest.fixture(scope="module")
def family_bench(estimation_split, tmp_path_factory):
    """The quick dataset with truth labels and its family split, and the family benchmark of Manual and Pred-MF
    run through the CLI (1 seed, 2 jobs) into ``root/results/family``."""
    ds = estimation_split[0]
    root = tmp_path_factory.mktemp("family")
    from_truth(ds, root / "labels" / ds.name / "truth")
    m = ds.manifest
    sp.write(root / "labels" / "splits" / ds.name / "family.json", ds.name, "family",
             sp.make("family", m.run_id.tolist(), m.task.tolist(), families=sp.task_families(ds)), seed=0)
    out = root / "results" / "family"
    result = CliRunner().invoke(app, ["eval", "--dataset", str(ds.root), "--protocol", "family", "--methods",
                                      ",".join(METHODS), "--seeds", "1", "--jobs", "2", "--root", str(root / "labels"),
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    return ds, root, out, result.output


def _group(task: str) -> str:
    return "peg" if task in PEGS else "connector"


def test_family_eval_through_the_cli_tests_each_group_on_all_its_runs(family_bench):
    ds, _, out, output = family_bench
    task_of = dict(zip(ds.manifest.run_id, ds.manifest.task))
    assert "family, 2 methods x 1 seed(s)" in output
    names = sorted(p.name for p in (out / "cells").glob("*.json.gz"))
    assert names == sorted(f"{m}__fold{j:02d}-{g}__seed0.json.gz" for m in METHODS for g in ("connector", "peg")
                           for j in range(3))
    for name in names:
        cell = read_cell(out / "cells" / name)
        group = name.split("__")[1].split("-", 1)[1]  # <method>__fold<k>-<group>__seed<s>
        assert cell["group"] == group and cell["task"] is None
        assert set(cell["runs"]) == {r for r, t in task_of.items() if _group(t) == group}
    splits = json.loads((out / "splits.json").read_text())
    assert splits["protocol"] == "family" and len(splits["folds"]) == 6
    assert json.loads((out / "config.json").read_text())["protocol"] == "family"


def test_a_cells_key_does_not_depend_on_the_other_methods_of_its_run(family_bench):
    """A run of one method (``eval --methods Manual``) keeps the cells a run of several methods wrote."""
    ds, root, out, _ = family_bench
    written = json.loads((out / "config.json").read_text())["keys"]
    alone = prepare(EvalConfig(dataset=str(ds.root), protocol="family", methods=("Manual",), seeds=1,
                               labels_root=str(root / "labels"))).keys
    assert alone == {"Manual": written["Manual"]} and written["Manual"] != written["Pred-MF"]


def test_family_tables_per_held_out_group_are_the_cells_scores(family_bench):
    _, _, out, _ = family_bench
    tidy = pd.read_csv(out / "results.csv")
    assert set(tidy.columns) == {"method", "fold", "task", "group", "seed", "metric", "value"}
    assert tidy.task.isna().all() and set(tidy.group) == {"peg", "connector"}
    summary = pd.read_csv(out / "summary.csv").set_index("method")
    groups = pd.read_csv(out / "per_group.csv").set_index(["method", "group"])
    assert sorted(groups.index) == sorted((m, g) for m in METHODS for g in ("connector", "peg"))
    for m in METHODS:
        acc = tidy[(tidy.method == m) & (tidy.metric == "accuracy")]
        assert summary.loc[m, "folds"] == 6  # (fold, group) pairs: folds are numbered 0-2 within each group
        assert summary.loc[m, "accuracy_mean"] == pytest.approx(acc.value.mean())
        for g in ("connector", "peg"):
            mine = acc[acc.group == g].value
            row = groups.loc[(m, g)]
            assert row.folds == 3
            assert row.accuracy_mean == pytest.approx(mine.mean())
            assert row.accuracy_std == pytest.approx(mine.std(ddof=0))
            cells = [read_cell(out / "cells" / f"{m}__fold{j:02d}-{g}__seed0.json.gz") for j in range(3)]
            true = np.concatenate([r["true"] for c in cells for r in c["runs"].values()])
            pred = np.concatenate([r["pred"] for c in cells for r in c["runs"].values()])
            assert row.accuracy_pooled == pytest.approx(np.mean(true == pred))
            assert row.accuracy_ci_low <= row.accuracy_pooled <= row.accuracy_ci_high
            assert row.mean_f1_ci_low <= row.mean_f1_pooled <= row.mean_f1_ci_high
        assert summary.loc[m, "accuracy_ci_low"] <= summary.loc[m, "accuracy_pooled"] <= \
            summary.loc[m, "accuracy_ci_high"]
    text = (out / "summary.md").read_text()
    assert "generalization (leave one family out: pegs, connectors)" in text and "## Per held-out group" in text
    assert "within each held-out group its tasks, then runs within each task" in text
    assert set(pd.read_csv(out / "per_state.csv").group) == {"peg", "connector"}
    assert set(pd.read_csv(out / "predicates.csv").group) == {"peg", "connector"}


def test_family_intervals_resample_each_groups_tasks_then_runs_with_paired_differences(family_bench, domain):
    from nistbench.bench.report import paired, protocol_resamples

    _, _, out, _ = family_bench
    cells = {m: [read_cell(p) for p in sorted((out / "cells").glob(f"{m}__*.json.gz"))] for m in METHODS}
    every = [c for mc in cells.values() for c in mc]
    group_of = {r: c["group"] for c in every for r in c["runs"]}
    task_of = {r: x["task"] for c in every for r, x in c["runs"].items()}
    runs_per_task = pd.Series(task_of).value_counts()
    resamples, by_group = protocol_resamples(every, "family", n_boot=200)
    assert len(resamples) == 200 and set(by_group) == {"peg", "connector"}
    for i, drawn in enumerate(resamples):
        assert drawn == by_group["connector"][i] + by_group["peg"][i]
        for g in ("peg", "connector"):
            mine = [r for r in drawn if group_of[r] == g]
            counts = pd.Series([task_of[r] for r in mine]).value_counts()
            # the group's 2 tasks drawn with replacement, each bringing as many draws as it has runs
            assert all(_group(t) == g and counts[t] % runs_per_task[t] == 0 for t in counts.index)
            assert sum(counts[t] // runs_per_task[t] for t in counts.index) == 2
    pairs = paired(cells, len(domain.state_names), reference="Manual", resamples=resamples).set_index("metric")
    pooled = {m: np.mean(np.concatenate([np.equal(r["true"], r["pred"]) for c in mc for r in c["runs"].values()]))
              for m, mc in cells.items()}
    row = pairs.loc["accuracy"]
    assert row.method == "Pred-MF" and row.difference == pytest.approx(pooled["Pred-MF"] - pooled["Manual"])
    assert row.ci_low <= row.difference <= row.ci_high and 0 <= row.p_value <= 1


def test_family_refuses_a_backbone_pretrained_on_a_held_out_groups_tasks(family_bench):
    ds, root, _, _ = family_bench
    with pytest.raises(EvalError, match="backbone 'nist-simclr' was pretrained on images of dsub, rect-8x7mm, "
                                        "round-16mm, usb, which family holds out"):
        evaluate(EvalConfig(dataset=str(ds.root), protocol="family", methods=("Manual",), seeds=1,
                            labels_root=str(root / "labels"), backbone="nist-simclr"), out=root / "refused")


def test_family_eval_refuses_a_split_whose_groups_are_not_the_datasets_in_one_line(family_bench):
    ds, root, _, _ = family_bench
    folds = sp.read(root / "labels" / "splits" / ds.name / "family.json")["folds"]
    swapped = [{**f, "group": "peg" if f["group"] == "connector" else "connector"} for f in folds]
    other = root / "swapped.json"
    sp.write(other, ds.name, "family", swapped, seed=0)
    result = CliRunner().invoke(app, ["eval", "--dataset", str(ds.root), "--protocol", "family", "--methods", "manual",
                                      "--seeds", "1", "--root", str(root / "labels"), "--splits", str(other),
                                      "--out", str(root / "refused")])
    assert result.exit_code == 2 and result.output.count("\n") == 1, result.output
    assert "fold 0 (held-out group peg) of the family split does not test the runs of its group" in result.output


def test_family_data_efficiency_through_the_cli(family_bench):
    ds, root, out, _ = family_bench
    result = CliRunner().invoke(app, ["efficiency", "--dataset", str(ds.root), "--protocol", "family", "--sizes",
                                      "1,all", "--methods", "manual", "--seeds", "1", "--root", str(root / "labels"),
                                      "--results", str(out.parent)])
    assert result.exit_code == 0, result.output
    everything = pd.read_csv(out.parent / "family-trainall" / "summary.csv").set_index("method")
    assert everything.loc["Manual", "folds"] == 6  # size 'all': the family benchmark itself
    assert everything.loc["Manual", "accuracy_mean"] == \
        pd.read_csv(out / "summary.csv").set_index("method").loc["Manual", "accuracy_mean"]
    curve = pd.read_csv(out.parent / "efficiency" / "family.csv")
    assert list(curve.train_runs.astype(str)) == ["1", "all"] and set(curve.method) == {"Manual"}
    one = json.loads((out.parent / "family-train1" / "splits.json").read_text())["folds"]
    task_of = dict(zip(ds.manifest.run_id, ds.manifest.task))
    for f in one:  # one training run of each of the other group's tasks
        assert sorted(task_of[r] for r in f["train"]) == sorted(t for t in set(task_of.values())
                                                                if _group(t) != f["group"])


def test_a_family_folder_rerenders_to_what_eval_wrote(family_bench, rerendered):
    _, _, out, _ = family_bench
    result, produced, original = rerendered(out)
    assert "per_group.csv" in produced and produced == original
    assert list(result["groups"]["group"]) == ["connector", "peg"] * len(METHODS)


def test_a_state_only_the_held_out_group_reaches_is_unseen_not_refused(family_bench, tmp_path, domain):
    """A family split whose connector-testing folds train on no run with the rarest state (those runs moved to
    validation): the benchmark runs instead of refusing, config.json lists the state for those folds, and every
    cell of those folds is scored on all of its group's test runs, the unseen state's frames included."""
    from nistbench.dataset import frames

    ds, root, _, _ = family_bench
    t = frames(ds)
    folds = sp.read(root / "labels" / "splits" / ds.name / "family.json")["folds"]
    held = [f for f in folds if f["group"] == "connector"]
    runs_with = t.groupby("truth_state", observed=True)["run_id"].agg(lambda r: set(r.astype(str)))
    # a state some, not all, of every held-out fold's training runs reach: moving those runs leaves training runs
    usable = [s for s, runs in runs_with.items() if all(0 < len(runs & set(f["train"])) < len(f["train"])
                                                        for f in held)]
    if not usable:
        pytest.skip("no state of this quick dataset is reached by some but not all peg training runs")
    rare = min(usable, key=lambda s: len(runs_with[s]))
    with_rare = runs_with[rare]
    changed = [{**f, "train": [r for r in f["train"] if r not in with_rare],
                "val": f["val"] + [r for r in f["train"] if r in with_rare]} if f["group"] == "connector" else f
               for f in folds]
    path = tmp_path / "family.json"
    sp.write(path, ds.name, "family", changed, seed=0)
    out = tmp_path / "out"
    evaluate(EvalConfig(dataset=str(ds.root), protocol="family", methods=("State-MF",), seeds=1,
                        labels_root=str(root / "labels"), splits=str(path), params={"State-MF": {"epochs": 3}}),
             out=out)
    config = json.loads((out / "config.json").read_text())
    assert config["missing_training_states"] == {sp.fold_name(f): [rare] for f in held}
    index = domain.state_names.index(rare)
    cells = list((out / "cells").glob("State-MF__fold*-connector__seed0.json.gz"))
    assert len(cells) == len(held)
    for name in cells:
        runs = read_cell(name)["runs"]
        assert set(runs) == {r for f in held for r in f["test"]}
        assert any(index in run["true"] for run in runs.values())  # the unseen state is in the test frames
