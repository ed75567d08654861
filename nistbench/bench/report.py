"""Scores, tables and plots of a benchmark's cells (``nistbench.bench.evaluate``).

Per cell (method x fold), over the fold's test frames: ``accuracy``, ``mean_f1`` (``frame_scores``), per-state
F1, the mean transition-detection latency of the entries detected (``latency_s``) and the share missed
(``missed``), and the mean NLL of the true state (``nll``). Across folds: mean and std. Pooled over the test
frames of every fold: accuracy and mean F1, with a bootstrap 95% interval (the test runs resampled with
replacement; a drawn run brings its frames from every fold that tested it). Written beside the cells:

* ``results.csv`` / ``results.json``: tidy, one row per method x fold x metric;
* ``summary.md`` / ``summary.csv``: method x metrics (mean ± std, interval);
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
from nistbench.bench.metrics import frame_scores, transition_latencies

METRICS = ("accuracy", "mean_f1", "latency_s", "missed", "nll")
LABELS = {"accuracy": "accuracy", "mean_f1": "mean F1", "latency_s": "latency s", "missed": "missed",
          "nll": "NLL", "fit_s": "fit s"}
PROTOCOL_TITLES = {"kfold": "offline (5-fold)", "loto": "generalization (leave one task out)"}


def read_cells(paths: list[Path]) -> list[dict]:
    from nistbench.bench.evaluate import read_cell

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
    return {"accuracy": fs["accuracy"], "mean_f1": fs["mean_f1"],
            "latency_s": float(np.mean(hits)) if hits else float("nan"),
            "missed": float(np.mean([x.missed for x in lat])) if lat else float("nan"),
            "nll": float(-np.mean(np.maximum(log_p, np.log(1e-12)))), "fit_s": cell["fit_s"],
            "per_state_f1": {s: v["f1"] for s, v in fs["per_state"].items()},
            "per_state": fs["per_state"],
            "confusion": _confusion(y_true, y_pred, len(states))}


def _confusion(y_true, y_pred, n: int) -> np.ndarray:
    return np.bincount(np.asarray(y_true) * n + np.asarray(y_pred), minlength=n * n).reshape(n, n)


def _scores_from_confusion(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Accuracy and macro F1 over the states present (truth or estimate) of a stack of confusions (B, S, S)."""
    tp = np.diagonal(c, axis1=1, axis2=2).astype(float)
    rows, cols = c.sum(axis=2), c.sum(axis=1)
    acc = tp.sum(axis=1) / np.maximum(c.sum(axis=(1, 2)), 1)
    f1 = np.where(rows + cols > 0, 2 * tp / np.maximum(rows + cols, 1), 0.0)
    present = (rows + cols) > 0
    return acc, (f1 * present).sum(axis=1) / np.maximum(present.sum(axis=1), 1)


def bootstrap(cells: list[dict], n_states: int, *, n_boot: int = 1000, seed: int = 0) -> dict:
    """95% percentile intervals of pooled accuracy and mean F1, resampling test runs: a drawn run brings its
    frames from every fold that tested it (loto tests each run in 3 folds)."""
    by_run: dict[str, np.ndarray] = {}
    for c in cells:
        for run_id, r in c["runs"].items():
            by_run[run_id] = by_run.get(run_id, 0) + _confusion(r["true"], r["pred"], n_states)
    units = np.array(list(by_run.values()))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(units), size=(n_boot, len(units)))
    totals = np.stack([units[i].sum(axis=0) for i in idx])
    acc, f1 = _scores_from_confusion(totals)
    return {"accuracy": tuple(np.percentile(acc, [2.5, 97.5])), "mean_f1": tuple(np.percentile(f1, [2.5, 97.5]))}


def write_report(out: Path, resolved: dict, cell_paths: list[Path]) -> dict:
    from nistbench.domain import load_domain

    states = load_domain().state_names
    cells = read_cells([p for p in cell_paths if p.exists()])
    methods = [m for m in resolved["methods"] if any(c["method"] == m for c in cells)]
    rows, per_state, confusion, summary, state_rows = [], {}, {}, [], []
    for m in methods:
        mc = [c for c in cells if c["method"] == m]
        scored = [cell_scores(c, states) for c in mc]
        for c, s in zip(mc, scored):
            for metric in (*METRICS, "fit_s"):
                rows.append({"method": m, "fold": c["fold"], "task": c["task"], "metric": metric,
                             "value": s[metric]})
        per_state[m] = pd.DataFrame([s["per_state_f1"] for s in scored]).reindex(columns=states).mean()
        for c, sc in zip(mc, scored):
            for state, v in sc["per_state"].items():
                state_rows.append({"method": m, "fold": c["fold"], "task": c["task"], "state": state, **v})
        confusion[m] = sum(s["confusion"] for s in scored)
        ci = bootstrap(mc, len(states))
        entry = {"method": m, "folds": len(mc)}
        for metric in (*METRICS, "fit_s"):
            v = np.array([s[metric] for s in scored], dtype=float)
            entry[f"{metric}_mean"] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
            entry[f"{metric}_std"] = float(np.nanstd(v)) if np.isfinite(v).any() else float("nan")
        pooled = _scores_from_confusion(confusion[m][None])
        for metric, value in zip(("accuracy", "mean_f1"), pooled):
            entry[f"{metric}_pooled"] = float(value[0])
            entry[f"{metric}_ci_low"], entry[f"{metric}_ci_high"] = (float(x) for x in ci[metric])
        summary.append(entry)
    tidy = pd.DataFrame(rows)
    summ = pd.DataFrame(summary)
    write_atomic(out / "results.csv", tidy.to_csv(index=False))
    write_atomic(out / "results.json", tidy.to_json(orient="records", indent=1))
    write_atomic(out / "summary.csv", summ.to_csv(index=False))
    write_atomic(out / "summary.md", summary_markdown(summ, resolved))
    ps = pd.DataFrame(per_state).T.reindex(methods)
    write_atomic(out / "per_state_f1.csv", ps.to_csv(index_label="method"))
    write_atomic(out / "per_state_f1.md", _markdown(ps.reset_index(names="method"), floatfmt=".3f"))
    write_atomic(out / "per_state.csv", pd.DataFrame(state_rows).to_csv(index=False))  # P/R/F1/support per fold
    for m in methods:
        write_atomic(out / "confusion" / f"{m}.csv",
                     pd.DataFrame(confusion[m], index=states, columns=states).to_csv(index_label="true \\ estimate"))
    _plots(out, summ, confusion, states, resolved)
    return {"summary": summ, "per_state": ps}


def summary_markdown(summ: pd.DataFrame, resolved: dict) -> str:
    title = PROTOCOL_TITLES.get(resolved["protocol"], resolved["protocol"])
    lines = [f"# {resolved['dataset_name']}: {title}", "",
             f"{len(resolved['folds'])} folds; labels `{resolved['labels']}`; backbone `{resolved['backbone']}` "
             f"({resolved['backbone_fingerprint']}); nistbench {resolved['nistbench']}. Mean ± std over folds; "
             f"then the score of all test frames pooled, with its 95% bootstrap interval over test runs. Pooled "
             f"mean F1 can exceed the folds' mean: a fold whose test runs have few frames of a state scores "
             f"that state's F1 on little data.", "",
             "| method | accuracy | mean F1 | latency s | missed | NLL | fit s |", "|---|---|---|---:|---:|---:|---:|"]
    for r in summ.itertuples():
        lines.append(f"| {r.method} | {r.accuracy_mean:.3f} ± {r.accuracy_std:.3f}; {r.accuracy_pooled:.3f} "
                     f"[{r.accuracy_ci_low:.3f}, {r.accuracy_ci_high:.3f}] | {r.mean_f1_mean:.3f} ± "
                     f"{r.mean_f1_std:.3f}; {r.mean_f1_pooled:.3f} "
                     f"[{r.mean_f1_ci_low:.3f}, {r.mean_f1_ci_high:.3f}] | "
                     f"{r.latency_s_mean:.2f} | {r.missed_mean:.2f} | {r.nll_mean:.2f} | {r.fit_s_mean:.1f} |")
    return "\n".join(lines) + "\n"


def _markdown(df: pd.DataFrame, floatfmt: str) -> str:
    head = "| " + " | ".join(map(str, df.columns)) + " |"
    sep = "|" + "|".join("---" for _ in df.columns) + "|"
    body = ["| " + " | ".join(format(v, floatfmt) if isinstance(v, float) else str(v) for v in row) + " |"
            for row in df.itertuples(index=False)]
    return "\n".join([head, sep, *body]) + "\n"


def _plots(out: Path, summ: pd.DataFrame, confusion: dict, states: list[str], resolved: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.6))
    _bars(ax, summ, PROTOCOL_TITLES.get(resolved["protocol"], resolved["protocol"]))
    _save(fig, out / "scores.png")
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
        _save(fig, out / "confusion" / f"{m}.png")
    both = {p: out.parent / p / "summary.csv" for p in PROTOCOL_TITLES}
    if all(p.exists() for p in both.values()):
        fig, axes = plt.subplots(1, 2, figsize=(14, 3.8), sharey=True)
        for ax, (p, path) in zip(axes, both.items()):
            _bars(ax, pd.read_csv(path), PROTOCOL_TITLES[p])
        _save(fig, out.parent / "summary.png")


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


def _save(fig, path: Path) -> None:
    import io

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    write_atomic(path, buf.getvalue())
