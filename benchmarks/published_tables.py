"""Print the markdown tables of docs/benchmarks.md from a dataset's published results (no statistic is computed
here: every number is read from the files `nistbench eval` and `nistbench efficiency` wrote).

    python benchmarks/published_tables.py benchmarks/results/nist-sim-v1
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

PAPER = {"Pred": "0.92 / 0.67 | 0.80", "State": "0.81 | 0.38", "Filter": "0.85 / 0.53 |"}
PROTOCOLS = ("kfold", "loto", "family")


def _cell(r, metric: str) -> str:
    return f"{r[f'{metric}_mean']:.3f} ± {r[f'{metric}_std']:.3f}"


def main_table(results: Path) -> str:
    kfold = pd.read_csv(results / "kfold" / "summary.csv").set_index("method")
    loto_csv = results / "loto" / "summary.csv"
    loto = pd.read_csv(loto_csv).set_index("method") if loto_csv.exists() else pd.DataFrame()
    lines = ["| method | kfold accuracy | kfold mean F1 | loto accuracy | loto mean F1 | loto pooled accuracy [95%] "
             "| paper kfold acc / F1 | paper loto acc |", "|---|---:|---:|---:|---:|---|---|---|"]
    for m in kfold.index:
        k, lo = kfold.loc[m], loto.loc[m] if m in loto.index else None
        loto_cells = (f"{_cell(lo, 'accuracy')} | {_cell(lo, 'mean_f1')} | {lo.accuracy_pooled:.3f} "
                      f"[{lo.accuracy_ci_low:.3f}, {lo.accuracy_ci_high:.3f}]") if lo is not None else "| |"
        lines.append(f"| {m} | {_cell(k, 'accuracy')} | {_cell(k, 'mean_f1')} | {loto_cells} | "
                     f"{PAPER.get(m, '|')} |")
    return "\n".join(lines)


def seeds_table(results: Path) -> str:
    kfold = pd.read_csv(results / "kfold" / "summary.csv")
    lines = ["| method | accuracy seed std | mean F1 seed std | ECE | NLL |", "|---|---:|---:|---:|---:|"]
    for r in kfold.itertuples():
        lines.append(f"| {r.method} | {r.accuracy_seed_std:.4f} | {r.mean_f1_seed_std:.4f} | {r.ece_pooled:.3f} | "
                     f"{r.nll_mean:.2f} |")
    return "\n".join(lines)


def paired_table(results: Path) -> str:
    tables = {p: pd.read_csv(results / p / "paired.csv") for p in PROTOCOLS if (results / p / "paired.csv").exists()}
    shown = [p for p in PROTOCOLS if p in tables] if "family" in tables else ["kfold", "loto"]
    lines = ["| method | " + " | ".join(f"{p} {m} − Pred" for p in shown for m in ("accuracy", "mean F1")) + " |",
             "|---|" + "---|" * (2 * len(shown))]
    for m in tables["kfold"].method.unique():
        cells = []
        for p in shown:
            for metric in ("accuracy", "mean_f1"):
                if p not in tables:
                    cells.append("")
                    continue
                r = tables[p][(tables[p].method == m) & (tables[p].metric == metric)]
                if not len(r):
                    cells.append("")
                    continue
                r = r.iloc[0]
                text = f"{r.difference:+.3f} [{r.ci_low:+.3f}, {r.ci_high:+.3f}]"
                cells.append(f"**{text}**" if r.significant else text)
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def loto_tasks(results: Path) -> str:
    tidy = pd.read_csv(results / "loto" / "results.csv")
    acc = tidy[tidy.metric == "accuracy"].groupby(["task", "method"]).value.mean().unstack()
    methods = [m for m in pd.read_csv(results / "loto" / "summary.csv").method if m in acc.columns]
    lines = ["| held-out task | " + " | ".join(methods) + " |", "|---|" + "---:|" * len(methods)]
    for task, row in acc.iterrows():
        lines.append(f"| {task} | " + " | ".join(f"{row[m]:.3f}" for m in methods) + " |")
    return "\n".join(lines)


def predicates(results: Path) -> str:
    out = []
    for p in PROTOCOLS:
        if not (results / p / "predicates.csv").exists():
            continue
        df = pd.read_csv(results / p / "predicates.csv")
        df = df[df.method == "Pred"].groupby("predicate", sort=False)[["tp", "fp", "fn", "tn"]].sum()
        n = df.sum(axis=1)
        out.append(pd.DataFrame({f"{p} accuracy": (df.tp + df.tn) / n, f"{p} precision": df.tp / (df.tp + df.fp),
                                 f"{p} recall": df.tp / (df.tp + df.fn)}))
    table = pd.concat(out, axis=1)
    lines = ["| predicate | " + " | ".join(table.columns) + " |", "|---|" + "---:|" * len(table.columns)]
    lines += [f"| {name} | " + " | ".join(f"{v:.3f}" for v in row) + " |" for name, row in table.iterrows()]
    return "\n".join(lines)


def efficiency(results: Path, protocol: str = "kfold") -> str:
    path = results / "efficiency" / f"{protocol}.csv"
    if not path.exists():
        return f"(no {protocol} efficiency curve)"
    curve = pd.read_csv(path)
    sizes = list(dict.fromkeys(curve.train_runs.astype(str)))
    lines = ["| method | " + " | ".join(f"{s} run(s)/task" for s in sizes) + " |", "|---|" + "---:|" * len(sizes)]
    for m, g in curve.groupby("method", sort=False):
        by = g.set_index(g.train_runs.astype(str))
        lines.append(f"| {m} | " + " | ".join(f"{by.loc[s, 'accuracy_mean']:.3f} / {by.loc[s, 'mean_f1_mean']:.3f}"
                                             for s in sizes) + " |")
    return "\n".join(lines)


def drops(results: Path) -> str:
    """Each method's accuracy and mean F1 under kfold, loto and family (fold means), and the drop from kfold."""
    tables = {p: pd.read_csv(results / p / "summary.csv").set_index("method") for p in PROTOCOLS
              if (results / p / "summary.csv").exists()}
    if "kfold" not in tables:
        return "(not published: kfold)"
    shown = [p for p in PROTOCOLS if p in tables]
    lines = ["| method | " + " | ".join([*shown, *(f"kfold -> {p}" for p in shown[1:])]) + " |",
             "|---|" + "---:|" * (2 * len(shown) - 1)]
    for m in tables["kfold"].index:
        rows = {p: tables[p].loc[m] for p in shown if m in tables[p].index}
        cells = [f"{rows[p].accuracy_mean:.3f} / {rows[p].mean_f1_mean:.3f}" if p in rows else "" for p in shown]
        k = rows["kfold"]
        cells += [f"{rows[p].accuracy_mean - k.accuracy_mean:+.3f} / {rows[p].mean_f1_mean - k.mean_f1_mean:+.3f}"
                  if p in rows else "" for p in shown[1:]]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def family_groups(results: Path) -> str:
    """Under family, per method: accuracy / mean F1 (mean over the group's folds) and the pooled accuracy with its
    interval, testing on each held-out group (``family/per_group.csv``)."""
    groups = pd.read_csv(results / "family" / "per_group.csv")
    order = list(dict.fromkeys(groups["group"]))
    lines = ["| method | " + " | ".join(f"tested on the {g}s" for g in order) + " |", "|---|" + "---|" * len(order)]
    for m, g in groups.groupby("method", sort=False):
        by = g.set_index("group")
        lines.append(f"| {m} | " + " | ".join(
            f"{by.at[x, 'accuracy_mean']:.3f} / {by.at[x, 'mean_f1_mean']:.3f} (pooled "
            f"{by.at[x, 'accuracy_pooled']:.3f} [{by.at[x, 'accuracy_ci_low']:.3f}, {by.at[x, 'accuracy_ci_high']:.3f}])"
            for x in order) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path)
    args = ap.parse_args()
    for title, fn in (("main", main_table), ("seeds, calibration", seeds_table), ("paired", paired_table),
                      ("loto per task", loto_tasks), ("predicates (Pred)", predicates),
                      ("efficiency kfold (accuracy / mean F1)", efficiency),
                      ("efficiency loto (accuracy / mean F1)", lambda r: efficiency(r, "loto")),
                      ("kfold -> loto -> family (accuracy / mean F1, fold means)", drops),
                      ("family per held-out group", family_groups)):
        try:
            text = fn(args.results)
        except FileNotFoundError as exc:  # a protocol not published for this dataset
            text = f"(not published: {Path(exc.filename).relative_to(args.results)})"
        print(f"## {title}\n\n{text}\n")


if __name__ == "__main__":
    main()
