"""Dataset folders: manifest build, refresh, and refusals."""

import pytest

from nistbench.dataset import Dataset
from nistbench.dataset.manifest import MANIFEST_FILE
from nistbench.errors import DatasetError


def test_manifest_lists_runs_and_refreshes(make_run, tmp_path):
    runs = tmp_path / "ds" / "runs"
    runs.mkdir(parents=True)
    make_run("run-0000", folder=runs)
    ds = Dataset.open(tmp_path / "ds")
    m = ds.manifest
    assert m["run_id"].tolist() == ["run-0000"]
    row = m.iloc[0]
    assert (row.task, row.source, row.outcome, row.frames) == ("round-12mm", "sim", "success", 30)
    assert row.duration_s == pytest.approx(2.99)
    assert (tmp_path / "ds" / MANIFEST_FILE).exists()
    make_run("run-0001", folder=runs, n=100)
    ds = Dataset.open(tmp_path / "ds")
    assert ds.run_ids == ["run-0000", "run-0001"] and ds.manifest["frames"].tolist() == [30, 10]
    assert ds.read("run-0001").info.run_id == "run-0001"


def test_refusals(make_run, tmp_path):
    with pytest.raises(DatasetError, match="no such dataset"):
        Dataset.open(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no runs"):
        Dataset.open(tmp_path / "empty")
    runs = tmp_path / "bad" / "runs"
    runs.mkdir(parents=True)
    path, _ = make_run("run-0000", folder=runs)
    path.rename(runs / "renamed.mcap")
    with pytest.raises(DatasetError, match="does not match the file name"):
        Dataset.open(tmp_path / "bad")
