"""`nistbench eval`: cells, resume, scores equal to scikit-learn's, tables and plots, refusals of bad input."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from sklearn.metrics import accuracy_score, f1_score

from nistbench.bench import splits as sp
from nistbench.bench.cells import read_cell
from nistbench.bench.config import EvalConfig
from nistbench.bench.evaluate import EvalError, evaluate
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
                      labels_root=str(root / "labels"), seeds=kw.pop("seeds", 1), **kw)


def _bar_heights(image: np.ndarray, colour: str) -> list[int]:
    """The heights in pixels, left to right, of the bars of one colour standing on the axes (legend swatches and
    lines left out): the median over each bar's columns of its run of pixels up from its lowest (the grid lines
    over a bar shade it, within the tolerance; the error bar crosses only its centre columns)."""
    from matplotlib.colors import to_rgb

    mask = np.abs(image[..., :3] - np.array(to_rgb(colour))).max(axis=2) < 0.2
    columns = np.flatnonzero(mask.sum(axis=0) >= 3)
    heights = []
    for bar in np.split(columns, np.flatnonzero(np.diff(columns) > 4) + 1):  # an error bar may split a low bar
        if len(bar) < 40:  # a legend swatch
            continue
        runs = []
        for c in bar:
            rows = np.flatnonzero(mask[:, c])
            top = rows[-1]
            for r in rows[::-1]:
                if top - r > 4:
                    break
                top = r
            runs.append(rows[-1] - top + 1)
        heights.append(int(np.median(runs)))
    return heights


def _check_score_bars(png, summary: pd.DataFrame) -> None:
    """scores.png is the 880x396 plot of each method's mean accuracy and mean F1, in the summary's order: the bars'
    heights are those values, on one scale, to 2 pixels (with 1.0 about 250 pixels high)."""
    import matplotlib.pyplot as plt

    image = plt.imread(png)
    assert image.shape[:2] == (396, 880)
    values = summary[["accuracy_mean", "mean_f1_mean"]].to_numpy().T.ravel()  # accuracy bars, then mean F1 bars
    heights = np.array(_bar_heights(image, "#1f77b4") + _bar_heights(image, "#ff7f0e"))
    assert len(heights) == 2 * len(summary) and values.min() > 0.05, (heights, values)
    scale = heights.max() / values[heights.argmax()]
    assert 200 < scale < 300
    np.testing.assert_allclose(heights, values * scale, atol=2.5)


def test_kfold_writes_tidy_results_tables_and_plots_and_scores_equal_scikit_learn(bench, estimation_split,
                                                                                   domain):
    ds, root = bench
    out = evaluate(_config(bench, "kfold"), out=root / "results" / "kfold")
    tidy = pd.read_csv(out / "results.csv")
    assert set(tidy.columns) == {"method", "fold", "task", "seed", "metric", "value"}
    assert len(tidy) == len(METHODS) * 3 * 7  # method x fold x (6 metrics + fit time)
    for name in ("summary.md", "summary.csv", "per_state_f1.csv", "per_state_f1.md", "config.json", "splits.json",
                 "scores.png", "confusion/Manual.png", "confusion/Pred-MF.csv", "predicates.csv", "predicates.md",
                 "calibration.csv", "reliability.png", "paired.csv"):
        assert (out / name).exists(), name
    _check_score_bars(out / "scores.png", pd.read_csv(out / "summary.csv"))
    config = json.loads((out / "config.json").read_text())
    assert config["protocol"] == "kfold" and config["methods"] == list(METHODS) and len(config["runs"]) == 12

    # fold 1's Manual accuracy and mean F1 are scikit-learn's on that fold's test frames
    cell = read_cell(out / "cells" / "Manual__fold01__seed0.json.gz")
    from nistbench.dataset import frames
    from nistbench.estimation.registry import create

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
    assert len(list((out / "cells").glob("Pred-MF__*__seed0.json.gz"))) == 12
    # loto numbers its folds 0-2 within each held-out task: the summary's folds are the 12 (fold, task) pairs
    summary = pd.read_csv(out / "summary.csv").set_index("method")
    acc = tidy[(tidy.method == "Pred-MF") & (tidy.metric == "accuracy")].value
    assert summary.loc["Pred-MF", "folds"] == 12
    assert summary.loc["Pred-MF", "accuracy_mean"] == pytest.approx(acc.mean())
    assert summary.loc["Pred-MF", "accuracy_std"] == pytest.approx(acc.std(ddof=0))
    assert (out.parent / "summary.png").exists() and kfold.parent == out.parent


def test_a_changed_split_recomputes_its_cells(bench, tmp_path):
    ds, root = bench
    out = evaluate(_config(bench, "kfold", methods=("Manual",)), out=tmp_path / "r")
    folds = sp.read(root / "labels" / "splits" / ds.name / "kfold.json")["folds"]
    swapped = [{**f, "val": f["train"], "train": f["val"]} for f in folds]
    other = tmp_path / "swapped.json"
    sp.write(other, ds.name, "kfold", swapped, seed=0)
    before = read_cell(out / "cells" / "Manual__fold00__seed0.json.gz")["key"]
    messages = []
    evaluate(_config(bench, "kfold", methods=("Manual",), splits=str(other)), out=out, log=messages.append)
    assert not messages  # nothing kept: every fold changed
    assert read_cell(out / "cells" / "Manual__fold00__seed0.json.gz")["key"] != before


def test_rerun_skips_finished_cells_unless_asked(bench):
    _, root = bench
    config = _config(bench, "kfold", methods=("Manual",))
    out = evaluate(config, out=root / "results" / "resume")
    cell = out / "cells" / "Manual__fold00__seed0.json.gz"
    before = cell.stat().st_mtime_ns
    messages = []
    evaluate(config, out=out, log=messages.append)
    assert cell.stat().st_mtime_ns == before and "3 finished cell(s) kept" in messages[0]
    evaluate(config, out=out, rerun=True)
    assert cell.stat().st_mtime_ns > before
    # a changed parameter is another configuration: its cells run again
    key = read_cell(cell)["key"]
    evaluate(_config(bench, "kfold", methods=("Manual",), params={"Manual": {"contact_force_n": 2.0}}), out=out)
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
        evaluate(EvalConfig(dataset=str(ds.root), protocol="kfold", methods=("Manual",), labels_root=str(labels),
                            seeds=1), out=out)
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


def test_seeds_paired_differences_predicate_scores_and_calibration(bench, domain):
    """Two seeds per cell; the paired differences, predicate scores and calibration recomputed from the cells."""
    from nistbench.metrics import calibration

    ds, root = bench
    # the shipped small backbone keeps this test quick; the benchmark's default is checked in test_backbone.py
    out = evaluate(_config(bench, "kfold", methods=("Pred", "Manual"), seeds=2, backbone="nist-simclr"),
                   out=root / "results" / "seeds")
    for seed in (0, 1):
        assert len(list((out / "cells").glob(f"Pred__fold*__seed{seed}.json.gz"))) == 3
    summary = pd.read_csv(out / "summary.csv").set_index("method")
    assert (summary["seeds"] == 2).all() and summary.loc["Pred", "accuracy_seed_std"] >= 0
    tidy = pd.read_csv(out / "results.csv")
    acc = tidy[(tidy.method == "Pred") & (tidy.metric == "accuracy")]
    # a fold's score is the mean over its seeds; the headline is the mean over folds of those
    assert summary.loc["Pred", "accuracy_mean"] == pytest.approx(acc.groupby("fold").value.mean().mean())
    assert summary.loc["Pred", "accuracy_seed_std"] == pytest.approx(acc.groupby("seed").value.mean().std(ddof=0))

    cells = [read_cell(p) for p in sorted((out / "cells").glob("Pred__*.json.gz"))]
    true = np.concatenate([r["true"] for c in cells for r in c["runs"].values()])
    pred = np.concatenate([r["pred"] for c in cells for r in c["runs"].values()])
    conf = np.concatenate([r["conf"] for c in cells for r in c["runs"].values()])
    assert summary.loc["Pred", "ece_pooled"] == pytest.approx(calibration(conf, true == pred)["ece"])
    assert summary.loc["Pred", "accuracy_pooled"] == pytest.approx(np.mean(true == pred))

    # paired: Manual minus Pred, the pooled difference, inside its interval
    pairs = pd.read_csv(out / "paired.csv").set_index(["method", "metric"])
    row = pairs.loc[("Manual", "accuracy")]
    assert row.reference == "Pred"
    pooled = summary["accuracy_pooled"]
    assert row.difference == pytest.approx(pooled["Manual"] - pooled["Pred"])
    assert row.ci_low <= row.difference <= row.ci_high and 0 <= row.p_value <= 1
    assert "Paired differences from Pred" in (out / "summary.md").read_text()

    # predicate scores: each predicate's frames are the test frames whose labelled state specifies it
    preds = pd.read_csv(out / "predicates.csv")
    assert set(preds.predicate) == set(domain.predicate_names) and set(preds.method) == {"Pred"}
    table = domain.value_table()
    for name in domain.predicate_names:
        j = list(domain.predicate_names).index(name)
        specified = int((~np.isnan(table[true, j])).sum())
        assert preds[preds.predicate == name].support.sum() == specified
    c, k = cells[0], cells[0]["predicate_names"].index("visual-inserted")
    truth = np.concatenate([table[r["true"], list(domain.predicate_names).index("visual-inserted")]
                            for r in c["runs"].values()])
    out_k = np.concatenate([r["predicates"][k] for r in c["runs"].values()])
    keep = ~np.isnan(truth)
    row = preds[(preds.fold == c["fold"]) & (preds.seed == c["seed"]) & (preds.predicate == "visual-inserted")].iloc[0]
    assert row.accuracy == pytest.approx(np.mean(out_k[keep] == truth[keep]))
    assert (out / "reliability.png").stat().st_size > 10_000


def test_rerender_from_the_stored_cells_writes_what_eval_wrote(bench, rerendered):
    """``report.rerender`` on a copy of a finished folder's configuration, splits and cells (no dataset, nothing
    fitted) writes the tables and plots ``evaluate`` wrote, byte for byte: two seeds, predicate scores."""
    _, root = bench
    out = evaluate(_config(bench, "kfold", methods=("Pred", "Manual"), seeds=2, backbone="nist-simclr"),
                   out=root / "results" / "seeds")
    result, produced, original = rerendered(out)
    assert {"results.csv", "summary.md", "predicates.csv", "paired.csv", "scores.png", "summary.png"} <= set(produced)
    assert produced == original
    assert list(result["summary"]["method"]) == ["Pred", "Manual"]


def test_loto_intervals_resample_tasks_then_runs():
    from nistbench.bench.report import bootstrap_units

    runs = {f"{t}-{i:03d}": t for t, n in (("a", 2), ("b", 3), ("c", 4)) for i in range(n)}
    members = {t: sum(1 for r in runs.values() if r == t) for t in "abc"}
    for drawn in bootstrap_units(runs, by_task=True, n_boot=200, seed=1):
        tasks = [runs[r] for r in drawn]
        # a drawn task brings as many runs as it has; three tasks are drawn
        counts = pd.Series(tasks).value_counts()
        assert sum(counts[t] // members[t] for t in counts.index) == 3
        assert all(counts[t] % members[t] == 0 for t in counts.index)
    flat = bootstrap_units(runs, by_task=False, n_boot=50, seed=1)
    assert all(len(d) == len(runs) for d in flat)


def test_no_test_run_reaches_training_or_tuning(bench, monkeypatch):
    """Every estimator's fit and fine_tune, spied on in a real benchmark of both protocols: the run ids they are
    given never include one of the fold's test runs; a fold that gives a test run another role is refused."""
    from nistbench.bench.cells import fold_frames
    from nistbench.estimation.registry import REGISTRY

    ds, root = bench
    seen: list[set] = []
    classes = {k for c in REGISTRY.values() for k in c.__mro__}
    for cls, name in ((k, n) for k in classes for n in ("fit", "fine_tune") if n in vars(k)):
        if True:  # each class that defines the method itself, so an inherited one is spied on once
            original = vars(cls)[name]

            def spy(self, train, val=None, _original=original):
                seen.append(set(train.run_id.astype(str)) | (set(val.run_id.astype(str)) if val is not None
                                                             else set()))
                return _original(self, train, val)

            monkeypatch.setattr(cls, name, spy)
    for protocol in ("kfold", "loto"):
        folds = sp.read(root / "labels" / "splits" / ds.name / f"{protocol}.json")["folds"]
        seen.clear()
        evaluate(_config(bench, protocol, methods=("Pred-MF", "State-MF", "Manual")),
                 out=root / "results" / f"guard-{protocol}", rerun=True)
        assert len(seen) == 3 * len(folds)
        for fold in folds:  # each fit saw exactly one fold's training and validation runs
            assert set(fold["train"]) | set(fold["val"]) in seen
        assert all(any(ids == set(f["train"]) | set(f["val"]) and not ids & set(f["test"]) for f in folds)
                   for ids in seen)
    fold = {"fold": 0, "train": list(ds.run_ids[:6]), "val": list(ds.run_ids[6:9]), "test": list(ds.run_ids[5:])}
    with pytest.raises(EvalError, match="fold 0: test run\\(s\\) .* are also training or validation runs"):
        fold_frames(pd.DataFrame({"run_id": ds.run_ids}), fold)


def test_loto_refuses_a_backbone_pretrained_on_the_held_out_task(bench):
    with pytest.raises(EvalError, match="backbone 'nist-simclr' was pretrained on images of dsub, rect-8x7mm, "
                                        "round-16mm, usb, which loto holds out"):
        evaluate(_config(bench, "loto", methods=("Manual",), backbone="nist-simclr"))


def test_training_runs_are_cut_to_nested_subsets_per_task():
    from nistbench.bench.evaluate import subsample_training

    tasks = {f"{t}-{i:03d}": t for t in ("a", "b") for i in range(6)}
    fold = {"fold": 0, "train": sorted(r for r in tasks if int(r[-1]) < 5), "val": ["a-005"], "test": ["b-005"]}
    one, three = (subsample_training([fold], tasks, n)[0] for n in (1, 3))
    for n, cut in ((1, one), (3, three)):
        assert sorted(tasks[r] for r in cut["train"]) == ["a"] * n + ["b"] * n
        assert cut["val"] == fold["val"] and cut["test"] == fold["test"]
    assert set(one["train"]) <= set(three["train"]) <= set(fold["train"])  # nested: a curve over more data
    assert subsample_training([fold], tasks, None) == [fold]
    with pytest.raises(EvalError, match="fold 0: task a has 5 training run\\(s\\), fewer than the 6 per task"):
        subsample_training([fold], tasks, 6)
    with pytest.raises(EvalError, match="training runs per task must be a whole number of at least 1"):
        EvalConfig(dataset="d", protocol="kfold", train_runs=0)
    with pytest.raises(EvalError, match="seeds must be a whole number of at least 1, got 0"):
        EvalConfig(dataset="d", protocol="kfold", seeds=0)


def test_data_efficiency_curve_runs_each_size_and_plots_it(bench):
    from nistbench.bench.efficiency import efficiency, parse_sizes

    ds, root = bench
    assert parse_sizes("1,2,all") == (1, 2, None)
    with pytest.raises(EvalError, match="got 'many'"):
        parse_sizes("1,many")
    results = root / "results" / "efficiency-test"
    main = evaluate(_config(bench, "loto", methods=("Manual", "Pred-MF"), seeds=2), out=results / "loto")
    before = (main / "summary.csv").read_bytes()
    messages = []
    out = efficiency(_config(bench, "loto", methods=("Manual", "Pred-MF")), parse_sizes("1,all"),
                     results=results, log=messages.append)
    # size 'all' starts from the protocol's finished cells of these methods and seed, and leaves its report alone
    assert "24 finished cell(s) kept" in " ".join(messages)
    assert (main / "summary.csv").read_bytes() == before
    assert len(list((results / "loto-trainall" / "cells").glob("*.json.gz"))) == 24
    curve = pd.read_csv(out / "loto.csv")
    assert set(curve.train_runs.astype(str)) == {"1", "all"} and set(curve.method) == {"Manual", "Pred-MF"}
    one = pd.read_csv(root / "results" / "efficiency-test" / "loto-train1" / "summary.csv").set_index("method")
    row = curve[(curve.method == "Pred-MF") & (curve.train_runs.astype(str) == "1")].iloc[0]
    assert row.accuracy_mean == pytest.approx(one.loc["Pred-MF", "accuracy_mean"])
    splits = json.loads((root / "results" / "efficiency-test" / "loto-train1" / "splits.json").read_text())
    assert all(len(f["train"]) == len({r.rsplit("-", 1)[0] for r in f["train"]}) for f in splits["folds"])
    assert (out / "loto.png").stat().st_size > 10_000 and "data efficiency" in (out / "loto.md").read_text()
