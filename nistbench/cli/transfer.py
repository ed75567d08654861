"""``nistbench export`` and ``nistbench import``: a dataset out as Parquet tables or a LeRobot dataset
(``nistbench.export.formats``), ROS bags in as runs of a dataset (``nistbench.io``)."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from nistbench.cli.common import ROOT, Command, error, on_interrupt, out, typer_app
from nistbench.errors import NistbenchError
from nistbench.export.formats import DEFAULT_FORMAT, DEFAULT_LABELS, FORMATS

commands = typer_app()

ExportFormat = Enum("ExportFormat", {f: f for f in FORMATS}, type=str)


@commands.command(cls=Command,
                  short_help="Export a dataset: Parquet tables, or a LeRobot v3.0 dataset.")
def export(
    dataset: Annotated[Path, typer.Argument(metavar="DATASET", help="Dataset folder.")],
    to: Annotated[ExportFormat, typer.Option("--to", help="parquet: per-stream tables and the frames table; "
                                                          "lerobot: LeRobot format v3.0, one episode per run.")]
    = ExportFormat[DEFAULT_FORMAT],
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Output folder (default: DATASET/export/<format>; "
                                                                  "lerobot: replaces an earlier export there).")]
    = None,
    no_images: Annotated[bool, typer.Option("--no-images", show_default=False,
                                            help="parquet: leave the JPEG bytes out of image.parquet.")] = False,
    labels: Annotated[str, typer.Option(help="lerobot: the annotation column's label set: truth, an annotator under "
                                             "labels/<dataset>/, a folder, or none.")] = DEFAULT_LABELS,
    root: Annotated[Path, ROOT] = Path("labels"),
) -> None:
    """Export a dataset: per-stream tables and the frames table as Parquet, or a LeRobot v3.0 dataset (meta/,
    data/ and videos/; one episode per run at the camera rate, the labelled state as an annotation column)."""
    from nistbench.export.formats import export as export_dataset

    r = export_dataset(dataset, to.value, out=out_dir, images=not no_images, labels=labels, labels_root=root,
                       progress=True)
    if to.value == "lerobot":
        skipped = f"; left out {r.skipped_frames} leading frame(s) without a sample yet" if r.skipped_frames else ""
        out.print(f"wrote {r.path}: {r.episodes} episodes, {r.frames} frames at {r.fps} fps, labels {r.labels} "
                  f"({r.seconds:.1f} s, {r.frames / max(r.seconds, 1e-9):.0f} frames/s){skipped}")
        return
    for p in r:
        out.print(f"wrote {p}")


@commands.command("import", cls=Command,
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
        on_interrupt(f"runs imported into {out_dir} are kept; the same command resumes")
        result = import_bags(bags, bag_map, out_dir, overwrite=overwrite,
                             say=lambda line: out.print(line, soft_wrap=True, highlight=False))  # one line each
    except MapError as exc:  # one line per mistake
        for problem in exc.problems:
            error("error:", f"{exc.path}: {problem}" if exc.path is not None else problem)
        raise typer.Exit(2) from None
    out.print(f"imported {len(result.written)} run(s), kept {len(result.kept)}, into {out_dir}")
