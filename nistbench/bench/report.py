"""Scores, tables and plots of a benchmark's cells (``nistbench.bench.evaluate``).

Per cell (method x fold x seed), over the fold's test frames: ``accuracy``, ``mean_f1`` (``frame_scores``),
per-state F1, the mean transition-detection latency of the entries detected (``latency_s``) and the share
missed (``missed``), the mean NLL of the true state (``nll``) and the expected calibration error (``ece``,
``metrics.calibration``). A fold's score is the mean over its seeds; across folds: mean and std, and the std
over seeds of the folds' mean (``<metric>_seed_std``: how much retraining with another seed moves the headline
number). Pooled over the test frames of every fold and seed: accuracy and mean F1, with a bootstrap 95%
interval (``bootstrap_units``: kfold resamples test runs; loto resamples tasks, then runs within each drawn
task, because the task is the unit of generalization; a drawn run brings its frames from every fold and seed
that tested it). Paired differences from Pred use the same resamples for both methods. Written beside the
cells:

* ``results.csv`` / ``results.json``: tidy, one row per method x fold x seed x metric;
* ``summary.md`` / ``summary.csv``: method x metrics (mean ± std, interval);
* ``paired.csv``: each method's pooled accuracy and mean F1 minus Pred's, the 95% interval of the difference,
  its two-sided bootstrap p-value and whether the interval excludes 0;
* ``predicates.csv`` / ``.md``: per method with predicate classifiers, each predicate's accuracy, precision and
  recall on the test frames where the labelled state specifies it (the paper's table of predicate scores);
* ``calibration.csv`` and ``reliability.png``: the reliability diagram's bins (confidence = the belief of the
  estimate) per method;
* ``per_state_f1.csv`` / ``.md``: method x state, mean over folds; ``per_state.csv``: precision, recall, F1 and
  support per method x fold x state;
* ``confusion/<method>.csv`` and ``.png``: summed over folds (rows: true states);
* ``scores.png``: accuracy and mean F1 per method with std error bars; ``../summary.png`` puts the protocols of
  the dataset side by side (offline and generalization) once both exist.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.atomic import write_atomic
from nistbench.bench.cells import read_cell
from nistbench.bench.metrics import (
    bootstrap_resamples,
    calibration,
    confusion_counts,
    frame_scores,
    nll_of_log_probs,
    paired_p_value,
    percentile_interval,
    pooled_scores,
    transition_latencies,
)
from nistbench.bench.render import markdown_table, save_figure

METRICS = ("accuracy", "mean_f1", "latency_s", "missed", "nll", "ece")
LABELS = {"accuracy": "accuracy", "mean_f1": "mean F1", "latency_s": "latency s", "missed": "missed",
          "nll": "NLL", "ece": "ECE", "fit_s": "fit s"}
REFERENCE = "Pred"  # the method the paired differences are taken from
PROTOCOL_TITLES = {"kfold": "offline (5-fold)", "loto": "generalization (leave one task out)"}


def read_cells(paths: list[Path]) -> list[dict]:
    return [read_cell(p) for p in paths]


def cell_scores(cell: dict, states: list[str]) -> dict:
    y_true = np.concatenate([r["true"] for r in cell["runs"].values()])
    y_pred = np.concatenate([r["pred"] for r in cell["runs"].values()])
    names = np.array(states, dtype=object)
    fs = frame_scores(names[y_true], names[y_pred], order=states)
    lat = [x for r in cell["runs"].values()
           for x in transition_latencies(names[r["true"]], names[r["pred"]], r["t_s"])]
    hits = [x.delay_s for x in lat if not x.missed]
    log_p = np.concatenate([r["log_p_true"] for r in cell["runs"].values()])
    conf = np.concatenate([r["conf"] for r in cell["runs"].values()])
    return {"accuracy": fs["accuracy"], "mean_f1": fs["mean_f1"],
            "ece": calibration(conf, y_true == y_pred)["ece"],
            "latency_s": float(np.mean(hits)) if hits else float("nan"),
            "missed": float(np.mean([x.missed for x in lat])) if lat else float("nan"),
            "nll": nll_of_log_probs(log_p), "fit_s": cell["fit_s"],
            "per_state_f1": {s: v["f1"] for s, v in fs["per_state"].items()},
            "per_state": fs["per_state"],
            "confusion": confusion_counts(y_true, y_pred, len(states))}


def run_confusions(cells: list[dict], n_states: int) -> dict[str, np.ndarray]:
    """Per test run, its (S, S) confusion summed over every fold and seed that tested it."""
    by_run: dict[str, np.ndarray] = {}
    for c in cells:
        for run_id, r in c["runs"].items():
            by_run[run_id] = by_run.get(run_id, 0) + confusion_counts(r["true"], r["pred"], n_states)
    return by_run


def bootstrap_units(run_tasks: dict[str, str], *, by_task: bool, n_boot: int = 1000, seed: int = 0) -> list:
    """``n_boot`` resamples of the test runs (``metrics.bootstrap_resamples``); ``by_task``: tasks, then runs."""
    return bootstrap_resamples(run_tasks, by_group=by_task, n_boot=n_boot, seed=seed)


def resampled_scores(by_run: dict[str, np.ndarray], resamples: list) -> tuple[np.ndarray, np.ndarray]:
    """Pooled accuracy and mean F1 (n_boot,) of each resample of the runs."""
    return pooled_scores(np.stack([sum(by_run[r] for r in drawn) for drawn in resamples]))


def bootstrap(cells: list[dict], n_states: int, *, by_task: bool = False, n_boot: int = 1000, seed: int = 0,
              resamples: list | None = None) -> dict:
    """95% percentile intervals of pooled accuracy and mean F1 over ``bootstrap_units`` resamples of the test
    runs: a drawn run brings its frames from every fold and seed that tested it (loto tests each run in 3
    folds)."""
    by_run = run_confusions(cells, n_states)
    tasks = {r: x["task"] for c in cells for r, x in c["runs"].items()}
    if resamples is None:
        resamples = bootstrap_units(tasks, by_task=by_task, n_boot=n_boot, seed=seed)
    acc, f1 = resampled_scores(by_run, resamples)
    return {"accuracy": percentile_interval(acc), "mean_f1": percentile_interval(f1)}


def paired(cells_by_method: dict[str, list[dict]], n_states: int, *, reference: str = REFERENCE,
           by_task: bool = False, n_boot: int = 1000, seed: int = 0, resamples: list | None = None) -> pd.DataFrame:
    """Each method's pooled accuracy and mean F1 minus the reference's, over the same bootstrap resamples of the
    test runs they share: the difference, its 95% interval, the two-sided bootstrap p-value (twice the smaller
    share of resampled differences on either side of 0, at most 1) and ``significant`` (the interval
    excludes 0)."""
    if reference not in cells_by_method:
        return pd.DataFrame()
    confusions = {m: run_confusions(c, n_states) for m, c in cells_by_method.items()}
    tasks = {r: x["task"] for c in cells_by_method[reference] for r, x in c["runs"].items()}
    if resamples is None:
        resamples = bootstrap_units(tasks, by_task=by_task, n_boot=n_boot, seed=seed)
    ref_point = pooled_scores(sum(confusions[reference].values())[None])
    ref_boot = resampled_scores(confusions[reference], resamples)
    rows = []
    for m, by_run in confusions.items():
        if m == reference or set(by_run) != set(tasks):
            continue
        point = pooled_scores(sum(by_run.values())[None])
        boot = resampled_scores(by_run, resamples)
        for k, metric in enumerate(("accuracy", "mean_f1")):
            d = boot[k] - ref_boot[k]
            lo, hi = percentile_interval(d)
            p = paired_p_value(d)
            rows.append({"method": m, "reference": reference, "metric": metric,
                         "difference": float(point[k][0] - ref_point[k][0]), "ci_low": float(lo),
                         "ci_high": float(hi), "p_value": float(p), "significant": bool(lo > 0 or hi < 0)})
    return pd.DataFrame(rows)


def predicate_scores(cells: list[dict], value_table: np.ndarray, names: list[str]) -> pd.DataFrame:
    """Per cell and predicate: accuracy, precision and recall of the classifier's output (logit > 0) against the
    domain's value of the labelled state, over the test frames where that value is specified, and the support."""
    index = {n: j for j, n in enumerate(names)}
    rows = []
    for c in cells:
        if "predicate_names" not in c:
            continue
        for k, name in enumerate(c["predicate_names"]):
            truth = np.concatenate([value_table[r["true"], index[name]] for r in c["runs"].values()])
            out = np.concatenate([r["predicates"][k] for r in c["runs"].values()])
            keep = ~np.isnan(truth)
            t, o = truth[keep].astype(int), out[keep]
            tp = int(((t == 1) & (o == 1)).sum())
            rows.append({"method": c["method"], "fold": c["fold"], "task": c["task"], "seed": c.get("seed", 0),
                         "predicate": name, "tp": tp, "fp": int(((t == 0) & (o == 1)).sum()),
                         "fn": int(((t == 1) & (o == 0)).sum()), "tn": int(((t == 0) & (o == 0)).sum())})
    return pd.DataFrame(rows)


def _rates(df: pd.DataFrame) -> pd.DataFrame:
    """Accuracy, precision, recall and support from tp/fp/fn/tn columns."""
    n = df.tp + df.fp + df.fn + df.tn
    return df.assign(accuracy=(df.tp + df.tn) / n.where(n > 0),
                     precision=df.tp / (df.tp + df.fp).where(df.tp + df.fp > 0),
                     recall=df.tp / (df.tp + df.fn).where(df.tp + df.fn > 0), support=n)


def write_report(out: Path, resolved: dict, cell_paths: list[Path]) -> dict:
    from nistbench.domain import load_domain

    domain = load_domain()
    states = domain.state_names
    by_task = resolved["protocol"] == "loto"
    cells = read_cells([p for p in cell_paths if p.exists()])
    methods = [m for m in resolved["methods"] if any(c["method"] == m for c in cells)]
    cells_by_method = {m: [c for c in cells if c["method"] == m] for m in methods}
    # one set of bootstrap resamples of the test runs for every method's interval and the paired differences
    resamples = bootstrap_units({r: x["task"] for c in cells for r, x in c["runs"].items()}, by_task=by_task)
    rows, per_state, confusion, summary, state_rows, reliability = [], {}, {}, [], [], {}
    for m, mc in cells_by_method.items():
        scored = [cell_scores(c, states) for c in mc]
        for c, s in zip(mc, scored):
            for metric in (*METRICS, "fit_s"):
                rows.append({"method": m, "fold": c["fold"], "task": c["task"], "seed": c.get("seed", 0),
                             "metric": metric, "value": s[metric]})
        per_state[m] = pd.DataFrame([s["per_state_f1"] for s in scored]).reindex(columns=states).mean()
        for c, sc in zip(mc, scored):
            for state, v in sc["per_state"].items():
                state_rows.append({"method": m, "fold": c["fold"], "task": c["task"], "seed": c.get("seed", 0),
                                   "state": state, **v})
        confusion[m] = sum(s["confusion"] for s in scored)
        y_true, y_pred, conf = (np.concatenate([r[k] for c in mc for r in c["runs"].values()])
                                for k in ("true", "pred", "conf"))
        reliability[m] = calibration(conf, y_true == y_pred)
        ci = bootstrap(mc, len(states), resamples=resamples)
        # a fold is (fold, held-out task): loto numbers its folds 0-2 within each task
        per_cell = pd.DataFrame([{"fold": f"{c['fold']}-{c['task']}", "seed": c.get("seed", 0),
                                  **{k: s[k] for k in (*METRICS, "fit_s")}} for c, s in zip(mc, scored)])
        entry = {"method": m, "folds": per_cell["fold"].nunique(), "seeds": per_cell["seed"].nunique()}
        by_fold = per_cell.groupby("fold").mean(numeric_only=True)  # a fold's score: the mean over its seeds
        by_seed = per_cell.groupby("seed").mean(numeric_only=True)  # a seed's headline: the mean over folds
        for metric in (*METRICS, "fit_s"):
            v = by_fold[metric].to_numpy(float)
            finite = np.isfinite(v).any()
            entry[f"{metric}_mean"] = float(np.nanmean(v)) if finite else float("nan")
            entry[f"{metric}_std"] = float(np.nanstd(v)) if finite else float("nan")
            entry[f"{metric}_seed_std"] = float(np.nanstd(by_seed[metric])) if finite else float("nan")
        pooled = pooled_scores(confusion[m][None])
        for metric, value in zip(("accuracy", "mean_f1"), pooled):
            entry[f"{metric}_pooled"] = float(value[0])
            entry[f"{metric}_ci_low"], entry[f"{metric}_ci_high"] = (float(x) for x in ci[metric])
        entry["ece_pooled"] = reliability[m]["ece"]
        summary.append(entry)
    tidy = pd.DataFrame(rows)
    summ = pd.DataFrame(summary)
    pairs = paired(cells_by_method, len(states), resamples=resamples)
    preds = predicate_scores(cells, domain.value_table(), list(domain.predicate_names))
    write_atomic(out / "results.csv", tidy.to_csv(index=False))
    write_atomic(out / "results.json", tidy.to_json(orient="records", indent=1))
    write_atomic(out / "summary.csv", summ.to_csv(index=False))
    write_atomic(out / "paired.csv", pairs.to_csv(index=False))
    write_atomic(out / "summary.md", summarymarkdown_table(summ, resolved, pairs))
    ps = pd.DataFrame(per_state).T.reindex(methods)
    write_atomic(out / "per_state_f1.csv", ps.to_csv(index_label="method"))
    write_atomic(out / "per_state_f1.md", markdown_table(ps.reset_index(names="method"), floatfmt=".3f"))
    write_atomic(out / "per_state.csv", pd.DataFrame(state_rows).to_csv(index=False))  # P/R/F1/support per cell
    if len(preds):
        write_atomic(out / "predicates.csv", _rates(preds).to_csv(index=False))
        write_atomic(out / "predicates.md", predicatesmarkdown_table(preds, resolved))
    write_atomic(out / "calibration.csv", pd.DataFrame(
        [{"method": m, **b} for m, r in reliability.items() for b in r["bins"]]).to_csv(index=False))
    for m in methods:
        write_atomic(out / "confusion" / f"{m}.csv",
                     pd.DataFrame(confusion[m], index=states, columns=states).to_csv(index_label="true \\ estimate"))
    _plots(out, summ, confusion, states, resolved, reliability)
    return {"summary": summ, "per_state": ps, "paired": pairs, "predicates": preds}


def predicatesmarkdown_table(preds: pd.DataFrame, resolved: dict) -> str:
    """Method x predicate: accuracy, precision and recall pooled over the test frames of every fold and seed."""
    pooled = _rates(preds.groupby(["method", "predicate"], sort=False)[["tp", "fp", "fn", "tn"]].sum().reset_index())
    lines = [f"# {resolved['dataset_name']}: predicate classifiers, {resolved['protocol']}", "",
             "Each predicate classifier's output (logit > 0) against the domain's value of the labelled state, on the "
             "test frames where the state specifies the predicate, pooled over folds and seeds (frames: test frames "
             "x seeds).", "",
             "| method | predicate | accuracy | precision | recall | frames |", "|---|---|---:|---:|---:|---:|"]
    for r in pooled.itertuples():
        lines.append(f"| {r.method} | {r.predicate} | {r.accuracy:.3f} | {r.precision:.3f} | {r.recall:.3f} | "
                     f"{int(r.support)} |")
    overall = _rates(preds.groupby("method", sort=False)[["tp", "fp", "fn", "tn"]].sum().reset_index())
    lines += ["", "| method | overall accuracy | precision | recall |", "|---|---:|---:|---:|"]
    lines += [f"| {r.method} | {r.accuracy:.3f} | {r.precision:.3f} | {r.recall:.3f} |" for r in overall.itertuples()]
    return "\n".join(lines) + "\n"


def summarymarkdown_table(summ: pd.DataFrame, resolved: dict, pairs: pd.DataFrame | None = None) -> str:
    title = PROTOCOL_TITLES.get(resolved["protocol"], resolved["protocol"])
    unit = "tasks, then runs within each task" if resolved["protocol"] == "loto" else "test runs"
    seeds = int(summ["seeds"].max()) if "seeds" in summ and len(summ) else 1
    lines = [f"# {resolved['dataset_name']}: {title}", "",
             f"{len(resolved['folds'])} folds x {seeds} training seed(s); labels `{resolved['labels']}`; backbone "
             f"`{resolved['backbone']}` ({resolved['backbone_fingerprint']}); nistbench {resolved['nistbench']}. "
             f"Mean ± std over folds (a fold's score is the mean over its seeds), then in parentheses the std over "
             f"seeds of that mean; then the score of all test frames pooled, with its 95% bootstrap interval "
             f"(resampling {unit}). Pooled mean F1 can exceed the folds' mean: a fold whose test runs have few "
             f"frames of a state scores that state's F1 on little data. ECE: expected calibration error of the "
             f"pooled frames (10 bins).", "",
             "| method | accuracy | mean F1 | latency s | missed | NLL | ECE | fit s |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for r in summ.itertuples():
        lines.append(f"| {r.method} | {r.accuracy_mean:.3f} ± {r.accuracy_std:.3f} ({r.accuracy_seed_std:.3f}); "
                     f"{r.accuracy_pooled:.3f} [{r.accuracy_ci_low:.3f}, {r.accuracy_ci_high:.3f}] | "
                     f"{r.mean_f1_mean:.3f} ± {r.mean_f1_std:.3f} ({r.mean_f1_seed_std:.3f}); {r.mean_f1_pooled:.3f} "
                     f"[{r.mean_f1_ci_low:.3f}, {r.mean_f1_ci_high:.3f}] | "
                     f"{r.latency_s_mean:.2f} | {r.missed_mean:.2f} | {r.nll_mean:.2f} | {r.ece_pooled:.3f} | "
                     f"{r.fit_s_mean:.1f} |")
    if pairs is not None and len(pairs):
        ref = pairs["reference"].iloc[0]
        lines += ["", f"## Paired differences from {ref}", "",
                  f"Pooled score minus {ref}'s, with the 95% interval over the same bootstrap resamples and the "
                  f"two-sided bootstrap p-value; **bold**: the interval excludes 0.", "",
                  "| method | accuracy − " + ref + " | p | mean F1 − " + ref + " | p |", "|---|---|---:|---|---:|"]
        for m, g in pairs.groupby("method", sort=False):
            cells = []
            for metric in ("accuracy", "mean_f1"):
                r = g[g.metric == metric].iloc[0]
                text = f"{r.difference:+.3f} [{r.ci_low:+.3f}, {r.ci_high:+.3f}]"
                cells += [f"**{text}**" if r.significant else text, f"{r.p_value:.3f}"]
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plots(out: Path, summ: pd.DataFrame, confusion: dict, states: list[str], resolved: dict,
           reliability: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.6))
    _bars(ax, summ, PROTOCOL_TITLES.get(resolved["protocol"], resolved["protocol"]))
    save_figure(fig, out / "scores.png")
    for m, c in confusion.items():
        fig, ax = plt.subplots(figsize=(5.2, 4.6))
        norm = c / np.maximum(c.sum(axis=1, keepdims=True), 1)
        ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
        for i in range(len(states)):
            for j in range(len(states)):
                if c[i, j]:
                    ax.text(j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=7,
                            color="white" if norm[i, j] > 0.6 else "black")
        ax.set_xticks(range(len(states)), states, rotation=45, ha="right", fontsize=7)
        ax.set_yticks(range(len(states)), states, fontsize=7)
        ax.set_xlabel("estimate")
        ax.set_ylabel("true state")
        ax.set_title(f"{m}: {resolved['protocol']} (row-normalized)", fontsize=9)
        save_figure(fig, out / "confusion" / f"{m}.png")
    _reliability_plot(out / "reliability.png", reliability, resolved)
    both = {p: out.parent / p / "summary.csv" for p in PROTOCOL_TITLES}
    if all(p.exists() for p in both.values()):
        fig, axes = plt.subplots(1, 2, figsize=(14, 3.8), sharey=True)
        for ax, (p, path) in zip(axes, both.items()):
            _bars(ax, pd.read_csv(path), PROTOCOL_TITLES[p])
        save_figure(fig, out.parent / "summary.png")


def _reliability_plot(path: Path, reliability: dict, resolved: dict) -> None:
    """One panel per method: accuracy against mean confidence per bin (the diagonal is perfect calibration),
    bar widths the bins, shading the share of frames in each bin."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgba

    n = len(reliability)
    cols = min(4, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 3.0 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, (m, r) in zip(axes.flat, reliability.items()):
        bins = pd.DataFrame(r["bins"])
        share = bins["count"] / max(bins["count"].sum(), 1)
        alpha = np.clip(0.2 + 0.8 * share / max(share.max(), 1e-9), 0.0, 1.0)
        ax.bar(bins["low"], bins["accuracy"].fillna(0), width=bins["high"] - bins["low"], align="edge",
               color=[to_rgba("#1f77b4", a) for a in alpha], edgecolor="#1f77b4")
        ax.plot([0, 1], [0, 1], color="grey", lw=1, ls="--")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_title(f"{m}: ECE {r['ece']:.3f}", fontsize=9)
        ax.set_xlabel("confidence", fontsize=8)
        ax.set_ylabel("accuracy", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(f"{resolved['dataset_name']} {resolved['protocol']}: reliability (darker: more frames)", fontsize=10)
    save_figure(fig, path)


def _bars(ax, summ: pd.DataFrame, title: str) -> None:
    x = np.arange(len(summ))
    for k, (metric, colour) in enumerate((("accuracy", "#1f77b4"), ("mean_f1", "#ff7f0e"))):
        ax.bar(x + (k - 0.5) * 0.38, summ[f"{metric}_mean"], 0.38, yerr=summ[f"{metric}_std"], capsize=2,
               color=colour, label=LABELS[metric])
    ax.set_xticks(x, summ["method"], rotation=30, ha="right", fontsize=8)
    ax.set_ylim(0, 1.15)
    ax.set_yticks(np.arange(0, 1.01, 0.2))
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", ncol=2, frameon=False)
