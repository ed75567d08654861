"""The report figures, inspected as matplotlib objects before they are written: every axes labelled, legends
clear of the data and inside the canvas, no bar above its axes, a colour bar on every confusion matrix, the
success whiskers explained and drawn on the mean, one colour per method and per failure category whatever else
a figure shows; and re-rendering a results folder from what it stores gives back the same files.

The figures come from the reports' own pipelines (``write_report``, ``write``, ``efficiency._plot``) on tiny
synthetic cells and trials in the stored formats, caught at ``save_figure``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_hex
from matplotlib.container import BarContainer
from matplotlib.patches import Rectangle
from matplotlib.transforms import Bbox

from nistbench.bench import efficiency, render
from nistbench.bench import report as bench_report
from nistbench.bench.cells import cell_name, write_cell
from nistbench.bench.plan import cell_key
from nistbench.errors import EvalError, NistbenchError
from nistbench.online import report as online_report
from nistbench.online.plan import FORMAT as ONLINE_FORMAT
from nistbench.online.state_machine import FAILURES

STATES = ("FREE", "ONSURFACE", "SEARCHING", "ALIGNED", "INSERTED", "FULLYINSERTED", "FALLEN")
METHODS = ("Pred", "State", "Manual")
TASKS = ("usb", "dsub")
SEED = 20240531


# --- catching and measuring figures ------------------------------------------------------------------------------

@pytest.fixture
def figures(monkeypatch):
    """Every figure the reports save, by file name relative to the folder it goes to, as saved (the real
    ``save_figure`` still writes it)."""
    caught: dict[str, object] = {}

    def catching(real):
        def save(fig, path):
            real(fig, path)
            caught[f"{Path(path).parent.name}/{Path(path).name}"] = fig
        return save

    for module in (bench_report, online_report, render):
        monkeypatch.setattr(module, "save_figure", catching(module.save_figure))
    return caught


def _find(caught: dict, name: str):
    hits = [fig for key, fig in caught.items() if key.endswith(name)]
    assert len(hits) == 1, (name, sorted(caught))
    return hits[0]


def _renderer(fig):
    if not hasattr(fig.canvas, "get_renderer"):  # a figure pyplot has closed
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        FigureCanvasAgg(fig)
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _data_axes(fig) -> list:
    """The visible axes that plot data (colour bars left out)."""
    return [ax for ax in fig.axes if ax.get_visible() and not hasattr(ax, "_colorbar")]


def _data_boxes(ax, renderer) -> list[Bbox]:
    """Window extents of the data an axes draws: bars, lines (error-bar caps too), collections (error bars,
    reference lines), images."""
    boxes = [p.get_window_extent(renderer) for p in ax.patches
             if isinstance(p, Rectangle) and p.get_width() and p.get_height()]
    boxes += [line.get_window_extent(renderer) for line in ax.lines if len(line.get_xdata())]
    boxes += [c.get_window_extent(renderer) for c in ax.collections if len(c.get_paths())]
    boxes += [im.get_window_extent(renderer) for im in ax.images]
    return [b for b in boxes if np.isfinite(b.extents).all()]  # an artist with nothing to draw has no extent


def _legends(fig) -> list:
    return [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend() is not None)]


def check_legends_clear(fig) -> None:
    """No legend covers a data artist of any axes (their window extents meet in less than one pixel) and every
    legend lies inside the canvas."""
    renderer = _renderer(fig)
    boxes = [b for ax in _data_axes(fig) for b in _data_boxes(ax, renderer)]
    assert boxes, "a figure without data"
    for legend in _legends(fig):
        lb = legend.get_window_extent(renderer)
        canvas = fig.bbox
        assert canvas.x0 - 0.5 <= lb.x0 and lb.x1 <= canvas.x1 + 0.5 and canvas.y0 - 0.5 <= lb.y0 \
            and lb.y1 <= canvas.y1 + 0.5, (lb, canvas)
        for b in boxes:
            meet = Bbox.intersection(lb, b)
            assert meet is None or meet.width * meet.height < 1.0, (lb, b)


def check_labelled(fig) -> None:
    for ax in _data_axes(fig):
        assert ax.get_xlabel().strip() and ax.get_ylabel().strip(), ax.get_title()


def check_bars_within(fig) -> None:
    """Every bar and error bar inside its axes' y limits, the tallest at least 1% of the axes' height below the
    frame (a bar reaching the frame reads as cut off)."""
    for ax in _data_axes(fig):
        low, high = ax.get_ylim()
        ceiling = high - 0.01 * (high - low)
        for p in ax.patches:
            if isinstance(p, Rectangle) and p.get_height():
                top = p.get_y() + p.get_height()
                assert low - 1e-9 <= min(p.get_y(), top) and max(p.get_y(), top) <= ceiling, (top, high)
        for c in ax.collections:
            for seg in getattr(c, "get_segments", list)():
                assert np.all(np.asarray(seg)[:, 1] <= ceiling), (seg, high)


def bar_colours(fig) -> dict[str, str]:
    """label -> the face colour of its bars, over every bar container of the figure (one colour per label)."""
    colours: dict[str, set] = {}
    for ax in fig.axes:
        for container in ax.containers:
            if isinstance(container, BarContainer) and not container.get_label().startswith("_"):
                colours.setdefault(container.get_label(), set()).update(
                    to_hex(p.get_facecolor()) for p in container.patches)
    assert all(len(c) == 1 for c in colours.values()), colours
    return {k: v.pop() for k, v in colours.items()}


# --- a tiny eval folder in the stored format ---------------------------------------------------------------------

def _cell(method: str, fold: dict, seed: int, key: str, error_rate: float, rng) -> dict:
    runs = {}
    for run_id in fold["test"]:
        true = np.repeat(np.arange(len(STATES)), 8)
        wrong = rng.random(len(true)) < error_rate
        pred = np.where(wrong, (true + rng.integers(1, len(STATES), len(true))) % len(STATES), true)
        conf = np.round(rng.uniform(0.4, 1.0, len(true)), 5)
        log_p = np.where(pred == true, np.log(conf), np.log((1 - conf) / (len(STATES) - 1) + 1e-12))
        runs[run_id] = {"true": true.tolist(), "pred": pred.tolist(), "log_p_true": np.round(log_p, 5).tolist(),
                        "conf": conf.tolist(), "t_s": np.round(np.arange(len(true)) * 0.1, 4).tolist(),
                        "task": run_id.split("-")[0]}
    return {"key": key, "method": method, "fold": fold["fold"], "task": fold.get("task"), "seed": seed,
            "fit_s": 0.5, "predict_s": 0.1, "runs": runs}


def make_eval_folder(folder: Path, protocol: str = "kfold", methods=METHODS, dataset_name: str = "synthetic") -> Path:
    """``folder`` as ``nistbench eval`` leaves it before its report: config.json, splits.json and one cell per
    method x fold (seed 0), each under its planned key."""
    rng = np.random.default_rng(SEED)
    print(f"synthetic cells: seed {SEED}")
    runs = [f"{t}-{k:03d}" for t in TASKS for k in range(6)]
    if protocol == "kfold":
        parts = [runs[k::3] for k in range(3)]
        folds = [{"fold": f, "test": parts[f], "val": parts[(f + 1) % 3], "train": parts[(f + 2) % 3]}
                 for f in range(3)]
    else:
        folds = [{"fold": f, "task": t, "test": [r for r in runs if r.startswith(t)][f::2],
                  "val": [], "train": [r for r in runs if not r.startswith(t)]} for t in TASKS for f in range(2)]
    keys = {m: f"key-{protocol}-{m}" for m in methods}
    config = {"format": "nistbench-eval/1", "nistbench": "test", "dataset": f"data/{dataset_name}",
              "protocol": protocol, "methods": list(methods), "labels": "truth", "labels_root": "labels",
              "splits": None, "backbone": "test-backbone", "views": 1, "seed": 0, "seeds": 1, "train_runs": None,
              "params": {}, "dataset_name": dataset_name, "splits_file": "splits.json",
              "backbone_fingerprint": "0000", "runs": {r: "c" for r in runs}, "labels_digest": "0",
              "parameters": {m: {} for m in methods}, "missing_training_states": {}, "keys": keys}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps(config, indent=1))
    (folder / "splits.json").write_text(json.dumps({"protocol": protocol, "folds": folds}, indent=1))
    errors = {"Pred": 0.1, "State": 0.25, "Manual": 0.4}
    for fold in folds:
        for m in methods:
            write_cell(folder / "cells" / f"{cell_name(m, fold, 0)}.json.gz",
                       _cell(m, fold, 0, cell_key(keys[m], fold, 0), errors.get(m, 0.3), rng))
    return folder


def write_eval_report(folder: Path) -> dict:
    """The report of a folder made by ``make_eval_folder``, as ``evaluate`` calls it."""
    config = json.loads((folder / "config.json").read_text())
    folds = json.loads((folder / "splits.json").read_text())["folds"]
    return bench_report.write_report(folder, {**config, "folds": folds}, sorted((folder / "cells").glob("*.json.gz")))


# --- tiny closed-loop trials in the stored format ----------------------------------------------------------------

def make_trials(methods=("Pred", "State", "Manual", "Oracle"), tasks=("dsub", "usb", "rj45"), n: int = 6,
                outcomes=FAILURES[:4], seed: int = SEED, rates: dict | None = None) -> pd.DataFrame:
    """trials.csv rows: each method succeeds with its rate (``rates``; Manual never: it fails every trial), a
    failure gets one of ``outcomes``."""
    rng = np.random.default_rng(seed)
    print(f"synthetic trials: seed {seed}")
    rate = rates or {"Pred": 0.8, "State": 0.5, "Oracle": 0.95}
    rows = []
    for ti, t in enumerate(tasks):
        for m in methods:
            for k in range(n):
                ok = bool(rng.random() < rate.get(m, 0.0))
                rows.append({"run_id": f"{t}-{m.lower()}-{k:02d}", "task": t, "method": m, "trial": k,
                             "seed": 700000 + 1000 * ti + k, "success": ok,
                             "outcome": "success" if ok else str(outcomes[rng.integers(len(outcomes))]),
                             "time_s": round(float(rng.uniform(5, 60)), 3), "resets": 0, "switches": 4,
                             "hole_x_m": float(rng.uniform(-2e-3, 2e-3)), "hole_y_m": 0.0, "hole_z_m": 0.0,
                             "wall_s": 1.0})
    return pd.DataFrame(rows)


def online_settings(methods, tasks, n: int) -> SimpleNamespace:
    return SimpleNamespace(dataset="data/synthetic", tasks=list(tasks), trials=n, methods=list(methods),
                           labels="truth", seed=700000, time_limit_s=60.0)


# --- eval figures --------------------------------------------------------------------------------------------------

def test_eval_figures_are_labelled_with_legends_clear_of_the_bars(tmp_path, figures):
    folder = make_eval_folder(tmp_path / "synthetic" / "kfold")
    write_eval_report(folder)
    scores = _find(figures, "kfold/scores.png")
    for fig in (scores, _find(figures, "reliability.png")):
        check_labelled(fig)
        check_legends_clear(fig)
        check_bars_within(fig)
    # the legend says what the error bars are: the std over folds of the fold scores
    (legend,) = _legends(scores)
    texts = [t.get_text() for t in legend.get_texts()]
    assert any("± 1 std over the 3 folds" in t and "mean over its seeds" in t for t in texts), texts
    # the error bars drawn are that std: one bar per method and metric, from mean - std to mean + std
    summary = pd.read_csv(folder / "summary.csv")
    (ax,) = _data_axes(scores)
    spans = sorted((round(s[0][1], 9), round(s[1][1], 9)) for c in ax.collections for s in c.get_segments())
    expected = sorted((round(r[f"{m}_mean"] - r[f"{m}_std"], 9), round(r[f"{m}_mean"] + r[f"{m}_std"], 9))
                      for _, r in summary.iterrows() for m in ("accuracy", "mean_f1"))
    np.testing.assert_allclose(spans, expected, atol=1e-9)


def test_every_confusion_matrix_has_a_colour_bar_and_named_axes(tmp_path, figures):
    folder = make_eval_folder(tmp_path / "synthetic" / "kfold")
    write_eval_report(folder)
    for m in METHODS:
        fig = _find(figures, f"confusion/{m}.png")
        (ax,) = _data_axes(fig)
        bars = [a for a in fig.axes if hasattr(a, "_colorbar")]
        assert len(bars) == 1 and bars[0]._colorbar.mappable is ax.images[0]
        assert ax.images[0].get_clim() == (0, 1)
        assert "row" in bars[0]._colorbar.ax.get_ylabel()
        assert ax.get_ylabel() == "true state" and ax.get_xlabel() == "estimated state"
        # the image is each row of the stored counts divided by its sum
        counts = pd.read_csv(folder / "confusion" / f"{m}.csv", index_col=0).to_numpy(float)
        np.testing.assert_allclose(ax.images[0].get_array(), counts / counts.sum(axis=1, keepdims=True))


def test_summary_png_for_any_out_and_beside_the_protocol_folders(tmp_path, figures):
    # an --out of any name: summary.png inside it, its protocol alone
    elsewhere = make_eval_folder(tmp_path / "my-run")
    write_eval_report(elsewhere)
    assert (elsewhere / "summary.png").exists() and not (tmp_path / "summary.png").exists()
    assert len(_data_axes(_find(figures, "my-run/summary.png"))) == 1
    # the default / published layout <dataset>/<protocol>: ../summary.png with every protocol there
    root = tmp_path / "results" / "synthetic"
    write_eval_report(make_eval_folder(root / "kfold"))
    write_eval_report(make_eval_folder(root / "loto", "loto"))
    fig = _find(figures, "synthetic/summary.png")
    assert [ax.get_title() for ax in _data_axes(fig)] == [bench_report.PROTOCOL_TITLES[p] for p in ("kfold", "loto")]
    assert not (root / "kfold" / "summary.png").exists() and not (root / "loto" / "summary.png").exists()
    check_labelled(fig)
    check_legends_clear(fig)
    check_bars_within(fig)
    # a sibling of another dataset is not put beside it
    other = tmp_path / "mixed"
    write_eval_report(make_eval_folder(other / "loto", "loto", dataset_name="another"))
    write_eval_report(make_eval_folder(other / "kfold"))
    assert len(_data_axes(_find(figures, "mixed/summary.png"))) == 1


# --- closed-loop figures -------------------------------------------------------------------------------------------

def test_success_whiskers_are_wilson_intervals_on_every_bar_and_explained(tmp_path, figures):
    methods, tasks, n = ("Pred", "State", "Manual", "Oracle"), ("dsub", "usb", "rj45"), 6
    result = online_report.write(tmp_path, make_trials(methods, tasks, n), online_settings(methods, tasks, n), [])
    fig = _find(figures, "success.png")
    check_labelled(fig)
    check_legends_clear(fig)
    check_bars_within(fig)
    (ax,) = _data_axes(fig)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("95% Wilson interval" in t and "pooled" in t for t in texts), texts
    # one whisker per bar, the mean's included; each spans the Wilson interval computed here from the counts
    whiskers = sorted((round(s[0][1], 9), round(s[1][1], 9)) for c in ax.collections if c.get_segments()
                      for s in c.get_segments() if s[0][0] == s[1][0])
    summ = result["summary"]
    expected = sorted((round(lo, 9), round(hi, 9)) for lo, hi in
                      (_wilson_by_hand(r.successes, r.trials) for r in summ.itertuples()))
    assert len(whiskers) == len(methods) * (len(tasks) + 1)
    np.testing.assert_allclose(whiskers, expected, atol=1e-9)


def _wilson_by_hand(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval written out from its textbook form: (p + z²/2n ± z √(p(1-p)/n + z²/4n²)) /
    (1 + z²/n)."""
    p = k / n
    centre, spread, scale = p + z * z / (2 * n), z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5, 1 + z * z / n
    return (centre - spread) / scale, (centre + spread) / scale


def test_no_whisker_on_the_mean_when_tasks_have_unequal_trials_and_the_legend_says_so(tmp_path, figures):
    methods, tasks = ("Pred", "Manual"), ("dsub", "usb")
    trials = make_trials(methods, tasks, 6)
    trials = trials[~((trials.task == "usb") & (trials.trial >= 4))]  # usb: 4 trials, dsub: 6
    online_report.write(tmp_path, trials, online_settings(methods, tasks, 6), [])
    (ax,) = _data_axes(_find(figures, "success.png"))
    n_whiskers = sum(len(c.get_segments()) for c in ax.collections if c.get_segments() and
                     all(s[0][0] == s[1][0] for s in c.get_segments()))
    assert n_whiskers == len(methods) * len(tasks)
    assert any("unequal trials" in t.get_text() for t in ax.get_legend().get_texts())


def test_failures_legend_clear_tallest_stack_inside_and_category_colours_fixed(tmp_path, figures):
    methods, tasks, n = ("Pred", "State", "Manual", "Oracle"), ("dsub", "usb", "rj45"), 6
    # every method fails most trials: no room is left for a legend among the stacks
    online_report.write(tmp_path / "a", make_trials(methods, tasks, n, outcomes=FAILURES[:4],
                                                    rates={"Pred": 0.1, "State": 0.05, "Oracle": 0.15}),
                        online_settings(methods, tasks, n), [])
    first = _find(figures, "a/failures.png")
    check_labelled(first)
    check_legends_clear(first)
    check_bars_within(first)
    (ax,) = _data_axes(first)
    stacks = pd.read_csv(tmp_path / "a" / "failures.csv").groupby("method")["count"].sum()
    assert stacks.max() == n * len(tasks)  # Manual fails every trial
    assert ax.get_ylim()[1] > stacks.max()
    # other categories, in another order of appearance, with another subset of methods in another order
    online_report.write(tmp_path / "b", make_trials(("Manual", "State"), ("usb",), 8,
                                                    outcomes=(FAILURES[3], FAILURES[1], FAILURES[6]), seed=1),
                        online_settings(("Manual", "State"), ("usb",), 8), [])
    a, b = bar_colours(first), bar_colours(_find(figures, "b/failures.png"))
    shared = set(a) & set(b)
    assert shared and all(a[c] == b[c] for c in shared), (a, b)
    assert len(set(a.values())) == len(a) and len(set(b.values())) == len(b)  # categories told apart
    # every category of the state machine has its own fixed colour
    assert set(FAILURES) <= set(online_report.FAILURE_COLOURS)
    assert len(set(online_report.FAILURE_COLOURS.values())) == len(online_report.FAILURE_COLOURS)


def test_a_category_outside_the_fixed_ones_keeps_its_colour():
    assert render.stable_colour("a new category", {}) == render.stable_colour("a new category", {"x": "#000000"})
    assert render.stable_colour("x", {"x": "#000000"}) == "#000000"


# --- one colour per method across figures ----------------------------------------------------------------------

def test_a_method_has_one_colour_in_every_figure_whatever_the_order(tmp_path, figures):
    tasks = ("usb",)
    online_report.write(tmp_path / "a", make_trials(("Pred", "State", "Manual"), tasks, 4),
                        online_settings(("Pred", "State", "Manual"), tasks, 4), [])
    online_report.write(tmp_path / "b", make_trials(("Manual", "Pred"), tasks, 4),
                        online_settings(("Manual", "Pred"), tasks, 4), [])
    success_a = bar_colours(_find(figures, "a/success.png"))
    success_b = bar_colours(_find(figures, "b/success.png"))
    assert success_a["Pred"] == success_b["Pred"] and success_a["Manual"] == success_b["Manual"]

    folder = make_eval_folder(tmp_path / "synthetic" / "kfold", methods=("Manual", "State", "Pred"))
    write_eval_report(folder)
    reliability = _find(figures, "reliability.png")
    edge = {ax.get_title().split(":")[0]: to_hex(ax.patches[0].get_edgecolor()) for ax in _data_axes(reliability)}

    curve = _curve(("State", "Pred-MF", "Pred", "Manual"))
    config = efficiency.EvalConfig(dataset=str(tmp_path / "synthetic"), protocol="kfold", methods=("Pred",))
    efficiency._plot(tmp_path / "efficiency" / "kfold.png", curve, config)
    fig = _find(figures, "efficiency/kfold.png")
    lines = {}
    for ax in _data_axes(fig):
        for container in ax.containers:
            lines.setdefault(container.get_label(), set()).add(to_hex(container.lines[0].get_color()))
    for m in ("Pred", "State", "Manual"):
        assert lines[m] == {success_a[m]} == {edge[m]} == {to_hex(render.method_colour(m))}, m


def _curve(methods) -> pd.DataFrame:
    rng = np.random.default_rng(SEED)
    rows = []
    for m in methods:
        for n in (1, 2, 4, 8, 11.2):
            rows.append({"method": m, "train_runs": n, "train_runs_per_task": n,
                         **{f"{k}_mean": float(rng.uniform(0.5, 0.95)) for k in ("accuracy", "mean_f1")},
                         **{f"{k}_std": float(rng.uniform(0.01, 0.1)) for k in ("accuracy", "mean_f1")}})
    return pd.DataFrame(rows)


def test_efficiency_curve_labelled_with_its_legend_beside_the_lines(tmp_path, figures):
    config = efficiency.EvalConfig(dataset=str(tmp_path / "synthetic"), protocol="kfold", methods=("Pred",))
    efficiency._plot(tmp_path / "kfold.png", _curve(("Pred", "State", "Filter", "Pred-MF", "State-MF")), config)
    fig = _find(figures, "kfold.png")
    check_labelled(fig)
    check_legends_clear(fig)
    check_bars_within(fig)
    assert (tmp_path / "kfold.png").read_bytes()[:4] == b"\x89PNG"


# --- re-rendering a folder -----------------------------------------------------------------------------------------

def _outputs(folder: Path, keep: set[str]) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.relative_to(folder).parts[0] not in keep}


EVAL_INPUTS = {"config.json", "splits.json", "cells"}


def test_eval_rerender_writes_back_the_same_tables_and_plots(tmp_path):
    folder = make_eval_folder(tmp_path / "run")
    write_eval_report(folder)  # what evaluate writes
    written = _outputs(folder, EVAL_INPUTS)
    assert {"summary.csv", "summary.md", "results.csv", "paired.csv", "scores.png", "confusion/Pred.csv",
            "summary.png"} <= set(written)
    for name in written:
        (folder / name).unlink()
    result = bench_report.rerender(folder)
    assert _outputs(folder, EVAL_INPUTS) == written
    assert list(result["summary"]["method"]) == list(METHODS)


def test_eval_rerender_refuses_unfinished_and_foreign_folders(tmp_path):
    folder = make_eval_folder(tmp_path / "run")
    cell = next((folder / "cells").glob("State__*"))
    cell.unlink()
    with pytest.raises(EvalError, match=r"1 of 9 cells are missing") as err:
        bench_report.rerender(folder)
    assert err.value.path == folder
    # a cell of another fold under this fold's name
    shutil.copy2(next((folder / "cells").glob("State__fold01*")), cell)
    with pytest.raises(EvalError, match=f"cells/{cell.name} holds another method, seed or test runs"):
        bench_report.rerender(folder)
    with pytest.raises(EvalError, match="no config.json"):
        bench_report.rerender(tmp_path / "nothing")
    online = tmp_path / "online"
    online.mkdir()
    (online / "config.json").write_text(json.dumps({"format": ONLINE_FORMAT}))
    with pytest.raises(EvalError, match="online.report.rerender"):
        bench_report.rerender(online)
    with pytest.raises(NistbenchError, match="bench.report.rerender"):
        online_report.rerender(folder)


def test_eval_rerender_keeps_the_keys_the_folder_was_written_with(tmp_path):
    """Keys from another version's key formula (as in a published folder) do not stop a re-render."""
    folder = make_eval_folder(tmp_path / "run")
    config = json.loads((folder / "config.json").read_text())
    config["keys"] = {m: "from-another-version" for m in config["keys"]}
    (folder / "config.json").write_text(json.dumps(config))
    assert len(bench_report.rerender(folder)["summary"]) == len(METHODS)


ONLINE_INPUTS = {"config.json", "trials.csv", "decisions.csv", "models.json"}


def test_online_rerender_writes_back_the_same_tables_and_plots(tmp_path):
    methods, tasks, n = ("Pred", "State", "Manual"), ("dsub", "usb"), 5
    settings = online_settings(methods, tasks, n)
    trials = make_trials(methods, tasks, n)
    decisions = pd.DataFrame([{"run_id": r, "task": r.split("-")[0], "method": m, "t_s": 0.1 * k, "source": "",
                               "target": "Search", "reason": "estimate ALIGNED" if k else "start",
                               "truth": "ALIGNED" if k % 2 else None}
                              for r, m in zip(trials.run_id, trials.method) for k in range(3)])
    models = [{"task": "usb", "method": "Pred", "val_mean_f1_pretrained": 0.7, "val_mean_f1_finetuned": 0.81234567,
               "fit_s": 1.5, "finetune_s": 0.25}]
    (tmp_path / "config.json").write_text(json.dumps({"format": ONLINE_FORMAT, **vars(settings), "key": "k"}))
    online_report.write(tmp_path, trials, settings, models, decisions)
    written = _outputs(tmp_path, {"config.json"})
    assert {"summary.csv", "summary.md", "failures.csv", "paired.csv", "success.png", "failures.png"} <= set(written)
    for name in set(written) - ONLINE_INPUTS:
        (tmp_path / name).unlink()
    online_report.rerender(tmp_path)
    assert _outputs(tmp_path, {"config.json"}) == written


def test_online_rerender_names_a_missing_table(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"format": ONLINE_FORMAT, **vars(online_settings(
        ("Pred",), ("usb",), 2))}))
    with pytest.raises(online_report.ReportError, match="no trials.csv") as err:
        online_report.rerender(tmp_path)
    assert err.value.path == tmp_path


def test_a_copied_eval_folder_rerenders_identically(tmp_path):
    folder = make_eval_folder(tmp_path / "a" / "kfold")
    write_eval_report(folder)
    copy = tmp_path / "b" / "kfold"
    copy.mkdir(parents=True)
    for name in EVAL_INPUTS:
        (shutil.copytree if (folder / name).is_dir() else shutil.copy2)(folder / name, copy / name)
    bench_report.rerender(copy)
    assert _outputs(copy, EVAL_INPUTS) == _outputs(folder, EVAL_INPUTS)
    assert (tmp_path / "b" / "summary.png").read_bytes() == (tmp_path / "a" / "summary.png").read_bytes()
