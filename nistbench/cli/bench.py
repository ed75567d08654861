"""``nistbench splits``, ``fit``, ``eval`` and ``efficiency``: a dataset's split files, one method fitted and saved
(``nistbench.estimation.fitting``), the benchmark and its data-efficiency curves (``nistbench.bench.launch``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from nistbench.cli.common import (
    BENCHMARK_BACKBONE,
    DEFAULT_BACKBONE,
    EXECUTOR,
    PUBLISH,
    RAY_ADDRESS,
    ROOT,
    Command,
    Default,
    names,
    on_interrupt,
    out,
    say,
    typer_app,
)

commands = typer_app()


def _default_method() -> str:
    from nistbench.estimation.registry import DEFAULT_METHOD

    return DEFAULT_METHOD


@commands.command(cls=Command,
                  short_help="Write a dataset's kfold, leave-one-task-out and family splits.")
def splits(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Folder for kfold.json, loto.json and "
                                                           "family.json (default: labels/splits/<dataset>).")]
    = None,
    seed: Annotated[int, typer.Option(help="Seed of the stratified shuffles.")] = 0,
    overwrite: Annotated[bool, typer.Option("--overwrite", show_default=False,
                                            help="Replace existing split files.")] = False,
) -> None:
    """Write the kfold, leave-one-task-out and family splits of a dataset's runs (runs are the unit); loto only
    for a dataset of two tasks or more, family only for one with tasks of both groups (pegs and connectors), by
    the families its runs record."""
    from nistbench.bench.launch import write_splits

    write_splits(dataset, out=out_dir, seed=seed, overwrite=overwrite, say=say)


@commands.command(cls=Command,
                  short_help="Fit one method on a labelled dataset and save it (.nbm).")
def fit(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    method: Annotated[str, typer.Option(help="Method name (Pred, State, Filter, Manual, Pred-MF, ...; any case).")]
    = Default(_default_method),
    labels: Annotated[str, typer.Option(help="Label set: an annotator name under labels/<dataset>/, or a folder.")]
    = "truth",
    out_path: Annotated[Optional[Path], typer.Option("--out", help="Saved estimator (default: "
                                                               "models/<dataset>/<method>.nbm).")] = None,
    backbone: Annotated[str, typer.Option(help="Image backbone: 'nist-simclr' or a checkpoint file.")]
    = DEFAULT_BACKBONE,
    val_fraction: Annotated[float, typer.Option(min=0.05, max=0.95, help="Share of runs for validation.")] = 0.25,
    seed: Annotated[int, typer.Option(help="Seed of the run split and of the method.")] = 0,
    root: Annotated[Path, ROOT] = Path("labels"),
) -> None:
    """Fit one method on a labelled dataset (runs split into training and validation) and save it."""
    from nistbench.estimation.fitting import fit_to_file

    saved = fit_to_file(dataset, method, out=out_path, labels=labels, backbone=backbone, val_fraction=val_fraction,
                        seed=seed, labels_root=root, progress=True)
    r = saved.result
    out.print(f"{saved.method} fitted on {len(r.train_runs)} runs in {r.seconds:.1f} s; on the {len(r.val_runs)} "
              f"validation runs: accuracy {r.scores['accuracy']:.3f}, mean F1 {r.scores['mean_f1']:.3f} "
              f"(optimistic: they took part in fitting; `nistbench eval` scores held-out runs)")
    out.print(f"wrote {saved.path}")


@commands.command("eval", cls=Command,
                  short_help="Benchmark every method: kfold, leave one task or family out.")
def eval_(
    dataset: Annotated[Path, typer.Option("--dataset", help="Dataset folder.")],
    protocol: Annotated[str, typer.Option(help="kfold (5 folds over runs), loto (leave one task out) or "
                                               "family (train on the pegs, test on the connectors, and the "
                                               "reverse).")],
    methods: Annotated[Optional[str], typer.Option(help="Comma-separated methods (default: the paper's eight, "
                                                        "State-HF, Filter-HF).")] = None,
    jobs: Annotated[int, typer.Option(min=1, help="Folds (and the image embeddings of runs not cached yet) run in "
                                                  "parallel processes.")] = 1,
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Results folder (default: "
                                                               "results/<dataset>/<protocol>).")] = None,
    publish: Annotated[bool, PUBLISH] = False,
    labels: Annotated[str, typer.Option(help="Label set: annotator name under labels/<dataset>/, or a folder.")]
    = "truth",
    splits_file: Annotated[Optional[Path], typer.Option("--splits", help="Split file (default: the published "
                                                                        "labels/splits/<dataset>/<protocol>.json).")]
    = None,
    backbone: Annotated[str, typer.Option(help="Image backbone: 'imagenet-mobilenetv2', 'nist-simclr' (not for "
                                               "loto or family: it saw every task) or a checkpoint file.")]
    = BENCHMARK_BACKBONE,
    seeds: Annotated[int, typer.Option(help="Training seeds per method and fold (random_state 0, 1, ...).")] = 3,
    rerun: Annotated[bool, typer.Option("--rerun", show_default=False, help="Redo finished cells too.")] = False,
    root: Annotated[Path, ROOT] = Path("labels"),
    executor: Annotated[str, EXECUTOR] = "local",
    ray_address: Annotated[Optional[str], RAY_ADDRESS] = None,
) -> None:
    """Train and score every method on every fold of a protocol and seed; write tables, plots and the
    configuration."""
    from rich.table import Table

    from nistbench.bench.launch import run_eval

    on_interrupt("finished cells are kept; run the same command again to resume")
    r = run_eval(dataset, protocol, methods=names(methods), labels=labels, labels_root=root, splits=splits_file,
                 backbone=backbone, seeds=seeds, out=out_dir, publish=publish, jobs=jobs, rerun=rerun,
                 executor=executor, ray_address=ray_address, progress=True, log=say)
    import pandas as pd

    summ = pd.read_csv(r.path / "summary.csv")
    table = Table("method", "accuracy", "mean F1", "acc 95% CI", "latency s", "missed", "NLL", "ECE", "fit s",
                  title=f"{r.config.dataset_name}: {protocol}, {len(summ)} methods x {seeds} seed(s)")
    for m in summ.itertuples():
        table.add_row(m.method, f"{m.accuracy_mean:.3f} ± {m.accuracy_std:.3f}",
                      f"{m.mean_f1_mean:.3f} ± {m.mean_f1_std:.3f}", f"[{m.accuracy_ci_low:.3f}, "
                      f"{m.accuracy_ci_high:.3f}]", f"{m.latency_s_mean:.2f}", f"{m.missed_mean:.2f}",
                      f"{m.nll_mean:.2f}", f"{m.ece_pooled:.3f}", f"{m.fit_s_mean:.1f}")
    out.print(table)
    out.print(f"wrote {r.path}/ (summary.md, paired.csv, predicates.md, calibration.csv, reliability.png, "
              f"results.csv/json, per_state_f1, confusion/, scores.png)")


@commands.command(cls=Command,
                  short_help="Data-efficiency curves: accuracy vs training runs per task.")
def efficiency(
    dataset: Annotated[Path, typer.Option("--dataset", help="Dataset folder.")],
    protocol: Annotated[str, typer.Option(help="kfold, loto or family.")],
    sizes: Annotated[str, typer.Option(help="Training runs per task, comma-separated ('all': every run).")]
    = "1,2,4,8,all",
    methods: Annotated[Optional[str], typer.Option(help="Comma-separated methods (default: Pred, State, Filter "
                                                        "and their -MF/-Image ablations).")] = None,
    jobs: Annotated[int, typer.Option(min=1, help="Cells run in parallel processes.")] = 1,
    seeds: Annotated[int, typer.Option(help="Training seeds per method and fold.")] = 3,
    results: Annotated[Optional[Path], typer.Option(help="Results folder of the dataset (default: "
                                                         "results/<dataset>).")] = None,
    publish: Annotated[bool, PUBLISH] = False,
    labels: Annotated[str, typer.Option(help="Label set: annotator name under labels/<dataset>/, or a folder.")]
    = "truth",
    backbone: Annotated[str, typer.Option(help="Image backbone (as for eval).")] = BENCHMARK_BACKBONE,
    root: Annotated[Path, ROOT] = Path("labels"),
    executor: Annotated[str, EXECUTOR] = "local",
    ray_address: Annotated[Optional[str], RAY_ADDRESS] = None,
) -> None:
    """Data-efficiency curves: the benchmark with 1, 2, 4, 8 and all training runs per task in every fold."""
    from nistbench.bench.launch import run_efficiency

    on_interrupt("finished cells are kept; run the same command again to resume")
    path = run_efficiency(dataset, protocol, sizes, methods=names(methods), labels=labels, labels_root=root,
                          backbone=backbone, seeds=seeds, results=results, publish=publish, jobs=jobs,
                          executor=executor, ray_address=ray_address, progress=True, log=say)
    out.print(f"wrote {path}/{protocol}.csv, .md and .png")
