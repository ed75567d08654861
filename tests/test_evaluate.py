"""`nistbench eval`: cells, resume, scores equal to scikit-learn's, tables and plots, refusals of bad input."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from sklearn.metrics import accuracy_score, f1_score

from nistbench.bench import splits as sp
from nistbench.bench.evaluate import EvalConfig, EvalError, evaluate, read_cell
from nistbench.errors import NistbenchError
from nistbench.labels import from_truth

METHODS = ("Manual", "Pred-MF")


@pytest.fixture(scope="module")
def bench(estimation_split, tmp_path_factory):
    """The quick dataset (4 tasks x 3 runs) with truth labels, its loto split and a hand-made 3-fold kfold."""
    ds = estimation_split[0]
    root = tmp_path_factory.mktemp("bench")
    from_truth(ds, root / "labels" / ds.name / "truth")
    m = ds.manifest
    runs = dict(zip(m.run_id, m.task))
    sp.write(root / "labels" / "splits" / ds.name / "loto.json", ds.name, "loto",
             sp.make("loto", list(runs), list(runs.values())), seed=0)
    by_k = {k: [r for r in runs if r.endswith(str(k))] for k in range(3)}
    folds = [{"fold": f, "test": by_k[f], "val": by_k[(f + 1) % 3], "train": by_k[(f + 2) % 3]} for f in range(3)]
    sp.write(root / "labels" / "splits" / ds.name / "kfold.json", ds.name, "kfold", folds, seed=0)
    return ds, root


def _config(bench, protocol, **kw) -> EvalConfig:
    ds, root = bench
    return EvalConfig(dataset=str(ds.root), protocol=protocol, methods=kw.pop("methods", METHODS),
                      labels_root=str(root / "labels"), **kw)


def test_kfold_writes_tidy_results_tables_and_plots_and_scores_equal_scikit_learn(bench, estimation_split,
                                                                                   domain):
    ds, root = bench
    out = evaluate(_config(bench, "kfold"), out=root / "results" / "kfold")
    tidy = pd.read_csv(out / "results.csv")
    assert set(tidy.columns) == {"method", "fold", "task", "metric", "value"}
    assert len(tidy) == len(METHODS) * 3 * 6  # method x fold x (5 metrics + fit time)
    for name in ("summary.md", "summary.csv", "per_state_f1.csv", "per_state_f1.md", "config.json", "splits.json",
                 "scores.png", "confusion/Manual.png", "confusion/Pred-MF.csv"):
        assert (out / name).exists(), name
    assert (out / "scores.png").stat().st_size > 10_000  # a real plot, not an empty canvas
    config = json.loads((out / "config.json").read_text())
    assert config["protocol"] == "kfold" and config["methods"] == list(METHODS) and len(config["runs"]) == 12

    # fold 1's Manual accuracy and mean F1 are scikit-learn's on that fold's test frames
    cell = read_cell(out / "cells" / "Manual__fold01.json.gz")
    from nistbench.dataset import frames
    from nistbench.estimation.base import create

    table = frames(ds)
    test = table[table.run_id.isin(sp.read(root / "labels" / "splits" / ds.name / "kfold.json")["folds"][1]["test"])]
    est = create("Manual", target="truth_state").fit(test, test)
    y_true, y_pred = [], []
    for _, run in test.groupby("run_id", observed=True):
        y_true.append(run.sort_values("frame").truth_state.to_numpy())
        y_pred.append(est.predict(run))
    y_true, y_pred = np.concatenate(y_true), np.concatenate(y_pred)
    row = tidy[(tidy.method == "Manual") & (tidy.fold == 1)].set_index("metric")["value"]
    assert row["accuracy"] == pytest.approx(accuracy_score(y_true, y_pred))
    assert row["mean_f1"] == pytest.approx(f1_score(y_true, y_pred, average="macro"))
    assert sorted(cell["runs"]) == sorted(test.run_id.astype(str).unique())

    summary = pd.read_csv(out / "summary.csv").set_index("method")
    for m in METHODS:
        accs = tidy[(tidy.method == m) & (tidy.metric == "accuracy")]["value"]
        assert summary.loc[m, "accuracy_mean"] == pytest.approx(accs.mean())
        assert summary.loc[m, "accuracy_ci_low"] <= summary.loc[m, "accuracy_pooled"] \
            <= summary.loc[m, "accuracy_ci_high"]


def test_loto_runs_one_cell_per_task_and_fold_and_both_protocols_are_plotted_together(bench):
    ds, root = bench
    kfold = evaluate(_config(bench, "kfold"), out=root / "results" / "kfold")
    out = evaluate(_config(bench, "loto"), out=root / "results" / "loto", jobs=2)
    tidy = pd.read_csv(out / "results.csv")
    assert tidy.groupby("method").fold.nunique().eq(3).all()
    assert set(tidy.task.dropna()) == set(ds.manifest.task)  # 4 held-out tasks x 3 folds
    assert len(list((out / "cells").glob("Pred-MF__*.json.gz"))) == 12
    assert (out.parent / "summary.png").exists() and kfold.parent == out.parent


def test_a_changed_split_recomputes_its_cells(bench, tmp_path):
    ds, root = bench
    out = evaluate(_config(bench, "kfold", methods=("Manual",)), out=tmp_path / "r")
    folds = sp.read(root / "labels" / "splits" / ds.name / "kfold.json")["folds"]
    swapped = [{**f, "val": f["train"], "train": f["val"]} for f in folds]
    other = tmp_path / "swapped.json"
    sp.write(other, ds.name, "kfold", swapped, seed=0)
    before = read_cell(out / "cells" / "Manual__fold00.json.gz")["key"]
    messages = []
    evaluate(_config(bench, "kfold", methods=("Manual",), splits=str(other)), out=out, log=messages.append)
    assert not messages  # nothing kept: every fold changed
    assert read_cell(out / "cells" / "Manual__fold00.json.gz")["key"] != before


def test_rerun_skips_finished_cells_unless_asked(bench):
    _, root = bench
    config = _config(bench, "kfold", methods=("Manual",))
    out = evaluate(config, out=root / "results" / "resume")
    cell = out / "cells" / "Manual__fold00.json.gz"
    before = cell.stat().st_mtime_ns
    messages = []
    evaluate(config, out=out, log=messages.append)
    assert cell.stat().st_mtime_ns == before and "3 finished cell(s) kept" in messages[0]
    evaluate(config, out=out, rerun=True)
    assert cell.stat().st_mtime_ns > before
    # a changed parameter is another configuration: its cells run again
    key = read_cell(cell)["key"]
    evaluate(_config(bench, "kfold", methods=("Manual",), seed=1), out=out)
    assert read_cell(cell)["key"] != key


def test_bad_input_gets_one_clear_error_and_keeps_written_results(bench, tmp_path):
    ds, root = bench
    with pytest.raises(EvalError, match="unknown method 'Kalman'; methods are Pred, State, Filter, Manual"):
        _config(bench, "kfold", methods=("Kalman",))
    with pytest.raises(EvalError, match="unknown protocol 'holdout'; protocols are kfold, loto"):
        _config(bench, "holdout")
    out = evaluate(_config(bench, "kfold", methods=("Manual",)), out=tmp_path / "r")
    kept = sorted(p.name for p in (out / "cells").iterdir())

    import shutil

    labels = tmp_path / "labels"
    shutil.copytree(root / "labels", labels)
    (labels / ds.name / "truth" / f"{ds.run_ids[4]}.yaml").unlink()
    with pytest.raises(NistbenchError, match=f"1 run\\(s\\) of {ds.name} have no labels.*{ds.run_ids[4]}"):
        evaluate(EvalConfig(dataset=str(ds.root), protocol="kfold", methods=("Manual",), labels_root=str(labels)),
                 out=out)
    assert sorted(p.name for p in (out / "cells").iterdir()) == kept

    other = tmp_path / "other.json"
    folds = sp.read(root / "labels" / "splits" / ds.name / "kfold.json")["folds"]
    sp.write(other, ds.name, "kfold", [{**f, "test": f["test"] + ["usb-099"]} for f in folds], seed=0)
    with pytest.raises(NistbenchError, match="1 run\\(s\\) of the split are missing \\(usb-099\\)"):
        evaluate(_config(bench, "kfold", methods=("Manual",), splits=str(other)), out=out)

    from nistbench.dataset import frames

    t = frames(ds)
    rare = t.truth_state.value_counts().index[-1]  # put every run with the rarest state in the test role
    with_rare = sorted(t[t.truth_state == rare].run_id.astype(str).unique())
    rest = [r for r in ds.run_ids if r not in with_rare]
    missing = tmp_path / "missing-state.json"
    sp.write(missing, ds.name, "kfold", [{"fold": 0, "test": with_rare, "val": rest[:2], "train": rest[2:]}], seed=0)
    with pytest.raises(EvalError, match=f"fold 0: state\\(s\\) .*{rare}.* have no training frame"):
        evaluate(_config(bench, "kfold", methods=("Manual",), splits=str(missing)), out=out)
    assert sorted(p.name for p in (out / "cells").iterdir()) == kept
