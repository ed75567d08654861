"""Scores, tables and plots of a benchmark's cells (``nistbench.bench.evaluate``).

Per cell (method x fold x seed), over the fold's test frames: ``accuracy``, ``mean_f1`` (``frame_scores``),
per-state F1, the mean transition-detection latency of the entries detected (``latency_s``) and the share
missed (``missed``), the mean NLL of the true state (``nll``) and the expected calibration error (``ece``,
``metrics.calibration``). A fold's score is the mean over its seeds; across folds: mean and std, and the std
over seeds of the folds' mean (``<metric>_seed_std``: how much retraining with another seed moves the headline
number). Pooled over the test frames of every fold and seed: accuracy and mean F1, with a bootstrap 95%
interval (``bootstrap_units``: kfold resamples test runs; loto resamples tasks, then runs within each drawn
task, because the task is the unit of generalization; family does the same within each held-out group, so every
resample holds both groups' share of tasks; a drawn run brings its frames from every fold and seed that tested
it). Paired differences from Pred use the same resamples for both methods. Written beside the cells:

* ``results.csv`` / ``results.json``: tidy, one row per method x fold x seed x metric;
* ``summary.md`` / ``summary.csv``: method x metrics (mean ± std, interval);
* under ``family``, ``per_group.csv`` (and a section of ``summary.md``): per method and held-out group, accuracy
  and mean F1 over the group's folds and pooled with the group's interval (``group_table``);
* ``paired.csv``: each method's pooled accuracy and mean F1 minus Pred's, the 95% interval of the difference,
  its two-sided bootstrap p-value and whether the interval excludes 0;
* ``predicates.csv`` / ``.md``: per method with predicate classifiers, each predicate's accuracy, precision and
  recall on the test frames where the labelled state specifies it (the paper's table of predicate scores);
* ``calibration.csv`` and ``reliability.png``: the reliability diagram's bins (confidence = the belief of the
  estimate) per method;
* ``per_state_f1.csv`` / ``.md``: method x state, mean over folds; ``per_state.csv``: precision, recall, F1 and
  support per method x fold x state;
* ``confusion/<method>.csv`` and ``.png``: summed over folds and seeds (rows: true states; the figure
  row-normalized, with its colour bar);
* ``scores.png``: accuracy and mean F1 per method, bars at the mean over folds, error bars ± 1 std over folds;
* ``summary.png``: the protocols side by side (offline and generalization, ``summary_panels``): for a folder
  named after its protocol (``results/<dataset>/kfold``) it is ``../summary.png``, shared with the sibling
  protocol's folder; for any other folder, inside it.

``rerender(folder)`` writes all of them again from a folder's stored configuration and cells.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.atomic import write_atomic
from nistbench.bench.cells import read_cell
from nistbench.bench.render import markdown_table, save_figure
from nistbench.errors import EvalError
from nistbench.metrics import (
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

METRICS = ("accuracy", "mean_f1", "latency_s", "missed", "nll", "ece")
LABELS = {"accuracy": "accuracy", "mean_f1": "mean F1", "latency_s": "latency s", "missed": "missed",
          "nll": "NLL", "ece": "ECE", "fit_s": "fit s"}
REFERENCE = "Pred"  # the method the paired differences are taken from
PROTOCOL_TITLES = {"kfold": "offline (5-fold)", "loto": "generalization (leave one task out)",
                   "family": "generalization (leave one family out: pegs, connectors)"}
BOOTSTRAP_UNITS = {"kfold": "test runs", "loto": "tasks, then runs within each task",
                   "family": "within each held-out group its tasks, then runs within each task"}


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


def bootstrap_units(run_tasks: dict[str, str], *, by_task: bool, strata: dict[str, str] | None = None,
                    n_boot: int = 1000, seed: int = 0) -> list:
    """``n_boot`` resamples of the test runs (``metrics.bootstrap_resamples``); ``by_task``: tasks, then runs.
    ``strata`` (run -> stratum: the held-out group under family): each stratum resampled on its own
    (``stratum_resamples``) and resample i the union of every stratum's resample i."""
    if strata is None:
        return bootstrap_resamples(run_tasks, by_group=by_task, n_boot=n_boot, seed=seed)
    return _joined(stratum_resamples(run_tasks, strata, by_task=by_task, n_boot=n_boot, seed=seed), n_boot)


def _joined(parts: dict[str, list], n_boot: int) -> list:
    """Resample i of each stratum, joined into one resample of every stratum's runs."""
    return [[r for p in parts.values() for r in p[i]] for i in range(n_boot)]


def stratum_resamples(run_tasks: dict[str, str], strata: dict[str, str], *, by_task: bool, n_boot: int = 1000,
                      seed: int = 0) -> dict[str, list]:
    """Per stratum (sorted), ``n_boot`` resamples of its runs (``by_task``: its tasks, then runs); the k-th
    stratum draws with the seed ``SeedSequence([seed, k])``, so the strata's draws are independent."""
    out = {}
    for k, stratum in enumerate(sorted(set(strata.values()))):
        runs = {r: t for r, t in run_tasks.items() if strata[r] == stratum}
        out[stratum] = bootstrap_resamples(runs, by_group=by_task, n_boot=n_boot,
                                           seed=int(np.random.SeedSequence([seed, k]).generate_state(1)[0]))
    return out


def protocol_resamples(cells: list[dict], protocol: str, *, n_boot: int = 1000,
                       seed: int = 0) -> tuple[list, dict[str, list]]:
    """The bootstrap resamples of a protocol's test runs (kfold: runs; loto: tasks, then runs; family: that
    within each held-out group), and under family each group's own resamples (empty otherwise)."""
    run_tasks = {r: x["task"] for c in cells for r, x in c["runs"].items()}
    if protocol != "family":
        return bootstrap_units(run_tasks, by_task=protocol == "loto", n_boot=n_boot, seed=seed), {}
    groups = stratum_resamples(run_tasks, {r: c["group"] for c in cells for r in c["runs"]}, by_task=True,
                               n_boot=n_boot, seed=seed)
    return _joined(groups, n_boot), groups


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
            rows.append({"method": c["method"], **cell_fold(c), "seed": c.get("seed", 0), "predicate": name,
                         "tp": tp, "fp": int(((t == 0) & (o == 1)).sum()), "fn": int(((t == 1) & (o == 0)).sum()),
                         "tn": int(((t == 0) & (o == 0)).sum())})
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
    cells = read_cells([p for p in cell_paths if p.exists()])
    methods = [m for m in resolved["methods"] if any(c["method"] == m for c in cells)]
    cells_by_method = {m: [c for c in cells if c["method"] == m] for m in methods}
    # one set of bootstrap resamples of the test runs for every method's interval and the paired differences
    resamples, group_resamples = protocol_resamples(cells, resolved["protocol"])
    rows, per_state, confusion, summary, state_rows, reliability, groups = [], {}, {}, [], [], {}, []
    for m, mc in cells_by_method.items():
        scored = [cell_scores(c, states) for c in mc]
        for c, s in zip(mc, scored):
            for metric in (*METRICS, "fit_s"):
                rows.append({"method": m, **cell_fold(c), "seed": c.get("seed", 0), "metric": metric,
                             "value": s[metric]})
        per_state[m] = pd.DataFrame([s["per_state_f1"] for s in scored]).reindex(columns=states).mean()
        for c, sc in zip(mc, scored):
            for state, v in sc["per_state"].items():
                state_rows.append({"method": m, **cell_fold(c), "seed": c.get("seed", 0), "state": state, **v})
        groups += group_table(m, mc, scored, group_resamples, len(states))
        confusion[m] = sum(s["confusion"] for s in scored)
        y_true, y_pred, conf = (np.concatenate([r[k] for c in mc for r in c["runs"].values()])
                                for k in ("true", "pred", "conf"))
        reliability[m] = calibration(conf, y_true == y_pred)
        ci = bootstrap(mc, len(states), resamples=resamples)
        entry = {"method": m, **fold_statistics(mc, scored, (*METRICS, "fit_s"))}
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
    groups = pd.DataFrame(groups)
    if len(groups):
        write_atomic(out / "per_group.csv", groups.to_csv(index=False))
    write_atomic(out / "summary.md", summarymarkdown_table(summ, resolved, pairs, groups))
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
    return {"summary": summ, "per_state": ps, "paired": pairs, "predicates": preds, "groups": groups}


def cell_fold(cell: dict) -> dict:
    """A cell's fold columns in the tables: its fold and held-out task (None except under loto), and under family
    its held-out group."""
    return {"fold": cell["fold"], "task": cell["task"], **({"group": cell["group"]} if "group" in cell else {})}


def fold_statistics(cells: list[dict], scored: list[dict], metrics) -> dict:
    """The folds and seeds of cells of one method, and per metric the mean and std over folds of the fold
    scores (a fold's score is the mean over its seeds; a fold is (fold, held-out task or group), as loto and
    family number their folds 0-2 within what they hold out) and the std over seeds of the mean over folds."""
    per_cell = pd.DataFrame([{"fold": f"{c['fold']}-{c.get('group', c['task'])}", "seed": c.get("seed", 0),
                              **{k: s[k] for k in metrics}} for c, s in zip(cells, scored)])
    entry = {"folds": per_cell["fold"].nunique(), "seeds": per_cell["seed"].nunique()}
    by_fold = per_cell.groupby("fold").mean(numeric_only=True)  # a fold's score: the mean over its seeds
    by_seed = per_cell.groupby("seed").mean(numeric_only=True)  # a seed's headline: the mean over folds
    for metric in metrics:
        v = by_fold[metric].to_numpy(float)
        finite = np.isfinite(v).any()
        entry[f"{metric}_mean"] = float(np.nanmean(v)) if finite else float("nan")
        entry[f"{metric}_std"] = float(np.nanstd(v)) if finite else float("nan")
        entry[f"{metric}_seed_std"] = float(np.nanstd(by_seed[metric])) if finite else float("nan")
    return entry


def group_table(method: str, cells: list[dict], scored: list[dict], group_resamples: dict[str, list],
                n_states: int) -> list[dict]:
    """Under family, one row per held-out group of ``method``'s cells (``scored``: their ``cell_scores``): the
    group's folds, accuracy and mean F1 as mean and std over its folds (``fold_statistics``), and pooled over
    its test frames with the 95% interval of the group's own resamples (its tasks, then runs)."""
    rows = []
    for group, resamples in group_resamples.items():
        pick = [k for k, c in enumerate(cells) if c.get("group") == group]
        if not pick:
            continue
        stats = fold_statistics([cells[k] for k in pick], [scored[k] for k in pick], ("accuracy", "mean_f1"))
        row = {"method": method, "group": group, "folds": stats["folds"], "seeds": stats["seeds"],
               **{f"{m}_{x}": stats[f"{m}_{x}"] for m in ("accuracy", "mean_f1") for x in ("mean", "std")}}
        by_run = run_confusions([cells[k] for k in pick], n_states)
        point = pooled_scores(sum(by_run.values())[None])
        boot = resampled_scores(by_run, resamples)
        for j, metric in enumerate(("accuracy", "mean_f1")):
            row[f"{metric}_pooled"] = float(point[j][0])
            row[f"{metric}_ci_low"], row[f"{metric}_ci_high"] = (float(x) for x in percentile_interval(boot[j]))
        rows.append(row)
    return rows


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


def summarymarkdown_table(summ: pd.DataFrame, resolved: dict, pairs: pd.DataFrame | None = None,
                          groups: pd.DataFrame | None = None) -> str:
    title = PROTOCOL_TITLES.get(resolved["protocol"], resolved["protocol"])
    unit = BOOTSTRAP_UNITS.get(resolved["protocol"], "test runs")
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
    if groups is not None and len(groups):
        lines += ["", "## Per held-out group", "",
                  ("Each group's folds test on all its runs after training on the other group's. Mean ± std over "
                   "the group's folds (a fold's score is the mean over its seeds); then the group's test frames "
                   "pooled, with the 95% bootstrap interval (resampling the group's tasks, then runs within each "
                   "task)."), "",
                  "| method | held-out group | folds | accuracy | mean F1 |", "|---|---|---:|---|---|"]
        for r in groups.itertuples():
            lines.append(f"| {r.method} | {r.group} | {r.folds} | {r.accuracy_mean:.3f} ± {r.accuracy_std:.3f}; "
                         f"{r.accuracy_pooled:.3f} [{r.accuracy_ci_low:.3f}, {r.accuracy_ci_high:.3f}] | "
                         f"{r.mean_f1_mean:.3f} ± {r.mean_f1_std:.3f}; {r.mean_f1_pooled:.3f} "
                         f"[{r.mean_f1_ci_low:.3f}, {r.mean_f1_ci_high:.3f}] |")
    return "\n".join(lines) + "\n"


def rerender(folder: str | Path) -> dict:
    """Re-write an eval results folder's tables and plots from what the folder stores, as ``nistbench eval``
    writes them (``write_report``): the resolved configuration (``config.json``), the folds (``splits.json``)
    and the cells (``cells/*.json.gz``). Nothing is fitted or predicted and no dataset is read, so a copied or
    published folder re-renders too. Holds the folder's lock, like ``eval``.

    The cells are those the configuration plans (method x fold x seed, by file name, in ``evaluate``'s order),
    each checked to hold its method, seed and its fold's test runs. Their keys are not compared with keys
    computed now: the version of nistbench that wrote the folder computed them.

    Returns ``write_report``'s tables (``summary``, ``per_state``, ``paired``, ``predicates``). Raises
    :class:`EvalError` (one line, carrying the folder) for a folder that is not an eval results folder (a
    closed-loop one is re-rendered by ``nistbench.online.report.rerender``) or that lacks a planned cell or
    holds one of other runs (an unfinished benchmark: ``nistbench eval`` with its settings finishes it)."""
    from nistbench.bench.plan import plan_cells
    from nistbench.lock import folder_lock

    folder = Path(folder)
    with folder_lock(folder):
        config = _stored_json(folder / "config.json", folder)
        kind = str(config.get("format", "")).split("/")[0]
        if kind != "nistbench-eval":
            other = " (a closed-loop results folder: nistbench.online.report.rerender)" \
                if kind == "nistbench-online" else ""
            raise EvalError(f"config.json is not an eval configuration{other}", path=folder)
        folds = _stored_json(folder / "splits.json", folder)["folds"]
        methods, seeds = config["methods"], range(config["seed"], config["seed"] + config["seeds"])
        planned = plan_cells(folds, methods, seeds, dict.fromkeys(methods, ""))  # names and order; keys unused
        cells_dir = folder / "cells"
        missing = [c.name for c in planned if not c.path(cells_dir).exists()]
        if missing:
            raise EvalError(f"{len(missing)} of {len(planned)} cells are missing (first: cells/{missing[0]}"
                            f".json.gz); `nistbench eval` with the folder's settings finishes them", path=folder)
        for c in planned:
            _check_cell(c, cells_dir, folder)
        return write_report(folder, {**config, "folds": folds}, [c.path(cells_dir) for c in planned])


def _check_cell(planned, cells_dir: Path, folder: Path) -> None:
    """The stored cell is the planned one: its method, seed and its fold's test runs."""
    try:
        cell = read_cell(planned.path(cells_dir))
    except (OSError, ValueError, EOFError) as exc:
        raise EvalError(f"cannot read cells/{planned.name}.json.gz: {exc}", path=folder) from None
    if cell.get("method") != planned.method or cell.get("seed", 0) != planned.seed or \
            sorted(cell.get("runs", {})) != sorted(planned.fold["test"]):
        raise EvalError(f"cells/{planned.name}.json.gz holds another method, seed or test runs than its fold in "
                        f"splits.json", path=folder)


def _stored_json(path: Path, folder: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise EvalError(f"no {path.name}: not a results folder", path=folder) from None
    except (OSError, ValueError) as exc:
        raise EvalError(f"cannot read {path.name}: {exc}", path=folder) from None


# --- figures -----------------------------------------------------------------------------------------------------

METRIC_COLOURS = {"accuracy": "#1f77b4", "mean_f1": "#ff7f0e"}


def _plots(out: Path, summ: pd.DataFrame, confusion: dict, states: list[str], resolved: dict,
           reliability: dict) -> None:
    protocol = resolved["protocol"]
    save_figure(scores_figure(summ, PROTOCOL_TITLES.get(protocol, protocol)), out / "scores.png")
    for m, c in confusion.items():
        save_figure(confusion_figure(c, states, f"{m}, {protocol}"), out / "confusion" / f"{m}.png")
    save_figure(reliability_figure(reliability, f"{resolved['dataset_name']} {protocol}"), out / "reliability.png")
    path, panels = summary_panels(out, resolved, summ)
    save_figure(summary_figure(panels), path)


def summary_panels(out: Path, resolved: dict, summ: pd.DataFrame) -> tuple[Path, dict[str, pd.DataFrame]]:
    """Where ``summary.png`` goes and the protocols it shows (protocol -> its ``summary.csv`` table). A folder
    named after its protocol (the default ``results/<dataset>/<protocol>``, the published
    ``benchmarks/results/<dataset>/<protocol>``) shares ``../summary.png`` with its sibling folders: every
    protocol whose sibling ``../<protocol>/`` holds results of the same dataset, side by side. Any other folder
    (an ``--out`` of another name, a data-efficiency size) gets its own ``summary.png`` of its protocol."""
    protocol = resolved["protocol"]
    if out.name != protocol:
        return out / "summary.png", {protocol: summ}
    panels = {}
    for p in dict.fromkeys([*PROTOCOL_TITLES, protocol]):
        if p == protocol:
            panels[p] = summ
            continue
        sibling = out.parent / p
        try:
            config = json.loads((sibling / "config.json").read_text())
            table = pd.read_csv(sibling / "summary.csv")
        except (OSError, ValueError):
            continue
        if config.get("protocol") == p and config.get("dataset_name") == resolved["dataset_name"]:
            panels[p] = table
    return out.parent / "summary.png", panels


def scores_figure(summ: pd.DataFrame, title: str):
    """Accuracy and mean F1 per method: bars at the mean over folds, error bars ± 1 std over folds."""
    from nistbench.bench.render import new_figure

    fig, ax = new_figure(8, 3.6)
    handles = _bars(ax, summ, title)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=8,
              frameon=False)
    return fig


def summary_figure(panels: dict[str, pd.DataFrame]):
    """The protocols side by side (protocol -> its summary table), one legend for all, outside the panels."""
    from nistbench.bench.render import new_figure

    fig, axes = new_figure(1.0 + 6.5 * len(panels), 3.8, 1, len(panels), sharey=True, squeeze=False)
    counts = []
    for ax, (p, summ) in zip(axes.flat, panels.items()):
        handles = _bars(ax, summ, PROTOCOL_TITLES.get(p, p))
        if "folds" in summ:
            counts.append(f"{p} {'/'.join(str(n) for n in dict.fromkeys(summ['folds'].astype(int)))}")
    if counts:  # one legend for panels of different fold counts: each panel's count
        handles[-1].set_label(f"error bar: ± 1 std over the folds ({', '.join(counts)})\n"
                              f"(a fold's score: mean over its seeds)")
    fig.legend(handles=handles, loc="outside right upper", fontsize=8, frameon=False)
    return fig


def _bars(ax, summ: pd.DataFrame, title: str) -> list:
    """Grouped bars of each method's mean accuracy and mean F1 over folds with ± 1 std over folds (``np.nanstd``
    of the fold scores, each the mean over its seeds); returns the legend handles, the error bars' included."""
    from matplotlib.lines import Line2D

    x = np.arange(len(summ))
    handles = []
    for k, metric in enumerate(("accuracy", "mean_f1")):
        handles.append(ax.bar(x + (k - 0.5) * 0.38, summ[f"{metric}_mean"], 0.38, yerr=summ[f"{metric}_std"],
                              capsize=2, error_kw={"elinewidth": 0.8}, color=METRIC_COLOURS[metric],
                              label=f"{LABELS[metric]}: mean over folds"))
    folds = "/".join(str(n) for n in dict.fromkeys(summ["folds"].astype(int))) + " " if "folds" in summ else ""
    handles.append(Line2D([], [], color="black", marker="|", markersize=9, markeredgewidth=0.8, ls="none",
                          label=f"error bar: ± 1 std over the {folds}folds\n(a fold's score: mean over its seeds)"))
    top = np.nanmax([1.0, *(summ["accuracy_mean"] + summ["accuracy_std"]),
                     *(summ["mean_f1_mean"] + summ["mean_f1_std"])])
    ax.set_ylim(0, 1.03 * top)
    ax.set_yticks(np.arange(0, 1.01, 0.2))
    ax.set_xticks(x, summ["method"], rotation=30, ha="right", fontsize=8)
    ax.set_xlabel("method", fontsize=9)
    ax.set_ylabel("score (0-1)", fontsize=9)
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    return handles


def confusion_figure(counts: np.ndarray, states: list[str], title: str):
    """An (S, S) confusion of frame counts (rows: true states), each row divided by its frames, with a colour
    bar of that share; the share is written in every cell with frames."""
    from nistbench.bench.render import new_figure

    fig, ax = new_figure(5.8, 4.8)
    norm = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
    image = ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(states)):
        for j in range(len(states)):
            if counts[i, j]:
                ax.text(j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if norm[i, j] > 0.6 else "black")
    ax.set_xticks(range(len(states)), states, rotation=45, ha="right", fontsize=7)
    ax.set_yticks(range(len(states)), states, fontsize=7)
    ax.set_xlabel("estimated state", fontsize=8)
    ax.set_ylabel("true state", fontsize=8)
    ax.set_title(f"{title}: frames summed over folds and seeds", fontsize=9)
    bar = fig.colorbar(image, ax=ax, shrink=0.9)
    bar.set_label("share of the true state's frames (each row sums to 1)", fontsize=8)
    bar.ax.tick_params(labelsize=7)
    return fig


def reliability_figure(reliability: dict, title: str):
    """One panel per method (in its colour): the accuracy of the frames in each confidence bin against the bin
    (the diagonal is perfect calibration), bar widths the bins, shading the share of frames in each bin; the
    legend below the panels."""
    from matplotlib.colors import to_rgba
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from nistbench.bench.render import method_colour, new_figure

    n = len(reliability)
    cols = min(4, n)
    rows = -(-n // cols)
    fig, axes = new_figure(3.0 * cols, 3.0 * rows + 0.7, rows, cols, squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, (m, r) in zip(axes.flat, reliability.items()):
        bins = pd.DataFrame(r["bins"])
        share = bins["count"] / max(bins["count"].sum(), 1)
        alpha = np.clip(0.2 + 0.8 * share / max(share.max(), 1e-9), 0.0, 1.0)
        colour = method_colour(m)
        ax.bar(bins["low"], bins["accuracy"].fillna(0), width=bins["high"] - bins["low"], align="edge",
               color=[to_rgba(colour, a) for a in alpha], edgecolor=colour)
        ax.plot([0, 1], [0, 1], color="black", lw=1, ls="--")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_yticks(np.arange(0, 1.01, 0.2))
        ax.set_title(f"{m}: ECE {r['ece']:.3f}", fontsize=9)
        ax.set_xlabel("confidence (belief of the estimate)", fontsize=8)
        ax.set_ylabel("accuracy in the bin", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.legend(handles=[Patch(facecolor="#bbbbbb", edgecolor="#555555",
                              label="accuracy of the frames in a confidence bin (darker: more of the frames)"),
                        Line2D([], [], color="black", lw=1, ls="--", label="perfect calibration")],
               loc="outside lower center", ncols=2, fontsize=8, frameon=False)
    fig.suptitle(f"{title}: reliability", fontsize=10)
    return fig
