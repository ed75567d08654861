"""The Parquet export (``nistbench.export.parquet``), called directly: one table per stream with every run's rows,
the frames table with the orientation at each frame, the manifest; read back with pandas."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from nistbench.dataset import Dataset, frames
from nistbench.errors import DatasetError
from nistbench.export.parquet import ORIENTATION, export_parquet, with_orientation
from nistbench.sim.scripted import record_dataset


def test_the_orientation_is_the_latest_pose_at_or_before_each_frame():
    pose = pd.DataFrame({"t_ns": [10, 20, 30], "qx": [0.0, 0.1, 0.2], "qy": [0.0, 0.0, 0.0],
                         "qz": [0.0, 0.0, 0.0], "qw": [1.0, 0.99, 0.98]})
    table = pd.DataFrame({"t_ns": [5, 10, 25, 40], "frame": [0, 1, 2, 3]})
    out = with_orientation(table, pose)
    # by hand: frame 0 is before every pose; 10 is the first pose's own time; 25 takes 20's; 40 takes 30's
    assert np.isnan(out["qx"].iloc[0]) and np.isnan(out["qw"].iloc[0])
    assert out["qx"].tolist()[1:] == [0.0, 0.1, 0.2] and out["qw"].tolist()[1:] == [1.0, 0.99, 0.98]
    assert list(table.columns) == ["t_ns", "frame"]  # the caller's table is left as it was


def test_export_writes_every_stream_of_every_run_and_the_frames(tmp_path):
    root = tmp_path / "scripted"
    record_dataset(root, runs=2, seed=3)
    ds = Dataset.open(root)
    written = export_parquet(ds, tmp_path / "out", images=False)
    names = {p.name for p in written}
    assert {"wrench.parquet", "pose.parquet", "frames.parquet", "manifest.parquet"} <= names
    wrench = pd.read_parquet(tmp_path / "out" / "wrench.parquet")
    assert sorted(wrench["run_id"].unique()) == sorted(ds.run_ids)
    for run_id in ds.run_ids:  # each run's rows, as the reader gives them
        mine = wrench[wrench["run_id"] == run_id].drop(columns="run_id").reset_index(drop=True)
        pd.testing.assert_frame_equal(mine, ds.read(run_id).streams["wrench"].reset_index(drop=True),
                                      check_dtype=False)
    table = pd.read_parquet(tmp_path / "out" / "frames.parquet")
    assert len(table) == len(frames(ds)) and set(ORIENTATION) <= set(table.columns)
    assert "data" not in pd.read_parquet(tmp_path / "out" / "image.parquet").columns  # images=False
    assert pd.read_parquet(tmp_path / "out" / "manifest.parquet")["run_id"].tolist() == ds.run_ids


def test_a_file_in_the_way_is_refused(tmp_path):
    root = tmp_path / "scripted"
    record_dataset(root, runs=1, seed=3)
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="not a folder"):
        export_parquet(Dataset.open(root), tmp_path / "file")
