"""The export formats (``nistbench export``): which exist, which options apply to which, where an export goes by
default, and which exporter writes it. :func:`export` is the one call.

Light at import: the exporters and the dataset are imported when :func:`export` runs, so the command line can
read :data:`FORMATS` at start-up.
"""

from __future__ import annotations

from pathlib import Path

FORMATS = ("parquet", "lerobot")  # per-stream tables and the frames table; a LeRobot v3.0 dataset
DEFAULT_FORMAT = "parquet"
DEFAULT_LABELS = "truth"  # a LeRobot export's annotation column: the ground truth's label set


def default_target(dataset: str | Path, to: str) -> Path:
    """``DATASET/export/<format>``."""
    return Path(dataset) / "export" / to


def check_options(to: str, *, images: bool = True, labels: str = DEFAULT_LABELS) -> None:
    """Refuse a format unknown, or an option the format has no use for (by its flag)."""
    from nistbench.errors import NistbenchError

    if to not in FORMATS:
        raise NistbenchError(f"unknown export format {to!r}; formats are {', '.join(FORMATS)}")
    if to == "lerobot" and not images:
        raise NistbenchError("--no-images applies to --to parquet only (a LeRobot export's frames are its videos)")
    if to == "parquet" and labels != DEFAULT_LABELS:
        raise NistbenchError("--labels applies to --to lerobot only (the Parquet export has no labels)")


def export(dataset: str | Path, to: str = DEFAULT_FORMAT, *, out: str | Path | None = None, images: bool = True,
           labels: str = DEFAULT_LABELS, labels_root: str | Path = "labels", progress: bool = False):
    """Export the dataset folder ``dataset`` as ``to`` into ``out`` (default :func:`default_target`). Returns the
    LeRobot export's summary (``lerobot.LeRobotExport``), or the Parquet files written (``parquet``)."""
    from nistbench.dataset import Dataset

    check_options(to, images=images, labels=labels)
    ds = Dataset.open(dataset, progress=progress)
    target = Path(out) if out is not None else default_target(dataset, to)
    if to == "lerobot":
        from nistbench.export.lerobot import export_lerobot

        return export_lerobot(ds, target, labels=labels, labels_root=labels_root, progress=progress)
    from nistbench.export.parquet import export_parquet

    return export_parquet(ds, target, images=images, progress=progress)
