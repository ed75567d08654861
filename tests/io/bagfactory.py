"""Bags written by rosbags' own writers (rosbag2 MCAP, rosbag2 SQLite3, ROS 1) for the import tests and the
import benchmark: a wrench at 100 Hz, a TF tree (world -> base_link static, base_link -> tool0 moving on /tf,
tool0 -> ft_sensor and -> camera_optical static), compressed or raw images, camera_info, joint states and a
primitive String topic; optionally topics no map reads (a Float64, a PointStamped and a type of a package of its
own) and a run marker topic (String or Bool)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

T0_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z


@dataclass(frozen=True)
class BagSpec:
    duration_s: float = 2.0
    wrench_hz: float = 100.0
    tf_hz: float = 50.0
    image_hz: float = 10.0
    width: int = 64
    height: int = 48
    raw_images: str | None = None  # None: CompressedImage JPEG; rgb8, bgr8 or mono8: sensor_msgs/Image
    tf: bool = True
    pose_topic: bool = False  # a PoseStamped /ee_pose beside TF
    twist_topic: bool = False
    joint_states: bool = True
    primitive: bool = True
    camera_info: bool = True
    nan_at: int | None = None  # a NaN in the wrench message of this index
    wrench_topics: int = 1
    second_tree: bool = False  # a static odom -> marker tree beside world's
    camera_info_size: tuple[int, int] | None = None  # (width, height) the CameraInfo says; default the images'
    unstamped_wrench: bool = False  # geometry_msgs/Wrench instead of WrenchStamped
    primitive_names: tuple[str, ...] = ()  # the String topic's values; default PRIMITIVES
    image_topic: str = ""  # default /camera/image_raw or /camera/image/compressed
    unknown_topics: bool = False  # /gripper/width (Float64), /contact_point (PointStamped), /gripper/state (Gripper)
    markers: tuple[tuple[float, object], ...] = ()  # (s from T0, value) on /task/active: String or Bool values


GRIPPER = "nistbench_test/msg/Gripper"  # a type of a package of its own: in no type store
GRIPPER_MSG = "std_msgs/Header header\nfloat64 width_m\nstring state\nuint8[] flags"


PRIMITIVES = ("Prepare", "MakeContact", "Search", "Insert")


def tool_pose(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """base_link -> tool0 at times t_s: positions (T, 3) m and unit quaternions (T, 4) x y z w."""
    position = np.column_stack([0.4 + 0.02 * np.sin(t_s), 0.01 * np.cos(2 * t_s), 0.3 - 0.01 * t_s])
    yaw, pitch = 0.3 * np.sin(0.7 * t_s), 0.1 * t_s
    # rotation z(yaw) * y(pitch)
    cz, sz, cy, sy = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    quat = np.column_stack([-sz * sy, cz * sy, sz * cy, cz * cy])
    return position, quat


STATIC = {  # child: (parent, translation, quaternion x y z w)
    "base_link": ("world", (0.1, -0.2, 0.05), (0.0, 0.0, 0.3826834323650898, 0.9238795325112867)),
    "ft_sensor": ("tool0", (0.0, 0.0, 0.05), (0.0, 0.0, 0.0, 1.0)),
    "camera_optical": ("tool0", (0.03, 0.0, 0.02), (0.5, -0.5, 0.5, -0.5)),
}


def _image(spec: BagSpec, k: int, rng) -> np.ndarray:
    y, x = np.mgrid[0:spec.height, 0:spec.width]
    base = np.stack([(x * 4 + k * 7) % 256, (y * 5 + k * 3) % 256, ((x + y) * 2) % 256], axis=2)
    return np.clip(base + rng.normal(0, 8, base.shape), 0, 255).astype(np.uint8)


def write_bag(path: Path, kind: str, spec: BagSpec = BagSpec(), *, seed: int = 0) -> Path:
    """Write a bag of ``kind`` (``mcap``, ``sqlite3`` or ``ros1``) at ``path`` and return it."""
    import cv2
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    from rosbags.typesys import get_types_from_msg

    if "tf2_msgs/msg/TFMessage" not in store.types:  # ROS 1's store lacks it; its definition is ROS 2's
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    if spec.unknown_topics:
        store.register(get_types_from_msg(GRIPPER_MSG, GRIPPER))
    T = store.types
    rng = np.random.default_rng(seed)

    def header(t_ns: int, frame: str):
        stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        if ros1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def vec(v):
        return T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(q):
        return T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def transform(t_ns, parent, child, p, q):
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(t_ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=vec(p), rotation=quat(q)))

    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
        serialize = store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        serialize = store.serialize_cdr
    messages: list[tuple[int, str, object]] = []  # (log time, topic, message)

    n = int(spec.duration_s * spec.wrench_hz)
    for i in range(n):
        t = T0_NS + int(round(i * 1e9 / spec.wrench_hz))
        f = rng.normal(0, 1, 6) + np.array([0.0, 0.0, -5.0, 0.0, 0.0, 0.0])
        if spec.nan_at == i:
            f[2] = float("nan")
        w = T["geometry_msgs/msg/Wrench"](force=vec(f[:3]), torque=vec(f[3:]))
        for j in range(spec.wrench_topics):
            msg = w if spec.unstamped_wrench else T["geometry_msgs/msg/WrenchStamped"](header=header(t, "ft_sensor"),
                                                                                       wrench=w)
            messages.append((t + 1000, "/ft_sensor/wrench" if j == 0 else f"/ft{j}/wrench", msg))
    if spec.tf:
        statics = [transform(T0_NS, parent, child, p, q) for child, (parent, p, q) in STATIC.items()]
        if spec.second_tree:
            statics.append(transform(T0_NS, "odom", "marker", (1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
        static = T["tf2_msgs/msg/TFMessage"](transforms=statics)
        messages.append((T0_NS, "/tf_static", static))
        m = int(spec.duration_s * spec.tf_hz) + 1
        t_tf = T0_NS + np.round(np.arange(m) * 1e9 / spec.tf_hz).astype(np.int64)
        pos, q = tool_pose((t_tf - T0_NS) / 1e9)
        for k in range(m):
            messages.append((int(t_tf[k]) + 500, "/tf", T["tf2_msgs/msg/TFMessage"](
                transforms=[transform(int(t_tf[k]), "base_link", "tool0", pos[k], q[k])])))
    if spec.pose_topic or spec.twist_topic:
        for i in range(n):
            t = T0_NS + int(round(i * 1e9 / spec.wrench_hz))
            p, q = tool_pose(np.array([(t - T0_NS) / 1e9]))
            if spec.pose_topic:
                messages.append((t + 2000, "/ee_pose", T["geometry_msgs/msg/PoseStamped"](
                    header=header(t, "base_link"), pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=p[0, 0], y=p[0, 1], z=p[0, 2]), orientation=quat(q[0])))))
            if spec.twist_topic:
                v = rng.normal(0, 0.01, 6)
                messages.append((t + 3000, "/ee_twist", T["geometry_msgs/msg/TwistStamped"](
                    header=header(t, "base_link"), twist=T["geometry_msgs/msg/Twist"](linear=vec(v[:3]),
                                                                                      angular=vec(v[3:])))))
    frames = int(spec.duration_s * spec.image_hz)
    image_topic = spec.image_topic or ("/camera/image_raw" if spec.raw_images else "/camera/image/compressed")
    for k in range(frames):
        t = T0_NS + int(round(k * 1e9 / spec.image_hz)) + 3_000_000
        rgb = _image(spec, k, rng)
        if spec.raw_images:
            enc = spec.raw_images
            data = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1], "mono8": rgb[:, :, 1]}[enc]
            step = spec.width * (1 if enc == "mono8" else 3)
            msg = T["sensor_msgs/msg/Image"](header=header(t, "camera_optical"), height=spec.height,
                                             width=spec.width, encoding=enc, is_bigendian=0, step=step,
                                             data=np.ascontiguousarray(data).reshape(-1))
        else:
            ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
            msg = T["sensor_msgs/msg/CompressedImage"](header=header(t, "camera_optical"), format="jpeg",
                                                       data=np.frombuffer(jpg.tobytes(), np.uint8))
        messages.append((t + 4000, image_topic, msg))
    if spec.camera_info:
        k_ = [50.0, 0.0, spec.width / 2, 0.0, 50.0, spec.height / 2, 0.0, 0.0, 1.0]
        width, height = spec.camera_info_size or (spec.width, spec.height)
        fields = dict(header=header(T0_NS, "camera_optical"), height=height, width=width,
                      distortion_model="plumb_bob", binning_x=0, binning_y=0,
                      roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                do_rectify=False))
        arrays = dict(d=np.array([0.01, -0.02, 0.0, 0.0, 0.0]), k=np.array(k_),
                      r=np.array([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]),
                      p=np.array([50.0, 0, spec.width / 2, 0.1, 0, 50.0, spec.height / 2, 0, 0, 0, 1.0, 0]))
        fields.update({(name.upper() if ros1 else name): v for name, v in arrays.items()})
        messages.append((T0_NS + 10, "/camera/camera_info", T["sensor_msgs/msg/CameraInfo"](**fields)))
    if spec.joint_states:
        for i in range(0, n, 2):
            t = T0_NS + int(round(i * 1e9 / spec.wrench_hz))
            messages.append((t + 5000, "/joint_states", T["sensor_msgs/msg/JointState"](
                header=header(t, ""), name=["j1", "j2", "j3"], position=rng.normal(0, 1, 3),
                velocity=rng.normal(0, 1, 3), effort=np.array([], dtype=np.float64))))
    if spec.primitive:
        names = spec.primitive_names or PRIMITIVES
        for i, name in enumerate(names):
            t = T0_NS + int(i * spec.duration_s / len(names) * 1e9) + 7
            messages.append((t, "/controller/phase", T["std_msgs/msg/String"](data=name)))
            messages.append((t + 10**8, "/controller/phase", T["std_msgs/msg/String"](data=name)))  # repeated
    if spec.unknown_topics:
        for i in range(0, n, 5):  # 20 Hz
            t = T0_NS + int(round(i * 1e9 / spec.wrench_hz))
            width = T["std_msgs/msg/Float64"](data=float(rng.normal(0.02, 0.001)))
            messages.append((t + 6000, "/gripper/width", width))
            messages.append((t + 6100, "/contact_point", T["geometry_msgs/msg/PointStamped"](
                header=header(t - 2000, "tool0"), point=T["geometry_msgs/msg/Point"](
                    x=float(rng.normal()), y=float(rng.normal()), z=float(rng.normal())))))
            if i % 20 == 0:  # 5 Hz
                messages.append((t + 6200, "/gripper/state", T[GRIPPER](
                    header=header(t, "gripper"), width_m=float(rng.normal(0.02, 0.001)),
                    state=("open", "closed")[(i // 20) % 2], flags=rng.integers(0, 255, 3).astype(np.uint8))))
    for t_s, value in spec.markers:
        msg = (T["std_msgs/msg/Bool"](data=value) if isinstance(value, bool) else T["std_msgs/msg/String"](data=value))
        messages.append((T0_NS + int(round(t_s * 1e9)) + 11, "/task/active", msg))
    types = {}
    for _, topic, msg in messages:
        types.setdefault(topic, msg.__msgtype__)
    messages.sort(key=lambda m: m[0])
    with writer:
        conns = {}
        for topic, msgtype in types.items():
            conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for t, topic, msg in messages:
            writer.write(conns[topic], t, serialize(msg, msg.__msgtype__))
    return path


# --- what rosbags decodes, and an independent TF computation: quaternions by hand ----------------------------


def rosbags_messages(bag: Path) -> dict[str, list]:
    """What rosbags decodes from the bag: topic -> [(log time, message)]."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def qrot(q, v):
    return qmul(qmul(q, [*v, 0.0]), [-q[0], -q[1], -q[2], q[3]])[:3]


def slerp(q0, q1, u):
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    dot = float(q0 @ q1)
    if dot < 0:
        q1, dot = -q1, -dot
    theta = np.arccos(min(dot, 1.0))
    if theta < 1e-12:
        return q0
    return (np.sin((1 - u) * theta) * q0 + np.sin(u * theta) * q1) / np.sin(theta)


def tool_in_world(tf: list, t_ns: int, tf_static: list | None = None):
    """world -> tool0 at t_ns from the decoded /tf messages (base_link -> tool0) and the static world -> base_link:
    the one in the decoded /tf_static messages ``tf_static``, else the one ``write_bag`` writes (``STATIC``)."""
    times = [stamp_ns(m.transforms[0]) for _, m in tf]
    k = int(np.searchsorted(times, t_ns, side="right")) - 1
    k = min(k, len(times) - 2)
    u = (t_ns - times[k]) / (times[k + 1] - times[k])
    a, b = tf[k][1].transforms[0].transform, tf[k + 1][1].transforms[0].transform
    pa = np.array([a.translation.x, a.translation.y, a.translation.z])
    pb = np.array([b.translation.x, b.translation.y, b.translation.z])
    p_bt = pa + u * (pb - pa)
    q_bt = slerp([a.rotation.x, a.rotation.y, a.rotation.z, a.rotation.w],
                  [b.rotation.x, b.rotation.y, b.rotation.z, b.rotation.w], u)
    _, p_wb, q_wb = STATIC["base_link"]
    if tf_static is not None:
        (w,) = [x.transform for _, m in tf_static for x in m.transforms if x.child_frame_id == "base_link"]
        p_wb = (w.translation.x, w.translation.y, w.translation.z)
        q_wb = (w.rotation.x, w.rotation.y, w.rotation.z, w.rotation.w)
    return np.asarray(p_wb) + qrot(q_wb, p_bt), qmul(q_wb, q_bt)


# the map of every stream of the factory's bags (BagSpec's topics), without runs or outcome
MAP = {
    "task": "round-12mm",
    "wrench": "/ft_sensor/wrench",
    "pose": {"tf": {"parent": "world", "child": "tool0"}},
    "twist": "derive",
    "image": "/camera/image/compressed",
    "camera_info": "/camera/camera_info",
    "joint_states": "/joint_states",
    "primitive": "/controller/phase",
}
