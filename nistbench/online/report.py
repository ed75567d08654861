"""Tables and plots of the closed-loop experiment, from its trials table.

* ``trials.csv``: one row per trial (task, method, trial, seed, success, outcome, time to the end, resets, the
  hole displacement, wall time);
* ``summary.csv``: per method and task (and ``mean`` over tasks): successes, trials, success rate with its
  95% Wilson interval, mean time to success;
* ``failures.csv``: per method, task and failure category, the count;
* ``decisions.csv``: every switch of every trial (time, from, to, why) with the ground truth at it;
* ``paired.csv``: each method against Manual on the same seeds: trials only it succeeded on, trials only Manual
  succeeded on, and the exact two-sided sign test of those discordant pairs;
* ``summary.md`` (all of it for people), ``success.png`` (the paper's bar plot) and ``failures.png``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.atomic import write_atomic
from nistbench.bench.render import markdown_table, save_figure
from nistbench.online.state_machine import FAILURES

# What the paper reports for its real-robot experiment (Migimatsu et al., ICRA 2022): a secondhand quote of it,
# not checked here against the paper's tables.
PAPER = {"Pred mean success rate": 0.72, "note": "Pred is the only method above Manual on every task"}
COLORS = {"Pred": "#2ca02c", "State": "#1f77b4", "Filter": "#9467bd", "Manual": "#7f7f7f", "Oracle": "#d62728",
          "Pred-MF": "#98df8a", "Pred-Image": "#bcbd22", "State-MF": "#aec7e8", "State-Image": "#17becf"}


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95% Wilson score interval of a success rate."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(centre - half), float(centre + half)


def summarize(trials: pd.DataFrame, methods: list[str], tasks: list[str]) -> pd.DataFrame:
    rows = []
    for m in methods:
        per_task = []
        for t in [*tasks, "mean"]:
            g = trials[(trials["method"] == m) & (trials["task"] == t)] if t != "mean" \
                else trials[trials["method"] == m]
            n, k = len(g), int(g["success"].sum())
            low, high = wilson(k, n)
            rate = float(np.mean(per_task)) if t == "mean" and per_task else (k / n if n else float("nan"))
            if t != "mean":
                per_task.append(rate)
            times = g.loc[g["success"], "time_s"]
            rows.append({"method": m, "task": t, "successes": k, "trials": n, "success_rate": rate,
                         "ci_low": low, "ci_high": high,
                         "mean_time_to_success_s": float(times.mean()) if len(times) else float("nan")})
    return pd.DataFrame(rows)


def failures(trials: pd.DataFrame) -> pd.DataFrame:
    failed = trials[~trials["success"]]
    if failed.empty:
        return pd.DataFrame(columns=["method", "task", "outcome", "count"])
    return failed.groupby(["method", "task", "outcome"]).size().rename("count").reset_index()


def paired(trials: pd.DataFrame, methods: list[str]) -> pd.DataFrame:
    """Each method against Manual on the same seeds (discordant pairs and their exact sign test)."""
    from scipy.stats import binomtest

    if "Manual" not in methods:
        return pd.DataFrame()
    base = trials[trials["method"] == "Manual"].set_index(["task", "seed"])["success"]
    rows = []
    for m in methods:
        if m == "Manual":
            continue
        other = trials[trials["method"] == m].set_index(["task", "seed"])["success"]
        both = pd.concat([other.rename("m"), base.rename("manual")], axis=1, join="inner")
        only_m, only_manual = int((both.m & ~both.manual).sum()), int((~both.m & both.manual).sum())
        n = only_m + only_manual
        rows.append({"method": m, "pairs": len(both), "only_method": only_m, "only_manual": only_manual,
                     "both": int((both.m & both.manual).sum()), "neither": int((~both.m & ~both.manual).sum()),
                     "sign_test_p": float(binomtest(only_m, n).pvalue) if n else 1.0})
    return pd.DataFrame(rows)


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
             f"fully inserted. Rates are successes / trials; the mean is over tasks.", "",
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
        lines += ["## Paired against Manual (same seeds)", "",
                  markdown_table(pairs.rename(columns={"only_method": "only this method", "only_manual": "only Manual",
                                                  "sign_test_p": "sign test p"}), ".3f"), ""]
    if models:
        table = pd.DataFrame([{"task": m["task"], "method": m["method"],
                               "val mean F1 trained": m["val_mean_f1_pretrained"],
                               "val mean F1 fine-tuned": m["val_mean_f1_finetuned"],
                               "fit s": m["fit_s"], "fine-tune s": m["finetune_s"]} for m in models])
        lines += ["## Models", "", "Trained on the other tasks' runs, fine-tuned on the task's (0.75 / 0.25). Mean "
                  "F1 on the task's validation runs, before and after fine-tuning (optimistic: those runs chose "
                  "the epoch and fitted Pred's observation models).", "", markdown_table(table, ".3f"), ""]
    return "\n".join(lines)


def _plots(out: Path, summ: pd.DataFrame, fails: pd.DataFrame, methods, tasks, config) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [*tasks, "mean"]
    fig, ax = plt.subplots(figsize=(1.6 + 1.5 * len(groups), 3.6))
    width = 0.8 / len(methods)
    x = np.arange(len(groups))
    for i, m in enumerate(methods):
        g = summ[summ["method"] == m].set_index("task").loc[groups]
        pos = x + (i - (len(methods) - 1) / 2) * width
        rate = g["success_rate"].to_numpy(float)
        err = np.array([np.clip(rate - g["ci_low"], 0, None), np.clip(g["ci_high"] - rate, 0, None)])
        ax.bar(pos, rate, width, color=COLORS.get(m, f"C{i}"), label=m)
        ax.errorbar(pos[:-1], rate[:-1], yerr=err[:, :-1], fmt="none", ecolor="black", elinewidth=0.8,
                    capsize=2)  # Wilson intervals per task; the mean over tasks has no single one
    if "Pred" in methods:
        ax.hlines(PAPER["Pred mean success rate"], x[-1] - 0.45, x[-1] + 0.45, colors="black", linestyles="--",
                  label="paper: Pred mean (real robot)")
    ax.set_xticks(x, groups)
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("success rate")
    ax.set_title(f"Closed-loop insertion, {config.trials} paired trials per task (simulated)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncol=len(methods) + 1, loc="upper center", frameon=False)
    save_figure(fig, out / "success.png")

    fig, ax = plt.subplots(figsize=(1.6 + 1.2 * len(methods), 3.4))
    categories = [c for c in FAILURES if c in set(fails["outcome"])] + \
        sorted(set(fails["outcome"]) - set(FAILURES))
    bottom = np.zeros(len(methods))
    for j, c in enumerate(categories):
        counts = np.array([fails[(fails["method"] == m) & (fails["outcome"] == c)]["count"].sum() for m in methods])
        ax.bar(methods, counts, bottom=bottom, label=c, color=f"C{j}")
        bottom += counts
    ax.set_ylabel(f"failed trials (of {config.trials * len(tasks)})")
    ax.set_title("Failures by category, all tasks", fontsize=10)
    if categories:
        ax.legend(fontsize=7, frameon=False)
    save_figure(fig, out / "failures.png")
