"""Fields of a decoded ROS message as the import reads them: its header stamp in nanoseconds, a vector as a
tuple, its sample time on the map's ``time`` clock."""

from __future__ import annotations


def stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def vec(v) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)


def time_of(msg, log_ns: int, use_header: bool) -> int:
    """A message's sample time: its header stamp (``time: header``, stamped types) or the bag's log time."""
    return stamp_ns(msg) if use_header and hasattr(msg, "header") else int(log_ns)


__all__ = [
    "stamp_ns",
    "time_of",
    "vec",
]
