"""``nistbench info`` and ``nistbench doctor``: what a run or a dataset holds, and a recording's end-to-end check
(``nistbench.recording``). A ROS bag given to either is one line naming the import command."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Optional

import typer

from nistbench.cli.common import Command, error, out, styled, typer_app
from nistbench.errors import FormatError, NotMcapError

log = logging.getLogger(__name__)
commands = typer_app()


@commands.command(cls=Command,
                  short_help="A run's channels, rates and outcome, or a dataset's runs per task.")
def info(path: Annotated[Path, typer.Argument(metavar="PATH", help="A run (.mcap) or a dataset folder.")]) -> None:
    """Channels, rates, duration, frames, task and outcome of a run, or a dataset's runs; exit 2 if a run's
    channels, schemas or format version are not v1 (`nistbench doctor` checks the content)."""
    if path.is_dir():
        if not (path / "manifest.parquet").exists() and not (path / "runs").is_dir():
            _refuse_foreign(path)  # a rosbag2 folder
        _dataset_info(path)
    else:
        _run_info(path)


def _run_info(path: Path) -> None:
    from rich.table import Table

    from nistbench.recording.summary import format_problems, summarize

    doctor_hint = f"run `nistbench doctor {path}` for the content checks"
    try:
        s = summarize(path)
    except NotMcapError:  # a ROS 1 or SQLite3 bag, or not a recording at all
        _refuse_foreign(path)
        raise
    except FormatError as exc:  # the metadata (format version among it): nothing to show
        _refuse_foreign(path)
        if "nistbench doctor" in exc.message:
            raise
        raise FormatError(f"{exc.message}; {doctor_hint}", path=exc.path) from None
    i = s.info
    out.print(styled((str(path), "bold"), "  run ", (str(i.run_id), "cyan"), "  task ", (str(i.task), "cyan"),
                     f"  source {i.source}  seed {i.seed}  outcome ", (str(i.outcome), "bold")))
    out.print(f"duration {s.duration_s:.2f} s  frames {s.frames}  size {s.size_bytes / 1e6:.2f} MB  "
              f"format v{i.format_version}  toolkit {i.toolkit_version}")
    if s.task is not None:
        t = s.task
        out.print(f"task {t.name} ({t.family}): part {_mm(t.part_dims_m)} mm, hole {_mm(t.hole_dims_m)} mm, "
                  f"clearance {t.clearance_m * 1e3:.3f} mm, depth {t.insertion_depth_m * 1e3:.1f} mm")
    table = Table("topic", "schema", "messages", "rate (Hz)")
    for c in s.channels:
        rate = f"{(c.messages - 1) / s.duration_s:.1f}" if c.messages > 1 and s.duration_s > 0 else "-"
        table.add_row(c.topic, c.schema, str(c.messages), rate)
    out.print(table)
    problems = format_problems(s)
    if problems:
        raise FormatError(f"{'; '.join(problems)}; {doctor_hint}", path=path)


def _refuse_foreign(path: Path) -> None:
    """One line, and the import command, for a ROS bag that is not a nistbench run (``info``, ``doctor``)."""
    from nistbench.io.bagfile import foreign_hint

    hint = foreign_hint(path)
    if hint is not None:
        raise FormatError(hint, path=path)


def _mm(dims: tuple[float, ...]) -> str:
    return " x ".join(f"{d * 1e3:g}" for d in dims)


def _dataset_info(path: Path) -> None:
    from rich.table import Table

    from nistbench.dataset import Dataset

    m = Dataset.open(path, progress=True).manifest
    out.print(styled((str(path), "bold"), f"  {len(m)} runs, {m['duration_s'].sum() / 60:.1f} min, "
                     f"{int(m['frames'].sum())} frames, {m['size_bytes'].sum() / 1e6:.1f} MB"))
    table = Table("task", "runs", "success", "failure", "other", "mean duration (s)", "frames")
    for task, g in m.groupby("task", sort=True):
        table.add_row(task, str(len(g)), str(int((g.outcome == "success").sum())),
                      str(int((g.outcome == "failure").sum())),
                      str(int((~g.outcome.isin(["success", "failure"])).sum())),
                      f"{g.duration_s.mean():.1f}", str(int(g.frames.sum())))
    out.print(table)


@commands.command(cls=Command,
                  short_help="Check a recording end to end; --recover rebuilds one after a crash.")
def doctor(
    path: Annotated[Path, typer.Argument(metavar="PATH", help="A run (.mcap, or .mcap.partial after a crash).")],
    recover: Annotated[bool, typer.Option("--recover", show_default=False,
                                          help="Write a readable file from the intact records.")] = False,
    out_path: Annotated[Optional[Path], typer.Option("--out", help="Where --recover writes.")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", show_default=False,
                                            help="Let --recover replace an existing --out.")] = False,
) -> None:
    """Check a recording end to end (CRCs, channels, timestamps, values, images); exit 2 if anything is wrong."""
    from nistbench.recording import doctor as doc

    if recover:
        r = doc.recover(path, out_path, overwrite=overwrite)
        for p in r.problems:
            log.warning("%s: %s", path, p.message)
        total = sum(r.messages.values())
        out.print(f"recovered {total} messages ({r.chunks_kept} chunks kept, {r.chunks_skipped} skipped) "
                  f"-> {r.target}")
        report = doc.check(r.target)
    else:
        try:
            report = doc.check(path)
        except NotMcapError:
            _refuse_foreign(path)
            raise
    if report.ok:
        run = report.run
        out.print(styled(("ok", "green"), f" {report.path}: run {run.run_id}, {run.duration_s:.2f} s, "
                         f"{len(run.streams.get('image', []))} frames, outcome {run.info.outcome}"))
        return
    if not recover:
        _refuse_foreign(path)  # a ROS bag, not a nistbench run: one line with the import command
    for p in report.problems:
        error("error:", f"{report.path}: {p.message}")
    raise typer.Exit(2)
