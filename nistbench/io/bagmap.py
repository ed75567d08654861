"""The topic map of ``nistbench import``: which topic of a bag feeds which stream of a run, and how to read it.

A map is a YAML file (``docs/bring-your-own-bag.md`` documents every key)::

    version: 1
    task: round-12mm            # default: the bag's file name
    outcome: unknown            # success, failure or unknown; or {run_id: outcome, ...}
    time: header                # header: the messages' header.stamp (log time for unstamped types); log
    wrench: {topic: /ft_sensor/wrench, frame: ft_sensor}    # WrenchStamped or Wrench
    pose: {tf: {parent: board, child: tool0}, at: wrench}   # or {topic: /ee_pose} (PoseStamped)
    twist: derive               # or {topic: /ee_twist} (TwistStamped or Twist)
    image: {topic: /camera/image/compressed, jpeg_quality: 90}   # CompressedImage, or Image (rgb8/bgr8/mono8)
    camera_info: /camera/camera_info                        # optional; a stream's value may be its topic
    joint_states: /joint_states                             # optional; kept as an extra channel
    primitive: none             # or {topic: /controller/phase, names: {approach: MakeContact}} (String)
    extras: all                 # the topics the map does not read, copied unchanged; none; or [topic, ...]
    runs: {by: time, ranges: [[0, 30], [30, 60]]}           # optional; or {by: topic, topic: /task/active}

``BagMap.from_dict`` checks the map alone (keys, values), ``BagMap.check_topics`` against a bag's topics; each
collects every mistake as one line (:class:`MapError`), so a map is fixed in one pass.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from nistbench.errors import NistbenchError
from nistbench.recording.metadata import OUTCOMES
from nistbench.recording.schema import CHANNEL_BY_TOPIC


class BagError(NistbenchError):
    """A bag cannot be imported: it does not open, a topic the map names is missing or of another type, a TF
    lookup has no path, a sample is NaN, the output folder belongs to another dataset. (Here, not in
    ``nistbench.errors``: that module is part of the code digest that keys every benchmark cell.)"""


class MapError(BagError):
    """A topic map is invalid; ``problems`` holds one line per mistake (the message joins them)."""

    def __init__(self, problems: list[str], *, path: str | Path | None = None):
        self.problems = list(problems)
        super().__init__("; ".join(self.problems), path=path)


MAP_VERSION = 1
TF_TOPICS = ("/tf", "/tf_static")
TF_TYPE = "tf2_msgs/msg/TFMessage"
MARKER_TYPES = ("std_msgs/msg/String", "std_msgs/msg/Bool")  # what a `runs: {by: topic}` marker topic is
TYPES: dict[str, tuple[str, ...]] = {  # what each stream reads, stamped type first
    "wrench": ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench"),
    "pose": ("geometry_msgs/msg/PoseStamped",),
    "twist": ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Twist"),
    "image": ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "joint_states": ("sensor_msgs/msg/JointState",),
    "primitive": ("std_msgs/msg/String",),
}
IMPORT_OUTCOMES = tuple(o for o in OUTCOMES if o != "incomplete")  # incomplete: a run its recorder did not close
_KEYS = ("version", "task", "outcome", "time", "wrench", "pose", "twist", "image", "camera_info", "joint_states",
         "primitive", "extras", "runs")
_STREAM_KEYS = {"wrench": ("topic", "frame"), "pose": ("topic", "tf", "at"), "twist": ("topic", "frame"),
                "image": ("topic", "jpeg_quality"), "camera_info": ("topic",), "joint_states": ("topic",),
                "primitive": ("topic", "names")}
_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")


@dataclass(frozen=True)
class Topic:
    """A stream read from one topic; ``frame`` overrides the frame id (an unstamped type has none)."""

    topic: str
    frame: str | None = None


@dataclass(frozen=True)
class TfLookup:
    """The pose of ``child`` in ``parent`` through /tf and /tf_static, at the wrench's sample times
    (``at="wrench"``) or at the times of the lookup's moving transforms (``at="tf"``)."""

    parent: str
    child: str
    at: str = "wrench"


@dataclass(frozen=True)
class PrimitiveTopic:
    """A std_msgs/String topic of primitive names; ``names`` renames a bag's names to the domain's actions."""

    topic: str
    names: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class RunsByTime:
    """Runs cut from a bag by time: each ``(start_s, end_s)`` of ``ranges`` one run, of the samples at
    start <= t < end, in seconds from the bag's start (its first message's log time), on the map's ``time``
    clock."""

    ranges: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class RunsByTopic:
    """Runs bracketed by a marker ``topic`` (std_msgs String or Bool, read as a level): a run starts at a message
    ``start`` (String) or ``true`` (Bool) while no run is open and ends, exclusive, at the next ``stop`` / ``false``
    (a run still open ends after the bag's last sample); repeated values change nothing."""

    topic: str


@dataclass(frozen=True)
class BagMap:
    """A parsed, checked topic map. ``twist=None`` derives the twist from the pose; ``primitive=None`` records
    no primitive (the channel is there, with no messages); ``extras`` is ``all``, ``none`` or the topics to copy
    unchanged as extra channels; ``runs=None`` makes the whole bag one run."""

    wrench: Topic
    pose: Topic | TfLookup
    image: Topic
    twist: Topic | None = None
    camera_info: Topic | None = None
    joint_states: Topic | None = None
    primitive: PrimitiveTopic | None = None
    task: str | None = None
    outcome: str | dict[str, str] = "unknown"
    time: str = "header"
    jpeg_quality: int = 90
    extras: str | tuple[str, ...] = "all"
    runs: RunsByTime | RunsByTopic | None = None
    version: int = MAP_VERSION

    # --- reading ------------------------------------------------------------------------------------------

    @classmethod
    def load(cls, path: str | Path) -> BagMap:
        """Read and check the map file at ``path`` (every mistake one line of the :class:`MapError`)."""
        path = Path(path)
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise MapError(["no such map file"], path=path) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise MapError([f"cannot read the map ({exc})"], path=path) from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" (line {mark.line + 1})" if mark is not None else ""
            raise MapError([f"not valid YAML{where}: {getattr(exc, 'problem', None) or exc}"], path=path) from None
        return cls.from_dict(data, path=path)

    @classmethod
    def from_dict(cls, data: Any, *, path: str | Path | None = None) -> BagMap:
        """The map of a YAML document's value; :class:`MapError` with one line per mistake."""
        problems: list[str] = []
        if not isinstance(data, dict):
            raise MapError([f"a map is a YAML mapping of streams to topics, got {type(data).__name__}"], path=path)
        for key in data:
            if key not in _KEYS:
                problems.append(f"unknown key {key!r} (keys: {', '.join(_KEYS)})")
        version = data.get("version", MAP_VERSION)
        if version != MAP_VERSION:
            problems.append(f"version: this nistbench reads map version {MAP_VERSION}, got {version!r}")
        kwargs: dict[str, Any] = {}
        for key in ("wrench", "pose", "image"):
            if data.get(key) is None:
                problems.append(f"{key}: missing; name its topic ({' or '.join(_short(t) for t in TYPES[key])}"
                                + (", or a TF lookup {tf: {parent: FRAME, child: FRAME}}" if key == "pose" else "")
                                + ")")
        for key in _STREAM_KEYS:
            if key not in data or data[key] is None:
                continue
            parsed = _stream(key, data[key], problems)
            if parsed is not None:
                kwargs[key] = parsed
        if "twist" not in data:
            problems.append("twist: missing; name a TwistStamped/Twist topic or write `twist: derive` (finite "
                            "differences of the pose)")
        if "primitive" not in data:
            problems.append("primitive: missing; name a std_msgs/String topic of primitive names or write "
                            "`primitive: none` (the run then has no primitive)")
        task = data.get("task")
        if task is not None:
            if not isinstance(task, str) or not _NAME.match(task):
                problems.append(f"task: a name of letters, digits and . _ + -, got {task!r}")
            else:
                kwargs["task"] = task
        outcome = data.get("outcome", "unknown")
        outcomes = outcome.values() if isinstance(outcome, dict) else [outcome]
        bad = [o for o in outcomes if o not in IMPORT_OUTCOMES]
        if bad:
            problems.append(f"outcome: one of {', '.join(IMPORT_OUTCOMES)} (or a mapping of run ids to them), "
                            f"got {bad[0]!r}")
        else:
            kwargs["outcome"] = {str(k): v for k, v in outcome.items()} if isinstance(outcome, dict) else outcome
        time = data.get("time", "header")
        if time not in ("header", "log"):
            problems.append(f"time: header (the messages' header.stamp) or log (the bag's log times), got {time!r}")
        else:
            kwargs["time"] = time
        image = data.get("image")
        if isinstance(image, dict) and "jpeg_quality" in image:
            q = image["jpeg_quality"]
            if isinstance(q, bool) or not isinstance(q, int) or not 1 <= q <= 100:
                problems.append(f"image.jpeg_quality: an integer from 1 to 100, got {q!r}")
            else:
                kwargs["jpeg_quality"] = q
        extras = data.get("extras", "all")
        if extras in ("all", "none"):
            kwargs["extras"] = extras
        elif isinstance(extras, list) and extras and all(isinstance(t, str) and t.startswith("/") for t in extras):
            if len(set(extras)) != len(extras):
                problems.append(f"extras: a topic is listed twice in {extras!r}")
            kwargs["extras"] = tuple(extras)
        else:
            problems.append(f"extras: all (every topic the map does not read), none, or a list of topics starting "
                            f"with '/', got {extras!r}")
        if data.get("runs") is not None:
            runs = _runs(data["runs"], problems)
            if runs is not None:
                kwargs["runs"] = runs
        if problems:
            raise MapError(problems, path=path)
        return cls(**kwargs)

    def check_topics(self, topics: dict[str, str], *, bag: str | Path | None = None) -> None:
        """Every topic the map names is in the bag (``topics``: topic -> type) with a type its stream reads; a
        TF lookup needs /tf or /tf_static. :class:`MapError`, one line per mistake, listing the bag's topics."""
        problems = []
        listing = ", ".join(f"{t} ({ty})" for t, ty in sorted(topics.items())) or "none"
        for stream, source in self.sources():
            if source.topic not in topics:
                problems.append(f"{stream}: topic {source.topic} is not in the bag (its topics: {listing})")
            elif topics[source.topic] not in TYPES[stream]:
                problems.append(f"{stream}: topic {source.topic} is {topics[source.topic]}; {stream} reads "
                                f"{' or '.join(TYPES[stream])}")
        if isinstance(self.pose, TfLookup):
            tf = [t for t in TF_TOPICS if t in topics]
            if not tf:
                problems.append(f"pose: a TF lookup reads /tf and /tf_static; the bag has neither (its topics: "
                                f"{listing})")
            for t in tf:
                if topics[t] != TF_TYPE:
                    problems.append(f"pose: topic {t} is {topics[t]}, not {TF_TYPE}")
        if isinstance(self.runs, RunsByTopic):
            marker = self.runs.topic
            if marker not in topics:
                problems.append(f"runs: topic {marker} is not in the bag (its topics: {listing})")
            elif topics[marker] not in MARKER_TYPES:
                problems.append(f"runs: topic {marker} is {topics[marker]}; a run marker is "
                                f"{' or '.join(MARKER_TYPES)}")
        used = self.used_topics(topics)
        if isinstance(self.extras, tuple):
            for t in self.extras:
                if t not in topics:
                    problems.append(f"extras: topic {t} is not in the bag (its topics: {listing})")
                elif t in used:
                    problems.append(f"extras: topic {t} is read by the map; extras copies topics the map does "
                                    "not read")
        for t in self.extra_topics(topics):
            if t in TF_TOPICS and topics[t] == TF_TYPE:
                continue  # the bag's TF tree, where no lookup reads it, joins the run's own /tf and /tf_static
            if t in CHANNEL_BY_TOPIC:
                problems.append(f"extras: topic {t} of the bag is a topic of nistbench's format; leave it out "
                                "with `extras: [topic, ...]` or `extras: none`")
        if problems:
            raise MapError(problems, path=bag)

    def used_topics(self, topics: dict[str, str]) -> set[str]:
        """The topics of the bag (``topics``: topic -> type) the map reads: its streams' topics, /tf and
        /tf_static for a TF lookup, the run marker topic."""
        used = {source.topic for _, source in self.sources()}
        if isinstance(self.pose, TfLookup):
            used.update(t for t in TF_TOPICS if t in topics)
        if isinstance(self.runs, RunsByTopic):
            used.add(self.runs.topic)
        return used

    def extra_topics(self, topics: dict[str, str]) -> list[str]:
        """The bag's topics copied unchanged as extra channels: every topic the map does not read (``all``, in
        name order), none, or the listed ones."""
        if self.extras == "none":
            return []
        if self.extras == "all":
            used = self.used_topics(topics)
            return sorted(t for t in topics if t not in used)
        return list(self.extras)

    def sources(self) -> list[tuple[str, Topic | PrimitiveTopic]]:
        """(stream, source) of every stream read from a topic of its own."""
        out = []
        for stream in ("wrench", "pose", "twist", "image", "camera_info", "joint_states", "primitive"):
            source = getattr(self, stream)
            if source is not None and not isinstance(source, TfLookup):
                out.append((stream, source))
        return out

    def outcome_of(self, run_id: str) -> str:
        if isinstance(self.outcome, dict):
            return self.outcome.get(run_id, "unknown")
        return self.outcome

    def to_dict(self) -> dict:
        """The map as YAML data (``from_dict`` gives it back)."""
        def topic(t: Topic | None):
            if t is None:
                return None
            return {"topic": t.topic, **({"frame": t.frame} if t.frame else {})}

        pose = ({"tf": {"parent": self.pose.parent, "child": self.pose.child}, "at": self.pose.at}
                if isinstance(self.pose, TfLookup) else topic(self.pose))
        out: dict[str, Any] = {"version": self.version}
        if self.task is not None:
            out["task"] = self.task
        out.update({"outcome": self.outcome, "time": self.time, "wrench": topic(self.wrench), "pose": pose,
                    "twist": "derive" if self.twist is None else topic(self.twist),
                    "image": {**topic(self.image), "jpeg_quality": self.jpeg_quality}})
        for key in ("camera_info", "joint_states"):
            if getattr(self, key) is not None:
                out[key] = topic(getattr(self, key))
        out["primitive"] = ("none" if self.primitive is None else
                            {"topic": self.primitive.topic, **({"names": self.primitive.names}
                                                               if self.primitive.names else {})})
        out["extras"] = list(self.extras) if isinstance(self.extras, tuple) else self.extras
        if isinstance(self.runs, RunsByTime):
            out["runs"] = {"by": "time", "ranges": [list(r) for r in self.runs.ranges]}
        elif isinstance(self.runs, RunsByTopic):
            out["runs"] = {"by": "topic", "topic": self.runs.topic}
        return out


def _short(type_name: str) -> str:
    return type_name.rsplit("/", 1)[-1]


def _stream(key: str, value: Any, problems: list[str]):
    """One stream's entry: a topic string, ``derive``/``none`` where allowed, or a mapping of its keys."""
    if key == "twist" and value == "derive":
        return None
    if key == "primitive" and value in ("none", False):
        return None
    if value == "TODO":
        problems.append(f"{key}: TODO is left in the map; choose its topic (the suggested map's comment lists "
                        "the candidates)")
        return None
    if isinstance(value, str):
        value = {"topic": value}
    if not isinstance(value, dict):
        problems.append(f"{key}: a topic name or a mapping ({', '.join(_STREAM_KEYS[key])}), got {value!r}")
        return None
    for k in value:
        if k not in _STREAM_KEYS[key]:
            problems.append(f"{key}: unknown key {k!r} (keys: {', '.join(_STREAM_KEYS[key])})")
    if key == "pose" and "tf" in value:
        if "topic" in value:
            problems.append("pose: give a topic or a TF lookup, not both")
            return None
        tf, at = value["tf"], value.get("at", "wrench")
        if at not in ("wrench", "tf"):
            problems.append(f"pose.at: wrench (the wrench's sample times) or tf (the lookup's transforms' "
                            f"times), got {at!r}")
        if not isinstance(tf, dict) or set(tf) != {"parent", "child"} or \
                not all(isinstance(v, str) and v for v in tf.values()):
            problems.append(f"pose.tf: a mapping with a parent and a child frame, got {tf!r}")
            return None
        if "TODO" in tf.values():
            problems.append("pose.tf: TODO is left in the map; choose the frame (the suggested map's comment "
                            "lists the candidates)")
            return None
        if tf["parent"] == tf["child"]:
            problems.append(f"pose.tf: parent and child are the same frame {tf['parent']!r}")
            return None
        return TfLookup(tf["parent"].lstrip("/"), tf["child"].lstrip("/"), at)
    if key == "pose" and "at" in value:
        problems.append("pose.at: applies to a TF lookup only")
    topic = value.get("topic")
    if not isinstance(topic, str) or not topic.startswith("/"):
        problems.append(f"{key}.topic: a topic name starting with '/', got {topic!r}")
        return None
    frame = value.get("frame")
    if frame is not None and (not isinstance(frame, str) or not frame):
        problems.append(f"{key}.frame: a frame id, got {frame!r}")
        frame = None
    if key == "primitive":
        names = value.get("names", {}) or {}
        if not isinstance(names, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                                  for k, v in names.items()):
            problems.append(f"primitive.names: a mapping of the bag's names to the domain's actions, got {names!r}")
            names = {}
        return PrimitiveTopic(topic, dict(names))
    return Topic(topic, frame)


def _runs(value: Any, problems: list[str]) -> RunsByTime | RunsByTopic | None:
    """The ``runs`` entry: ``{by: time, ranges: [[start_s, end_s], ...]}`` or ``{by: topic, topic: TOPIC}``."""
    by = value.get("by") if isinstance(value, dict) else None
    if by not in ("time", "topic"):
        problems.append(f"runs: {{by: time, ranges: [[start_s, end_s], ...]}} or {{by: topic, topic: TOPIC}}, "
                        f"got {value!r}")
        return None
    keys = ("by", "ranges") if by == "time" else ("by", "topic")
    for k in value:
        if k not in keys:
            problems.append(f"runs: unknown key {k!r} for `by: {by}` (keys: {', '.join(keys)})")
    if by == "topic":
        topic = value.get("topic")
        if not isinstance(topic, str) or not topic.startswith("/"):
            problems.append(f"runs.topic: a topic name starting with '/', got {topic!r}")
            return None
        return RunsByTopic(topic)
    ranges = value.get("ranges")
    if not isinstance(ranges, list) or not ranges:
        problems.append(f"runs.ranges: a list of [start_s, end_s] pairs, got {ranges!r}")
        return None
    out: list[tuple[float, float]] = []
    for i, r in enumerate(ranges):
        if not isinstance(r, list) or len(r) != 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                             for x in r):
            problems.append(f"runs.ranges[{i}]: a pair [start_s, end_s] of seconds, got {r!r}")
        elif r[0] < 0:
            problems.append(f"runs.ranges[{i}]: {r!r} starts before the bag (seconds from its start, from 0)")
        elif r[0] >= r[1]:
            problems.append(f"runs.ranges[{i}]: start {r[0]} s is not before its end {r[1]} s")
        else:
            out.append((float(r[0]), float(r[1])))
    if len(out) != len(ranges):
        return None
    ordered = sorted(out)
    for a, b in itertools.pairwise(ordered):
        if b[0] < a[1]:
            problems.append(f"runs.ranges: [{a[0]:g}, {a[1]:g}] and [{b[0]:g}, {b[1]:g}] overlap (a sample belongs "
                            "to one run)")
    return RunsByTime(tuple(out))
