"""``nistbench export DATASET --to parquet``: per-stream tables of every run and the frames table, as Parquet."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from nistbench.atomic import write_parquet_atomic
from nistbench.dataset import Dataset, frames
from nistbench.errors import DatasetError
from nistbench.progress import track


def export_parquet(dataset: Dataset, out: Path, *, images: bool = True, progress: bool = False) -> list[Path]:
    """Write ``out/<stream>.parquet`` (all runs, with a ``run_id`` column), ``frames.parquet`` and
    ``manifest.parquet``. Dict-valued columns (primitive params, camera matrices) become JSON text."""
    if out.exists() and not out.is_dir():
        raise DatasetError("export target exists and is not a folder", path=out)
    parts: dict[str, list[pd.DataFrame]] = {}
    for run_id in track(dataset.run_ids, "exporting runs", total=len(dataset.run_ids), enabled=progress):
        run = dataset.read(run_id)
        for stream, df in run.streams.items():
            df = df.copy()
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
    for name, table in (("frames", frames(dataset, progress=progress)), ("manifest", dataset.manifest)):
        path = out / f"{name}.parquet"
        write_parquet_atomic(table, path)
        written.append(path)
    return written
