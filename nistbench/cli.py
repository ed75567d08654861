"""The ``nistbench`` command line. Each command parses its options and calls one library function."""

from __future__ import annotations

import sys
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.table import Table

from nistbench import __version__
from nistbench.errors import NistbenchError

app = typer.Typer(help="Symbolic state estimation for contact-rich robot insertion (NIST ATB1).",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
_WIDTH = None if sys.stdout.isatty() else 140  # rich would wrap piped output at 80 columns
out = Console(width=_WIDTH)
err = Console(stderr=True, width=None if sys.stderr.isatty() else 160)


def _fail(exc: NistbenchError) -> None:
    err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def _version(value: bool) -> None:
    if value:
        out.print(f"nistbench {__version__}")
        raise typer.Exit()


@app.callback()
def main(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                               help="Print the version and exit.")] = False) -> None:
    """nistbench: record, label, estimate and benchmark symbolic states of insertion runs."""


class Source(str, Enum):
    scripted = "scripted"


@app.command()
def record(
    out_dir: Annotated[Path, typer.Option("--out", help="Dataset folder to write (runs/ and manifest).")],
    source: Annotated[Source, typer.Option(help="Where the runs come from.")] = Source.scripted,
    runs: Annotated[int, typer.Option(min=1, help="Number of runs.")] = 4,
    seed: Annotated[int, typer.Option(help="Seed of the first run; run k uses seed + k.")] = 0,
    overwrite: Annotated[bool, typer.Option(help="Rewrite runs that exist.")] = False,
) -> None:
    """Record runs into a dataset (scripted stand-in source; the MuJoCo simulator replaces it)."""
    from nistbench.dataset import Dataset
    from nistbench.sources.scripted import record_dataset

    try:
        written, skipped = record_dataset(out_dir, runs=runs, seed=seed, overwrite=overwrite, progress=True)
        dataset = Dataset.open(out_dir)
    except NistbenchError as exc:
        _fail(exc)
    out.print(f"wrote {written} run(s), kept {skipped} existing, in {out_dir} ({len(dataset.run_ids)} runs)")


@app.command()
def info(path: Annotated[Path, typer.Argument(help="A run (.mcap) or a dataset folder.")]) -> None:
    """Channels, rates, duration, frames, task and outcome of a run, or a dataset's runs."""
    try:
        if path.is_dir():
            _dataset_info(path)
        else:
            _run_info(path)
    except NistbenchError as exc:
        _fail(exc)


def _run_info(path: Path) -> None:
    from nistbench.recording.summary import summarize

    s = summarize(path)
    i = s.info
    out.print(f"[bold]{path}[/]  run [cyan]{i.run_id}[/]  task [cyan]{i.task}[/]  source {i.source}  "
              f"seed {i.seed}  outcome [bold]{i.outcome}[/]")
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


def _mm(dims: tuple[float, ...]) -> str:
    return " x ".join(f"{d * 1e3:g}" for d in dims)


def _dataset_info(path: Path) -> None:
    from nistbench.dataset import Dataset

    m = Dataset.open(path, progress=True).manifest
    out.print(f"[bold]{path}[/]  {len(m)} runs, {m['duration_s'].sum() / 60:.1f} min, {int(m['frames'].sum())} "
              f"frames, {m['size_bytes'].sum() / 1e6:.1f} MB")
    table = Table("task", "runs", "success", "failure", "other", "mean duration (s)", "frames")
    for task, g in m.groupby("task", sort=True):
        table.add_row(task, str(len(g)), str(int((g.outcome == "success").sum())),
                      str(int((g.outcome == "failure").sum())),
                      str(int((~g.outcome.isin(["success", "failure"])).sum())),
                      f"{g.duration_s.mean():.1f}", str(int(g.frames.sum())))
    out.print(table)


@app.command()
def doctor(
    path: Annotated[Path, typer.Argument(help="A run (.mcap, or .mcap.partial after a crash).")],
    recover: Annotated[bool, typer.Option("--recover", help="Write a readable file from the intact records.")] = False,
    out_path: Annotated[Optional[Path], typer.Option("--out", help="Where --recover writes.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Let --recover replace an existing --out.")] = False,
) -> None:
    """Check a recording end to end (CRCs, channels, timestamps, values, images); exit 2 if anything is wrong."""
    from nistbench.recording import doctor as doc

    try:
        if recover:
            r = doc.recover(path, out_path, overwrite=overwrite)
            for p in r.problems:
                err.print(f"[yellow]{path}:[/] {p.message}", highlight=False, soft_wrap=True)
            total = sum(r.messages.values())
            out.print(f"recovered {total} messages ({r.chunks_kept} chunks kept, {r.chunks_skipped} skipped) "
                      f"-> {r.target}")
            report = doc.check(r.target)
        else:
            report = doc.check(path)
    except NistbenchError as exc:
        _fail(exc)
    if report.ok:
        run = report.run
        out.print(f"[green]ok[/] {report.path}: run {run.run_id}, {run.duration_s:.2f} s, "
                  f"{len(run.streams.get('image', []))} frames, outcome {run.info.outcome}")
        return
    for p in report.problems:
        err.print(f"[bold red]error:[/] {report.path}: {p.message}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


class ExportFormat(str, Enum):
    parquet = "parquet"


@app.command()
def export(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder.")],
    to: Annotated[ExportFormat, typer.Option("--to", help="Output format.")] = ExportFormat.parquet,
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Output folder [default: DATASET/export/parquet]")]
    = None,
    images: Annotated[bool, typer.Option(help="Include JPEG bytes in image.parquet.")] = True,
) -> None:
    """Export per-stream tables and the frames table."""
    from nistbench.dataset import Dataset
    from nistbench.export import export_parquet

    try:
        ds = Dataset.open(dataset, progress=True)
        target = out_dir or dataset / "export" / to.value
        written = export_parquet(ds, target, images=images, progress=True)
    except NistbenchError as exc:
        _fail(exc)
    for p in written:
        out.print(f"wrote {p}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
