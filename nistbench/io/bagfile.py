"""A ROS bag on disk (a ROS 1 ``.bag`` file, a rosbag2 folder of MCAP or SQLite3 files, a bare ``.mcap`` or
``.db3``): its kind, opening it with ``rosbags`` (no ROS install), its topics, the run id its name gives, and the
line ``info`` and ``doctor`` print for a bag that is not a nistbench run."""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from nistbench.io.bagmap import BagError

_RUN_ID_BAD = re.compile(r"[^A-Za-z0-9_.+-]+")


def bag_kind(path: Path) -> str:
    """``ros1``, ``rosbag2-mcap`` or ``rosbag2-sqlite3``, from the path (a .bag file, a rosbag2 folder or a bare
    .mcap / .db3 file)."""
    if path.suffix == ".bag":
        return "ros1"
    if path.suffix == ".mcap":
        return "rosbag2-mcap"
    if path.suffix == ".db3":
        return "rosbag2-sqlite3"
    if path.is_dir():
        if any(path.glob("*.mcap")):
            return "rosbag2-mcap"
        if any(path.glob("*.db3")):
            return "rosbag2-sqlite3"
    raise BagError("not a bag: a ROS 1 .bag file, a rosbag2 folder (metadata.yaml with .mcap or .db3 files) or a "
                   "bare .mcap", path=path)


@contextmanager
def open_bag(path: str | Path) -> Iterator:
    """The bag at ``path``, opened as a ``rosbags.highlevel.AnyReader`` for the ``with`` block."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise BagError("no such bag", path=path)
    bag_kind(path)
    reader_path = path.parent if path.suffix == ".db3" else path  # rosbags opens a SQLite3 bag by its folder
    try:
        reader = AnyReader([reader_path])
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises its own errors, and OSError/KeyError on damage
        raise BagError(f"rosbags cannot open the bag: {exc}", path=path) from None
    try:
        yield reader
    finally:
        reader.close()


def foreign_hint(path: str | Path) -> str | None:
    """One line for ``info`` and ``doctor`` when ``path`` is a ROS bag (ROS 1, rosbag2 MCAP or SQLite3, or a bare
    MCAP) that is not a nistbench run: its kind, topics and types, and the import command; None for a nistbench
    run (an MCAP with the ``run`` metadata record) or for what is not a bag at all."""
    path = Path(path)
    try:
        kind = bag_kind(path)
    except BagError:
        return None
    if path.is_file() and path.suffix == ".mcap" and _has_run_record(path):
        return None
    try:
        with open_bag(path) as reader:
            topics = bag_topics(reader)
    except BagError:
        return None  # not readable as a bag either: the caller's own error says what is wrong
    shown = ", ".join(f"{t} ({m})" for t, m in list(topics.items())[:6])
    more = f" and {len(topics) - 6} more" if len(topics) > 6 else ""
    return (f"not a nistbench run but a {kind} bag with {len(topics)} topic(s): {shown}{more}; import it with "
            f"`nistbench import {path} --suggest-map` (a topic map to check), then `nistbench import {path} --map "
            f"MAP.yaml --out DATASET`")


def _has_run_record(path: Path) -> bool:
    """Whether an MCAP file's summary indexes a ``run`` metadata record (every nistbench run has one)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - a damaged file: not decided here (doctor reports the damage)
        return True
    return summary is None or any(m.name == "run" for m in summary.metadata_indexes)


def bag_topics(reader) -> dict[str, str]:
    """topic -> message type of every connection of the bag."""
    out: dict[str, str] = {}
    for c in reader.connections:
        out.setdefault(c.topic, c.msgtype)
    return out


def run_id_of(path: str | Path) -> str:
    """The run id (and default task) of a bag: its file or folder name without its suffix, spaces and slashes
    replaced by ``-``."""
    path = Path(path)
    name = path.name
    for suffix in (".bag", ".mcap", ".db3"):
        name = name.removesuffix(suffix)
    if path.suffix in (".mcap", ".db3") and path.parent.joinpath("metadata.yaml").exists():
        name = path.parent.name  # a file inside a rosbag2 folder: the folder is the bag
    name = _RUN_ID_BAD.sub("-", name).strip("-")
    if not name:
        raise BagError("cannot make a run id of the bag's name", path=path)
    return name


__all__ = [
    "bag_kind",
    "bag_topics",
    "foreign_hint",
    "open_bag",
    "run_id_of",
]
