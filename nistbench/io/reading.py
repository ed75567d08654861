"""The first pass over a bag (:func:`read_bag`): every stream the topic map takes, read and checked over the whole
bag (topics and types, time order, NaN, the TF path, primitive names), of the images and the copied topics only
their times (the second pass, :mod:`nistbench.io.writing`, reads and writes those). The streams:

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
the bag's log (receive) times.

A bag whose reader fails part-way (:func:`damage_errors`: a chunk that fails its checksum or does not decompress,
a record that does not parse) is imported up to the last message read intact: the runs hold what came before,
the import says in one line what was lost and so do the runs' notes. A bag that rosbags cannot open (a
truncated one: its index or summary is at its end) or whose first message is unreadable is refused.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from nistbench.io.bagdata import BagData, Damage, Extra, Samples, Times
from nistbench.io.bagfile import bag_kind, bag_topics
from nistbench.io.bagmap import TF_TOPICS, TF_TYPE, BagError, BagMap, RunsByTopic, TfLookup
from nistbench.io.extras import Ros2Copy
from nistbench.io.messages import stamp_ns, vec
from nistbench.io.messages import time_of as _time_of  # read_bag's own time_of binds the map's clock
from nistbench.io.tf import TfTree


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
            stream.add(time_of(msg, log_ns), (*vec(getattr(v, first)), *vec(getattr(v, second))), named)
        return on_message

    wrench = _Stream(bag_map.wrench.topic, bag_map.wrench.frame or SENSOR_FRAME)
    want(bag_map.wrench.topic, vector_pair(wrench, bag_map.wrench.frame, "wrench", "force", "torque"))

    pose = twist = None
    tree = TfTree()
    if isinstance(bag_map.pose, TfLookup):
        def on_tf(msg, log_ns, raw, conn):
            static = conn.topic == "/tf_static"
            for tr in msg.transforms:
                t = stamp_ns(tr) if use_header else int(log_ns)
                r = tr.transform.rotation
                tree.add(tr.header.frame_id, tr.child_frame_id, t, vec(tr.transform.translation),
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
                                                          vec(tr.transform.translation), (r.x, r.y, r.z, r.w))

        want("/tf_static", on_static)
    extra_times: dict[str, tuple[list[int], list[int]]] = {topic: ([], []) for topic in extras}
    for topic, (msgtype, _) in extras.items():
        stamped = use_header and ros2.has_header(msgtype)

        def on_extra(msg, log_ns, raw, conn, stamped=stamped):
            logs, times = extra_times[conn.topic]
            logs.append(int(log_ns))
            times.append(stamp_ns(msg) if stamped else int(log_ns))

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


__all__ = [
    "damage_errors",
    "derive_twist",
    "read_bag",
]
