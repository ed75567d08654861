"""The export formats as the library settles them (``nistbench.export.formats``): which exist, which options
apply to which, the default folder, and the exporter that writes each (a real export of a scripted dataset)."""

from __future__ import annotations

from pathlib import Path

import pytest

from nistbench.errors import NistbenchError
from nistbench.export import formats


def test_the_formats_and_the_default_folder():
    assert formats.FORMATS == ("parquet", "lerobot") and formats.DEFAULT_FORMAT == "parquet"
    assert formats.default_target("data/d", "lerobot") == Path("data/d/export/lerobot")


def test_an_option_of_the_other_format_is_refused():
    formats.check_options("parquet", images=False)
    formats.check_options("lerobot", labels="none")
    with pytest.raises(NistbenchError, match=r"^--no-images applies to --to parquet only \(a LeRobot export's "
                                             r"frames are its videos\)$"):
        formats.check_options("lerobot", images=False)
    with pytest.raises(NistbenchError, match=r"^--labels applies to --to lerobot only \(the Parquet export has "
                                             r"no labels\)$"):
        formats.check_options("parquet", labels="alice")
    with pytest.raises(NistbenchError, match="unknown export format 'csv'; formats are parquet, lerobot"):
        formats.check_options("csv")


def test_export_checks_before_it_opens_the_dataset(tmp_path):
    with pytest.raises(NistbenchError, match="--labels applies to --to lerobot only"):
        formats.export(tmp_path / "missing", "parquet", labels="alice")


def test_export_picks_the_exporter_and_the_folder(tmp_path):
    """A real LeRobot export of two scripted runs into the default folder, with an annotator's labels found under
    ``labels_root``; and a real Parquet export into ``out``."""
    import json

    from nistbench.dataset import Dataset
    from nistbench.labels import from_truth
    from nistbench.sim.scripted import record_dataset

    record_dataset(tmp_path / "d", runs=2)
    from_truth(Dataset.open(tmp_path / "d"), tmp_path / "L" / "d" / "alice")
    summary = formats.export(tmp_path / "d", "lerobot", labels="alice", labels_root=tmp_path / "L")
    target = tmp_path / "d" / "export" / "lerobot"
    assert (summary.path, summary.episodes, summary.labels) == (target, 2, "alice")
    for name in ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet",
                 "data/chunk-000/file-000.parquet", "videos/observation.images.wrist/chunk-000/file-000.mp4"):
        assert (target / name).is_file(), name
    info = json.loads((target / "meta" / "info.json").read_text())
    assert (info["codebase_version"], info["total_episodes"], info["total_frames"]) == ("v3.0", 2, summary.frames)
    assert json.loads((target / "meta" / "nistbench.json").read_text())["labels"] == str(tmp_path / "L" / "d" / "alice")
    written = formats.export(tmp_path / "d", out=tmp_path / "pq", images=False)
    assert tmp_path / "pq" / "frames.parquet" in written and tmp_path / "pq" / "wrench.parquet" in written
    assert not (tmp_path / "d" / "export" / "parquet").exists()
