"""What the first pass over a bag holds: a stream's samples (:class:`Samples`), the times of the images and of a
copied topic (:class:`Times`, :class:`Extra`), where the reader failed (:class:`Damage`), the whole bag
(:class:`BagData`), one run's span of it (:class:`Span`) and that run's part (:class:`BagRun`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nistbench.io.extras import Ros2Copy


@dataclass
class Samples:
    """One stream's samples: times ``t_ns`` (N,), ``values`` (N, K), a frame id per sample."""

    topic: str
    t_ns: np.ndarray
    values: np.ndarray
    frames: list[str]

    def inside(self, start_ns: int, end_ns: int) -> Samples:
        """The samples at start_ns <= t < end_ns."""
        keep = (self.t_ns >= start_ns) & (self.t_ns < end_ns)
        return Samples(self.topic, self.t_ns[keep], self.values[keep], [f for f, k in zip(self.frames, keep) if k])


@dataclass
class Times:
    """The log times ``log_ns`` (N,) and sample times ``t_ns`` (N,) of one topic's messages, in the bag's order."""

    log_ns: np.ndarray
    t_ns: np.ndarray

    def inside(self, start_ns: int, end_ns: int) -> Times:
        """The messages whose sample time is start_ns <= t < end_ns."""
        keep = (self.t_ns >= start_ns) & (self.t_ns < end_ns)
        return Times(self.log_ns[keep], self.t_ns[keep])


@dataclass
class Extra:
    """A topic copied unchanged as an extra channel: its type, the type's ``ros2msg`` text, its messages' times
    (the messages themselves are read again when the run is written)."""

    msgtype: str
    definition: str
    times: Times


@dataclass(frozen=True)
class Damage:
    """Where the bag's reader failed: after the message at log time ``after_ns`` (``after_s`` from the bag's
    start, of its ``duration_s``), ``lost`` of the ``total`` messages of the read topics unread, and why."""

    after_ns: int
    after_s: float
    duration_s: float
    lost: int
    total: int
    error: str

    def line(self) -> str:
        return (f"the bag cannot be read after {self.after_s:.3f} s of its {self.duration_s:.3f} s ({self.error}): "
                f"imported what came before; {self.lost} of its {self.total} messages after that are unreadable")


@dataclass
class BagData:
    """The first pass over a whole bag: every stream read and checked, of the images and the copied topics only
    their times, the run markers; ``damage`` where the reader failed part-way."""

    bag: Path
    kind: str
    wrench: Samples
    pose: Samples
    twist: Samples
    twist_derived: bool
    image_topic: str
    images: Times
    camera_info: bytes | None  # ROS 2 CDR of sensor_msgs/msg/CameraInfo
    camera_size: tuple[int, int] | None  # its (width, height)
    extras: dict[str, Extra]  # topic -> what is copied; the joint states first
    primitives: list[tuple[int, str]]
    markers: list[tuple[int, object]]  # (t_ns, value) of the `runs: {by: topic}` topic
    use_header: bool
    ros2: Ros2Copy
    origin_ns: int  # the bag's start: its first message's log time (the origin of `runs: {by: time}` ranges)
    damage: Damage | None = None
    skipped: list[str] = field(default_factory=list)  # `extras: all` topics not copied, each with why
    mounted: list = field(default_factory=list)  # Transforms end_effector -> the wrench's / camera's frames

    @property
    def start_ns(self) -> int:
        """The first sample time of any stream."""
        return min(_firsts(self.wrench, self.pose, self.twist, self.images.t_ns, self.primitives, self.extras))

    @property
    def end_ns(self) -> int:
        """The last sample time of any stream."""
        lasts = [int(s.t_ns[-1]) for s in (self.wrench, self.pose, self.twist) if len(s.t_ns)]
        lasts.append(int(self.images.t_ns.max()))
        lasts += [self.primitives[-1][0]] if self.primitives else []
        lasts += [int(e.times.t_ns.max()) for e in self.extras.values() if len(e.times.t_ns)]
        return max(lasts)


@dataclass(frozen=True)
class Span:
    """One run's part of a bag: the samples at ``start_ns`` <= t < ``end_ns``; ``index`` its number among the
    bag's ``count`` runs (None: the whole bag is the run); ``origin_ns`` the bag's start (its first message's log
    time)."""

    run_id: str
    start_ns: int
    end_ns: int
    origin_ns: int
    index: int | None = None
    count: int = 1

    def seconds(self) -> tuple[float, float]:
        """(start, end) in seconds from the bag's start."""
        return (self.start_ns - self.origin_ns) / 1e9, (self.end_ns - self.origin_ns) / 1e9

    def to_dict(self) -> dict:
        start_s, end_s = self.seconds()
        return {"start_ns": self.start_ns, "end_ns": self.end_ns, "start_s": start_s, "end_s": end_s,
                "index": self.index, "runs": self.count}


@dataclass
class BagRun(BagData):
    """One run's part of its bag's first pass (:func:`cut_run`): every stream, time and marker inside ``span``;
    the second pass (:func:`write_run`) fills ``frames`` and ``images_encoded``."""

    span: Span | None = None
    frames: int = 0
    images_encoded: int = 0

    @property
    def log_range(self) -> tuple[int, int]:
        """[first, last + 1) log time of the run's images and copied messages: what the second pass reads."""
        logs = [self.images.log_ns] + [e.times.log_ns for e in self.extras.values() if len(e.times.log_ns)]
        return int(min(a.min() for a in logs)), int(max(a.max() for a in logs)) + 1


def _firsts(wrench: Samples, pose: Samples, twist: Samples, image_t: np.ndarray, primitives, extras) -> list[int]:
    firsts = [int(s.t_ns[0]) for s in (wrench, pose, twist) if len(s.t_ns)]
    firsts += [int(image_t.min())] if len(image_t) else []
    firsts += [primitives[0][0]] if primitives else []
    firsts += [int(e.times.t_ns.min()) for e in extras.values() if len(e.times.t_ns)]
    return firsts


__all__ = [
    "BagData",
    "BagRun",
    "Damage",
    "Extra",
    "Samples",
    "Span",
    "Times",
]
