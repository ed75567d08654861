"""The export formats as the library settles them (``nistbench.export.formats``): which exist, which options
apply to which, the default folder, and the exporter that writes each."""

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


def test_export_picks_the_exporter_and_the_folder(tmp_path, monkeypatch):
    from nistbench.sim.scripted import record_dataset

    record_dataset(tmp_path / "d", runs=2)
    seen = []
    monkeypatch.setattr("nistbench.export.lerobot.export_lerobot",
                        lambda ds, target, **k: seen.append(("lerobot", ds.name, target, k)) or "summary")
    assert formats.export(tmp_path / "d", "lerobot", labels="none", labels_root="L") == "summary"
    assert seen == [("lerobot", "d", tmp_path / "d" / "export" / "lerobot",
                     {"labels": "none", "labels_root": "L", "progress": False})]
    written = formats.export(tmp_path / "d", out=tmp_path / "pq", images=False)
    assert tmp_path / "pq" / "frames.parquet" in written and tmp_path / "pq" / "wrench.parquet" in written
