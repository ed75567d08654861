"""``nistbench online``: the closed loop, estimators driving the insertion in simulation
(``nistbench.online.launch``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from nistbench.cli.common import (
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
    typer_app,
)

commands = typer_app()


def _paper_tasks() -> str:
    from nistbench.online.config import PAPER_TASKS

    return ",".join(PAPER_TASKS)


def _paper_methods() -> str:
    from nistbench.online.config import PAPER_METHODS

    return ",".join(m.lower() for m in PAPER_METHODS)


@commands.command(cls=Command,
                  short_help="Closed loop: estimators drive the insertion in simulation.")
def online(
    dataset: Annotated[Path, typer.Option("--dataset", help="Labelled simulated training dataset; its settings "
                                                            "are the trials' simulation settings.")]
    = Path("data/nist-sim-v1"),
    tasks: Annotated[str, typer.Option(help="Comma-separated tasks.")] = Default(_paper_tasks),
    trials: Annotated[Optional[int], typer.Option(min=1, help="Trials per task and method (default 20; "
                                                              "--quick: 2).")] = None,
    methods: Annotated[str, typer.Option(help="Comma-separated methods: any estimator (pred, state, filter, "
                                              "pred-mf, ...), manual (the open-loop policy: no retry), "
                                              "manual-retry (its thresholds driving the estimators' state "
                                              "machine), oracle (the ground truth as the estimate).")]
    = Default(_paper_methods),
    jobs: Annotated[int, typer.Option(min=1, help="Trials (and model trainings) run in parallel processes.")] = 1,
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Results folder (default: "
                                                               "results/<dataset>/online).")] = None,
    publish: Annotated[bool, PUBLISH] = False,
    labels: Annotated[str, typer.Option(help="Label set: annotator name under labels/<dataset>/, or a folder.")]
    = "truth",
    backbone: Annotated[str, typer.Option(help="Image backbone: 'nist-simclr' or a checkpoint file.")]
    = DEFAULT_BACKBONE,
    time_limit: Annotated[float, typer.Option("--time-limit", min=1.0, help="A trial fails past this (s).")]
    = 60.0,
    confirm_frames: Annotated[int, typer.Option("--confirm-frames", min=1, help="The state machine acts on an "
                                                "estimate held this many camera frames in a row.")] = 2,
    max_resets: Annotated[int, typer.Option("--max-resets", min=0, help="Resets after a FALLEN estimate before "
                                            "the machine gives up.")] = 3,
    drop_trigger: Annotated[bool, typer.Option("--drop-trigger", show_default=False,
                                               help="The search's own drop threshold also switches to Insert "
                                                    "(default: the estimate alone).")] = False,
    quick: Annotated[bool, typer.Option("--quick", show_default=False,
                                        help="Test scale: 2 trials, 64 px images, a 10 s open-loop search, "
                                             "30 s limit, 3 training epochs.")] = False,
    rerun: Annotated[bool, typer.Option("--rerun", show_default=False,
                                        help="Redo finished models and trials too.")] = False,
    replay: Annotated[bool, typer.Option("--replay", show_default=False,
                                         help="Then score each model on the Oracle's trials and on its own "
                                              "against the ground truth (replay.csv; needs oracle in "
                                              "--methods).")] = False,
    train_trials: Annotated[Optional[Path], typer.Option("--train-trials", help="An earlier experiment's folder: "
                                                         "its recorded trials join the training runs (a separate "
                                                         "experiment; default folder results/<dataset>/"
                                                         "online-with-trials).")] = None,
    seed: Annotated[Optional[int], typer.Option(min=0, help="Trial k of task t has seed SEED + 1000 index(t) + k "
                                                            "(default 700000); it also seeds the models' "
                                                            "training split.")] = None,
    model_seeds: Annotated[int, typer.Option("--model-seeds", min=1, help="Training seeds per learned model "
                                             "(random_state SEED, SEED + 1, ...), each driving the same trials; "
                                             "successes pooled over them.")] = 1,
    root: Annotated[Path, ROOT] = Path("labels"),
    executor: Annotated[str, EXECUTOR] = "local",
    ray_address: Annotated[Optional[str], RAY_ADDRESS] = None,
) -> None:
    """Closed loop: each estimator drives the insertion state machine in simulation; success table, failure
    breakdown, plots, and every trial as an MCAP run with its belief and decisions; with --replay, each model's
    accuracy on trials the Oracle drove against its accuracy on its own (the closed loop's shift); with
    --train-trials, models trained with an earlier experiment's trials too."""
    from nistbench.online.launch import run

    on_interrupt("finished models and trials are kept; run the same command again to resume")
    r = run(dataset, out=out_dir, publish=publish, jobs=jobs, rerun=rerun, replay=replay, executor=executor,
            ray_address=ray_address, progress=True, tasks=names(tasks), trials=trials, methods=names(methods),
            labels=labels, labels_root=str(root), backbone=backbone, quick=quick, time_limit_s=time_limit,
            confirm_frames=confirm_frames, max_resets=max_resets, drop_trigger=drop_trigger,
            train_trials=train_trials, seed=seed, model_seeds=model_seeds)
    import pandas as pd
    from rich.table import Table

    from nistbench.online.report import success_table

    summ = pd.read_csv(r.path / "summary.csv")
    wide = success_table(summ, list(r.config.tasks))
    table = Table(*wide.columns, title=f"closed loop on {dataset.name}: {r.config.trials} trials per task (simulated)")
    for row in wide.itertuples(index=False):
        table.add_row(*map(str, row))
    out.print(table)
    result = r.result
    out.print(f"{result.ran} trial(s) run, {len(result.trials) - result.ran} kept, in {result.seconds:.0f} s; "
              f"wrote {r.path}/ (summary.md, trials.csv, failures.csv, paired.csv, success.png, runs/)")
    if replay:
        table = Table("task", "method", "trials", "accuracy", "mean F1",
                      title="each model against the ground truth: replayed on the Oracle's trials / on its own")
        for (task, method, model_seed), g in r.scores.groupby(["task", "method", "model_seed"], sort=False):
            by = g.set_index("source").reindex(["replay", "own"])
            both = lambda col, fmt: " / ".join("-" if pd.isna(v) else format(v, fmt) for v in by[col])  # noqa: E731
            table.add_row(task, method + (f" (seed {model_seed})" if model_seed else ""), both("trials", ".0f"),
                          both("accuracy", ".3f"), both("mean_f1", ".3f"))
        out.print(table)
        out.print(f"wrote {r.path}/replay.csv, replay_confusions.csv")
