"""One run's labels being edited: the authoritative per-frame states, boundaries, undo/redo, autosave.

The labeler (``nistbench label``) keeps the labels here, in Python; the viewer only shows them. Every frame
always has a state: a run without labels starts as its pre-label, or as the domain's initial state
everywhere. The edits are the labeler's keys:

* ``set_state(frame, state)``: the state from ``frame`` onward, up to the next boundary (the segment holding
  ``frame`` is split there);
* ``remove_boundary(frame)``: the boundary nearest ``frame`` goes; the later segment takes the earlier one's
  state;
* ``move_boundary(frame, by)``: the boundary nearest ``frame`` moves ``by`` frames (never onto or past its
  neighbours);
* ``undo()`` / ``redo()``, which return what they undid or redid, in words;
* ``accept()``: the labels as they stand are the person's (saved even when nothing changed, a pre-label
  reviewed as right).

After every change the file is saved atomically (``nistbench.labels.labelset.write``), keeping the previous
version as ``.bak``, so a crash or Ctrl-C loses nothing, and the change is appended to the run's edit log
(``nistbench.labels.editlog``, ``<run_id>.edits.jsonl``) with the time and the annotator.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nistbench.domain import Domain
from nistbench.labels import editlog
from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import RunLabels, log_path, read, segments_from_frames, validate, write

UNDO_DEPTH = 500


class LabelSession:
    def __init__(self, *, run_id: str, frame_t_ns: np.ndarray, states: np.ndarray, domain: Domain,
                 annotator: str, path: str | Path | None = None) -> None:
        self.run_id, self.domain, self.annotator = run_id, domain, annotator
        self.frame_t = np.asarray(frame_t_ns, dtype=np.int64)
        self.states = np.asarray(states, dtype=object).copy()
        if len(self.states) != len(self.frame_t) or not len(self.frame_t):
            raise LabelError(f"run {run_id}: {len(self.frame_t)} frames but {len(self.states)} states")
        self._check_states(self.states)
        self.path = Path(path) if path is not None else None
        self.log_path = log_path(self.path) if self.path is not None else None
        self._undo: list[tuple[np.ndarray, dict]] = []  # (states before, the change that followed)
        self._redo: list[tuple[np.ndarray, dict]] = []  # (states after, the change undone)
        self._pending: dict = {}  # the change being made, logged once it is saved
        self.saves = 0

    @classmethod
    def open(cls, path: str | Path, *, run_id: str, frame_t_ns: np.ndarray, domain: Domain, annotator: str,
             prelabel: np.ndarray | None = None) -> LabelSession:
        """The run's labels from ``path`` if it exists (refusing another domain's), else the pre-label, else
        the domain's initial state on every frame."""
        path = Path(path)
        frame_t = np.asarray(frame_t_ns, dtype=np.int64)
        if path.exists():
            labels = read(path)
            if labels.domain != (domain.name, domain.version):
                raise LabelError(f"labelled for domain {labels.domain[0]!r} v{labels.domain[1]}, not "
                                 f"{domain.name!r} v{domain.version}; label it under another annotator name",
                                 path=path)
            problems = validate(labels, domain, frame_t=frame_t)
            unknown = [p for p in problems if "unknown state" in p or "not every frame" in p or "gap" in p
                       or "overlap" in p or "ends before" in p]
            if unknown:  # refused and kept as it is: the person fixes it, or labels under another name
                raise LabelError(f"{unknown[0]}" + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""),
                                 path=path)
            states = labels.states_at(frame_t)
        elif prelabel is not None:
            states = np.asarray(prelabel, dtype=object)
        else:
            states = np.full(len(frame_t), domain.initial[0], dtype=object)
        return cls(run_id=run_id, frame_t_ns=frame_t, states=states, domain=domain, annotator=annotator, path=path)

    # --- queries ----------------------------------------------------------------------------------------------

    @property
    def n_frames(self) -> int:
        return len(self.states)

    def boundaries(self) -> np.ndarray:
        """Frames where a new segment starts (the first frame excluded)."""
        return np.flatnonzero(self.states[1:] != self.states[:-1]) + 1

    def segments(self):
        return segments_from_frames(self.frame_t, self.states)

    def next_boundary(self, frame: int) -> int | None:
        b = self.boundaries()
        after = b[b > frame]
        return int(after[0]) if len(after) else None

    def previous_boundary(self, frame: int) -> int | None:
        b = self.boundaries()
        before = b[b < frame]
        return int(before[-1]) if len(before) else None

    def labels(self) -> RunLabels:
        return RunLabels(run_id=self.run_id, annotator=self.annotator,
                         domain=(self.domain.name, self.domain.version), segments=self.segments())

    # --- edits ------------------------------------------------------------------------------------------------

    def set_state(self, frame: int, state: str) -> bool:
        """``state`` from ``frame`` up to the next boundary; returns whether anything changed."""
        self._check_states([state])
        frame = self._frame(frame)
        end = self.next_boundary(frame) or self.n_frames
        if (self.states[frame:end] == state).all():
            return False
        was = str(self.states[frame])
        self._push({"op": "set", "from_frame": frame, "to_frame": end - 1, "state": state, "was": was})
        self.states[frame:end] = state
        self._changed()
        return True

    def remove_boundary(self, frame: int) -> int | None:
        """Remove the boundary nearest ``frame`` (the later segment takes the earlier state); returns the frame
        of the boundary removed, or None if the run has a single segment."""
        b = self.boundaries()
        if not len(b):
            return None
        at = int(b[np.argmin(np.abs(b - self._frame(frame)))])
        end = self.next_boundary(at) or self.n_frames
        self._push({"op": "remove", "frame": at, "state": str(self.states[at]), "into": str(self.states[at - 1])})
        self.states[at:end] = self.states[at - 1]
        self._changed()
        return at

    def move_boundary(self, frame: int, by: int) -> tuple[int, int] | None:
        """Move the boundary nearest ``frame`` by ``by`` frames (later if positive), stopping one frame short
        of its neighbours (a segment never vanishes); returns (from, to), or None if there is no boundary or
        it cannot move that way."""
        b = self.boundaries()
        if not len(b) or not by:
            return None
        i = int(np.argmin(np.abs(b - self._frame(frame))))
        at = int(b[i])
        low = int(b[i - 1]) + 1 if i > 0 else 1
        high = int(b[i + 1]) - 1 if i + 1 < len(b) else self.n_frames - 1
        to = int(np.clip(at + by, low, high))
        if to == at:
            return None
        before, after = self.states[at - 1], self.states[at]
        self._push({"op": "move", "from_frame": at, "to_frame": to, "between": [str(before), str(after)]})
        if to > at:
            self.states[at:to] = before
        else:
            self.states[to:at] = after
        self._changed()
        return at, to

    def accept(self) -> Path | None:
        """The labels as they stand are the person's: saved (even unchanged, a pre-label reviewed as right)
        and logged as accepted."""
        path = self.save()
        self._log({"op": "accept", "segments": len(self.boundaries()) + 1})
        return path

    def undo(self) -> str | None:
        """Go back one change; returns what was undone, in words (None if there was nothing to undo)."""
        return self._restore(self._undo, self._redo, "undo")

    def redo(self) -> str | None:
        """Make the last undone change again; returns it in words (None if there is nothing to redo)."""
        return self._restore(self._redo, self._undo, "redo")

    def _restore(self, source: list, other: list, op: str) -> str | None:
        """Go back to the last version on ``source``, keeping the current one on ``other``."""
        if not source:
            return None
        states, change = source.pop()
        other.append((self.states.copy(), change))
        self.states = states
        what = describe(change)
        self.save()
        self._log({"op": op, "what": what})
        return what

    def save(self) -> Path | None:
        """Write the labels (atomically; the previous version kept as ``.bak``)."""
        if self.path is None:
            return None
        self.saves += 1
        return write(self.path, self.labels())

    def forbidden(self) -> list[tuple[int, str, str]]:
        """The transitions the domain does not allow, as (frame, from state, to state)."""
        return [(int(f), str(self.states[f - 1]), str(self.states[f])) for f in self.boundaries()
                if not self.domain.allows(self.states[f - 1], self.states[f])]

    def history(self) -> list[dict]:
        """The run's edit log (every session's, oldest first)."""
        return editlog.read(self.log_path) if self.log_path is not None else []

    # --- internals --------------------------------------------------------------------------------------------

    def _frame(self, frame: int) -> int:
        if not 0 <= frame < self.n_frames:
            raise LabelError(f"frame {frame} is outside run {self.run_id} (0..{self.n_frames - 1})")
        return int(frame)

    def _check_states(self, states) -> None:
        unknown = sorted(set(states) - set(self.domain.state_names))
        if unknown:
            raise LabelError(f"unknown state(s) {', '.join(map(repr, unknown))}; the domain's states are "
                             f"{', '.join(self.domain.state_names)}")

    def _push(self, change: dict) -> None:
        self._undo.append((self.states.copy(), change))
        del self._undo[:-UNDO_DEPTH]
        self._redo.clear()
        self._pending = change

    def _changed(self) -> None:
        self.save()
        self._log(self._pending)

    def _log(self, change: dict) -> None:
        if self.log_path is not None:
            editlog.append(self.log_path, annotator=self.annotator, run_id=self.run_id, change=change)


def describe(change: dict) -> str:
    """A change of the edit log in words: "ONSURFACE at frames 40-57", "boundary 40 -> 43"."""
    op = change.get("op")
    if op == "set":
        a, b = change["from_frame"], change["to_frame"]
        return f"{change['state']} at frame{'s' if b > a else ''} {a}{f'-{b}' if b > a else ''} (was {change['was']})"
    if op == "move":
        return f"boundary {change['between'][0]} -> {change['between'][1]} moved {change['from_frame']} -> " \
               f"{change['to_frame']}"
    if op == "remove":
        return f"removed the boundary at frame {change['frame']} ({change['state']} became {change['into']})"
    return str(op)
