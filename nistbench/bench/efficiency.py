"""Data efficiency: accuracy and mean F1 against the number of training runs per task (the paper's second claim).

For each size n (runs per task) the benchmark of a protocol runs with every fold's training runs cut to n of
each task (``EvalConfig.train_runs``, ``evaluate.subsample_training``: nested subsets, validation and test runs
unchanged), into ``<results>/<protocol>-train<n>/``. The size ``all`` goes to ``<protocol>-trainall/``, which
starts from the protocol's own finished cells of the same seeds (their keys are the same, so they are kept, not
recomputed; the protocol's folder and its report stay as they are). The curve
(``OUT/<protocol>.csv``, ``.md`` and ``.png``) holds, per method and size, the mean and std over folds of the
fold scores (a fold's score is the mean over its seeds) and the pooled score with its bootstrap interval,
read from each size's ``summary.csv``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.atomic import write_atomic
from nistbench.bench.config import EvalConfig
from nistbench.bench.evaluate import EvalError, default_out, evaluate

CURVE_METHODS = ("Pred", "State", "Filter", "Pred-MF", "State-MF", "Pred-Image", "State-Image")
SIZES = (1, 2, 4, 8, None)  # None: every training run (the protocol's own results)
COLUMNS = ("accuracy_mean", "accuracy_std", "mean_f1_mean", "mean_f1_std", "accuracy_pooled", "accuracy_ci_low",
           "accuracy_ci_high", "mean_f1_pooled", "mean_f1_ci_low", "mean_f1_ci_high")


def parse_sizes(text: str) -> tuple[int | None, ...]:
    """``"1,2,4,8,all"`` -> (1, 2, 4, 8, None); one clear error for anything else."""
    sizes = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        if part == "all":
            sizes.append(None)
        elif part.isdigit() and int(part) >= 1:
            sizes.append(int(part))
        else:
            raise EvalError(f"training runs per task must be whole numbers of at least 1 or 'all', got {part!r}")
    if not sizes:
        raise EvalError("no training-run sizes given")
    return tuple(dict.fromkeys(sizes))


def efficiency(config: EvalConfig, sizes: tuple[int | None, ...] = SIZES, *, results: str | Path | None = None,
               out: str | Path | None = None, jobs: int = 1, progress: bool = False, log=None,
               engine=None) -> Path:
    """Run (or resume) the benchmark at each size, then write the curve; returns its folder
    (default ``<results>/efficiency``, ``results`` default ``results/<dataset>``)."""
    results = Path(results) if results is not None else default_out(config).parent
    out = Path(out) if out is not None else results / "efficiency"
    from nistbench.dataset import Dataset

    manifest = Dataset.open(config.dataset).manifest
    tasks = dict(zip(manifest["run_id"], manifest["task"]))
    rows = []
    for n in sizes:
        sized = replace(config, train_runs=n)
        folder = results / f"{config.protocol}-train{'all' if n is None else n}"
        if n is None:
            _reuse_cells(results / config.protocol / "cells", folder / "cells", sized)
        if log:
            log(f"{config.protocol}, {'every' if n is None else n} training run(s) per task -> {folder}")
        evaluate(sized, out=folder, jobs=jobs, progress=progress, log=log, engine=engine)
        summary = pd.read_csv(folder / "summary.csv")
        for r in summary.to_dict("records"):
            rows.append({"method": r["method"], "train_runs": "all" if n is None else n,
                         "train_runs_per_task": _runs_per_task(folder, tasks) if n is None else n,
                         **{c: r[c] for c in COLUMNS}})
    curve = pd.DataFrame(rows)
    write_atomic(out / f"{config.protocol}.csv", curve.to_csv(index=False))
    write_atomic(out / f"{config.protocol}.md", curve_markdown(curve, config))
    _plot(out / f"{config.protocol}.png", curve, config)
    return out


def _reuse_cells(source: Path, target: Path, config: EvalConfig) -> None:
    """Copy the protocol's finished cells of these methods and seeds (``evaluate`` keeps those whose key matches
    and recomputes the others)."""
    import shutil

    for m in config.methods:
        for seed in config.seed_values:
            for path in source.glob(f"{m}__fold*__seed{seed}.json.gz"):
                if not (target / path.name).exists():
                    target.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(path, target / path.name)


def _runs_per_task(folder: Path, tasks: dict[str, str]) -> float:
    """The mean number of training runs per task over the folds of a results folder (the size 'all')."""
    import json

    folds = json.loads((folder / "splits.json").read_text())["folds"]
    per = [len(f["train"]) / len({tasks[r] for r in f["train"]}) for f in folds]
    return round(sum(per) / len(per), 2)


def curve_markdown(curve: pd.DataFrame, config: EvalConfig) -> str:
    lines = [f"# {config.dataset_name}: data efficiency, {config.protocol}", "",
             "Training runs per task in each fold (validation and test runs unchanged); mean ± std over folds of "
             "the fold scores (each the mean over its seeds).", "",
             "| method | runs per task | accuracy | mean F1 |", "|---|---:|---|---|"]
    for r in curve.itertuples():
        lines.append(f"| {r.method} | {r.train_runs} | {r.accuracy_mean:.3f} ± {r.accuracy_std:.3f} | "
                     f"{r.mean_f1_mean:.3f} ± {r.mean_f1_std:.3f} |")
    return "\n".join(lines) + "\n"


def _plot(path: Path, curve: pd.DataFrame, config: EvalConfig) -> None:
    from nistbench.bench.render import save_figure

    save_figure(curve_figure(curve, f"{config.dataset_name}: data efficiency, {config.protocol}"), path)


def curve_figure(curve: pd.DataFrame, title: str):
    """Accuracy and mean F1 against the training runs per task (log 2 scale), one line per method in its colour
    (dashed: an ablation), mean ± 1 std over folds; the legend right of the panels."""
    from nistbench.bench.render import method_colour, new_figure

    fig, axes = new_figure(11, 4, 1, 2, sharex=True)
    for ax, metric, label in zip(axes, ("accuracy", "mean_f1"), ("accuracy", "mean F1")):
        for method, g in curve.groupby("method", sort=False):
            g = g.sort_values("train_runs_per_task")
            ax.errorbar(g["train_runs_per_task"], g[f"{metric}_mean"], yerr=g[f"{metric}_std"], marker="o",
                        ms=4, capsize=2, ls="--" if "-" in method else "-", color=method_colour(method),
                        label=method)
        ax.set_xscale("log", base=2)
        ax.set_xlabel("training runs per task")
        ax.set_ylabel(f"{label} (mean ± 1 std over folds)")
        ax.set_ylim(0, max(1.02, 1.03 * np.nanmax(curve[f"{metric}_mean"] + curve[f"{metric}_std"])))
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize=8, frameon=False, title="method",
               title_fontsize=8)
    fig.suptitle(title, fontsize=10)
    return fig
