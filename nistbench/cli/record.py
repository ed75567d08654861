"""``nistbench record``: runs from the MuJoCo simulation or the scripted stand-in (``nistbench.sim.record``)."""

from __future__ import annotations

import logging
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from nistbench.cli.common import EXECUTOR, RAY_ADDRESS, Command, on_interrupt, out, typer_app
from nistbench.sim.record import DEFAULT_SOURCE, SOURCES

log = logging.getLogger(__name__)
commands = typer_app()

Source = Enum("Source", {s: s for s in SOURCES}, type=str)


@commands.command(cls=Command,
                  short_help="Record runs: the MuJoCo simulation of the 8 tasks, or the scripted stand-in.")
def record(
    out_dir: Annotated[Path, typer.Option("--out", help="Dataset folder to write (runs/, manifest, definition).")],
    source: Annotated[Source, typer.Option(help="Where the runs come from: the MuJoCo simulation, or the "
                                                "kinematic scripted stand-in.")] = Source[DEFAULT_SOURCE],
    definition: Annotated[Optional[Path], typer.Option(
        help="Dataset definition file (sim); default: the nist-sim-v1 settings, as in "
             "benchmarks/datasets/nist-sim-v1.yaml.")]
    = None,
    tasks: Annotated[Optional[str], typer.Option(help="'all' (default) or comma-separated task names (sim).")] = None,
    runs_per_task: Annotated[Optional[int], typer.Option(min=1, help="Runs per task (sim; default 15).")] = None,
    image_px: Annotated[Optional[int], typer.Option(help="Camera image size in pixels, e.g. 500 (sim; default 128).")]
    = None,
    image_rate: Annotated[Optional[int], typer.Option(help="Camera and ground-truth rate in Hz (sim; default 10).")]
    = None,
    signal_rate: Annotated[Optional[int], typer.Option(help="Pose/twist/wrench rate in Hz (sim; default 100).")]
    = None,
    quick: Annotated[bool, typer.Option("--quick", show_default=False,
                                        help="Test scale: one short run per task, 64 px (sim).")]
    = False,
    jobs: Annotated[int, typer.Option(min=1, help="Worker processes (sim).")] = 1,
    runs: Annotated[int, typer.Option(min=1, help="Number of runs (scripted).")] = 4,
    seed: Annotated[Optional[int], typer.Option(help="Base seed (sim: of the definition; scripted: run k "
                                                     "uses seed + k).")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", show_default=False,
                                            help="Rewrite runs that exist.")] = False,
    executor: Annotated[str, EXECUTOR] = "local",
    ray_address: Annotated[Optional[str], RAY_ADDRESS] = None,
) -> None:
    """Record runs into a dataset: simulated insertions (default) or the scripted stand-in."""
    from nistbench.sim.record import record as record_runs

    on_interrupt(f"finished runs in {out_dir} are kept; the same command resumes")
    r = record_runs(out_dir, source=source.value, definition=definition, tasks=tasks, runs_per_task=runs_per_task,
                    image_px=image_px, image_rate=image_rate, signal_rate=signal_rate, quick=quick, jobs=jobs,
                    runs=runs, seed=seed, overwrite=overwrite, executor=executor, ray_address=ray_address,
                    progress=True)
    if r.source == "scripted":
        out.print(f"wrote {r.written} run(s), kept {r.kept} existing, in {out_dir} ({r.runs} runs)")
        return
    from rich.table import Table

    from nistbench.sim.dataset import FAILURE_REASONS

    table = Table("task", "runs", "success", *FAILURE_REASONS.values(), title="outcomes per task")
    for task in r.tasks:
        row = r.outcomes.get(task, {})
        table.add_row(task, str(sum(row.values())), str(row.get("fully inserted", 0)),
                      *(str(row.get(reason, 0)) for reason in FAILURE_REASONS))
    out.print(table)
    if r.truth_jumps:
        log.warning("%d ground-truth transition(s) the domain does not allow (see docs/simulator.md, ground truth)",
                    r.truth_jumps)
    speed = f", {r.sim_s / r.wall_s:.1f} simulated s per worker-second" if r.wall_s > 0 else ""
    out.print(f"wrote {r.written} run(s), kept {r.kept} existing, in {out_dir} ({r.runs} runs{speed})")
