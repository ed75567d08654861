"""The ``nistbench`` command line. Each command parses its options and calls one library function.

Every command runs inside :meth:`_Handled.invoke`, the root group's: a :class:`NistbenchError` is one line on
stderr and exit 2, Ctrl-C is one line (``interrupted``, plus what the command kept) and exit 130, anything else
is a bug and keeps its traceback. Warnings are ``logging`` records of the ``nistbench`` loggers, rendered on stderr.

Both consoles print text as it is (``markup=False``): paths, run ids, task names and error messages may hold
``[...]``, which rich markup would eat or fail on. Styled words are :class:`rich.text.Text` parts (``_styled``).
Commands that write into a folder hold its lock (:mod:`nistbench.lock`) for the command's life: ``record`` its
dataset, ``eval`` and ``online`` their results folder, ``label`` its label set (taken in ``labels.labeler.label``).
"""

from __future__ import annotations

import logging
import os
import re
import sys
import textwrap
from contextvars import ContextVar
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.highlighter import NullHighlighter
from rich.logging import RichHandler
from rich.table import Table
from rich.text import Text
from typer.core import TyperCommand, TyperGroup

from nistbench import __version__
from nistbench.errors import FormatError, NistbenchError, NotMcapError

log = logging.getLogger(__name__)
_WIDTH = None if sys.stdout.isatty() else 140  # rich would wrap piped output at 80 columns
out = Console(width=_WIDTH, markup=False)
err = Console(stderr=True, width=None if sys.stderr.isatty() else 160, markup=False)
_kept: ContextVar[str | None] = ContextVar("nistbench_kept_on_interrupt", default=None)


def _styled(*parts: str | tuple[str, str]) -> Text:
    """A line of plain strings and (text, style) parts; nothing in it is read as markup."""
    return Text.assemble(*parts)


def _error(prefix: str, message: str) -> None:
    err.print(_styled((prefix, "bold red"), " ", message), highlight=False, soft_wrap=True)


def _say(message) -> None:
    """The ``log``/``say`` callback handed to library functions: each message as one plain line."""
    out.print(str(message))


def _fail(exc: NistbenchError) -> None:
    _error("error:", str(exc))
    raise typer.Exit(2)


def _on_interrupt(kept: str) -> None:
    """What the running command has kept if Ctrl-C stops it now (printed after ``interrupted:``)."""
    _kept.set(kept)


class _LineHandler(RichHandler):
    """Each record as one ``warning: message`` line, like the CLI's ``error:`` lines (no padded columns)."""

    def render(self, *, record, traceback, message_renderable):
        level = record.levelname.lower()
        return Text.assemble((f"{level}:", f"logging.level.{level}"), " ", message_renderable)


def _log_to_stderr() -> None:
    """The one handler of the ``nistbench`` loggers: warnings (and worse) rendered by rich on stderr. Idempotent."""
    package = logging.getLogger("nistbench")
    if not any(isinstance(h, _LineHandler) for h in package.handlers):
        package.addHandler(_LineHandler(console=err, level=logging.WARNING, highlighter=NullHighlighter()))


class _HelpFormatter(typer.Context.formatter_class):
    """Click's help layout, wrapped so that no word is split at a hyphen (``--no-overwrite``, ``nist-sim-v1``,
    paths) and a ``[default: ...]``, ``[required]`` or range note stays whole on one line."""

    def write_dl(self, rows, col_max: int = 30, col_spacing: int = 2) -> None:
        rows = list(rows)
        first_col = min(max((len(r[0]) for r in rows), default=0), col_max) + col_spacing
        for first, second in rows:
            self.write(f"{'':>{self.current_indent}}{first}")
            if not second:
                self.write("\n")
                continue
            if len(first) <= first_col - col_spacing:
                self.write(" " * (first_col - len(first)))
            else:
                self.write("\n" + " " * (first_col + self.current_indent))
            kept = re.sub(r"\[[^\]]*\]", lambda m: m.group(0).replace(" ", _NBSP), second)
            wrapper = textwrap.TextWrapper(max(self.width - first_col - 2, 10), break_on_hyphens=False,
                                           break_long_words=False)
            lines = [line.replace(_NBSP, " ") for line in wrapper.wrap(kept)] or [""]
            self.write(lines[0] + "\n")
            for line in lines[1:]:
                self.write(f"{'':>{first_col + self.current_indent}}{line}\n")


_NBSP = "\u00a0"


class _Context(typer.Context):
    formatter_class = _HelpFormatter


class _Command(TyperCommand):
    context_class = _Context


class _Group(TyperGroup):
    context_class = _Context


class _Handled(TyperGroup):
    """The root group: every command, nested ones too, runs inside its ``invoke``, so none can miss the handling."""

    context_class = _Context

    def invoke(self, ctx):
        _log_to_stderr()
        token = _kept.set(None)
        try:
            return super().invoke(ctx)
        except NistbenchError as exc:
            _fail(exc)
        except KeyboardInterrupt:
            kept = _kept.get()
            err.print(f"interrupted: {kept}" if kept else "interrupted", highlight=False, soft_wrap=True)
            raise typer.Exit(130) from None
        finally:
            _kept.reset(token)


app = typer.Typer(cls=_Handled, help="Symbolic state estimation for contact-rich robot insertion (NIST ATB1).",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  rich_markup_mode=None)


def _version(value: bool) -> None:
    if value:
        out.print(f"nistbench {__version__}")
        raise typer.Exit()


@app.callback()
def main(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                               help="Print the version and exit.")] = False) -> None:
    """nistbench: record, label, estimate and benchmark symbolic states of insertion runs."""


class Source(str, Enum):
    sim = "sim"
    scripted = "scripted"


_EXECUTOR = typer.Option("--executor", help="Where the work runs: local (this machine's processes) or ray (a "
                                            "Ray cluster; see docs/scale-out.md).")
_RAY_ADDRESS = typer.Option("--ray-address", help="With --executor ray: auto or HOST:PORT of a running cluster "
                                                  "(default: start a local Ray with --jobs CPUs).")


_PUBLISH = typer.Option("--publish", show_default=False,
                        help="Write the published reference under benchmarks/results/ instead of results/.")


def _check_publish(out_dir: Path | None, publish: bool, *, flag: str = "--out") -> None:
    if out_dir is not None and publish:
        raise NistbenchError(f"give {flag} or --publish, not both (--publish writes benchmarks/results/<dataset>)")


def _engine(executor: str, ray_address: str | None):
    from nistbench.executors import Engine

    return Engine(executor, ray_address)


@app.command(cls=_Command,
             short_help="Record runs: the MuJoCo simulation of the 8 tasks, or the scripted stand-in.")
def record(
    out_dir: Annotated[Path, typer.Option("--out", help="Dataset folder to write (runs/, manifest, definition).")],
    source: Annotated[Source, typer.Option(help="Where the runs come from: the MuJoCo simulation, or the "
                                                "kinematic scripted stand-in.")] = Source.sim,
    definition: Annotated[Optional[Path], typer.Option(
        help="Dataset definition file (sim); default: the nist-sim-v1 settings, as in benchmarks/datasets/nist-sim-v1.yaml.")]
    = None,
    tasks: Annotated[Optional[str], typer.Option(help="'all' (default) or comma-separated task names (sim).")] = None,
    runs_per_task: Annotated[Optional[int], typer.Option(min=1, help="Runs per task (sim; default 15).")] = None,
    image_px: Annotated[Optional[int], typer.Option(help="Camera image size in pixels, e.g. 500 (sim; default 128).")]
    = None,
    image_rate: Annotated[Optional[int], typer.Option(help="Camera and ground-truth rate in Hz (sim; default 10).")] = None,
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
    executor: Annotated[str, _EXECUTOR] = "local",
    ray_address: Annotated[Optional[str], _RAY_ADDRESS] = None,
) -> None:
    """Record runs into a dataset: simulated insertions (default) or the scripted stand-in."""
    from nistbench.dataset.manifest import check_manifest_owner
    from nistbench.lock import folder_lock

    _on_interrupt(f"finished runs in {out_dir} are kept; the same command resumes")
    check_manifest_owner(out_dir)  # before the lock creates the folder or anything is recorded
    with folder_lock(out_dir):  # the whole command: recording and the manifest (sim: record_dataset takes it too)
        _record(out_dir, source, definition, tasks, runs_per_task, image_px, image_rate, signal_rate, quick, jobs,
                runs, seed, overwrite, _engine(executor, ray_address))


def _record(out_dir, source, definition, tasks, runs_per_task, image_px, image_rate, signal_rate, quick, jobs,
            runs, seed, overwrite, engine) -> None:
    from nistbench.dataset import Dataset

    if source is Source.scripted:
        from nistbench.sim.scripted import record_dataset

        sim_only = {"--definition": definition, "--tasks": tasks, "--runs-per-task": runs_per_task,
                    "--image-px": image_px, "--image-rate": image_rate, "--signal-rate": signal_rate,
                    "--quick": quick or None, "--jobs": jobs if jobs != 1 else None,
                    "--executor": engine.kind if engine.kind != "local" else None}
        given = [name for name, value in sim_only.items() if value is not None]
        if given:
            raise NistbenchError(f"{', '.join(given)} apply to --source sim only")

        written, skipped = record_dataset(out_dir, runs=runs, seed=seed or 0, overwrite=overwrite, progress=True)
        dataset = Dataset.open(out_dir)
        out.print(f"wrote {written} run(s), kept {skipped} existing, in {out_dir} ({len(dataset.run_ids)} runs)")
        return
    _record_sim(out_dir, definition, tasks, runs_per_task, image_px, image_rate, signal_rate, quick, jobs,
                seed, overwrite, engine)


def _record_sim(out_dir, definition_path, tasks, runs_per_task, image_px, image_rate, signal_rate, quick, jobs,
                seed, overwrite, engine) -> None:
    import dataclasses

    from nistbench.dataset import Dataset
    from nistbench.sim import dataset as simds
    from nistbench.tasks import resolve_tasks

    d = simds.DatasetDefinition.load(definition_path) if definition_path else simds.DatasetDefinition()
    if quick:
        d = simds.quick(d)
    base = d
    sim_changes = {k: v for k, v in (("image_px", image_px), ("image_rate_hz", image_rate),
                                     ("signal_rate_hz", signal_rate)) if v is not None}
    if sim_changes:
        d = d.replace(sim=dataclasses.replace(d.sim, **sim_changes))
    changes = {k: v for k, v in (("runs_per_task", runs_per_task), ("seed", seed)) if v is not None}
    if tasks is not None:
        changes["tasks"] = tuple(resolve_tasks(tasks))
    d = simds.variant(base, d.replace(**changes))
    summary = simds.record_dataset(out_dir, d, jobs=jobs, overwrite=overwrite, progress=True, engine=engine)
    dataset = Dataset.open(out_dir)
    table = Table("task", "runs", "success", *simds.FAILURE_REASONS.values(), title="outcomes per task")
    counts = simds.outcome_table(summary.runs)
    for task in d.tasks:
        row = counts.get(task, {})
        table.add_row(task, str(sum(row.values())), str(row.get("fully inserted", 0)),
                      *(str(row.get(r, 0)) for r in simds.FAILURE_REASONS))
    out.print(table)
    jumps = sum(r["truth_jumps"] for r in summary.written)
    if jumps:
        log.warning("%d ground-truth transition(s) the domain does not allow (see docs/simulator.md, ground truth)",
                    jumps)
    wall = sum(r["wall_s"] for r in summary.written)
    sim_s = sum(r["duration_s"] for r in summary.written)
    speed = f", {sim_s / wall:.1f} simulated s per worker-second" if wall > 0 else ""
    out.print(f"wrote {len(summary.written)} run(s), kept {len(summary.kept)} existing, in {out_dir} "
              f"({len(dataset.run_ids)} runs{speed})")


@app.command(cls=_Command,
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
    out.print(_styled((str(path), "bold"), "  run ", (str(i.run_id), "cyan"), "  task ", (str(i.task), "cyan"),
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
    from nistbench.dataset import Dataset

    m = Dataset.open(path, progress=True).manifest
    out.print(_styled((str(path), "bold"), f"  {len(m)} runs, {m['duration_s'].sum() / 60:.1f} min, "
                      f"{int(m['frames'].sum())} frames, {m['size_bytes'].sum() / 1e6:.1f} MB"))
    table = Table("task", "runs", "success", "failure", "other", "mean duration (s)", "frames")
    for task, g in m.groupby("task", sort=True):
        table.add_row(task, str(len(g)), str(int((g.outcome == "success").sum())),
                      str(int((g.outcome == "failure").sum())),
                      str(int((~g.outcome.isin(["success", "failure"])).sum())),
                      f"{g.duration_s.mean():.1f}", str(int(g.frames.sum())))
    out.print(table)


@app.command(cls=_Command,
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
        out.print(_styled(("ok", "green"), f" {report.path}: run {run.run_id}, {run.duration_s:.2f} s, "
                          f"{len(run.streams.get('image', []))} frames, outcome {run.info.outcome}"))
        return
    if not recover:
        _refuse_foreign(path)  # a ROS bag, not a nistbench run: one line with the import command
    for p in report.problems:
        _error("error:", f"{report.path}: {p.message}")
    raise typer.Exit(2)


class ExportFormat(str, Enum):
    parquet = "parquet"
    lerobot = "lerobot"


@app.command(cls=_Command,
             short_help="Export a dataset: Parquet tables, or a LeRobot v3.0 dataset.")
def export(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    to: Annotated[ExportFormat, typer.Option("--to", help="parquet: per-stream tables and the frames table; "
                                                          "lerobot: LeRobot format v3.0, one episode per run.")]
    = ExportFormat.parquet,
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Output folder (default: DATASET/export/<format>; "
                                                                  "lerobot: replaces an earlier export there).")]
    = None,
    no_images: Annotated[bool, typer.Option("--no-images", show_default=False,
                                            help="parquet: leave the JPEG bytes out of image.parquet.")] = False,
    labels: Annotated[str, typer.Option(help="lerobot: the annotation column's label set: truth, an annotator under "
                                             "labels/<dataset>/, a folder, or none.")] = "truth",
    root: Annotated[Path, _ROOT] = Path("labels"),
) -> None:
    """Export a dataset: per-stream tables and the frames table as Parquet, or a LeRobot v3.0 dataset (meta/,
    data/ and videos/; one episode per run at the camera rate, the labelled state as an annotation column)."""
    from nistbench.dataset import Dataset

    if to is ExportFormat.lerobot and no_images:
        raise NistbenchError("--no-images applies to --to parquet only (a LeRobot export's frames are its videos)")
    if to is ExportFormat.parquet and labels != "truth":
        raise NistbenchError("--labels applies to --to lerobot only (the Parquet export has no labels)")
    ds = Dataset.open(dataset, progress=True)
    target = out_dir or dataset / "export" / to.value
    if to is ExportFormat.lerobot:
        from nistbench.export.lerobot import export_lerobot

        r = export_lerobot(ds, target, labels=labels, labels_root=root, progress=True)
        skipped = f"; left out {r.skipped_frames} leading frame(s) without a sample yet" if r.skipped_frames else ""
        out.print(f"wrote {r.path}: {r.episodes} episodes, {r.frames} frames at {r.fps} fps, labels {r.labels} "
                  f"({r.seconds:.1f} s, {r.frames / max(r.seconds, 1e-9):.0f} frames/s){skipped}")
        return
    from nistbench.export.parquet import export_parquet

    written = export_parquet(ds, target, images=not no_images, progress=True)
    for p in written:
        out.print(f"wrote {p}")


@app.command("import", cls=_Command,
             short_help="Import ROS bags (rosbag2 MCAP or SQLite3, ROS 1) as runs of a dataset, with a topic map.")
def import_(
    bags: Annotated[list[Path], typer.Argument(metavar="BAG", help="Bags (one run each, or the map's runs): ROS 1 "
                                                                    ".bag files, rosbag2 folders or bare .mcap "
                                                                    "files.")],
    map_path: Annotated[Optional[Path], typer.Option("--map", help="Topic map (YAML; docs/bring-your-own-bag.md).")]
    = None,
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Dataset folder to write (runs/, manifest, "
                                                                  "import.json).")] = None,
    suggest: Annotated[bool, typer.Option("--suggest-map", show_default=False,
                                          help="Print a map from the bag's topics and types, and exit.")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", show_default=False,
                                            help="Import again runs that exist.")] = False,
) -> None:
    """Import ROS bags as runs of a dataset (one run per bag, or the runs its map cuts from it): the topics the map
    names are read, the others copied. `--suggest-map` prints a map to start from."""
    from nistbench.io.bagmap import BagMap, MapError
    from nistbench.io.importer import import_bags
    from nistbench.io.suggest import suggest_map

    if suggest:
        if len(bags) != 1 or map_path is not None or out_dir is not None:
            raise NistbenchError("--suggest-map takes one BAG and neither --map nor --out")
        out.print(suggest_map(bags[0]), end="", soft_wrap=True, highlight=False)
        return
    if map_path is None or out_dir is None:
        raise NistbenchError("give --map MAP.yaml and --out DATASET (or --suggest-map to print a map)")
    try:
        bag_map = BagMap.load(map_path)
        _on_interrupt(f"runs imported into {out_dir} are kept; the same command resumes")
        result = import_bags(bags, bag_map, out_dir, overwrite=overwrite,
                             say=lambda line: out.print(line, soft_wrap=True, highlight=False))  # one line each
    except MapError as exc:  # one line per mistake
        for problem in exc.problems:
            _error("error:", f"{exc.path}: {problem}" if exc.path is not None else problem)
        raise typer.Exit(2) from None
    out.print(f"imported {len(result.written)} run(s), kept {len(result.kept)}, into {out_dir}")


@app.command(cls=_Command,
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
    from nistbench.bench import splits as sp
    from nistbench.dataset import Dataset
    from nistbench.errors import DatasetError

    ds = Dataset.open(dataset)
    target = out_dir or Path("labels") / "splits" / ds.name
    existing = [target / f"{p}.json" for p in sp.PROTOCOLS if (target / f"{p}.json").exists()]
    if existing and not overwrite:
        raise NistbenchError(f"{existing[0]} exists (published splits are not replaced silently); pass "
                             f"--overwrite to replace it")
    m = ds.manifest
    ids, tasks = m["run_id"].tolist(), m["task"].tolist()
    made = {"kfold": sp.make("kfold", ids, tasks, seed=seed)}  # every dataset needs it: too few runs stop here
    for protocol in ("loto", "family"):  # one task has no loto, one group no family split: said, not needed
        try:
            families = sp.task_families(ds) if protocol == "family" else None
            made[protocol] = sp.make(protocol, ids, tasks, seed=seed, families=families)
        except DatasetError as exc:
            out.print(f"no {protocol} split: {exc.message}")
    for protocol, folds in made.items():  # all are built before any is written
        path = sp.write(target / f"{protocol}.json", ds.name, protocol, folds, seed=seed)
        out.print(f"wrote {path} ({len(folds)} folds)")
    for path in existing:  # --overwrite: a protocol this dataset no longer allows keeps no split of other runs
        if path.stem not in made:
            path.unlink()
            out.print(f"removed {path} (no {path.stem} split of this dataset)")


_ROOT = typer.Option("--root", help="Folder holding label sets as ROOT/<dataset>/<annotator>/.")


@app.command(cls=_Command,
             short_help="Fit one method on a labelled dataset and save it (.nbm).")
def fit(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    method: Annotated[str, typer.Option(help="Method name (Pred, State, Filter, Manual, Pred-MF, ...; any case).")]
    = "Pred",
    labels: Annotated[str, typer.Option(help="Label set: an annotator name under labels/<dataset>/, or a folder.")]
    = "truth",
    out_path: Annotated[Optional[Path], typer.Option("--out", help="Saved estimator (default: "
                                                               "models/<dataset>/<method>.nbm).")] = None,
    backbone: Annotated[str, typer.Option(help="Image backbone: 'nist-simclr' or a checkpoint file.")]
    = "nist-simclr",
    val_fraction: Annotated[float, typer.Option(min=0.05, max=0.95, help="Share of runs for validation.")] = 0.25,
    seed: Annotated[int, typer.Option(help="Seed of the run split and of the method.")] = 0,
    root: Annotated[Path, _ROOT] = Path("labels"),
) -> None:
    """Fit one method on a labelled dataset (runs split into training and validation) and save it."""
    from nistbench.dataset import Dataset
    from nistbench.estimation.fitting import fit_method
    from nistbench.estimation.persist import MODEL_SUFFIX
    from nistbench.estimation.registry import resolve_method

    ds = Dataset.open(dataset)
    name = resolve_method(method)
    r = fit_method(ds, name, labels=labels, backbone=backbone, val_fraction=val_fraction, seed=seed,
                   progress=True, annotator_root=root)
    path = r.estimator.save(out_path or Path("models") / ds.name / f"{name}{MODEL_SUFFIX}")
    out.print(f"{name} fitted on {len(r.train_runs)} runs in {r.seconds:.1f} s; on the {len(r.val_runs)} "
              f"validation runs: accuracy {r.scores['accuracy']:.3f}, mean F1 {r.scores['mean_f1']:.3f} "
              f"(optimistic: they took part in fitting; `nistbench eval` scores held-out runs)")
    out.print(f"wrote {path}")


@app.command("eval", cls=_Command,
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
    publish: Annotated[bool, _PUBLISH] = False,
    labels: Annotated[str, typer.Option(help="Label set: annotator name under labels/<dataset>/, or a folder.")]
    = "truth",
    splits_file: Annotated[Optional[Path], typer.Option("--splits", help="Split file (default: the published "
                                                                        "labels/splits/<dataset>/<protocol>.json).")]
    = None,
    backbone: Annotated[str, typer.Option(help="Image backbone: 'imagenet-mobilenetv2', 'nist-simclr' (not for "
                                               "loto or family: it saw every task) or a checkpoint file.")]
    = "imagenet-mobilenetv2",
    seeds: Annotated[int, typer.Option(help="Training seeds per method and fold (random_state 0, 1, ...).")] = 3,
    rerun: Annotated[bool, typer.Option("--rerun", show_default=False, help="Redo finished cells too.")] = False,
    root: Annotated[Path, _ROOT] = Path("labels"),
    executor: Annotated[str, _EXECUTOR] = "local",
    ray_address: Annotated[Optional[str], _RAY_ADDRESS] = None,
) -> None:
    """Train and score every method on every fold of a protocol and seed; write tables, plots and the
    configuration."""
    from nistbench.bench.config import EvalConfig
    from nistbench.bench.evaluate import default_out, evaluate
    from nistbench.lock import folder_lock

    _check_publish(out_dir, publish)
    _on_interrupt("finished cells are kept; run the same command again to resume")
    config = EvalConfig(dataset=str(dataset), protocol=protocol,
                        methods=tuple(m.strip() for m in methods.split(",") if m.strip()) if methods else (),
                        labels=labels, labels_root=str(root), splits=str(splits_file) if splits_file else None,
                        backbone=backbone, seeds=seeds)
    target = out_dir or default_out(config, publish=publish)
    engine = _engine(executor, ray_address)
    with folder_lock(target):
        path = evaluate(config, out=target, jobs=jobs, rerun=rerun, progress=True, log=_say, engine=engine)
    import pandas as pd

    summ = pd.read_csv(path / "summary.csv")
    table = Table("method", "accuracy", "mean F1", "acc 95% CI", "latency s", "missed", "NLL", "ECE", "fit s",
                  title=f"{config.dataset_name}: {protocol}, {len(summ)} methods x {seeds} seed(s)")
    for r in summ.itertuples():
        table.add_row(r.method, f"{r.accuracy_mean:.3f} ± {r.accuracy_std:.3f}",
                      f"{r.mean_f1_mean:.3f} ± {r.mean_f1_std:.3f}", f"[{r.accuracy_ci_low:.3f}, "
                      f"{r.accuracy_ci_high:.3f}]", f"{r.latency_s_mean:.2f}", f"{r.missed_mean:.2f}",
                      f"{r.nll_mean:.2f}", f"{r.ece_pooled:.3f}", f"{r.fit_s_mean:.1f}")
    out.print(table)
    out.print(f"wrote {path}/ (summary.md, paired.csv, predicates.md, calibration.csv, reliability.png, "
              f"results.csv/json, per_state_f1, confusion/, scores.png)")


@app.command(cls=_Command,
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
    publish: Annotated[bool, _PUBLISH] = False,
    labels: Annotated[str, typer.Option(help="Label set: annotator name under labels/<dataset>/, or a folder.")]
    = "truth",
    backbone: Annotated[str, typer.Option(help="Image backbone (as for eval).")] = "imagenet-mobilenetv2",
    root: Annotated[Path, _ROOT] = Path("labels"),
    executor: Annotated[str, _EXECUTOR] = "local",
    ray_address: Annotated[Optional[str], _RAY_ADDRESS] = None,
) -> None:
    """Data-efficiency curves: the benchmark with 1, 2, 4, 8 and all training runs per task in every fold."""
    from nistbench.bench.config import EvalConfig
    from nistbench.bench.efficiency import CURVE_METHODS, parse_sizes
    from nistbench.bench.efficiency import efficiency as run_efficiency
    from nistbench.bench.evaluate import results_root

    _check_publish(results, publish, flag="--results")
    _on_interrupt("finished cells are kept; run the same command again to resume")
    config = EvalConfig(dataset=str(dataset), protocol=protocol,
                        methods=tuple(m.strip() for m in methods.split(",") if m.strip()) if methods
                        else CURVE_METHODS, labels=labels, labels_root=str(root), backbone=backbone, seeds=seeds)
    results = results or results_root(config.dataset_name, publish=publish)
    path = run_efficiency(config, parse_sizes(sizes), results=results, jobs=jobs, progress=True, log=_say,
                          engine=_engine(executor, ray_address))
    out.print(f"wrote {path}/{protocol}.csv, .md and .png")


@app.command(cls=_Command,
             short_help="Closed loop: estimators drive the insertion in simulation.")
def online(
    dataset: Annotated[Path, typer.Option("--dataset", help="Labelled simulated training dataset; its settings "
                                                            "are the trials' simulation settings.")]
    = Path("data/nist-sim-v1"),
    tasks: Annotated[str, typer.Option(help="Comma-separated tasks.")] = "dsub,usb,rj45",
    trials: Annotated[Optional[int], typer.Option(min=1, help="Trials per task and method (default 20; "
                                                              "--quick: 2).")] = None,
    methods: Annotated[str, typer.Option(help="Comma-separated methods: any estimator (pred, state, filter, "
                                              "pred-mf, ...), manual (the open-loop policy: no retry), "
                                              "manual-retry (its thresholds driving the estimators' state "
                                              "machine), oracle (the ground truth as the estimate).")]
    = "pred,state,filter,manual",
    jobs: Annotated[int, typer.Option(min=1, help="Trials (and model trainings) run in parallel processes.")] = 1,
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Results folder (default: "
                                                               "results/<dataset>/online).")] = None,
    publish: Annotated[bool, _PUBLISH] = False,
    labels: Annotated[str, typer.Option(help="Label set: annotator name under labels/<dataset>/, or a folder.")]
    = "truth",
    backbone: Annotated[str, typer.Option(help="Image backbone: 'nist-simclr' or a checkpoint file.")]
    = "nist-simclr",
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
    root: Annotated[Path, _ROOT] = Path("labels"),
    executor: Annotated[str, _EXECUTOR] = "local",
    ray_address: Annotated[Optional[str], _RAY_ADDRESS] = None,
) -> None:
    """Closed loop: each estimator drives the insertion state machine in simulation; success table, failure
    breakdown, plots, and every trial as an MCAP run with its belief and decisions; with --replay, each model's
    accuracy on trials the Oracle drove against its accuracy on its own (the closed loop's shift); with
    --train-trials, models trained with an earlier experiment's trials too."""
    from nistbench.bench.evaluate import results_root
    from nistbench.online.config import TRIAL_SEED, OnlineConfig
    from nistbench.online.experiment import run_online

    _check_publish(out_dir, publish)
    names = [m.strip() for m in methods.split(",") if m.strip()]
    params = {m: {"epochs": 3} for m in ("State", "Filter")} if quick else {}
    _on_interrupt("finished models and trials are kept; run the same command again to resume")
    config = OnlineConfig(dataset=str(dataset), tasks=tuple(t.strip() for t in tasks.split(",") if t.strip()),
                          trials=trials or (2 if quick else 20), methods=tuple(names), labels=labels,
                          labels_root=str(root), backbone=backbone, quick=quick,
                          time_limit_s=30.0 if quick and time_limit == 60.0 else time_limit, params=params,
                          confirm_frames=confirm_frames, max_resets=max_resets, drop_trigger=drop_trigger,
                          train_trials=str(train_trials) if train_trials is not None else None,
                          seed=TRIAL_SEED if seed is None else seed, model_seeds=model_seeds)
    name = ("online-quick" if quick else "online") + ("-with-trials" if train_trials is not None else "")
    path = out_dir or results_root(dataset.resolve().name, publish=publish) / name
    from nistbench.lock import folder_lock

    if replay and "Oracle" not in config.methods:
        raise NistbenchError("--replay scores the models on the Oracle's trials: add oracle to --methods")
    with folder_lock(path):
        result = run_online(config, path, jobs=jobs, rerun=rerun, progress=True,
                            engine=_engine(executor, ray_address))
        if replay:
            from nistbench.online.replay import replay as replay_trials

            scores, _ = replay_trials(path, progress=True)
    import pandas as pd

    from nistbench.online.report import success_table

    summ = pd.read_csv(path / "summary.csv")
    wide = success_table(summ, list(config.tasks))
    table = Table(*wide.columns, title=f"closed loop on {dataset.name}: {config.trials} trials per task (simulated)")
    for row in wide.itertuples(index=False):
        table.add_row(*map(str, row))
    out.print(table)
    out.print(f"{result.ran} trial(s) run, {len(result.trials) - result.ran} kept, in {result.seconds:.0f} s; "
              f"wrote {path}/ (summary.md, trials.csv, failures.csv, paired.csv, success.png, runs/)")
    if replay:
        table = Table("task", "method", "trials", "accuracy", "mean F1",
                      title="each model against the ground truth: replayed on the Oracle's trials / on its own")
        for (task, method, model_seed), g in scores.groupby(["task", "method", "model_seed"], sort=False):
            by = g.set_index("source").reindex(["replay", "own"])
            both = lambda col, fmt: " / ".join("-" if pd.isna(v) else format(v, fmt) for v in by[col])  # noqa: E731
            table.add_row(task, method + (f" (seed {model_seed})" if model_seed else ""), both("trials", ".0f"),
                          both("accuracy", ".3f"), both("mean_f1", ".3f"))
        out.print(table)
        out.print(f"wrote {path}/replay.csv, replay_confusions.csv")


@app.command(cls=_Command,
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
    from nistbench.bench.regression import run_regression

    _on_interrupt(f"the dataset, labels and results in {work} are kept; the same command resumes")
    r = run_regression(work, jobs=jobs, refresh=refresh, progress=True, log=_say)
    table = Table("method", "metric", "expected", "measured", "delta", "", title="nist-sim-ci regression")
    for row in r.table.itertuples():
        table.add_row(row.method, row.metric, f"{row.expected}", f"{row.measured}", f"{row.delta:+.4f}"
                      if row.delta is not None and row.delta == row.delta else "-", "ok" if row.ok else "MOVED")
    out.print(table)
    if r.failed:
        _error("regression:", f"{len(r.failed)} number(s) moved beyond the tolerance: " + "; ".join(r.failed))
        raise typer.Exit(1)
    out.print("every method within tolerance")


@app.command(cls=_Command,
             short_help="Re-render a results folder's tables and plots from its stored cells or trials.")
def report(folder: Annotated[Path, typer.Argument(metavar="FOLDER", help="An eval or online results folder.")]
           ) -> None:
    """Re-write an eval or online results folder's tables and plots from what it stores (the configuration and
    the cells, or the trials and their decisions); nothing is fitted, simulated or read from the dataset."""
    import json

    from nistbench.bench import report as bench_report
    from nistbench.online import report as online_report
    from nistbench.online.plan import FORMAT as ONLINE_FORMAT

    try:
        kind = json.loads((folder / "config.json").read_text(encoding="utf-8")).get("format")
    except (OSError, ValueError, AttributeError):
        kind = None  # the eval re-render names what is wrong with the folder
    if kind == ONLINE_FORMAT:
        online_report.rerender(folder)
        out.print(f"re-rendered {folder}/ from its trials (summary.md, failures.csv, paired.csv, success.png, "
                  f"failures.png)")
    else:
        bench_report.rerender(folder)
        out.print(f"re-rendered {folder}/ from its cells (summary.md, paired.csv, predicates.md, calibration.csv, "
                  f"results.csv/json, per_state_f1, confusion/, plots)")


@app.command("label", cls=_Command,
             short_help="Label runs from the terminal, shown in the Rerun viewer, or in one browser window.")
def label_(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    run: Annotated[Optional[str], typer.Option(help="Run to open (default: the first without labels).")] = None,
    annotator: Annotated[str, typer.Option(help="Your label set: labels/<dataset>/<annotator>/.")] = "default",
    prelabel: Annotated[Optional[str], typer.Option(help="Start from 'truth' (simulated runs), 'recorded' (the "
                                                         "belief a closed-loop run recorded: nistbench online) or "
                                                         "a saved estimator's predictions (a .nbm file "
                                                         "from nistbench fit).")]
    = None,
    connect: Annotated[Optional[str], typer.Option(help="A running viewer's URL (rerun+http://127.0.0.1:9876/proxy)"
                                                        "; default: spawn one on 127.0.0.1.")] = None,
    headless: Annotated[bool, typer.Option("--headless", show_default=False,
                                           help="Spawn the viewer without a window (scripts, CI); with --web, "
                                                "open no browser (the page's address is printed).")] = False,
    web: Annotated[bool, typer.Option("--web", show_default=False,
                                      help="Label in one browser window: the Rerun web viewer beside the label "
                                           "panel, every key working there, served on 127.0.0.1.")] = False,
    port: Annotated[Optional[int], typer.Option(min=1, max=65535, help="With --web: the page's port on "
                                                                       "127.0.0.1 (default: a free one).")]
    = None,
    root: Annotated[Path, _ROOT] = Path("labels"),
) -> None:
    """Label runs with keys in the terminal (arrows move the cursor, 1-7 set states, ? for help), shown in the
    Rerun viewer, whose cursor follows; or, with --web, in one browser page. Labels are saved after every
    change (the previous version kept as .bak) and each change is logged in <run>.edits.jsonl."""
    from nistbench.labeler.app import label

    _on_interrupt("every change was already saved")
    label(dataset, annotator=annotator, root=root, run=run, prelabel=prelabel, connect=connect,
          headless=headless, web=web, port=port, say=_say)


labels_app = typer.Typer(cls=_Group, help="Label sets: write from ground truth, check, compare annotators.",
                         no_args_is_help=True, rich_markup_mode=None)
app.add_typer(labels_app, name="labels", short_help="Label sets: from ground truth, check, agreement.")


def _labelset(root: Path, dataset_path: Path, annotator: str):
    from nistbench.labels import LabelSet

    if os.sep in annotator or "/" in annotator:  # a path to a label set folder
        return LabelSet(Path(annotator))
    return LabelSet(root / dataset_path.resolve().name / annotator)


_SIM_DATASET = typer.Argument(metavar="DATASET", help="A simulated dataset folder (its runs carry ground truth).")


@labels_app.command("from-truth", cls=_Command,
                    short_help="Write a label set from a simulated dataset's ground truth.")
def labels_from_truth(
    dataset: Annotated[Path, _SIM_DATASET],
    annotator: Annotated[str, typer.Option(help="Name of the label set.")] = "truth",
    root: Annotated[Path, _ROOT] = Path("labels"),
    overwrite: Annotated[bool, typer.Option("--overwrite", show_default=False,
                                            help="Replace existing files (kept as .bak).")] = False,
) -> None:
    """Write the label set of a simulated dataset from its ground truth."""
    from nistbench.dataset import Dataset
    from nistbench.labels import from_truth

    ds = Dataset.open(dataset)
    labelset = _labelset(root, dataset, annotator)
    written = from_truth(ds, labelset.folder, overwrite=overwrite, progress=True)
    out.print(f"wrote {len(written)} label file(s) to {labelset.folder}")


@labels_app.command("simulate", cls=_Command,
                    short_help="Write a simulated annotator's label set from the ground truth.")
def labels_simulate(
    dataset: Annotated[Path, _SIM_DATASET],
    name: Annotated[str, typer.Option(help="Name of the label set (its annotator).")] = "sim-annotator",
    seed: Annotated[int, typer.Option(help="The annotator: its bias, and with each run's id that run's noise.")]
    = 0,
    noise_scale: Annotated[float, typer.Option(help="Multiplies the boundary spreads and the bias (0: confusions "
                                                    "only; 2.4 and 6: the spreads of BEOID and Breakfast).")]
    = 1.0,
    root: Annotated[Path, _ROOT] = Path("labels"),
    overwrite: Annotated[bool, typer.Option("--overwrite", show_default=False,
                                            help="Replace existing simulated files (kept as .bak); a person's "
                                                 "labels are never replaced.")] = False,
) -> None:
    """Write a simulated annotator's labels of a simulated dataset: its ground truth with each boundary a
    little off and a few states taken for their neighbours (docs/labeling.md, "A simulated annotator")."""
    from nistbench.dataset import Dataset
    from nistbench.labels.annotator import AnnotatorModel, simulate

    model = AnnotatorModel(noise_scale=noise_scale)
    ds = Dataset.open(dataset)
    labelset = _labelset(root, dataset, name)
    r = simulate(ds, labelset.folder, model, seed=seed, overwrite=overwrite, progress=True)
    out.print(f"wrote {len(r.written)} label file(s) to {labelset.folder}: bias {r.bias_s:+.3f} s, {r.moved} of "
              f"{r.boundaries} boundaries moved, {r.confused} of {r.truth_segments} segments confused")


@labels_app.command("check", cls=_Command,
                    short_help="Every run labelled, no gaps, transitions the domain allows.")
def labels_check(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    annotator: Annotated[str, typer.Option(help="Label set to check.")] = "truth",
    root: Annotated[Path, _ROOT] = Path("labels"),
    domain: Annotated[str, typer.Option(help="Domain spec: a name or a YAML file.")] = "insertion",
) -> None:
    """Every run labelled, no gaps or overlaps, known states, transitions the domain allows; exit 2 if not."""
    from nistbench.dataset import Dataset
    from nistbench.domain import load_domain
    from nistbench.labels.labelset import check

    ds = Dataset.open(dataset)
    labelset = _labelset(root, dataset, annotator)
    problems = check(ds, labelset.folder, load_domain(domain))
    if not problems:
        out.print(_styled(("ok", "green"), f" {labelset.folder}: {len(ds.run_ids)} runs labelled, no problems"))
        return
    for path, found in problems.items():
        for p in found:
            _error("error:", f"{path}: {p}")
    raise typer.Exit(2)


@labels_app.command("agree", cls=_Command,
                    short_help="Agreement of two label sets: kappa, per-state F1, boundaries.")
def labels_agree(
    a: Annotated[str, typer.Argument(metavar="A", help="First label set (annotator name, or a folder).")],
    b: Annotated[str, typer.Argument(metavar="B", help="Second label set (annotator name, or a folder).")],
    dataset: Annotated[Path, typer.Option("--dataset", help="Dataset folder the labels are for.")],
    root: Annotated[Path, _ROOT] = Path("labels"),
    domain: Annotated[str, typer.Option(help="Domain spec: a name or a YAML file.")] = "insertion",
    tolerance: Annotated[float, typer.Option(help="Boundary F1: seconds within which a boundary of B matches one "
                                                  "of A.")] = 0.5,
) -> None:
    """Frame agreement, Cohen's kappa, per-state F1, boundary offsets and boundary F1 of B against A; both sets
    are checked first (as by `labels check`, over the runs both label) and any problem is an error line,
    exit 2."""
    from nistbench.dataset import Dataset
    from nistbench.domain import load_domain
    from nistbench.labels.agreement import agreement
    from nistbench.labels.labelset import LabelProblems

    ds = Dataset.open(dataset)
    try:
        r = agreement(ds, _labelset(root, dataset, a), _labelset(root, dataset, b), load_domain(domain),
                      tolerance_s=tolerance)
    except LabelProblems as exc:
        for line in exc.lines:
            _error("error:", line)
        raise typer.Exit(2) from None
    out.print(f"{r['runs']} runs, {r['frames']} frames: agreement {r['agreement']:.3f}, Cohen's kappa "
              f"{r['kappa']:.3f}, mean F1 {r['mean_f1']:.3f}")
    out.print(f"boundaries: {r['boundaries']} ({r['unmatched']} unmatched), offset |b - a| median "
              f"{r['offset_median_s']:.2f} s, mean {r['offset_mean_s']:.2f} s, max {r['offset_max_s']:.2f} s; "
              f"signed median {r['offset_signed_median_s']:+.2f} s")
    out.print(f"boundary F1 at {r['boundary_tolerance_s']:g} s: {r['boundary_f1']:.3f} (precision "
              f"{r['boundary_precision']:.3f}, recall {r['boundary_recall']:.3f}; {r['boundaries_matched']} "
              f"matched of {r['boundaries']} in A and {r['boundaries_b']} in B)")
    table = Table("state", "precision", "recall", "F1", "frames (A)")
    for state, m in r["per_state"].items():
        table.add_row(state, f"{m['precision']:.3f}", f"{m['recall']:.3f}", f"{m['f1']:.3f}", str(m["support"]))
    out.print(table)


@labels_app.command("review", cls=_Command,
                    short_help="Review queue: runs and frames by a model's uncertainty or annotators' disagreement.")
def labels_review(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    model: Annotated[Optional[Path], typer.Option(help="A saved estimator (.nbm, nistbench fit): runs and frames "
                                                       "by its uncertainty.")] = None,
    annotators: Annotated[Optional[str], typer.Option(help="Two or more label sets, comma-separated (names under "
                                                           "labels/<dataset>/ or folders): by their "
                                                           "disagreement.")] = None,
    annotator: Annotated[str, typer.Option(help="Your label set, which the review writes.")] = "review",
    top: Annotated[Optional[int], typer.Option(min=1, help="Only the first N runs of the queue.")] = None,
    list_only: Annotated[bool, typer.Option("--list", show_default=False,
                                            help="Print the queue and exit; open nothing.")] = False,
    out_file: Annotated[Optional[Path], typer.Option("--out", help="Also write the queue as JSON here.")] = None,
    web: Annotated[bool, typer.Option("--web", show_default=False, help="Review in one browser window (as label "
                                                                        "--web).")] = False,
    headless: Annotated[bool, typer.Option("--headless", show_default=False,
                                           help="Viewer without a window; with --web, open no browser.")] = False,
    root: Annotated[Path, _ROOT] = Path("labels"),
) -> None:
    """Order the runs by a model's uncertainty (--model) or by disagreement between annotators (--annotators),
    print the queue, and open the runs in that order, each at its first flagged frame; c jumps to the next
    flagged frame and says why it is flagged. With --model the runs start from its labels (as --prelabel)."""
    from nistbench.atomic import write_atomic
    from nistbench.dataset import Dataset
    from nistbench.labeler import review as rv
    from nistbench.labeler.app import label

    if (model is None) == (annotators is None):
        raise typer.BadParameter("give one of --model (a saved estimator) or --annotators (label sets a,b)")
    ds = Dataset.open(dataset)
    if model is not None:
        if not model.is_file():
            raise typer.BadParameter(f"no saved estimator at {model}", param_hint="--model")
        items, kind, source = rv.by_model(ds, model, progress=True), "uncertainty", str(model)
    else:
        names = [n.strip() for n in annotators.split(",") if n.strip()]
        sets = [_labelset(root, dataset, n) for n in names]
        mine = _labelset(root, dataset, annotator).folder.resolve()
        if any(s.folder.resolve() == mine for s in sets):
            raise typer.BadParameter(f"{annotator} is one of the sets under review: write the review to another "
                                     f"label set", param_hint="--annotator")
        items = rv.by_disagreement(ds, sets, progress=True)
        kind, source = "disagreement", ",".join(names)
    items = items[:top] if top else items
    table = Table("#", "run", kind, "flagged frames", "first", title=f"review queue: {len(items)} run(s) by {kind}")
    for i, r in enumerate(items, 1):
        table.add_row(str(i), r.run_id, f"{r.score:.3f}", f"{len(r.frames)} of {r.n_frames}",
                      str(int(r.frames[0])) if len(r.frames) else "-")
    out.print(table)
    if out_file is not None:
        write_atomic(out_file, rv.to_json(items, kind=kind, source=source))
        out.print(f"wrote {out_file}")
    if list_only:
        return
    if not items:
        out.print("the review queue is empty: nothing to open")
        return
    _on_interrupt("every change was already saved")
    label(dataset, annotator=annotator, root=root, prelabel=str(model) if model is not None else None,
          headless=headless, web=web, say=_say, run_ids=[r.run_id for r in items],
          review={r.run_id: r for r in items})


backbone_app = typer.Typer(cls=_Group, no_args_is_help=True, rich_markup_mode=None,
                           help="Image backbones: pretrain the shipped SimCLR network, inspect a checkpoint.")
app.add_typer(backbone_app, name="backbone", short_help="Image backbones: pretrain, inspect.")


@backbone_app.command("pretrain", cls=_Command,
                      short_help="Reproduce the shipped SimCLR backbone.")
def backbone_pretrain(
    out_path: Annotated[Path, typer.Option("--out", help="Weights file to write.")]
    = Path("nistbench/estimation/weights/nist-simclr.pt"),
    data: Annotated[Path, typer.Option(help="Folder for the pretraining runs (recorded, or resumed).")]
    = Path("data/nist-simclr-pretrain"),
    epochs: Annotated[int, typer.Option(min=1, help="SimCLR epochs.")] = 25,
    jobs: Annotated[int, typer.Option(min=1, help="Simulation worker processes.")] = 2,
) -> None:
    """Record the pretraining runs (seeds disjoint from the benchmark datasets) and train the backbone with
    SimCLR; the defaults reproduce the shipped weights."""
    from nistbench.estimation.simclr import SimCLRConfig, pretrain_backbone

    _on_interrupt(f"recorded pretraining runs in {data} are kept; the same command resumes")
    path = pretrain_backbone(out_path, dataset_dir=data, config=SimCLRConfig(epochs=epochs), jobs=jobs,
                             progress=True, log=_say)
    out.print(f"wrote {path}")


@backbone_app.command("info", cls=_Command,
                      short_help="A backbone's architecture, sizes and provenance.")
def backbone_info(spec: Annotated[str, typer.Argument(metavar="SPEC",
                                                      help="'nist-simclr', 'imagenet-mobilenetv2' or a checkpoint "
                                                          "file.")] = "nist-simclr"
                  ) -> None:
    """Architecture, embedding size, input size and provenance of a backbone."""
    from nistbench.estimation.backbone import load_backbone

    b = load_backbone(spec)
    out.print(f"{b.name}: {b.info.get('architecture', 'small-resnet')}, embedding {b.dim}, input {b.input_px} px, "
              f"fingerprint {b.fingerprint}")
    for key in ("method", "images", "final_loss", "train_seconds", "command", "weights", "sha256"):
        if key in b.info:
            out.print(f"  {key}: {b.info[key]}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
