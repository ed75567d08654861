"""The labeler's cursor against a viewer that applies moves late: a lagging reading is not a person's move,
a reading elsewhere is (a click in the viewer's window), and it is taken at the next key."""

from __future__ import annotations

import numpy as np

from nistbench.labeler.app import Labeler
from nistbench.labeler.session import LabelSession
from nistbench.labels.labelset import LabelSet

T = 1_000_000_000 + np.arange(100, dtype=np.int64) * 100_000_000


class LateViewer:
    """A viewer whose cursor shows each move one reading late (``shows``: what the next reading returns)."""

    def __init__(self) -> None:
        self.shows, self.pending, self.moves = 0, [], []

    def set_frame(self, frame, recording_id=None):
        self.moves.append(frame)
        self.pending.append(frame)

    def cursor_frame(self, offsets, recording_id=None):
        seen = self.shows
        if self.pending:
            self.shows = self.pending.pop(0)
        return seen


def _labeler(tmp_path, domain, viewer):
    labeler = Labeler(None, LabelSet(tmp_path / "a"), domain, viewer, run_ids=["r"], say=lambda s: None)
    labeler.session = LabelSession(run_id="r", frame_t_ns=T, states=np.full(100, "FREE", object), domain=domain,
                                   annotator="a", path=tmp_path / "a" / "r.yaml")
    labeler.offsets, labeler.recording_id, labeler.index = T - T[0], "r.x", 0
    labeler.pre = type("Pre", (), {"states": None, "beliefs": None})()
    labeler.prelabel_changes = labeler.primitive_changes = np.array([], int)
    labeler.rec, labeler.version = NoStream(), 0
    return labeler


class NoStream:
    """A recording stream that sends nothing."""

    def send_columns(self, *args, **kwargs):
        pass

    def flush(self):
        pass


def test_a_late_viewer_does_not_pull_the_cursor_back(tmp_path, domain):
    viewer = LateViewer()
    labeler = _labeler(tmp_path, domain, viewer)
    for key in ["right", "right", "right", "shift-right"]:
        labeler.handle(key)
    assert labeler.frame == 13 and viewer.moves == [1, 2, 3, 13]


def test_a_move_in_the_viewer_is_taken_at_the_next_key(tmp_path, domain):
    viewer = LateViewer()
    labeler = _labeler(tmp_path, domain, viewer)
    labeler.handle("right")  # frame 1
    labeler.handle("right")  # frame 2; the viewer has caught up with 1
    viewer.pending.clear()
    viewer.shows = 40  # a click in the viewer's time panel
    labeler.handle("2")
    assert labeler.frame == 40 and labeler.session.states[40] == "ONSURFACE" and labeler.session.states[39] == "FREE"
    viewer.shows = 2  # a click back onto a frame the labeler had sent the viewer to, once it caught up
    labeler.handle("right")
    assert labeler.frame == 3
