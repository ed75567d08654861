"""``nistbench regression`` and ``nistbench report``: the CI regression against the expected numbers
(``nistbench.bench.regression``), and a results folder's tables and plots re-rendered from what it stores
(``nistbench.online.launch.rerender``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from nistbench.cli.common import Command, error, on_interrupt, out, say, typer_app

commands = typer_app()


@commands.command(cls=Command,
                  short_help="The CI regression: nist-sim-ci against the expected numbers.")
def regression(
    work: Annotated[Path, typer.Option(help="Folder for the CI dataset, its labels and results (kept, resumed).")]
    = Path("data"),
    refresh: Annotated[bool, typer.Option("--refresh", show_default=False,
                                          help="Rewrite benchmarks/expected/nist-sim-ci.json with these "
                                               "numbers (on purpose: a method changed).")] = False,
    jobs: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 2,
) -> None:
    """The CI regression benchmark: record nist-sim-ci, run kfold on every method, compare with the expected
    numbers; exit 1 if any method's accuracy or mean F1 moved beyond the tolerance."""
    from rich.table import Table

    from nistbench.bench.regression import run_regression

    on_interrupt(f"the dataset, labels and results in {work} are kept; the same command resumes")
    r = run_regression(work, jobs=jobs, refresh=refresh, progress=True, log=say)
    table = Table("method", "metric", "expected", "measured", "delta", "", title="nist-sim-ci regression")
    for row in r.table.itertuples():
        table.add_row(row.method, row.metric, f"{row.expected}", f"{row.measured}", f"{row.delta:+.4f}"
                      if row.delta is not None and row.delta == row.delta else "-", "ok" if row.ok else "MOVED")
    out.print(table)
    if r.failed:
        error("regression:", f"{len(r.failed)} number(s) moved beyond the tolerance: " + "; ".join(r.failed))
        raise typer.Exit(1)
    out.print("every method within tolerance")


@commands.command(cls=Command,
                  short_help="Re-render a results folder's tables and plots from its stored cells or trials.")
def report(folder: Annotated[Path, typer.Argument(metavar="FOLDER", help="An eval or online results folder.")]
           ) -> None:
    """Re-write an eval or online results folder's tables and plots from what it stores (the configuration and
    the cells, or the trials and their decisions); nothing is fitted, simulated or read from the dataset."""
    from nistbench.online.launch import rerender

    if rerender(folder) == "online":
        out.print(f"re-rendered {folder}/ from its trials (summary.md, failures.csv, paired.csv, success.png, "
                  f"failures.png)")
    else:
        out.print(f"re-rendered {folder}/ from its cells (summary.md, paired.csv, predicates.md, calibration.csv, "
                  f"results.csv/json, per_state_f1, confusion/, plots)")
