"""``nistbench import``: ROS bags (rosbag2 MCAP, rosbag2 SQLite3, ROS 1) to runs of a dataset, one run per bag or
several cut from one bag.

The ``rosbags`` library reads and decodes the bag (no ROS install); a topic map (:mod:`nistbench.io.bagmap`)
says which topic feeds which stream. Two passes over the bag: the first reads and checks every stream of the whole
bag, of the images and the copied topics only their times (topics and types, time order, NaN, the TF path,
primitive names, :func:`read_bag`); the second, once per run, reads, checks and encodes the images and copies the
extra topics as it hands every message to the :class:`~nistbench.recording.Recorder` with the stamp clock, at its
sample time (:func:`write_run`), so the Recorder's writer thread compresses while the bag is read and no image
or copied message is held in memory. Any error removes the half-written file. The streams:

* wrench, pose (``PoseStamped``), twist (``TwistStamped``/``Twist``): the values as decoded, frame ids as the
  headers say (an unstamped type: the map's ``frame``, else the format's frame);
* pose by TF: :meth:`nistbench.io.tf.TfTree.lookup` at the wrench's sample times (or the lookup's own
  transform times) inside the span where every moving transform of the path is known; frame id: the parent;
* twist ``derive``: backward differences of the pose, so no value looks ahead of its sample time:
  v_i = (p_i - p_{i-1}) / dt_i and w_i = rotvec(R_i R_{i-1}^T) / dt_i (both in the parent frame), from the
  second pose sample on; the run's notes and ``source_config.json`` say the twist is derived;
* images: JPEG ``CompressedImage`` bytes as they are; raw ``Image`` (rgb8, bgr8, mono8) and other compressed
  frames (PNG, grayscale JPEG) encoded once to colour JPEG at the map's quality;
* camera_info: the bag's first message, bytes as in the bag (a ROS 1 message converted to ROS 2 CDR), written at
  the run's first sample time;
* joint states and the extra topics (the map's ``extras``: by default every topic the map does not read): every
  message as ROS 2 CDR with its type's definition on an extra channel of the bag's topic
  (:mod:`nistbench.io.extras`, ``Run.extra_topics``), at its sample time;
* primitive: each change of the ``String`` topic's value (renamed by ``names``), which must be an action of the
  domain; with ``primitive: none`` the channel has no messages and no frame has a primitive.

Times: ``time: header`` uses each stamped message's header.stamp (log time for unstamped types), ``time: log``
the bag's log (receive) times. The outcome and task come from the map (the task defaults to the bag's name).

Runs (the map's ``runs``, :func:`run_spans`): by default the whole bag is one run, its id the bag's name. Cut by
time or by a marker topic, the k-th run is ``<bag name>-<kkk>`` (``-000``, ``-001``, ...) and spans
start <= t < end; every stream is read and derived (the TF lookup, the derived twist) over the whole bag, and
each run gets the samples inside its span (:func:`cut_run`). A run starts at its first sample.

A bag whose reader fails part-way (:func:`damage_errors`: a chunk that fails its checksum or does not decompress,
a record that does not parse) is imported up to the last message read intact: the runs hold what came before,
the import says in one line what was lost and so do the runs' notes. A bag that rosbags cannot open (a
truncated one: its index or summary is at its end) or whose first message is unreadable is refused.
"""

from __future__ import annotations

import contextlib
import json
import re
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from nistbench.io.bagmap import (
    TF_TOPICS,
    TF_TYPE,
    TYPES,
    BagError,
    BagMap,
    RunsByTime,
    RunsByTopic,
    TfLookup,
)
from nistbench.io.extras import Ros2Copy
from nistbench.io.tf import TfTree

IMPORT_FILE = "import.json"  # DATASET/import.json: the bag, map and span of every imported run
_RUN_ID_BAD = re.compile(r"[^A-Za-z0-9_.+-]+")
_END = 2**63 - 1  # after every sample time


# --- opening a bag -----------------------------------------------------------------------------------------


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


# --- what a bag holds ----------------------------------------------------------------------------------------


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


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _vec(v) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)


def _time_of(msg, log_ns: int, use_header: bool) -> int:
    """A message's sample time: its header stamp (``time: header``, stamped types) or the bag's log time."""
    return _stamp_ns(msg) if use_header and hasattr(msg, "header") else int(log_ns)


class _Stream:
    """Samples of one stream gathered message by message."""

    def __init__(self, topic: str, default_frame: str) -> None:
        self.topic, self.default_frame = topic, default_frame
        self.t: list[int] = []
        self.values: list[tuple] = []
        self.frames: list[str] = []

    def add(self, t_ns: int, values: tuple, frame: str | None) -> None:
        self.t.append(t_ns)
        self.values.append(values)
        self.frames.append(frame or self.default_frame)

    def samples(self, width: int) -> Samples:
        values = np.asarray(self.values, dtype=float).reshape(-1, width)
        return Samples(self.topic, np.asarray(self.t, dtype=np.int64), values, self.frames)


def damage_errors() -> tuple[type[BaseException], ...]:
    """What rosbags' readers raise part-way through damaged data: their ReaderError (ROS 1: a record or header
    that does not parse, a short read; rosbag2 MCAP: a chunk that fails its checksum or size, a short read), zstd's
    error on an MCAP chunk that does not decompress, SQLite's on a damaged database page. Anything else raised
    while reading is not damage to skip past, and refuses the bag."""
    import apsw
    from rosbags.rosbag1 import ReaderError as Ros1ReaderError
    from rosbags.rosbag2 import ReaderError as Ros2ReaderError

    try:
        from compression.zstd import ZstdError  # Python 3.14 on, what rosbags uses there
    except ImportError:
        from backports.zstd import ZstdError
    return Ros1ReaderError, Ros2ReaderError, ZstdError, apsw.CorruptError


def read_bag(reader, path: Path, bag_map: BagMap, *, domain) -> BagData:
    """The first pass over the opened bag ``reader`` (of the bag at ``path``): read and check every stream
    ``bag_map`` takes from the whole bag, of the images and the copied topics only their times
    (:class:`BagError` / :class:`MapError`, one line, naming the bag). Where the reader fails part-way
    (:func:`damage_errors`), what came before is kept and ``damage`` says where."""
    from nistbench.recording.schema import BOARD_FRAME, SENSOR_FRAME

    kind = bag_kind(path)
    topics = bag_topics(reader)
    bag_map.check_topics(topics, bag=path)
    use_header = bag_map.time == "header"
    ros2 = Ros2Copy(reader)
    handlers: dict[int, tuple[bool, Callable]] = {}  # connection id -> (decode the message first, handler)
    conns = []

    def want(topic: str, handler: Callable, decode: bool = True) -> None:
        for c in reader.connections:
            if c.topic == topic:
                handlers[c.id] = (decode, handler)
                conns.append(c)

    def time_of(msg, log_ns: int) -> int:
        return _time_of(msg, log_ns, use_header)

    def vector_pair(stream: _Stream, frame: str | None, field: str, first: str, second: str) -> Callable:
        """The handler of a stamped or bare pair of vectors (Wrench: force, torque; Twist: linear, angular):
        the map's frame, else the header's."""
        def on_message(msg, log_ns, raw, conn):
            v = getattr(msg, field) if hasattr(msg, field) else msg
            named = frame or (msg.header.frame_id if hasattr(msg, "header") else None)
            stream.add(time_of(msg, log_ns), (*_vec(getattr(v, first)), *_vec(getattr(v, second))), named)
        return on_message

    wrench = _Stream(bag_map.wrench.topic, bag_map.wrench.frame or SENSOR_FRAME)
    want(bag_map.wrench.topic, vector_pair(wrench, bag_map.wrench.frame, "wrench", "force", "torque"))

    pose = twist = None
    tree = TfTree()
    if isinstance(bag_map.pose, TfLookup):
        def on_tf(msg, log_ns, raw, conn):
            static = conn.topic == "/tf_static"
            for tr in msg.transforms:
                t = _stamp_ns(tr) if use_header else int(log_ns)
                r = tr.transform.rotation
                tree.add(tr.header.frame_id, tr.child_frame_id, t, _vec(tr.transform.translation),
                         (r.x, r.y, r.z, r.w), static=static)

        for topic in TF_TOPICS:
            if topic in topics:
                want(topic, on_tf)
    else:
        pose = _Stream(bag_map.pose.topic, bag_map.pose.frame or BOARD_FRAME)

        def on_pose(msg, log_ns, raw, conn):
            p, q = msg.pose.position, msg.pose.orientation
            pose.add(time_of(msg, log_ns), (p.x, p.y, p.z, q.x, q.y, q.z, q.w),
                     bag_map.pose.frame or msg.header.frame_id)

        want(bag_map.pose.topic, on_pose)

    if bag_map.twist is not None:
        twist = _Stream(bag_map.twist.topic, bag_map.twist.frame or BOARD_FRAME)
        want(bag_map.twist.topic, vector_pair(twist, bag_map.twist.frame, "twist", "linear", "angular"))

    image_log: list[int] = []
    image_t: list[int] = []
    image_frames: set[str] = set()

    def on_image(msg, log_ns, raw, conn):
        image_log.append(int(log_ns))
        image_t.append(int(log_ns) if msg is None else time_of(msg, log_ns))
        if msg is not None and len(image_frames) < 2:
            image_frames.add(msg.header.frame_id)

    want(bag_map.image.topic, on_image, decode=use_header)

    camera: list = []

    def on_camera_info(msg, log_ns, raw, conn):
        if not camera:
            camera.append((ros2.cdr(conn.msgtype, raw, msg), (int(msg.width), int(msg.height))))

    if bag_map.camera_info is not None:
        want(bag_map.camera_info.topic, on_camera_info)

    extras, skipped = _extras(reader, ros2, bag_map, topics, path)
    statics: dict[str, tuple] = {}  # child -> (parent, translation, rotation) of the bag's /tf_static
    if "/tf_static" in extras and topics["/tf_static"] == TF_TYPE:  # no lookup reads the tree: it is copied
        del extras["/tf_static"]  # as the run's own /tf_static, once at its start, whatever its span

        def on_static(msg, log_ns, raw, conn):
            for tr in msg.transforms:
                r = tr.transform.rotation
                statics[tr.child_frame_id.lstrip("/")] = (tr.header.frame_id.lstrip("/"),
                                                          _vec(tr.transform.translation), (r.x, r.y, r.z, r.w))

        want("/tf_static", on_static)
    extra_times: dict[str, tuple[list[int], list[int]]] = {topic: ([], []) for topic in extras}
    for topic, (msgtype, _) in extras.items():
        stamped = use_header and ros2.has_header(msgtype)

        def on_extra(msg, log_ns, raw, conn, stamped=stamped):
            logs, times = extra_times[conn.topic]
            logs.append(int(log_ns))
            times.append(_stamp_ns(msg) if stamped else int(log_ns))

        want(topic, on_extra, decode=stamped)

    primitive_raw: list[tuple[int, str]] = []
    if bag_map.primitive is not None:
        def on_primitive(msg, log_ns, raw, conn):
            primitive_raw.append((int(log_ns), str(msg.data)))

        want(bag_map.primitive.topic, on_primitive)

    markers: list[tuple[int, object]] = []
    if isinstance(bag_map.runs, RunsByTopic):
        def on_marker(msg, log_ns, raw, conn):
            markers.append((time_of(msg, log_ns), msg.data))

        want(bag_map.runs.topic, on_marker)

    damage = _read(reader, conns, handlers, path)

    wrench_s = wrench.samples(6)
    _check_samples("wrench", wrench_s, path)
    if isinstance(bag_map.pose, TfLookup):
        pose_s = _tf_pose(tree, bag_map.pose, wrench_s, path)
        mounted = _mounted(tree, bag_map.pose.child, {*wrench_s.frames, *image_frames} - {""})
    else:
        pose_s = pose.samples(7)
        mounted = _static_transforms(statics, path)
    _check_samples("pose", pose_s, path)
    if twist is None:
        try:
            twist_s = derive_twist(pose_s)
        except ValueError as exc:  # scipy refuses a zero quaternion
            raise BagError(f"twist: derive: the pose of topic {pose_s.topic} has an orientation scipy refuses: "
                           f"{exc}", path=path) from None
    else:
        twist_s = twist.samples(6)
        _check_samples("twist", twist_s, path)
    images = Times(np.array(image_log, dtype=np.int64), np.array(image_t, dtype=np.int64))
    _check_times("image", bag_map.image.topic, images.t_ns, path)
    lost = f" (before {damage.line()})" if damage else ""
    for name, count in (("wrench", len(wrench_s.t_ns)), ("pose", len(pose_s.t_ns)), ("twist", len(twist_s.t_ns)),
                        ("image", len(images.t_ns))):
        if count == 0:
            raise BagError(f"{name}: no samples from the bag{lost} (a run needs every one of wrench, pose, twist, "
                           "image)", path=path)
    camera_info, camera_size = camera[0] if camera else (None, None)
    kept: dict[str, Extra] = {}
    for topic, (msgtype, definition) in extras.items():
        logs, times = extra_times[topic]
        kept[topic] = Extra(msgtype, definition, Times(np.array(logs, dtype=np.int64), np.array(times, dtype=np.int64)))
        _check_times("joint_states" if bag_map.joint_states and topic == bag_map.joint_states.topic else "extras",
                     topic, kept[topic].times.t_ns, path, also="or leave the topic out of `extras: [topic, ...]`")
    primitives = _primitives(primitive_raw, bag_map, domain, path)
    if markers:
        _check_times("runs", bag_map.runs.topic, np.array([t for t, _ in markers], dtype=np.int64), path)
    return BagData(path, kind, wrench_s, pose_s, twist_s, twist is None, bag_map.image.topic, images, camera_info,
                   camera_size, kept, primitives, markers, use_header, ros2, int(reader.start_time), damage, skipped,
                   mounted)


def _static_transforms(statics: dict[str, tuple], bag: Path) -> list:
    """The bag's /tf_static edges as the run's fixed transforms, each rotation normalized (as tf2 does)."""
    from nistbench.recording import Transform

    out = []
    for child, (parent, translation, rotation) in sorted(statics.items()):
        norm = float(np.linalg.norm(rotation))
        if not np.isfinite(norm) or norm < 1e-9 or not np.all(np.isfinite(translation)):
            raise BagError(f"/tf_static: the transform {parent} -> {child} is not a pose (translation "
                           f"{list(translation)}, rotation {list(rotation)})", path=bag)
        out.append(Transform(parent, child, tuple(translation), tuple(np.asarray(rotation) / norm)))
    return out


def _mounted(tree: TfTree, tool: str, frames: set[str]) -> list:
    """The fixed transforms from the tool frame (the run's ``end_effector``) to the wrench's and the camera's
    frames, where the bag's TF tree joins them by static edges alone (a sensor that moves on the tool is not
    fixed): what the run's ``/tf_static`` says."""
    from nistbench.recording import Transform
    from nistbench.recording.schema import EE_FRAME

    out = []
    known = set(tree.frames)
    for frame in sorted(frames):
        if frame == tool or frame not in known or tree.root(frame) != tree.root(tool) \
                or tree.moving_edges(tool, frame):
            continue
        position, quat = tree.lookup(tool, frame, np.zeros(1, dtype=np.int64))
        out.append(Transform(EE_FRAME, frame, tuple(position[0]), tuple(quat[0])))
    return out


def _extras(reader, ros2: Ros2Copy, bag_map: BagMap, topics: dict[str, str],
            bag: Path) -> tuple[dict[str, tuple[str, str]], list[str]]:
    """topic -> (type, ros2msg text) of every topic copied as an extra channel (the joint states first), and the
    `extras: all` topics that cannot be (a type the bag does not define), each with why."""
    wanted = ([bag_map.joint_states.topic] if bag_map.joint_states is not None else []) + \
        bag_map.extra_topics(topics)
    out: dict[str, tuple[str, str]] = {}
    skipped: list[str] = []
    for topic in wanted:
        types = sorted({c.msgtype for c in reader.connections if c.topic == topic})
        if len(types) > 1:
            raise BagError(f"extras: topic {topic} has {len(types)} types ({', '.join(types)}) and a channel one; "
                           "leave it out with `extras: [topic, ...]`", path=bag)
        if not ros2.has_type(types[0]):
            if bag_map.extras == "all" and not (bag_map.joint_states and topic == bag_map.joint_states.topic):
                skipped.append(f"{topic} ({types[0]}, which the bag does not define)")
                continue
            raise BagError(f"extras: topic {topic} is {types[0]}, which the bag does not define: it cannot be "
                           "copied decodably", path=bag)
        out[topic] = (types[0], ros2.definition(types[0]))
    return out, skipped


def _read(reader, conns: list, handlers: dict[int, tuple[bool, Callable]], bag: Path) -> Damage | None:
    """Hand every message of ``conns`` to its handler, in the bag's order; where the reader fails part-way
    (:func:`damage_errors`), stop and say where. Nothing read at all, or any other error, is a :class:`BagError`."""
    errors = damage_errors()
    deserialize = reader.deserialize
    messages = reader.messages(connections=conns)
    count, last = 0, None
    while True:
        try:
            conn, log_ns, raw = next(messages)
        except StopIteration:
            return None
        except errors as exc:
            if last is None:
                raise BagError(f"rosbags cannot read the bag's messages: {exc}", path=bag) from None
            total = sum(c.msgcount for c in conns)
            return Damage(last, (last - reader.start_time) / 1e9, reader.duration / 1e9, total - count, total,
                          f"{type(exc).__name__}: {exc}")
        except Exception as exc:  # noqa: BLE001 - rosbags' own failures on a bag it opened: one line
            raise BagError(f"rosbags cannot read the bag's messages: {exc}", path=bag) from None
        decode, handler = handlers[conn.id]
        try:
            handler(deserialize(raw, conn.msgtype) if decode else None, log_ns, raw, conn)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - a message that does not decode (rosbags', struct errors)
            raise BagError(f"rosbags cannot decode message {count} (topic {conn.topic}, log time {log_ns} ns): "
                           f"{exc}", path=bag) from None
        count += 1
        last = int(log_ns)


def _check_times(stream: str, topic: str, t_ns: np.ndarray, bag: Path, *, also: str = "") -> None:
    back = np.flatnonzero(np.diff(t_ns) < 0)
    if len(back):
        i = int(back[0]) + 1
        raise BagError(f"{stream}: topic {topic} goes back in time at message {i} ({t_ns[i]} ns after "
                       f"{t_ns[i - 1]} ns); `time: log` in the map imports by the bag's log times"
                       + (f", {also}" if also else ""), path=bag)


def _check_samples(stream: str, s: Samples, bag: Path) -> None:
    _check_times(stream, s.topic, s.t_ns, bag)
    bad = np.flatnonzero(~np.isfinite(s.values).all(axis=1))
    if len(bad):
        i = int(bad[0])
        raise BagError(f"{stream}: topic {s.topic} message {i} (t {s.t_ns[i]} ns) has NaN or inf values "
                       f"{s.values[i].tolist()}; nothing was written", path=bag)


def _tf_pose(tree: TfTree, lookup: TfLookup, wrench: Samples, bag: Path) -> Samples:
    """The pose of the lookup's child in its parent at the wrench's times (or the path's transform times)."""
    try:
        moving = tree.moving_edges(lookup.parent, lookup.child)
        span = tree.covered(lookup.parent, lookup.child)
    except BagError as exc:
        raise BagError(exc.message, path=bag) from None
    if lookup.at == "tf" and moving:
        times = np.unique(np.concatenate([np.asarray(e.t_ns, dtype=np.int64) for e in moving]))
    else:
        times = wrench.t_ns
    if span is not None:
        times = times[(times >= span[0]) & (times <= span[1])]
    if not len(times):
        raise BagError(f"pose: the TF lookup {lookup.parent} -> {lookup.child} is known from {span[0]} to "
                       f"{span[1]} ns, and no {lookup.at} sample lies in that span", path=bag)
    try:
        position, quat = tree.lookup(lookup.parent, lookup.child, times)
    except ValueError as exc:  # scipy refuses a zero quaternion
        raise BagError(f"pose: the TF lookup {lookup.parent} -> {lookup.child} has a transform scipy refuses: "
                       f"{exc}", path=bag) from None
    topic = " and ".join(TF_TOPICS)
    return Samples(topic, times, np.hstack([position, quat]), [lookup.parent] * len(times))


def derive_twist(pose: Samples) -> Samples:
    """Backward differences of the pose (module docstring): (N-1, 6) linear m/s and angular rad/s in the pose's
    frame, at the pose's times from the second on (samples at a repeated time are skipped)."""
    from nistbench.kinematics import backward_twist

    kept, twist = backward_twist(pose.t_ns, pose.values)
    return Samples(pose.topic, pose.t_ns[kept], twist, [pose.frames[k] for k in kept])


def _jpeg_of(msg, quality: int, *, topic: str, index: int, t_ns: int, bag: Path) -> tuple[bytes, int]:
    """(colour JPEG bytes of an image message, 1 if they were encoded here and 0 if kept as they are)."""
    from nistbench.recording import jpeg

    where = f"image: topic {topic} message {index} (t {t_ns} ns)"
    if hasattr(msg, "format"):  # CompressedImage
        data = msg.data.tobytes() if hasattr(msg.data, "tobytes") else bytes(msg.data)
        try:
            jpeg.check(data)
            return data, 0
        except ValueError:
            pass
        import cv2

        array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if array is None:
            raise BagError(f"{where} ({msg.format!r}) does not decode", path=bag)
        rgb = cv2.cvtColor(array, cv2.COLOR_BGR2RGB)
    else:  # Image
        rgb = _raw_rgb(msg, where, bag)
    out = jpeg.encode(np.ascontiguousarray(rgb), quality)
    if out is None:
        raise BagError(f"{where}: OpenCV failed to encode it as JPEG", path=bag)
    return out, 1


def _raw_rgb(msg, where: str, bag: Path) -> np.ndarray:
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(msg.encoding)
    if channels is None:
        raise BagError(f"{where} has encoding {msg.encoding!r}; import reads rgb8, bgr8 and mono8", path=bag)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if h * w == 0 or step < w * channels or data.size < h * step:
        raise BagError(f"{where}: {data.size} bytes do not hold {w}x{h} {msg.encoding} at step {step}", path=bag)
    rows = data[: h * step].reshape(h, step)[:, : w * channels]
    if channels == 1:
        return np.repeat(rows.reshape(h, w, 1), 3, axis=2)
    image = rows.reshape(h, w, 3)
    return image[:, :, ::-1] if msg.encoding == "bgr8" else image


def _primitives(raw: list[tuple[int, str]], bag_map: BagMap, domain, bag: Path) -> list[tuple[int, str]]:
    """Each change of the primitive topic's value, renamed by the map; every name an action of the domain."""
    if bag_map.primitive is None:
        return []
    names = bag_map.primitive.names
    out: list[tuple[int, str]] = []
    for t, value in raw:
        name = names.get(value, value)
        if not out or out[-1][1] != name:
            out.append((t, name))
    unknown = sorted({n for _, n in out} - set(domain.actions))
    if unknown:
        raise BagError(f"primitive: topic {bag_map.primitive.topic} holds {', '.join(map(repr, unknown[:6]))}, not "
                       f"actions of domain {domain.name!r} ({', '.join(domain.actions)}); rename them in the map "
                       f"with primitive.names: {{bag name: action}}", path=bag)
    _check_times("primitive", bag_map.primitive.topic, np.array([t for t, _ in out], dtype=np.int64), bag)
    return out


# --- runs cut from a bag -------------------------------------------------------------------------------------


def run_spans(data: BagData, bag_map: BagMap, name: str) -> list[Span]:
    """The spans of the runs the bag ``data`` (named ``name``: :func:`run_id_of`) gives under the map's ``runs``:

    * none: the whole bag, one run with the bag's name as its id;
    * ``by: time``: each range [start_s, end_s) in seconds from the bag's start (its first message's log time,
      where ``ros2 bag info``, ``rosbag info`` and Foxglove's timeline start), on the map's ``time`` clock; run ids
      ``<name>-000``, ``<name>-001``, ... in the ranges' order; a range that starts after the bag's last sample is
      refused (one that ends after it ends with the bag);
    * ``by: topic``: the marker topic read as a level: a run starts at a ``start`` (String) / ``true`` (Bool)
      message while none is open and ends, exclusive, at the next ``stop`` / ``false``; a run still open at the
      end ends after the bag's last sample; a value that is neither is refused.
    """
    origin, last = data.origin_ns, data.end_ns
    runs = bag_map.runs
    if runs is None:
        return [Span(name, data.start_ns, last + 1, origin)]
    if isinstance(runs, RunsByTime):
        spans = []
        for i, (start_s, end_s) in enumerate(runs.ranges):
            start, end = origin + round(start_s * 1e9), origin + round(end_s * 1e9)
            if start > last:
                lost = f", up to where it can be read ({data.damage.line()})" if data.damage else ""
                raise BagError(f"runs.ranges[{i}]: [{start_s:g}, {end_s:g}] s is outside the bag, whose samples "
                               f"end at {(last - origin) / 1e9:.3f} s{lost}", path=data.bag)
            spans.append(Span(f"{name}-{i:03d}", start, end, origin, i, len(runs.ranges)))
        return spans
    bounds: list[tuple[int, int]] = []
    opened = None
    for k, (t, value) in enumerate(data.markers):
        if value in ("start", True):
            opened = t if opened is None else opened
        elif value in ("stop", False):
            if opened is not None:
                bounds.append((opened, t))
            opened = None
        else:
            raise BagError(f"runs: topic {runs.topic} message {k} (t {t} ns) is {value!r}; a run marker is 'start' "
                           "or 'stop' (String), true or false (Bool)", path=data.bag)
    if opened is not None:
        bounds.append((opened, last + 1))
    if not bounds:
        raise BagError(f"runs: topic {runs.topic} starts no run ({len(data.markers)} messages; a run starts at "
                       "'start' (String) or true (Bool))", path=data.bag)
    return [Span(f"{name}-{i:03d}", a, b, origin, i, len(bounds)) for i, (a, b) in enumerate(bounds)]


def cut_run(data: BagData, span: Span) -> BagRun:
    """The samples of ``data`` inside ``span`` (each stream read and derived over the whole bag, then cut); a
    span without a sample of wrench, pose, twist or image is refused."""
    a, b = span.start_ns, span.end_ns
    inside = {"wrench": data.wrench.inside(a, b), "pose": data.pose.inside(a, b), "twist": data.twist.inside(a, b),
              "images": data.images.inside(a, b),
              "extras": {topic: Extra(e.msgtype, e.definition, e.times.inside(a, b))
                         for topic, e in data.extras.items()},
              "primitives": [(t, p) for t, p in data.primitives if a <= t < b],
              "markers": [(t, v) for t, v in data.markers if a <= t < b]}
    run = BagRun(**{f.name: inside.get(f.name, getattr(data, f.name)) for f in fields(BagData)}, span=span)
    for name, count in (("wrench", len(run.wrench.t_ns)), ("pose", len(run.pose.t_ns)),
                        ("twist", len(run.twist.t_ns)), ("image", len(run.images.t_ns))):
        if count == 0:
            start_s, end_s = span.seconds()
            raise BagError(f"run {span.run_id} ({start_s:.3f} to {end_s:.3f} s of the bag): {name}: no samples in "
                           "its span (a run needs every one of wrench, pose, twist, image)", path=data.bag)
    return run


# --- writing a run -------------------------------------------------------------------------------------------


def source_config(run: BagRun, bag_map: BagMap) -> dict:
    """What ``source_config.json`` of an imported run holds: the bag, the map, the run's span, what was derived,
    encoded or copied, what was lost."""
    return {
        "source": "import",
        "bag": run.bag.name,
        "bag_kind": run.kind,
        "map": bag_map.to_dict(),
        "span": run.span.to_dict(),
        "twist": "derived: backward differences of the pose" if run.twist_derived else f"topic {run.twist.topic}",
        "pose": (f"TF lookup {bag_map.pose.parent} -> {bag_map.pose.child} at the {bag_map.pose.at} times"
                 if isinstance(bag_map.pose, TfLookup) else f"topic {run.pose.topic}"),
        "primitive": None if bag_map.primitive is None else bag_map.primitive.topic,
        "image": (f"topic {run.image_topic}: JPEG frames kept as they are, other frames encoded once to JPEG at "
                  f"quality {bag_map.jpeg_quality} (the run's notes count them)"),
        "extras": {topic: e.msgtype for topic, e in run.extras.items()},
        "extras_not_copied": run.skipped,
        "damage": run.damage.line() if run.damage else None,
    }


def notes_of(run: BagRun, bag_map: BagMap) -> str:
    parts = [f"imported from {run.bag.name} ({run.kind})"]
    if run.span.index is not None:
        start_s, end_s = run.span.seconds()
        parts.append(f"run {run.span.index + 1} of {run.span.count} cut from the bag: {start_s:.3f} to "
                     f"{end_s:.3f} s")
    if run.twist_derived:
        parts.append("twist derived from the pose (backward differences)")
    if bag_map.primitive is None:
        parts.append("no primitive")
    if run.mounted:
        parts.append(f"/tf_static from the bag's TF: {', '.join(f'{t.parent} -> {t.child}' for t in run.mounted)}")
    if run.images_encoded:
        parts.append(f"{run.images_encoded} image(s) encoded to JPEG")
    merged = [t for t in run.extras if t in TF_TOPICS]
    if merged:
        parts.append(f"the bag's {' and '.join(merged)} merged into the run's")
    if len(run.extras) > len(merged):
        parts.append(f"{len(run.extras) - len(merged)} topic(s) copied as extra channels")
    if run.skipped:
        parts.append(f"not copied: {', '.join(run.skipped)}")
    if run.damage:
        parts.append(run.damage.line())
    return "; ".join(parts)


def write_run(reader, run: BagRun, path: str | Path, *, bag_map: BagMap, domain, overwrite: bool = False) -> Path:
    """The second pass: write ``run`` through the Recorder to ``path`` (``RUN.mcap``), reading the run's images
    and copied messages from the opened bag ``reader`` as they come (the images checked and encoded), so that
    the Recorder's writer thread compresses while the bag is read. The wrench, pose, twist and primitive go in
    time order, each image and copied message in the bag's order after every one of them up to its time (by
    stream within one time: wrench, pose, twist, image, primitive, extras). On any error no file is left."""
    from nistbench.recording import Recorder, RunInfo, jpeg, partial_path
    from nistbench.recording.schema import CAMERA_FRAME

    path = Path(path)
    run_id = run.span.run_id
    info = RunInfo(run_id=run_id, task=bag_map.task or run_id_of(run.bag),
                   source="robot" if run.kind == "ros1" else "ros2bag", start_time_ns=run.start_ns,
                   notes=notes_of(run, bag_map))
    # the bag's /tf (copied where no lookup reads it) goes into the format's /tf; its /tf_static is in run.mounted
    merged = {topic: topic.lstrip("/") for topic in run.extras if topic in TF_TOPICS}
    extra_channels = {topic: (e.msgtype, e.definition) for topic, e in run.extras.items() if topic not in merged}
    events = [(s.t_ns, k) for k, s in enumerate((run.wrench, run.pose, run.twist))]
    events.append((np.array([t for t, _ in run.primitives], dtype=np.int64), 4))
    t_all = np.concatenate([t for t, _ in events])
    kind_all = np.concatenate([np.full(len(t), k, dtype=np.int64) for t, k in events])
    index_all = np.concatenate([np.arange(len(t), dtype=np.int64) for t, _ in events])
    order = np.lexsort((kind_all, t_all))
    times, kinds, indices = t_all[order].tolist(), kind_all[order].tolist(), index_all[order].tolist()
    ros2, start, end = run.ros2, run.span.start_ns, run.span.end_ns
    stamped = {topic: run.use_header and ros2.has_header(e.msgtype) for topic, e in run.extras.items()}
    conns = [c for c in reader.connections if c.topic == run.image_topic or c.topic in run.extras]
    deserialize, is2 = reader.deserialize, reader.is2
    try:
        with Recorder(path, run=info, domain=domain, clock="stamp", overwrite=overwrite,
                      jpeg_quality=bag_map.jpeg_quality, source_config=source_config(run, bag_map),
                      extra_channels=extra_channels or None, static_transforms=run.mounted) as rec:
            if run.camera_info is not None:
                rec.write_serialized("camera_info", run.start_ns, run.camera_info)
            w, p, tw = run.wrench.values.tolist(), run.pose.values.tolist(), run.twist.values.tolist()
            w_frames, p_frames, tw_frames = run.wrench.frames, run.pose.frames, run.twist.frames
            done = 0

            def write_until(t_ns: int, before: int) -> None:
                """Every sample before ``t_ns`` and, at ``t_ns``, those of the streams numbered below ``before``."""
                nonlocal done
                while done < len(times) and (times[done] < t_ns or (times[done] == t_ns and kinds[done] < before)):
                    t, k, i = times[done], kinds[done], indices[done]
                    if k == 0:
                        rec.wrench(t, w[i][:3], w[i][3:], frame_id=w_frames[i])
                    elif k == 1:
                        rec.pose(t, p[i][:3], p[i][3:], frame_id=p_frames[i])
                    elif k == 2:
                        rec.twist(t, tw[i][:3], tw[i][3:], frame_id=tw_frames[i])
                    else:
                        rec.primitive(t, run.primitives[i][1])
                    done += 1

            size, last = run.camera_size, None
            first_log, stop_log = run.log_range
            messages = reader.messages(connections=conns, start=first_log, stop=stop_log)
            while True:
                try:
                    conn, log_ns, raw = next(messages)
                    image = conn.topic == run.image_topic
                    msg = deserialize(raw, conn.msgtype) if image or not is2 or stamped[conn.topic] else None
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - a damaged bag: rosbags' errors, struct/zstd errors
                    raise BagError(f"rosbags cannot read the bag's messages: {exc}", path=run.bag) from None
                if not image:
                    t = _stamp_ns(msg) if stamped[conn.topic] else int(log_ns)
                    if start <= t < end:
                        write_until(t, 5)
                        rec.write_serialized(merged.get(conn.topic, conn.topic), t, ros2.cdr(conn.msgtype, raw, msg))
                    continue
                t = _time_of(msg, log_ns, run.use_header)
                if not start <= t < end:
                    continue
                where = f"image: topic {run.image_topic} message {run.frames} (t {t} ns)"
                if last is not None and t < last:
                    raise BagError(f"{where} goes back in time ({t} ns after {last} ns); `time: log` in the map "
                                   "imports by the bag's log times", path=run.bag)
                data, encoded = _jpeg_of(msg, bag_map.jpeg_quality, topic=run.image_topic, index=run.frames,
                                         t_ns=t, bag=run.bag)
                header = jpeg.header(data)
                if size is None:
                    size = (header.width, header.height)
                elif (header.width, header.height) != size:
                    first = "camera_info" if run.camera_size is not None else "first image"
                    raise BagError(f"{where} is {header.width}x{header.height} pixels, its {first} "
                                   f"{size[0]}x{size[1]}: every frame of a run has one size", path=run.bag)
                write_until(t, 3)
                rec.image(t, data, frame_id=msg.header.frame_id or CAMERA_FRAME)
                run.frames += 1
                run.images_encoded += encoded
                last = t
            write_until(_END, 5)
            rec.set_outcome(bag_map.outcome_of(run_id), notes=notes_of(run, bag_map))
    except BaseException:
        partial_path(path).unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            path.parent.rmdir()  # the runs folder, if this run was to be its first
        raise
    return path


def read_runs(reader, bag: Path, bag_map: BagMap, *, domain) -> tuple[BagData, list[BagRun]]:
    """The first pass over the opened bag (:func:`read_bag`) and the runs cut from it, every one checked."""
    data = read_bag(reader, bag, bag_map, domain=domain)
    return data, [cut_run(data, span) for span in run_spans(data, bag_map, run_id_of(bag))]


# --- a dataset of imported runs ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImportResult:
    written: list[str]
    kept: list[str]


def _bag_fingerprint(bag: Path) -> dict:
    files = [bag] if bag.is_file() else sorted(p for p in bag.iterdir() if p.is_file())
    return {"name": bag.name, "files": [[p.name, p.stat().st_size, p.stat().st_mtime_ns] for p in files]}


def _load_import_file(out_dir: Path) -> dict:
    path = out_dir / IMPORT_FILE
    if not path.exists():
        return {"format": 1, "runs": {}}
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, dict) or not isinstance(data.get("runs"), dict):
            raise ValueError("no runs")
    except (ValueError, OSError) as exc:
        raise BagError(f"{IMPORT_FILE} is not the import record nistbench writes ({exc}); move it away or use "
                       "another --out", path=out_dir) from None
    return data


def check_output_folder(out_dir: Path) -> dict:
    """The import record of ``out_dir``; :class:`BagError` if the folder holds another dataset (simulated or
    recorded runs, or runs without an import record)."""
    from nistbench.dataset.manifest import RUNS_DIR, check_manifest_owner

    if out_dir.exists() and not out_dir.is_dir():
        raise BagError("--out is a file, not a dataset folder", path=out_dir)
    check_manifest_owner(out_dir)
    if (out_dir / "definition.yaml").exists():
        raise BagError("holds a simulated dataset (definition.yaml); import into another folder", path=out_dir)
    record = _load_import_file(out_dir)
    present = sorted(p.name.split(".mcap")[0] for p in (out_dir / RUNS_DIR).glob("*.mcap*"))
    foreign = [r for r in present if r not in record["runs"]]
    if foreign:
        raise BagError(f"holds runs that nistbench import did not write ({', '.join(foreign[:4])}"
                       f"{', ...' if len(foreign) > 4 else ''}): another dataset; import into another folder",
                       path=out_dir)
    return record


def import_bags(bags: Sequence[str | Path], bag_map: BagMap, out_dir: str | Path, *, overwrite: bool = False,
                say: Callable[[str], None] | None = None) -> ImportResult:
    """Import each bag as the runs the map cuts from it (one by default) into the dataset ``out_dir``
    (``runs/<run_id>.mcap``, the manifest, and ``import.json`` recording each run's bag, map and span). The
    folder is locked throughout. A run already imported from the same bag files with the same map is kept (a bag
    all of whose runs are is not read again); one of another bag or map is refused unless ``overwrite``. Every
    bag is read and all its runs checked before the first is written, so a refused bag writes nothing. A bag
    whose reader fails part-way is imported up to there, and ``say`` tells what was lost."""
    from nistbench.atomic import write_atomic
    from nistbench.dataset import Dataset
    from nistbench.dataset.manifest import run_path
    from nistbench.domain import load_domain
    from nistbench.lock import folder_lock
    from nistbench.recording import partial_path

    out_dir = Path(out_dir)
    bags = [Path(b) for b in bags]
    names = [run_id_of(b) for b in bags]
    seen: dict[str, Path] = {}
    for bag, name in zip(bags, names):
        if name in seen:
            raise BagError(f"bags {seen[name]} and {bag} give the same run id {name!r}; rename one")
        seen[name] = bag
    say = say or (lambda message: None)
    check_output_folder(out_dir)  # before the lock creates the folder
    domain = load_domain()
    written, kept = [], []
    owner: dict[str, Path] = {}  # run id -> its bag: runs cut from two bags must not share an id either
    with folder_lock(out_dir):
        record = check_output_folder(out_dir)
        for bag in bags:
            source = {"bag": str(bag.resolve()), "fingerprint": _bag_fingerprint(bag), "map": bag_map.to_dict()}

            def same(entry: dict | None, source: dict = source) -> bool:
                """Whether a run's import record is of this bag's files and this map."""
                return entry is not None and all(entry.get(k) == v for k, v in source.items())

            before = [r for r, entry in record["runs"].items() if same(entry)]
            if before and not overwrite and all(run_path(out_dir, r).exists() for r in before):
                for run_id in sorted(before):
                    kept.append(run_id)
                    say(f"kept {run_id} (imported before from the same bag and map)")
                continue
            with open_bag(bag) as reader:
                data, runs = read_runs(reader, bag, bag_map, domain=domain)
                todo = []
                for run in runs:
                    run_id, path = run.span.run_id, run_path(out_dir, run.span.run_id)
                    if run_id in owner and owner[run_id] != bag:
                        raise BagError(f"bags {owner[run_id]} and {bag} give the same run id {run_id!r}; rename one")
                    owner[run_id] = bag
                    if path.exists() and not overwrite:
                        if same(record["runs"].get(run_id)):
                            kept.append(run_id)
                            say(f"kept {run_id} (imported before from the same bag and map)")
                            continue
                        raise BagError(f"run {run_id} exists, imported from another bag or map; --overwrite imports "
                                       "it again", path=path)
                    todo.append(run)
                if data.damage and todo:
                    say(f"warning: {bag}: {data.damage.line()}")
                for run in todo:
                    run_id, path = run.span.run_id, run_path(out_dir, run.span.run_id)
                    partial_path(path).unlink(missing_ok=True)  # a dead import's leftover: the folder is locked
                    write_run(reader, run, path, bag_map=bag_map, domain=domain, overwrite=True)
                    record["runs"][run_id] = {**source, "span": run.span.to_dict(),
                                              **({"damage": run.damage.line()} if run.damage else {})}
                    write_atomic(out_dir / IMPORT_FILE, json.dumps(record, indent=2, sort_keys=True) + "\n")
                    written.append(run_id)
                    cut = ""
                    if run.span.index is not None:
                        start_s, end_s = run.span.seconds()
                        cut = f" [{start_s:.3f}, {end_s:.3f}) s"
                    say(f"imported {bag}{cut} -> {path} ({run.frames} frames, "
                        f"{(run.wrench.t_ns[-1] - run.wrench.t_ns[0]) / 1e9:.1f} s"
                        f"{', twist derived' if run.twist_derived else ''}"
                        f"{', no primitive' if bag_map.primitive is None else ''}"
                        f"{f', {len(run.extras)} extra topic(s)' if run.extras else ''})")
        Dataset.open(out_dir)  # the manifest
    return ImportResult(written, kept)


# --- a suggested map -----------------------------------------------------------------------------------------


def _one(topics: dict[str, str], stream: str) -> tuple[str | None, list[str]]:
    """(the topic when exactly one has a type of ``stream``, every candidate)."""
    found = sorted(t for t, ty in topics.items() if ty in TYPES[stream])
    return (found[0] if len(found) == 1 else None), found


def _tool_frame(tree: TfTree, sensor_frames: set[str]) -> tuple[str | None, str, list[str]]:
    """(the tool frame, why, the candidates): the one moving frame with no moving frame below it, followed down
    through its only static child that is not a sensor's frame."""
    moving = {c for c, e in tree.edges.items() if e.moving}
    below = {c: {d for d in tree.edges if c in [e.parent for e in tree.chain(d)]} for c in moving}
    leaves = sorted(c for c in moving if not below[c] & moving)
    if len(leaves) != 1:
        return None, "", leaves or sorted(tree.edges)
    frame = leaves[0]
    while True:
        children = [c for c, e in tree.edges.items() if e.parent == frame and not e.moving and c not in sensor_frames]
        if len(children) != 1:
            break
        frame = children[0]
    return frame, ("its moving leaf frame" if frame == leaves[0] else
                   f"the static child of its moving leaf frame {leaves[0]}"), leaves


def suggest_map(path: str | Path) -> str:
    """A map for the bag at ``path`` as YAML text, with a comment on every choice: what the bag settles
    (one topic of a stream's types) and what is guessed. Where every choice is unambiguous it imports as is;
    an ambiguous stream is ``TODO`` with its candidates, which the map refuses until one is chosen."""
    from nistbench.recording.schema import CAMERA_FRAME, SENSOR_FRAME

    path = Path(path)
    with open_bag(path) as reader:
        topics = bag_topics(reader)
        tree = TfTree()
        frames: dict[str, str] = {}
        wanted = {t for t in TF_TOPICS if topics.get(t) == TF_TYPE}
        picks = {s: _one(topics, s) for s in ("wrench", "pose", "twist", "image", "camera_info", "joint_states",
                                              "primitive")}
        firsts = {picks[s][0] for s in ("wrench", "image", "camera_info") if picks[s][0]}
        conns = [c for c in reader.connections if c.topic in wanted | firsts]
        try:
            for conn, log_ns, raw in reader.messages(connections=conns):
                if conn.topic in wanted:
                    msg = reader.deserialize(raw, conn.msgtype)
                    for tr in msg.transforms:
                        r = tr.transform.rotation
                        tree.add(tr.header.frame_id, tr.child_frame_id, _stamp_ns(tr),
                                 _vec(tr.transform.translation), (r.x, r.y, r.z, r.w),
                                 static=conn.topic == "/tf_static")
                elif conn.topic not in frames:
                    msg = reader.deserialize(raw, conn.msgtype)
                    frames[conn.topic] = msg.header.frame_id if hasattr(msg, "header") else ""
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - a damaged bag
            raise BagError(f"rosbags cannot read the bag's messages: {exc}", path=path) from None
    name = run_id_of(path)
    lines = [f"# nistbench import map, suggested from {path.name} by `nistbench import BAG --suggest-map`",
             "# (docs/bring-your-own-bag.md). 'guessed' marks what the bag did not settle: check it.",
             "version: 1",
             f"# task: NAME                               # default: the bag's name ({name})",
             "outcome:      unknown                     # guessed: a bag does not say; success or failure if you know it",
             "time:         header                      # the messages' header stamps (log: the bag's receive times)"]

    def stream(key: str, value: str, note: str) -> None:
        lines.append(f"{key + ':':<14}{value:<27} # {note}")  # YAML: a comment needs a space before its #

    def todo(key: str, candidates: list[str], what: str) -> None:
        listing = ", ".join(candidates) if candidates else "none in this bag"
        stream(key, "TODO", f"choose {what}: {listing}")

    topic, found = picks["wrench"]
    if topic:
        frame = frames.get(topic) or SENSOR_FRAME
        stream("wrench", topic, f"the bag's one {topics[topic].rsplit('/', 1)[-1]} topic (frame {frame})")
    else:
        todo("wrench", found, "one WrenchStamped/Wrench topic")
    topic, found = picks["pose"]
    if topic:
        stream("pose", topic, "the bag's one PoseStamped topic")
    elif tree.edges and len(tree.roots) == 1:
        sensors = {frames.get(t, "") for t in firsts} - {""}
        child, why, candidates = _tool_frame(tree, sensors)
        root = tree.roots[0]
        if child:
            lines.append(f"pose:         {{tf: {{parent: {root}, child: {child}}}, at: wrench}}")
            lines.append(f"              # guessed: the TF tree's root ({root}) and {why} ({child}), at the "
                         "wrench's times")
        else:
            lines.append(f"pose:         {{tf: {{parent: {root}, child: TODO}}, at: wrench}}")
            lines.append(f"              # choose the tool frame: {', '.join(candidates)}")
    else:
        what = (f"a PoseStamped topic ({', '.join(found)}) or a TF lookup" if found else
                f"a TF lookup; the TF trees' roots: {', '.join(tree.roots)}" if tree.edges else
                "a PoseStamped topic or a TF lookup (the bag has neither)")
        stream("pose", "TODO", f"choose {what}")
    topic, found = picks["twist"]
    if topic:
        stream("twist", topic, f"the bag's one {topics[topic].rsplit('/', 1)[-1]} topic")
    elif found:
        todo("twist", found, "one TwistStamped/Twist topic, or derive")
    else:
        stream("twist", "derive", "guessed: no twist topic; finite differences of the pose")
    topic, found = picks["image"]
    if topic:
        stream("image", topic, f"the bag's one camera topic ({topics[topic].rsplit('/', 1)[-1]}, frame "
                               f"{frames.get(topic) or CAMERA_FRAME})")
    else:
        todo("image", found, "one CompressedImage/Image topic")
    for key, what in (("camera_info", "CameraInfo"), ("joint_states", "JointState")):
        topic, found = picks[key]
        if topic:
            stream(key, topic, f"the bag's one {what} topic")
        elif found:
            lines.append(f"# {key}: one of {', '.join(found)}   # optional")
    topic, found = picks["primitive"]
    if topic:
        stream("primitive", topic, "guessed: the bag's one String topic, read as primitive names")
    elif found:
        lines.append(f"primitive:    none                        # guessed: or one of the String topics "
                     f"{', '.join(found)}")
    else:
        stream("primitive", "none", "no String topic: the run has no primitive")
    used = {topic for topic, _ in picks.values() if topic}
    if not picks["pose"][0] and tree.edges and len(tree.roots) == 1:
        used |= wanted  # the TF lookup reads /tf and /tf_static
    copied = sorted(set(topics) - used)
    stream("extras", "all", "the topics the map does not read, copied unchanged as extra channels: "
           + (", ".join(copied) if copied else "none in this bag"))
    return "\n".join(lines) + "\n"


__all__ = [
    "IMPORT_FILE",
    "BagData",
    "BagRun",
    "Damage",
    "ImportResult",
    "Span",
    "bag_kind",
    "bag_topics",
    "check_output_folder",
    "cut_run",
    "damage_errors",
    "derive_twist",
    "import_bags",
    "open_bag",
    "read_bag",
    "read_runs",
    "run_id_of",
    "run_spans",
    "suggest_map",
    "write_run",
]
