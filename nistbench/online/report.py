"""Tables and plots of the closed-loop experiment, from its trials table.

* ``trials.csv``: one row per trial (task, method, model seed, trial, seed, success, outcome, time to the end,
  resets, the hole displacement, wall time);
* ``summary.csv``: per method and task (and ``mean`` over tasks): successes, trials (pooled over a method's model
  seeds), success rate with its 95% Wilson interval, mean time to success; on the ``mean`` row the number of model
  seeds and the std over them of the mean success;
* ``failures.csv``: per method, task and failure category, the count;
* ``decisions.csv``: every switch of every trial (time, from, to, why) with the ground truth at it;
* ``paired.csv``: every pair of methods on the same trials (seeds): trials only the one succeeded on, only the
  other, both, neither, and the exact two-sided sign test of the discordant pairs;
* ``summary.md`` (all of it for people), ``success.png`` (the paper's bar plot, whiskers the 95% Wilson
  intervals) and ``failures.png`` (failed trials stacked by category, a fixed colour per category).

``rerender(folder)`` writes them again from the files a results folder keeps.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.atomic import write_atomic
from nistbench.bench.render import markdown_table, save_figure
from nistbench.errors import NistbenchError
from nistbench.online.state_machine import FAILURES

# What the paper reports for its real-robot experiment (Migimatsu et al., ICRA 2022): a secondhand quote of it,
# not checked here against the paper's tables.
PAPER = {"Pred mean success rate": 0.72, "note": "Pred is the only method above Manual on every task"}
# One colour per failure category in every figure, whichever categories a run has (``FAILURES`` and the
# open-loop policy's "fell (no retry)").
FAILURE_COLOURS = {"time-out while searching": "#1f77b4", "missed ALIGNED": "#ff7f0e", "repeated falls": "#d62728",
                   "false insert": "#9467bd", "missed FALLEN": "#8c564b", "time-out while inserting": "#17becf",
                   "time-out before contact": "#bcbd22", "dropped from the gripper": "#e377c2",
                   "fell (no retry)": "#7f7f7f"}


class ReportError(NistbenchError):
    """A folder's closed-loop tables and plots cannot be written again from what it keeps."""


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95% Wilson score interval of a success rate."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(centre - half), float(centre + half)


def summarize(trials: pd.DataFrame, methods: list[str], tasks: list[str]) -> pd.DataFrame:
    """Per method and task (and ``mean``): successes and trials pooled over the method's model seeds, the rate,
    its 95% Wilson interval (over the pooled trials; with several model seeds they share trial seeds, so the
    interval is narrower than independent trials would give), the mean time to success; and in the ``mean``
    row the number of model seeds and the std over them of the mean success over tasks (NaN with one seed)."""
    trials = trials if "model_seed" in trials.columns else trials.assign(model_seed=0)
    rows = []
    for m in methods:
        per_task = []
        mine = trials[trials["method"] == m]
        for t in [*tasks, "mean"]:
            g = mine[mine["task"] == t] if t != "mean" else mine
            n, k = len(g), int(g["success"].sum())
            low, high = wilson(k, n)
            rate = float(np.mean(per_task)) if t == "mean" and per_task else (k / n if n else float("nan"))
            if t != "mean":
                per_task.append(rate)
            times = g.loc[g["success"], "time_s"]
            row = {"method": m, "task": t, "successes": k, "trials": n, "success_rate": rate,
                   "ci_low": low, "ci_high": high,
                   "mean_time_to_success_s": float(times.mean()) if len(times) else float("nan")}
            if t == "mean":
                by_seed = mine.groupby(["model_seed", "task"])["success"].mean().groupby("model_seed").mean()
                row.update(model_seeds=len(by_seed), seed_std=float(by_seed.std(ddof=1)) if len(by_seed) > 1
                           else float("nan"))
            rows.append(row)
    return pd.DataFrame(rows)


def failures(trials: pd.DataFrame) -> pd.DataFrame:
    failed = trials[~trials["success"]]
    if failed.empty:
        return pd.DataFrame(columns=["method", "task", "outcome", "count"])
    return failed.groupby(["method", "task", "outcome"]).size().rename("count").reset_index()


def paired(trials: pd.DataFrame, methods: list[str]) -> pd.DataFrame:
    """Every pair of methods on the same trials: trial k of a task has one seed whatever the method, so the two
    methods' outcomes on it are a pair. Per pair of methods a, b (a before b in ``methods``): the paired trials,
    those only a succeeded on, only b, both, neither, and the exact two-sided sign test of the discordant pairs
    (under H0 each discordant pair favours a with probability 1/2). A method with several model seeds scores a
    trial by the share of its seeds that succeeded on it: "only a" is then a trial a scored higher on, "both"
    and "neither" one every seed of both succeeded or failed on (equal shares in between are ties, in none)."""
    from itertools import combinations

    from scipy.stats import binomtest

    # a method's outcome on a trial: its success, or with several model seeds the share of them that succeeded
    score = {m: trials[trials["method"] == m].groupby(["task", "seed"])["success"].mean() for m in methods}
    rows = []
    for a, b in combinations(methods, 2):
        both = pd.concat([score[a].rename("a"), score[b].rename("b")], axis=1, join="inner")
        only_a, only_b = int((both.a > both.b).sum()), int((both.a < both.b).sum())
        n = only_a + only_b
        rows.append({"method": a, "versus": b, "pairs": len(both), "only_method": only_a, "only_versus": only_b,
                     "both": int(((both.a == 1) & (both.b == 1)).sum()),
                     "neither": int(((both.a == 0) & (both.b == 0)).sum()),
                     "sign_test_p": float(binomtest(only_a, n).pvalue) if n else 1.0})
    columns = ["method", "versus", "pairs", "only_method", "only_versus", "both", "neither", "sign_test_p"]
    return pd.DataFrame(rows, columns=columns)


def switch_table(decisions: pd.DataFrame, methods: list[str]) -> pd.DataFrame:
    """(method, estimate acted on) x ground-truth state: how often each switch on the estimate was right."""
    acted = decisions[decisions["reason"].str.startswith("estimate ")] if len(decisions) else decisions
    if acted.empty:
        return pd.DataFrame()
    acted = acted.assign(estimate=acted["reason"].str.split().str[1])
    table = acted.pivot_table(index=["method", "estimate"], columns="truth", values="t_s", aggfunc="count",
                              fill_value=0)
    order = [m for m in methods if m in table.index.get_level_values(0)]
    return table.reindex(order, level=0).reset_index()


def write(out: Path, trials: pd.DataFrame, config, models: list[dict], decisions: pd.DataFrame | None = None) -> dict:
    methods, tasks = list(config.methods), list(config.tasks)
    trials = trials.drop(columns=["key"], errors="ignore")
    decisions = decisions if decisions is not None else pd.DataFrame(columns=["method", "reason", "truth", "t_s"])
    summ = summarize(trials, methods, tasks)
    fails = failures(trials)
    pairs = paired(trials, methods)
    switches = switch_table(decisions, methods)
    write_atomic(out / "decisions.csv", decisions.to_csv(index=False))
    write_atomic(out / "trials.csv", trials.to_csv(index=False))
    write_atomic(out / "summary.csv", summ.to_csv(index=False))
    write_atomic(out / "failures.csv", fails.to_csv(index=False))
    write_atomic(out / "paired.csv", pairs.to_csv(index=False))
    write_atomic(out / "models.json", json.dumps(models, indent=2))
    write_atomic(out / "summary.md", markdown(summ, fails, pairs, models, config, switches))
    _plots(out, summ, fails, methods, tasks, config)
    return {"summary": summ, "failures": fails, "paired": pairs}


def success_table(summ: pd.DataFrame, tasks: list[str]) -> pd.DataFrame:
    """Methods x (tasks, mean): 'k/n (rate)'."""
    wide = {}
    for m, g in summ.groupby("method", sort=False):
        g = g.set_index("task")
        wide[m] = {t: f"{g.at[t, 'successes']}/{g.at[t, 'trials']} ({g.at[t, 'success_rate']:.2f})"
                   for t in tasks}
        wide[m]["mean"] = f"{g.at['mean', 'success_rate']:.2f}"
        if "model_seeds" in g.columns and summ["model_seeds"].max() > 1:
            std = g.at["mean", "seed_std"]
            wide[m]["model seeds"] = f"{int(g.at['mean', 'model_seeds'])}"
            wide[m]["mean: std over model seeds"] = f"{std:.2f}" if np.isfinite(std) else "-"
        time_s = g.at["mean", "mean_time_to_success_s"]  # over every successful trial
        wide[m]["mean time to success (s)"] = f"{time_s:.1f}" if np.isfinite(time_s) else "-"
    return pd.DataFrame(wide).T.reset_index(names="method")


def markdown(summ, fails, pairs, models, config, switches=None) -> str:
    tasks = list(config.tasks)
    lines = [f"# Closed-loop insertion: {', '.join(tasks)}", "",
             f"{config.trials} trials per task and method, the hole displaced up to ±2 mm on every axis, the same "
             f"seeds (trial k of a task: seed {config.seed} + 1000·task index + k) for every method; the trial "
             f"fails past {config.time_limit_s:.0f} s. Simulated (MuJoCo), trained on `{config.dataset}` "
             f"(labels `{config.labels}`). Success: the state machine stopped on FULLYINSERTED and the part is "
             f"fully inserted. Rates are successes / trials; the mean is over tasks."
             + (f" Each learned method trained with {seeds} model seeds (random_state {config.seed} + 0..{seeds - 1}),"
                f" each driving the same trials: its successes and trials are pooled over them, and the Wilson "
                f"intervals of `summary.csv` treat the pooled trials as independent, which trials sharing a seed "
                f"are not." if (seeds := getattr(config, "model_seeds", 1)) > 1 else ""), "",
             "## Success", "", markdown_table(success_table(summ, tasks), ".2f"),
             f"The paper (real robot): Pred {PAPER['Pred mean success rate']:.2f} mean; {PAPER['note']}.", ""]
    if not fails.empty:
        wide = fails.pivot_table(index="method", columns="outcome", values="count", aggfunc="sum", fill_value=0)
        order = [c for c in FAILURES if c in wide.columns] + [c for c in wide.columns if c not in FAILURES]
        lines += ["## Failures (all tasks)", "", markdown_table(wide[order].reset_index(), "d"), ""]
    if switches is not None and not switches.empty:
        lines += ["## Switches on the estimate, against the ground truth", "",
                  "Every switch the state machine made on an estimate (held 2 frames), by the estimate it acted on "
                  "and the true state at that frame: the diagonal is right, the rest is what misled it.", "",
                  markdown_table(switches, "d"), ""]
    if not pairs.empty:
        lines += ["## Paired comparisons (the same trials)", "",
                  "Every pair of methods on the same trials (trial k of a task has one seed, so one hole "
                  "displacement, friction and noise, whatever the method): the trials only the method succeeded "
                  "on, only the one it is compared with, both, neither, and the exact two-sided sign test of the "
                  "discordant trials. A method with several model seeds scores a trial by the share of its seeds "
                  "that succeeded on it: \"only\" is then the higher share, \"both\" and \"neither\" every seed "
                  "succeeding or failing (equal shares in between are ties, counted in none).", "",
                  markdown_table(pairs.rename(columns={"only_method": "only method", "only_versus": "only versus",
                                                       "sign_test_p": "sign test p"}), ".3f"), ""]
    if models:
        seeded = any(m.get("model_seed", 0) for m in models)
        table = pd.DataFrame([{"task": m["task"], "method": m["method"],
                               **({"model seed": m.get("model_seed", 0)} if seeded else {}),
                               "val mean F1 trained": m["val_mean_f1_pretrained"],
                               "val mean F1 fine-tuned": m["val_mean_f1_finetuned"],
                               "fit s": m["fit_s"], "fine-tune s": m["finetune_s"]} for m in models])
        lines += ["## Models", "", "Trained on the other tasks' runs, fine-tuned on the task's (0.75 / 0.25). Mean "
                  "F1 on the task's validation runs, before and after fine-tuning (optimistic: those runs chose "
                  "the epoch and fitted Pred's observation models).", "", markdown_table(table, ".3f"), ""]
    return "\n".join(lines)


# The settings ``write`` reads from the configuration (``OnlineConfig``'s fields as ``config.json`` stores them).
STORED_SETTINGS = ("dataset", "tasks", "trials", "methods", "labels", "seed", "time_limit_s")


def rerender(folder: str | Path) -> dict:
    """Re-write a closed-loop results folder's tables and plots from what the folder keeps, as ``nistbench
    online`` writes them (``write``): its configuration (``config.json``), the trials (``trials.csv``), their
    switches (``decisions.csv``) and the models' training record (``models.json``). Nothing is trained or
    simulated and no dataset is read: the published folders keep these files (not the recordings, models or
    per-trial files), and so re-render in a clone. Holds the folder's lock, like ``online``.

    Returns ``write``'s tables (``summary``, ``failures``, ``paired``). Raises :class:`ReportError` (one line,
    carrying the folder) for a folder that is not a closed-loop results folder (an eval one is re-rendered by
    ``nistbench.bench.report.rerender``) or that lacks one of those files."""
    from types import SimpleNamespace

    from nistbench.lock import folder_lock
    from nistbench.online.plan import FORMAT

    folder = Path(folder)
    with folder_lock(folder):
        config = _stored(folder, "config.json", json.loads)
        if config.get("format") != FORMAT:
            other = " (an eval results folder: nistbench.bench.report.rerender)" \
                if str(config.get("format", "")).startswith("nistbench-eval/") else ""
            raise ReportError(f"config.json is not a closed-loop configuration{other}", path=folder)
        missing = [k for k in STORED_SETTINGS if k not in config]
        if missing:
            raise ReportError(f"config.json lacks {', '.join(missing)}", path=folder)
        settings = SimpleNamespace(**{k: config[k] for k in STORED_SETTINGS},
                                   model_seeds=config.get("model_seeds", 1))  # folders before model seeds: 1
        trials = _stored(folder, "trials.csv", _read_table)
        decisions = _stored(folder, "decisions.csv", _read_table)
        models = _stored(folder, "models.json", json.loads)
        return write(folder, trials, settings, models, decisions)


def _read_table(text: str) -> pd.DataFrame:
    """A table ``write`` wrote, read back as it was: floats to the last digit, only empty fields missing."""
    import io

    return pd.read_csv(io.StringIO(text), keep_default_na=False, na_values=[""])


def _stored(folder: Path, name: str, parse):
    try:
        return parse((folder / name).read_text())
    except FileNotFoundError:
        raise ReportError(f"no {name}: not a closed-loop results folder (or an unfinished one: `nistbench "
                          f"online` with its settings finishes it)", path=folder) from None
    except (OSError, ValueError) as exc:
        raise ReportError(f"cannot read {name}: {exc}", path=folder) from None


def _plots(out: Path, summ: pd.DataFrame, fails: pd.DataFrame, methods, tasks, config) -> None:
    seeds = getattr(config, "model_seeds", 1)
    save_figure(success_figure(summ, list(methods), list(tasks), config.trials, model_seeds=seeds),
                out / "success.png")
    totals = sorted(set(summ[summ["task"] == "mean"]["trials"].astype(int)))
    save_figure(failures_figure(fails, list(methods), " or ".join(map(str, totals))), out / "failures.png")


def success_figure(summ: pd.DataFrame, methods: list[str], tasks: list[str], trials: int, *, model_seeds: int = 1):
    """Success rate per task and method (``summarize``), and the mean over tasks, with each rate's 95% Wilson
    interval as a whisker; the mean's whisker is the Wilson interval of the method's trials pooled over tasks,
    drawn when the tasks have the same number of trials (then the mean over tasks is the pooled rate). With
    ``model_seeds`` above 1 a learned method's rates pool its seeds' trials, as ``summarize`` does."""
    from matplotlib.lines import Line2D

    from nistbench.bench.render import method_colour, new_figure

    groups = [*tasks, "mean"]
    fig, ax = new_figure(3.6 + 1.5 * len(groups), 3.6)
    width = 0.8 / len(methods)
    x = np.arange(len(groups))
    # equal trials per task: the mean over tasks is the pooled rate, whose Wilson interval ``summarize`` gives
    pooled_mean = bool(summ[summ["task"] != "mean"].groupby("method")["trials"].nunique().le(1).all())
    whiskered = np.array([True] * len(tasks) + [pooled_mean])
    for i, m in enumerate(methods):
        g = summ[summ["method"] == m].set_index("task").loc[groups]
        pos = x + (i - (len(methods) - 1) / 2) * width
        rate = g["success_rate"].to_numpy(float)
        low, high = g["ci_low"].to_numpy(float), g["ci_high"].to_numpy(float)
        err = np.array([np.clip(rate - low, 0, None), np.clip(high - rate, 0, None)])
        ax.bar(pos, rate, width, color=method_colour(m), label=m)
        ax.errorbar(pos[whiskered], rate[whiskered], yerr=err[:, whiskered], fmt="none", ecolor="black",
                    elinewidth=0.8, capsize=2)
    handles, _ = ax.get_legend_handles_labels()
    if "Pred" in methods:
        handles.append(ax.hlines(PAPER["Pred mean success rate"], x[-1] - 0.45, x[-1] + 0.45, colors="black",
                                 linestyles="--", label="paper: Pred mean (real robot)"))
    mean = "mean: all its trials pooled" if pooled_mean else "mean: none, the tasks have unequal trials"
    handles.append(Line2D([], [], color="black", marker="|", markersize=9, markeredgewidth=0.8, ls="none",
                          label=f"whisker: 95% Wilson interval\nof the success rate (a task:\nits {trials} trials"
                                + (f" x {model_seeds}\nmodel seeds for a learned\nmethod" if model_seeds > 1 else "")
                                + f"; {mean})"))
    ax.set_xticks(x, groups)
    ax.set_ylim(0, 1.04)
    ax.set_xlabel("task (mean: the mean over tasks)", fontsize=9)
    ax.set_ylabel("success rate (successes / trials)", fontsize=9)
    seeds = f", {model_seeds} model seeds" if model_seeds > 1 else ""
    ax.set_title(f"Closed-loop insertion, {trials} paired trials per task{seeds} (simulated)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=7,
              frameon=False)
    return fig


def failures_figure(fails: pd.DataFrame, methods: list[str], trials_per_method: int | str):
    """Failed trials per method, stacked by failure category (``failures``), each category in its colour
    (``FAILURE_COLOURS``) and in the order of ``FAILURES``; the legend right of the axes, the y axis above the
    tallest stack."""
    from matplotlib.ticker import MaxNLocator

    from nistbench.bench.render import new_figure, stable_colour

    fig, ax = new_figure(3.6 + 1.0 * len(methods), 3.4)
    present = set(fails["outcome"])
    categories = [c for c in FAILURES if c in present] + sorted(present - set(FAILURES))
    bottom = np.zeros(len(methods))
    for c in categories:
        counts = np.array([fails[(fails["method"] == m) & (fails["outcome"] == c)]["count"].sum() for m in methods],
                          float)
        ax.bar(methods, counts, bottom=bottom, label=c, color=stable_colour(c, FAILURE_COLOURS))
        bottom += counts
    ax.set_xticks(range(len(methods)), methods, rotation=30, ha="right", fontsize=8)
    ax.set_ylim(0, max(1.0, bottom.max(initial=0.0)) * 1.08)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("method", fontsize=9)
    ax.set_ylabel(f"failed trials (of {trials_per_method})", fontsize=9)
    ax.set_title("Failures by category, all tasks", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    if categories:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=7, frameon=False,
                  title="failure category", title_fontsize=7)
    else:
        ax.text(0.5, 0.5, "no failed trials", transform=ax.transAxes, ha="center", va="center", fontsize=9)
    return fig
