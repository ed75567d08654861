"""A dataset is a folder ``DATASET/runs/<run_id>.mcap`` plus ``DATASET/manifest.parquet`` (one row per run).

The manifest is derived data: it is rebuilt for any run whose file changed (size or mtime), written atomically,
and never needed by hand. Path names are constants here, so every module agrees on the layout.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from nistbench.atomic import write_parquet_atomic
from nistbench.errors import DatasetError
from nistbench.progress import track
from nistbench.recording import Run, read_run
from nistbench.recording.summary import summarize

RUNS_DIR = "runs"
MANIFEST_FILE = "manifest.parquet"
CACHE_DIR = ".cache"
MANIFEST_COLUMNS = ("run_id", "task", "source", "outcome", "seed", "duration_s", "frames", "start_time_ns",
                    "path", "size_bytes", "mtime_ns", "content_key", "format_version")


def _row(root: Path, path: Path) -> dict:
    s = summarize(path)
    if s.info.run_id != path.stem:
        raise DatasetError(f"run_id {s.info.run_id!r} in its metadata does not match the file name", path=path)
    stat = path.stat()
    return {
        "run_id": s.info.run_id, "task": s.info.task, "source": s.info.source, "outcome": s.info.outcome,
        "seed": s.info.seed, "duration_s": s.duration_s, "frames": s.frames, "start_time_ns": s.info.start_time_ns,
        "path": str(path.relative_to(root)), "size_bytes": stat.st_size, "mtime_ns": stat.st_mtime_ns,
        "content_key": s.content_key, "format_version": s.info.format_version,
    }


def build_manifest(root: str | Path, *, previous: pd.DataFrame | None = None, progress: bool = False) -> pd.DataFrame:
    """One row per run file; rows of ``previous`` whose file is unchanged (size, mtime) are reused."""
    root = Path(root)
    paths = sorted((root / RUNS_DIR).glob("*.mcap"))
    reuse = {}
    if previous is not None and len(previous):
        reuse = {row.path: row._asdict() for row in previous.itertuples(index=False)}
    rows = []
    for path in track(paths, "indexing runs", total=len(paths), enabled=progress):
        rel, stat = str(path.relative_to(root)), path.stat()
        old = reuse.get(rel)
        if old is not None and old["size_bytes"] == stat.st_size and old["mtime_ns"] == stat.st_mtime_ns:
            rows.append(old)
        else:
            rows.append(_row(root, path))
    df = pd.DataFrame(rows, columns=list(MANIFEST_COLUMNS))  # run ids are unique: each is its file's name
    return df.astype({"seed": "Int64", "frames": "int64", "start_time_ns": "int64", "size_bytes": "int64",
                      "mtime_ns": "int64", "format_version": "string"})


_OWN_COLUMNS = frozenset({"run_id", "path", "size_bytes", "mtime_ns"})  # what a manifest's reuse relies on


def check_manifest_owner(root: str | Path) -> None:
    """Refuse a folder whose ``manifest.parquet`` nistbench did not write (a user's own table): recording into
    it or opening it would replace that file. A manifest that does not read at all, in a folder with runs, is
    a damaged copy of the derived one and is rebuilt."""
    root = Path(root)
    path = root / MANIFEST_FILE
    if not path.exists():
        return
    try:
        import pyarrow.parquet as pq

        names = set(pq.read_schema(path).names)
    except Exception:  # noqa: BLE001 - not Parquet, or damaged
        names = None
    if names is not None and _OWN_COLUMNS <= names:
        return
    if names is None and any((root / RUNS_DIR).glob("*.mcap")):
        return
    what = ("not a Parquet file" if names is None else
            f"columns {', '.join(sorted(names)[:6])}{', ...' if len(names) > 6 else ''}")
    raise DatasetError(f"{MANIFEST_FILE} here is not a nistbench dataset manifest ({what}) and would be "
                       f"overwritten; move it away or use another folder", path=root)


@dataclass
class Dataset:
    """An opened dataset: its root folder and its (fresh) manifest."""

    root: Path
    manifest: pd.DataFrame

    @classmethod
    def open(cls, root: str | Path, *, progress: bool = False) -> Dataset:
        """Open ``root``, refreshing its manifest if a run was added, removed or changed."""
        root = Path(root)
        if not root.is_dir():
            raise DatasetError("no such dataset folder", path=root)
        if not (root / RUNS_DIR).is_dir() or not any((root / RUNS_DIR).glob("*.mcap")):
            raise DatasetError(f"no runs: expected {RUNS_DIR}/<run_id>.mcap files", path=root)
        check_manifest_owner(root)
        manifest_path = root / MANIFEST_FILE
        previous = None
        if manifest_path.exists():
            try:
                previous = pd.read_parquet(manifest_path)
            except Exception:  # derived data: rebuild it rather than fail
                previous = None
        manifest = build_manifest(root, previous=previous, progress=progress)
        stale = previous is None or not previous.reset_index(drop=True).equals(manifest.reset_index(drop=True))
        if stale and os.access(root, os.W_OK):
            write_parquet_atomic(manifest, manifest_path)
        return cls(root, manifest)

    @property
    def name(self) -> str:
        return self.root.resolve().name

    @property
    def run_ids(self) -> list[str]:
        return self.manifest["run_id"].tolist()

    def path(self, run_id: str) -> Path:
        rows = self.manifest.loc[self.manifest["run_id"] == run_id, "path"]
        if rows.empty:
            raise DatasetError(f"no run {run_id!r}", path=self.root)
        return self.root / rows.iloc[0]

    def read(self, run_id: str, **kwargs) -> Run:
        return read_run(self.path(run_id), **kwargs)

    def cache_dir(self) -> Path:
        """``DATASET/.cache`` where writable, else a per-dataset folder under ~/.cache/nistbench."""
        local = self.root / CACHE_DIR
        if os.access(self.root, os.W_OK):
            return local
        import hashlib

        digest = hashlib.sha256(str(self.root.resolve()).encode()).hexdigest()[:16]
        return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "nistbench" / digest


def run_path(root: str | Path, run_id: str) -> Path:
    """Where run ``run_id`` of the dataset at ``root`` is stored."""
    return Path(root) / RUNS_DIR / f"{run_id}.mcap"


__all__ = ["Dataset", "build_manifest", "check_manifest_owner", "run_path"]
