"""The labeler's segment logic: set, remove, undo/redo, coverage, autosave with backups, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from nistbench.labeler.session import LabelSession
from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import read, validate

T = 1_000_000_000 + np.arange(20, dtype=np.int64) * 100_000_000  # 20 frames at 10 Hz


def _session(tmp_path, domain, states=None):
    return LabelSession.open(tmp_path / "run-1.yaml", run_id="run-1", frame_t_ns=T, domain=domain,
                             annotator="alice", prelabel=states)


def test_a_new_run_starts_as_the_initial_state_and_set_state_fills_up_to_the_next_boundary(tmp_path, domain):
    s = _session(tmp_path, domain)
    assert set(s.states) == {"FREE"} and not len(s.boundaries())
    assert s.set_state(5, "ONSURFACE")  # frames 5..19
    assert s.set_state(10, "SEARCHING")  # frames 10..19
    assert s.set_state(7, "ALIGNED")  # frames 7..9: up to the boundary at 10, not beyond
    assert list(s.boundaries()) == [5, 7, 10]
    assert list(s.states[[4, 5, 7, 9, 10, 19]]) == ["FREE", "ONSURFACE", "ALIGNED", "ALIGNED", "SEARCHING",
                                                    "SEARCHING"]
    assert not s.set_state(8, "ALIGNED")  # no change: no save, nothing to undo
    saved = read(tmp_path / "run-1.yaml")
    assert validate(saved, frame_t=T) == []  # covers every frame, no gap or overlap
    assert list(saved.states_at(T)) == list(s.states)


def test_remove_boundary_undo_redo(tmp_path, domain):
    s = _session(tmp_path, domain)
    s.set_state(5, "ONSURFACE")
    s.set_state(10, "SEARCHING")
    assert s.remove_boundary(9) == 10  # the nearest boundary; the later segment takes the earlier state
    assert list(s.boundaries()) == [5] and s.states[15] == "ONSURFACE"
    assert s.undo() and list(s.boundaries()) == [5, 10]
    assert s.undo() and list(s.boundaries()) == [5]
    assert s.redo() and list(s.boundaries()) == [5, 10]
    assert s.next_boundary(5) == 10 and s.previous_boundary(10) == 5 and s.next_boundary(10) is None
    assert not s.set_state(0, "FREE")  # no change
    s.set_state(12, "ALIGNED")
    assert not s.redo()  # a new edit clears the redo stack
    assert read(tmp_path / "run-1.yaml").states_at(T)[12] == "ALIGNED"  # saved after every change


def test_every_save_keeps_the_previous_version(tmp_path, domain):
    s = _session(tmp_path, domain)
    s.set_state(5, "ONSURFACE")
    s.set_state(10, "SEARCHING")
    bak = (tmp_path / "run-1.yaml.bak").read_text()
    assert "ONSURFACE" in bak and "SEARCHING" not in bak
    reopened = _session(tmp_path, domain)  # a crash: the file has every change
    assert list(reopened.states) == list(s.states)


def test_prelabels_and_refusals(tmp_path, domain):
    pre = np.array(["FREE"] * 8 + ["ONSURFACE"] * 12, dtype=object)
    s = _session(tmp_path, domain, pre)
    assert list(s.boundaries()) == [8] and not (tmp_path / "run-1.yaml").exists()  # nothing saved yet
    with pytest.raises(LabelError, match="unknown state\\(s\\) 'HOVERING'; the domain's states are FREE"):
        s.set_state(3, "HOVERING")
    with pytest.raises(LabelError, match="frame 20 is outside run run-1"):
        s.set_state(20, "FREE")
    s.set_state(3, "ONSURFACE")
    text = (tmp_path / "run-1.yaml").read_text()
    (tmp_path / "run-1.yaml").write_text(text.replace("name: insertion", "name: cable-routing"))
    with pytest.raises(LabelError, match="labelled for domain 'cable-routing'"):
        _session(tmp_path, domain)
    (tmp_path / "run-1.yaml").write_text(text.replace("segments:", "segments: [[\n"))
    with pytest.raises(LabelError, match="not valid YAML at line"):
        _session(tmp_path, domain)
    assert "[[" in (tmp_path / "run-1.yaml").read_text()  # a corrupt file is kept, not overwritten


def test_a_file_that_does_not_cover_the_run_is_refused_and_kept(tmp_path, domain):
    s = _session(tmp_path, domain)
    s.set_state(5, "ONSURFACE")
    longer = np.concatenate([T, T[-1] + np.arange(1, 6) * 100_000_000])  # the run was recorded again, longer
    text = (tmp_path / "run-1.yaml").read_text()
    with pytest.raises(LabelError, match="not every frame"):
        LabelSession.open(tmp_path / "run-1.yaml", run_id="run-1", frame_t_ns=longer, domain=domain,
                          annotator="alice")
    assert (tmp_path / "run-1.yaml").read_text() == text
