"""``nistbench export DATASET --to parquet``: per-stream tables of every run and the frames table, as Parquet."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.atomic import write_parquet_atomic
from nistbench.dataset import Dataset, frames
from nistbench.errors import DatasetError
from nistbench.progress import track

ORIENTATION = ("qx", "qy", "qz", "qw")  # the pose's unit quaternion (x, y, z, w)


def with_orientation(table: pd.DataFrame, pose: pd.DataFrame) -> pd.DataFrame:
    """One run's frames ``table`` with the orientation of the run's latest ``pose`` sample at or before each
    frame's log time (``ORIENTATION``; NaN before the first pose). The latest sample only: a component-wise
    mean, min or max of rotations is not a rotation."""
    out = table.copy()
    t = pose["t_ns"].to_numpy(np.int64)
    k = np.searchsorted(t, table["t_ns"].to_numpy(np.int64), side="right") - 1
    for name in ORIENTATION:
        values = pose[name].to_numpy(float)
        out[name] = np.where(k >= 0, values[np.maximum(k, 0)], np.nan) if len(values) else np.nan
    return out


def export_parquet(dataset: Dataset, out: Path, *, images: bool = True, progress: bool = False) -> list[Path]:
    """Write ``out/<stream>.parquet`` (all runs, with a ``run_id`` column), ``frames.parquet`` (the frames table
    with the pose's orientation, :func:`with_orientation`) and ``manifest.parquet``. Dict-valued columns
    (primitive params, camera matrices) become JSON text; ``tf`` and ``tf_static`` have one row per transform
    (``Run.transforms``)."""
    if out.exists() and not out.is_dir():
        raise DatasetError("export target exists and is not a folder", path=out)
    parts: dict[str, list[pd.DataFrame]] = {}
    poses: dict[str, pd.DataFrame] = {}
    for run_id in track(dataset.run_ids, "exporting runs", total=len(dataset.run_ids), enabled=progress):
        run = dataset.read(run_id)
        poses[run_id] = run.streams["pose"]
        for stream, df in run.streams.items():
            df = run.transforms(stream) if stream in ("tf", "tf_static") else df.copy()  # one row per transform
            if stream == "image" and not images:
                df = df.drop(columns="data")
            for column in df.columns:
                if df[column].dtype == object and len(df) and isinstance(df[column].iloc[0], (dict, tuple, list)):
                    df[column] = [json.dumps(v) for v in df[column]]
            df.insert(0, "run_id", run_id)
            parts.setdefault(stream, []).append(df)
    written = []
    for stream, dfs in parts.items():
        if dfs:
            path = out / f"{stream}.parquet"
            write_parquet_atomic(pd.concat(dfs, ignore_index=True), path)
            written.append(path)
    table = frames(dataset, progress=progress)
    runs = table["run_id"].astype(str)
    table = pd.concat([with_orientation(table[runs == r], poses[r]) for r in pd.unique(runs)])
    for name, table in (("frames", table), ("manifest", dataset.manifest)):
        path = out / f"{name}.parquet"
        write_parquet_atomic(table, path)
        written.append(path)
    return written
