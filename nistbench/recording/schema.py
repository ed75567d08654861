"""Recording format v1.1: channels, their ROS 2 message types and the text of those types.

The message definitions are the ``.msg`` files under ``recordings_schema/msg/`` (the files people read); this
module loads them, concatenates each type with its dependencies the way rosbag2 does (``ros2msg`` schema
encoding) and names the channels of a run.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path

FORMAT_VERSION = "1.1"  # what the Recorder writes
READABLE_VERSIONS = ("1", "1.1")  # v1.1 adds channels and records to v1 and changes nothing of v1's
PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"

PRIMITIVE_TYPES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string wstring".split()
)

# rosbag2 (Humble and later) writes this for a reliable, volatile publisher with infinite durations.
_QOS_TEMPLATE = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: {durability}\n"
    "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  avoid_ros_namespace_conventions: false"
)
QOS_VOLATILE = _QOS_TEMPLATE.format(durability=2)
QOS_TRANSIENT_LOCAL = _QOS_TEMPLATE.format(durability=1)

# Limits of format v1, so a damaged or forged file costs bounded time and memory (recordings_schema/README.md,
# "Reliability"). A v1 chunk holds at most 1 MiB of records plus the one message that crossed that mark, and the
# largest message is a camera frame, itself bounded by MAX_IMAGE_PIXELS (a 4096 x 4096 noise JPEG at quality 100
# is 32 MiB): 64 MiB is a chunk no v1 writer produces.
MAX_CHUNK_BYTES = 64 << 20
# Every record costs its reader the same however well it compresses: a chunk holds at most one record per byte of
# its compressed data (a run whose every value is constant, at 1 kHz, needs 5.7 bytes per message at zstd level 19).
MAX_RECORDS_PER_COMPRESSED_BYTE = 1
MAX_IMAGE_PIXELS = 4096 * 4096  # width x height of one camera frame (48 MiB decoded)
# A Huffman-coded JPEG spends at least 2 bits on every 8 x 8 block of every component (a DC code and an end of
# block), so a frame of N bytes holds at most 256 N pixels; a header promising more is forged or truncated.
MAX_JPEG_PIXELS_PER_BYTE = 256
MAX_RUN_SPAN_NS = 24 * 3600 * 10**9  # the log times of all the streams of one run lie within a day


@dataclass(frozen=True)
class ChannelSpec:
    """One channel of a v1 recording.

    ``stream`` is the key of the channel's table in :class:`nistbench.recording.Run`.
    """

    stream: str
    topic: str
    schema: str
    required: bool
    latched: bool = False
    description: str = ""
    closed_loop: bool = False  # registered only by closed-loop recordings (``Recorder(closed_loop=True)``)
    since: str = "1"  # the format version that added the channel

    @property
    def qos(self) -> str:
        return QOS_TRANSIENT_LOCAL if self.latched else QOS_VOLATILE


CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec("pose", "/robot/ee_pose", "geometry_msgs/msg/PoseStamped", True,
                description="end-effector pose in the board frame (m, unit quaternion x y z w)"),
    ChannelSpec("twist", "/robot/ee_twist", "geometry_msgs/msg/TwistStamped", True,
                description="end-effector velocity in the board frame (m/s, rad/s)"),
    ChannelSpec("wrench", "/robot/wrench", "geometry_msgs/msg/WrenchStamped", True,
                description="wrist force/torque sensor in the sensor frame (N, N m)"),
    ChannelSpec("image", "/camera/wrist/image/compressed", "sensor_msgs/msg/CompressedImage", True,
                description="wrist camera, JPEG"),
    ChannelSpec("camera_info", "/camera/wrist/camera_info", "sensor_msgs/msg/CameraInfo", False, latched=True,
                description="wrist camera intrinsics (pixels)"),
    ChannelSpec("primitive", "/controller/primitive", "nistbench_msgs/msg/Primitive", True,
                description="active controller primitive and its parameters, written when it changes"),
    ChannelSpec("truth", "/truth/state", "nistbench_msgs/msg/SymbolicState", False,
                description="ground-truth symbolic state and predicates (simulated runs only)"),
    # Format v1.1: the TF tree (ids 8 and 9), so a 3D view places the end-effector, the sensor and the camera.
    ChannelSpec("tf_static", "/tf_static", "tf2_msgs/msg/TFMessage", False, latched=True, since="1.1",
                description="the fixed transforms: end_effector -> ft_sensor and -> wrist_camera_optical, once"),
    ChannelSpec("tf", "/tf", "tf2_msgs/msg/TFMessage", False, since="1.1",
                description="board -> end_effector, the end-effector pose again as a transform, at each pose"),
    # Closed-loop runs (``nistbench online``) add these two, after the others (v1.1: ids 10 and 11; v1: 8, 9).
    ChannelSpec("belief", "/estimator/belief", "nistbench_msgs/msg/Belief", False, closed_loop=True,
                description="the state estimator's belief over the domain's states, at each camera frame"),
    ChannelSpec("decision", "/controller/decision", "nistbench_msgs/msg/Decision", False, closed_loop=True,
                description="the insertion state machine's switches: primitive ended, what follows, why"),
)
CHANNEL_BY_TOPIC = {c.topic: c for c in CHANNELS}
CHANNEL_BY_STREAM = {c.stream: c for c in CHANNELS}

# Frame ids written in the headers and the TF tree.
BOARD_FRAME = "board"
EE_FRAME = "end_effector"  # the pose's child frame (v1.1's /tf)
SENSOR_FRAME = "ft_sensor"
CAMERA_FRAME = "wrist_camera_optical"


def channels_of(version: str, *, closed_loop: bool) -> tuple[ChannelSpec, ...]:
    """The channels a Recorder of format ``version`` registers, in the order it registers them (channel and
    schema ids 1, 2, ...): v1's seven, v1.1's TF channels, then a closed-loop recording's two."""
    if version not in READABLE_VERSIONS:
        raise ValueError(f"format v{version} is not one of {READABLE_VERSIONS}")
    return tuple(c for c in CHANNELS if (closed_loop or not c.closed_loop) and (c.since == "1" or version != "1"))


def schema_dir() -> Path:
    """Folder holding the ``.msg`` files: shipped in the wheel, or the repository's recordings_schema/msg."""
    package = Path(__file__).resolve().parent.parent
    for candidate in (package / "_recordings_schema" / "msg", package.parent / "recordings_schema" / "msg"):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError("recordings_schema/msg not found beside the nistbench package")  # broken install


def _split_type(full: str) -> tuple[str, str]:
    parts = full.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ValueError(f"not a ROS 2 message type name: {full!r}")


def _definition(package: str, name: str) -> str:
    path = schema_dir() / package / "msg" / f"{name}.msg"
    return path.read_text()


_FIELD = re.compile(r"^\s*([A-Za-z0-9_/]+)(?:\[[^\]]*\])?\s+[A-Za-z0-9_]+")  # type[array] name


def _dependencies(package: str, text: str) -> list[tuple[str, str]]:
    deps = []
    for line in text.splitlines():
        line = line.split("#", 1)[0]
        match = _FIELD.match(line)
        if not match or match.group(1) in PRIMITIVE_TYPES:
            continue  # blank, comment, primitive field or constant (constants are always primitive)
        base = match.group(1)
        if base == "Header":
            deps.append(("std_msgs", "Header"))
        elif "/" in base:
            deps.append(_split_type(base))
        else:
            deps.append((package, base))
    return deps


@cache
def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of ``type_name``: its definition, then each dependency once, as rosbag2 writes."""
    package, name = _split_type(type_name)
    text = _definition(package, name)
    seen: list[tuple[str, str]] = []
    stack = list(reversed(_dependencies(package, text)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.append(dep)
        stack.extend(reversed(_dependencies(dep[0], _definition(*dep))))
    parts = [text.rstrip("\n")]
    for pkg, dep_name in seen:
        parts.append("=" * 80 + f"\nMSG: {pkg}/{dep_name}\n" + _definition(pkg, dep_name).rstrip("\n"))
    return "\n".join(parts) + "\n"


def definition_fields(text: str) -> tuple[str, ...]:
    """The lines of a ``ros2msg`` text that carry meaning: comments, blank lines and spacing removed (two ROS 2
    distributions ship the same types with other comments)."""
    lines = (" ".join(line.split("#", 1)[0].split()) for line in text.splitlines())
    return tuple(line for line in lines if line)


@cache
def _expected_fields(type_name: str) -> tuple[str, ...]:
    return definition_fields(message_definition(type_name))


def matches_definition(type_name: str, data: bytes) -> bool:
    """Whether schema text ``data`` defines ``type_name`` (a v1 type) as format v1 does, comments aside."""
    try:
        text = data.decode()
    except UnicodeDecodeError:
        return False
    return definition_fields(text) == _expected_fields(type_name)


@cache
def _typestore():
    """A rosbags type store of the types under ``recordings_schema/msg`` (the format's own text of each)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    types: dict = {}
    for path in sorted(schema_dir().glob("*/msg/*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{path.parent.parent.name}/msg/{path.stem}"))
    store.register(types)
    return store


@cache
def type_hash(type_name: str) -> str:
    """The REP 2011 type description hash (``RIHS01_<sha256 hex>``) of a format type, as ROS 2 (Iron and later)
    and rosbag2 write it in a channel's ``topic_type_hash``; computed by rosbags from the format's definitions."""
    return _typestore().hash_rihs01(type_name)
