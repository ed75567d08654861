"""The edit log beside each label file: what a session appends, how it is read back (a torn last line
skipped), and the rules `labels check` draws from it for a person's label set."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nistbench.labeler.session import LabelSession
from nistbench.labels import editlog
from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import log_path, person_problems, read

T = 1_000_000_000 + np.arange(20, dtype=np.int64) * 100_000_000  # 20 frames at 10 Hz


def _session(tmp_path, domain, prelabel=None):
    return LabelSession.open(tmp_path / "run-1.yaml", run_id="run-1", frame_t_ns=T, domain=domain,
                             annotator="alice", prelabel=prelabel)


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_every_change_is_one_line_with_time_annotator_and_change(tmp_path, domain):
    s = _session(tmp_path, domain)
    s.set_state(5, "ONSURFACE")
    s.move_boundary(4, 2)  # 5 -> 7: frames 5, 6 back to FREE
    s.remove_boundary(7)
    assert s.undo() == "removed the boundary at frame 7 (ONSURFACE became FREE)"
    assert s.redo() == "removed the boundary at frame 7 (ONSURFACE became FREE)"
    s.accept()
    log = tmp_path / "run-1.edits.jsonl"
    assert s.log_path == log == log_path(tmp_path / "run-1.yaml")
    entries = _lines(log)
    assert [e["change"] for e in entries] == [
        {"op": "set", "from_frame": 5, "to_frame": 19, "state": "ONSURFACE", "was": "FREE"},
        {"op": "move", "from_frame": 5, "to_frame": 7, "between": ["FREE", "ONSURFACE"]},
        {"op": "remove", "frame": 7, "state": "ONSURFACE", "into": "FREE"},
        {"op": "undo", "what": "removed the boundary at frame 7 (ONSURFACE became FREE)"},
        {"op": "redo", "what": "removed the boundary at frame 7 (ONSURFACE became FREE)"},
        {"op": "accept", "segments": 1}]
    assert {e["annotator"] for e in entries} == {"alice"} and {e["run_id"] for e in entries} == {"run-1"}
    assert all(e["t"].endswith("Z") and e["t"][10] == "T" for e in entries)
    assert [e["t"] for e in entries] == sorted(e["t"] for e in entries)
    assert s.history() == entries


def test_the_log_is_appended_to_never_rewritten(tmp_path, domain):
    s = _session(tmp_path, domain)
    s.set_state(5, "ONSURFACE")
    first = (tmp_path / "run-1.edits.jsonl").read_bytes()
    again = _session(tmp_path, domain)  # a second session on the same run
    again.set_state(10, "SEARCHING")
    text = (tmp_path / "run-1.edits.jsonl").read_bytes()
    assert text.startswith(first) and text.count(b"\n") == 2


def test_move_boundary_stops_short_of_its_neighbours(tmp_path, domain):
    s = _session(tmp_path, domain)
    s.set_state(5, "ONSURFACE")
    s.set_state(10, "SEARCHING")
    assert s.move_boundary(9, 30) == (10, 19)  # the last frame: the segment after keeps one frame
    assert s.move_boundary(19, -30) == (19, 6)  # one frame after the boundary at 5
    assert list(s.boundaries()) == [5, 6]
    assert s.move_boundary(5, -1) == (5, 4)
    assert s.move_boundary(0, -10) == (4, 1)  # frame 0 keeps its state
    assert s.move_boundary(1, -1) is None and s.move_boundary(1, 0) is None
    assert list(read(tmp_path / "run-1.yaml").states_at(T)) == list(s.states)


def test_a_torn_last_line_is_skipped_and_any_other_bad_line_named(tmp_path):
    log = tmp_path / "r.edits.jsonl"
    editlog.append(log, annotator="a", run_id="r", change={"op": "accept", "segments": 1})
    with open(log, "ab") as f:
        f.write(b'{"t": "2026-12-15T0')  # a crash in the middle of a write
    assert [e["change"]["op"] for e in editlog.read(log)] == ["accept"]
    log.write_text(log.read_text() + "\n" + log.read_text().splitlines()[0] + "\n")
    with pytest.raises(LabelError, match="r.edits.jsonl: edit log line 2 is not an entry"):
        editlog.read(log)
    assert editlog.read(tmp_path / "none.edits.jsonl") == []
    with pytest.raises(ValueError, match="unknown op 'paint'"):
        editlog.append(log, annotator="a", run_id="r", change={"op": "paint"})


def test_a_persons_labels_need_a_change_and_one_state_needs_an_accept(tmp_path, domain):
    s = _session(tmp_path, domain)
    assert person_problems(s.labels(), [], "run-1.edits.jsonl")[0].startswith(
        "never touched by a person (no edits in run-1.edits.jsonl)")
    s.set_state(5, "ONSURFACE")
    assert person_problems(s.labels(), s.history(), "x") == []
    s.undo()  # back to FREE everywhere: changed, yet one state nobody said is right
    assert person_problems(s.labels(), s.history(), "x")[0].startswith(
        "one state (FREE) over the whole run and not accepted since its last change")
    s.accept()
    assert person_problems(s.labels(), s.history(), "x") == []
    s.set_state(3, "ONSURFACE")
    s.undo()  # a change after the accept: accept again
    assert person_problems(s.labels(), s.history(), "x") != []


def test_accepting_a_prelabel_saves_it_unchanged(tmp_path, domain):
    pre = np.array(["FREE"] * 8 + ["ONSURFACE"] * 12, dtype=object)
    s = _session(tmp_path, domain, prelabel=pre)
    assert not (tmp_path / "run-1.yaml").exists()  # opening saves nothing
    s.accept()
    assert list(read(tmp_path / "run-1.yaml").states_at(T)) == list(pre)
    assert person_problems(s.labels(), s.history(), "x") == []
