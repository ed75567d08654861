"""The edit log of a run's labels: an append-only JSON-lines file beside the label file,
``<run_id>.edits.jsonl``, one line per change a person made in the labeler::

    {"t": "2026-12-15T01:02:03.456Z", "annotator": "alice", "run_id": "usb-003",
     "change": {"op": "set", "from_frame": 40, "to_frame": 57, "state": "ONSURFACE", "was": "FREE"}}

``op`` is one of ``set`` (a state over frames ``from_frame``..``to_frame``), ``move`` (a boundary from frame
``from_frame`` to ``to_frame``), ``remove`` (the boundary at ``frame``), ``undo`` / ``redo`` (``what``: the
change undone or redone, in words) and ``accept`` (the person accepted the run's labels as they stand:
``segments``, how many). Lines are only ever appended (one ``write`` per line on a file opened for appending,
then fsync), so the log is the history of the file; a torn last line (a crash mid-write) is skipped when read.

``labels check`` reads it: a person's label set (any set but ``truth``) must show a person's change for every
run, and a run labelled as one single state must have been accepted explicitly.
"""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime
from pathlib import Path

from nistbench.labels.errors import LabelError

LOG_SUFFIX = ".edits.jsonl"
OPS = ("set", "move", "remove", "undo", "redo", "accept")


def now_utc() -> str:
    """The time now in UTC, ISO 8601 to the millisecond (``2026-12-15T01:02:03.456Z``)."""
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def append(path: str | Path, *, annotator: str, run_id: str, change: dict) -> dict:
    """Append one entry (``change`` must have an ``op`` of :data:`OPS`) to the log at ``path``; returns it."""
    if change.get("op") not in OPS:
        raise ValueError(f"edit log: unknown op {change.get('op')!r} (ops: {', '.join(OPS)})")
    entry = {"t": now_utc(), "annotator": annotator, "run_id": run_id, "change": change}
    line = (json.dumps(entry, ensure_ascii=False, separators=(",", ":")) + "\n").encode()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        os.write(fd, line)  # one write on an O_APPEND file: the line lands whole, after every earlier line
        os.fsync(fd)
    finally:
        os.close(fd)
    return entry


def read(path: str | Path) -> list[dict]:
    """The entries of the log at ``path`` (empty if there is none), oldest first. A last line cut short by a
    crash is skipped; any other line that is not an entry is a LabelError naming the file and line."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError) as exc:
        raise LabelError(f"edit log cannot be read ({getattr(exc, 'strerror', None) or exc})", path=path) from None
    lines = text.split("\n")
    entries = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
            ok = isinstance(entry, dict) and isinstance(entry.get("change"), dict) \
                and entry["change"].get("op") in OPS and isinstance(entry.get("annotator"), str)
        except json.JSONDecodeError:
            ok = False
        if not ok:
            if i == len(lines) - 1:  # no newline after it: a write cut short
                continue
            raise LabelError(f"edit log line {i + 1} is not an entry (JSON with annotator and change.op)",
                             path=path)
        entries.append(entry)
    return entries
