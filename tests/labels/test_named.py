"""A label set as the commands name it (``nistbench.labels.labelset.named_labelset``): an annotator of the
dataset, or a folder."""

from __future__ import annotations

import os
from pathlib import Path

from nistbench.labels.labelset import is_path, named_labelset


def test_a_name_is_an_annotator_of_the_dataset_under_the_root(tmp_path):
    s = named_labelset("alice", tmp_path / "data" / "nist-sim-v1", tmp_path / "L")
    assert s.folder == tmp_path / "L" / "nist-sim-v1" / "alice"
    assert named_labelset("truth", "data/nist-sim-v1").folder == Path("labels/nist-sim-v1/truth")


def test_a_path_is_the_folder_itself_whether_it_exists_or_not(tmp_path):
    assert is_path("sets/alice") and is_path(f"sets{os.sep}alice") and not is_path("alice")
    assert named_labelset(str(tmp_path / "new" / "set"), "data/d").folder == tmp_path / "new" / "set"
    assert named_labelset("./alice", "data/d", "L").folder == Path("alice")
