"""nistbench import: bags written by rosbags' own writers (rosbag2 MCAP, rosbag2 SQLite3, ROS 1) become runs whose
every value equals what rosbags decodes from the source; the pose through TF matches an independent computation
(hand-written quaternion algebra and slerp); info, doctor and the frames table accept the result; the suggested
map of an unambiguous bag imports as is; the topics a map does not read are copied unchanged (an independent
decoder, mcap_ros2, reads them back as rosbags decodes the source); a bag cut into runs by time or by a marker topic
gives each run exactly the source's samples inside its span; a bag whose reader fails part-way imports what came
before; bad input is one line per problem and writes nothing."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.dataset import Dataset
from nistbench.dataset.frames import frames
from nistbench.io.extras import read_extra
from nistbench.recording import read_run
from tests.io.bagfactory import (
    GRIPPER,
    PRIMITIVES,
    STATIC,
    T0_NS,
    BagSpec,
    qmul,
    qrot,
    rosbags_messages,
    stamp_ns,
    tool_in_world,
    write_bag,
)
from tests.io.bagfactory import MAP as STREAMS

runner = CliRunner()
KINDS = ("mcap", "sqlite3", "ros1")
MAP = {**STREAMS, "outcome": {"b-mcap": "success", "b-sqlite3": "failure"}}


def _bag_name(kind: str, stem: str = "b") -> str:
    return f"{stem}-{kind}" + (".bag" if kind == "ros1" else "")


def _write_map(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _import(*args) -> object:
    return runner.invoke(app, ["import", *map(str, args)])


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    root = tmp_path_factory.mktemp("import")
    bags = {kind: write_bag(root / _bag_name(kind), kind) for kind in KINDS}
    map_path = _write_map(root / "map.yaml", MAP)
    result = _import(*bags.values(), "--map", map_path, "--out", root / "ds")
    assert result.exit_code == 0, result.output
    return root, bags


# --- every value as rosbags decodes it -------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
def test_imported_values_equal_the_source(work, kind):
    root, bags = work
    src = rosbags_messages(bags[kind])
    run = read_run(root / "ds" / "runs" / f"b-{kind}.mcap")
    assert run.info.source == ("robot" if kind == "ros1" else "ros2bag")
    assert run.info.task == "round-12mm"
    assert run.info.outcome == MAP["outcome"].get(f"b-{kind}", "unknown")
    # wrench: stamps, frame ids and all six values, exactly
    wrench = src["/ft_sensor/wrench"]
    w = run.wrench
    assert w["t_ns"].tolist() == [stamp_ns(m) for _, m in wrench] == w["stamp_ns"].tolist()
    assert set(w["frame_id"]) == {"ft_sensor"}
    expected = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x,
                          m.wrench.torque.y, m.wrench.torque.z] for _, m in wrench])
    np.testing.assert_array_equal(w[["fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm"]].to_numpy(), expected)
    # images: the JPEG bytes as they are, at their stamps
    images = src["/camera/image/compressed"]
    assert run.images["t_ns"].tolist() == [stamp_ns(m) for _, m in images]
    assert [bytes(d) for d in run.images["data"]] == [m.data.tobytes() for _, m in images]
    assert set(run.images["frame_id"]) == {"camera_optical"}
    # camera_info: every field of the first message
    (_, ci), = src["/camera/camera_info"]
    row = run.streams["camera_info"].iloc[0]
    upper = kind == "ros1"
    for name in "dkrp":
        np.testing.assert_array_equal(np.asarray(row[name], float), getattr(ci, name.upper() if upper else name))
    assert (row["width"], row["height"], row["distortion_model"]) == (ci.width, ci.height, ci.distortion_model)
    # primitive: each change of the String topic, at its log time
    changes = []
    for t, m in src["/controller/phase"]:
        if not changes or changes[-1][1] != m.data:
            changes.append((t, m.data))
    assert list(zip(run.primitive["t_ns"], run.primitive["name"])) == changes
    assert list(run.primitive["name"]) == list(PRIMITIVES)
    # joint states: an extra channel whose messages rosbags decodes to the source's values
    assert run.extra_topics == {"/joint_states": "sensor_msgs/msg/JointState"}
    out = rosbags_messages(run.path)["/joint_states"]
    joints = src["/joint_states"]
    assert [t for t, _ in out] == [stamp_ns(m) for _, m in joints]
    for (_, a), (_, b) in zip(out, joints):
        assert a.name == b.name and stamp_ns(a) == stamp_ns(b)
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.velocity, b.velocity)
    config = json.loads(run.attachments["source_config.json"])
    assert config["twist"].startswith("derived") and "twist derived" in run.info.notes


@pytest.mark.parametrize("kind", KINDS)
def test_pose_through_tf_matches_an_independent_computation(work, kind):
    root, bags = work
    src = rosbags_messages(bags[kind])
    run = read_run(root / "ds" / "runs" / f"b-{kind}.mcap")
    pose = run.pose
    assert pose["t_ns"].tolist() == [stamp_ns(m) for _, m in src["/ft_sensor/wrench"]]  # at the wrench's times
    assert set(pose["frame_id"]) == {"world"}
    for row in pose.itertuples():
        p, q = tool_in_world(src["/tf"], row.t_ns)
        np.testing.assert_allclose([row.x_m, row.y_m, row.z_m], p, atol=1e-12)
        got = np.array([row.qx, row.qy, row.qz, row.qw])
        assert min(np.abs(got - q).max(), np.abs(got + q).max()) < 1e-9
    # derived twist: backward differences, no look-ahead
    twist = run.twist
    assert twist["t_ns"].tolist() == pose["t_ns"].tolist()[1:]
    xyz, quat = pose[["x_m", "y_m", "z_m"]].to_numpy(), pose[["qx", "qy", "qz", "qw"]].to_numpy()
    dt = np.diff(pose["t_ns"].to_numpy()) / 1e9
    np.testing.assert_allclose(twist[["vx_mps", "vy_mps", "vz_mps"]].to_numpy(), np.diff(xyz, axis=0) / dt[:, None],
                               rtol=1e-9, atol=1e-12)
    for i in range(1, len(quat)):
        dq = qmul(quat[i], [-quat[i - 1][0], -quat[i - 1][1], -quat[i - 1][2], quat[i - 1][3]])
        dq = dq if dq[3] >= 0 else -dq
        norm = np.linalg.norm(dq[:3])
        rotvec = dq[:3] / norm * 2 * np.arctan2(norm, dq[3]) if norm > 0 else np.zeros(3)
        np.testing.assert_allclose(twist.iloc[i - 1][["wx_radps", "wy_radps", "wz_radps"]].to_numpy(float),
                                   rotvec / dt[i - 1], atol=1e-7)


def test_info_doctor_and_frames_accept_the_dataset(work):
    root, _ = work
    result = runner.invoke(app, ["info", str(root / "ds")])
    assert result.exit_code == 0, result.output
    for kind in KINDS:
        path = root / "ds" / "runs" / f"b-{kind}.mcap"
        for args in (["info", str(path)], ["doctor", str(path)]):
            result = runner.invoke(app, args)
            assert result.exit_code == 0, result.output
    ds = Dataset.open(root / "ds")
    assert sorted(ds.run_ids) == [f"b-{k}" for k in sorted(KINDS)]
    table = frames(ds, cache=False)
    assert len(table) == int(ds.manifest["frames"].sum()) == 60
    first = table[table["run_id"] == "b-mcap"]
    assert first["action"].iloc[0] == "Prepare" and first["action"].iloc[-1] == "Insert"
    assert np.isfinite(first[["fz_n", "x_m", "vx_mps"]].to_numpy(float)[1:]).all()


def _rerun_check(path: Path) -> str:
    """rerun-sdk's `rerun mcap check` of a file (every channel decoded by its schema): its output, or a failure."""
    import os
    import subprocess
    import sys

    exe = Path(sys.executable).parent / "rerun"
    exe = str(exe) if exe.exists() else shutil.which("rerun")
    assert exe, "the rerun binary (rerun-sdk) is neither beside python nor on PATH"
    result = subprocess.run([exe, "mcap", "check", str(path)], capture_output=True, text=True, timeout=120,
                            env={**os.environ, "RERUN_ANALYTICS": "false"})
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def test_imported_runs_pass_rerun_mcap_check(work):
    """An independent reader of the files: rerun-sdk's `rerun mcap check` (every channel, the extra one too)."""
    root, _ = work
    for kind in KINDS:
        output = _rerun_check(root / "ds" / "runs" / f"b-{kind}.mcap")
        assert "/joint_states" in output and "/robot/ee_pose" in output


def test_import_again_keeps_and_another_map_is_refused(work):
    root, bags = work
    result = _import(bags["mcap"], "--map", root / "map.yaml", "--out", root / "ds")
    assert result.exit_code == 0 and "kept 1" in result.stdout, result.output
    other = _write_map(root / "other.yaml", {**MAP, "outcome": "unknown"})
    result = _import(bags["mcap"], "--map", other, "--out", root / "ds")
    assert result.exit_code == 2 and result.stderr.count("error:") == 1
    assert "--overwrite" in result.stderr


# --- other bags: raw images, topics instead of TF, no primitive -------------------------------------------------


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_raw_images_are_encoded_once(tmp_path, encoding):
    spec = BagSpec(duration_s=0.5, raw_images=encoding, pose_topic=True, twist_topic=True, tf=False,
                   joint_states=False, primitive=False)
    bag = write_bag(tmp_path / "raw", "mcap", spec)
    m = {"wrench": "/ft_sensor/wrench", "pose": "/ee_pose", "twist": "/ee_twist",
         "image": {"topic": "/camera/image_raw", "jpeg_quality": 95}, "camera_info": "/camera/camera_info",
         "primitive": "none"}
    result = _import(bag, "--map", _write_map(tmp_path / "m.yaml", m), "--out", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    run = read_run(tmp_path / "ds" / "runs" / "raw.mcap")
    src = rosbags_messages(bag)
    assert len(run.images) == len(src["/camera/image_raw"]) == 5
    for i, (_, msg) in enumerate(src["/camera/image_raw"]):
        data = np.asarray(msg.data).reshape(msg.height, msg.width, -1)
        rgb = {"rgb8": data, "bgr8": data[:, :, ::-1], "mono8": np.repeat(data, 3, axis=2)}[encoding]
        # encoded once, at the map's quality: the bytes OpenCV writes for the source's pixels
        ok, expected = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                                    [cv2.IMWRITE_JPEG_QUALITY, 95])
        assert ok and bytes(run.images["data"].iloc[i]) == expected.tobytes()
        decoded = run.image(i)
        assert decoded.shape == rgb.shape and np.abs(decoded.astype(int) - rgb.astype(int)).mean() < 12
    assert "5 image(s) encoded to JPEG" in run.info.notes
    assert "encoded once to JPEG at quality 95" in json.loads(run.attachments["source_config.json"])["image"]
    # pose and twist from their topics, exactly
    poses = src["/ee_pose"]
    np.testing.assert_array_equal(run.pose[["x_m", "qw"]].to_numpy(),
                                  [[m_.pose.position.x, m_.pose.orientation.w] for _, m_ in poses])
    twists = src["/ee_twist"]
    np.testing.assert_array_equal(run.twist["wz_radps"].to_numpy(), [m_.twist.angular.z for _, m_ in twists])
    assert set(run.pose["frame_id"]) == {"base_link"} and "twist derived" not in run.info.notes
    # no primitive: the channel is there, empty; every frame has none
    assert len(run.primitive) == 0 and "no primitive" in run.info.notes
    table = frames(tmp_path / "ds", cache=False)
    assert table["action"].isna().all() and (table["primitive_index"] == -1).all()
    assert runner.invoke(app, ["doctor", str(run.path)]).exit_code == 0


def test_suggested_map_imports_as_is(work, tmp_path):
    _, bags = work
    result = _import(bags["ros1"], "--suggest-map")
    assert result.exit_code == 0, result.output
    text = result.stdout
    assert "guessed" in text and "child: tool0" in text and "twist:        derive" in text
    suggested = BagMap_from_text(text)
    assert suggested["wrench"] == "/ft_sensor/wrench" and suggested["primitive"] == "/controller/phase"
    result = _import(bags["ros1"], "--map", _write_map(tmp_path / "s.yaml", suggested), "--out", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    (tmp_path / "s2.yaml").write_text(text)  # the text itself, comments and all
    result = _import(bags["mcap"], "--map", tmp_path / "s2.yaml", "--out", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    assert read_run(tmp_path / "ds" / "runs" / "b-ros1.mcap").info.task == "b-ros1"  # from the bag's name


def test_a_suggested_map_with_a_long_topic_name_reads_back(tmp_path):
    """A topic longer than the map's value column still reads back as itself (the comment after it is YAML's)."""
    topic = "/wrist_camera/color/image_rect/compressed"
    bag = write_bag(tmp_path / "long", "mcap", BagSpec(duration_s=0.3, image_topic=topic))
    result = _import(bag, "--suggest-map")
    assert result.exit_code == 0, result.output
    assert yaml.safe_load(result.stdout)["image"] == topic


def BagMap_from_text(text: str) -> dict:
    return yaml.safe_load(text)


def test_suggested_map_of_an_ambiguous_bag_names_the_choices(tmp_path):
    spec = BagSpec(duration_s=0.3, wrench_topics=2, second_tree=True, primitive=False, joint_states=False)
    bag = write_bag(tmp_path / "amb", "mcap", spec)
    result = _import(bag, "--suggest-map")
    assert result.exit_code == 0, result.output
    assert "/ft1/wrench, /ft_sensor/wrench" in result.stdout and "odom, world" in result.stdout
    (tmp_path / "m.yaml").write_text(result.stdout)
    result = _import(bag, "--map", tmp_path / "m.yaml", "--out", tmp_path / "ds")
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("error: ") and "TODO" in line for line in lines), lines
    assert not (tmp_path / "ds").exists()


# --- topics the map does not read: copied unchanged ----------------------------------------------------------

UNKNOWN = {"/contact_point": "geometry_msgs/msg/PointStamped", "/gripper/state": GRIPPER,
           "/gripper/width": "std_msgs/msg/Float64"}


def _decoded(path: Path, topic: str) -> list:
    """(log time, message) of a run's channel, decoded by mcap_ros2 from the channel's own schema text: a reader
    that shares no code with rosbags."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(m.log_time, d) for _, _, m, d in reader.iter_decoded_messages(topics=[topic])]


def _assert_same(decoded, source, where: str = "") -> None:
    """Every field of an mcap_ros2 message equals the rosbags-decoded source's, exactly (a ROS 1 source's fields
    that ROS 2 lacks, e.g. header.seq, aside)."""
    for name in decoded.__slots__:
        a, b = getattr(decoded, name), getattr(source, name)
        if hasattr(a, "__slots__"):
            _assert_same(a, b, f"{where}.{name}")
        elif isinstance(a, list) and a and hasattr(a[0], "__slots__"):
            assert len(a) == len(b), where
            for k, (x, y) in enumerate(zip(a, b)):
                _assert_same(x, y, f"{where}.{name}[{k}]")
        elif isinstance(a, (bytes, list, np.ndarray)):
            assert list(a) == np.asarray(b).tolist(), f"{where}.{name}"
        else:
            assert a == b, f"{where}.{name}: {a!r} != {b!r}"


@pytest.mark.parametrize("kind", KINDS)
def test_topics_the_map_does_not_read_are_copied_unchanged(tmp_path, kind):
    """`extras: all` (the default): each topic the map does not read is an extra channel whose every message an
    independent decoder reads back as rosbags decodes the source, at its header stamp (stamped types) or log time;
    a ROS 1 bag's messages, a type of a package of its own among them, become ROS 2 CDR with ROS 2 definitions."""
    bag = write_bag(tmp_path / _bag_name(kind, "u"), kind, BagSpec(duration_s=0.5, unknown_topics=True))
    result = _import(bag, "--map", _write_map(tmp_path / "m.yaml", MAP), "--out", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    run = read_run(tmp_path / "ds" / "runs" / f"u-{kind}.mcap")
    assert run.extra_topics == {"/joint_states": "sensor_msgs/msg/JointState", **UNKNOWN}
    src = rosbags_messages(bag)
    for topic in UNKNOWN:
        expected = [(stamp_ns(m) if hasattr(m, "header") else t, m) for t, m in src[topic]]
        out = _decoded(run.path, topic)
        assert len(out) == len(expected) > 0
        assert [t for t, _ in out] == [t for t, _ in expected]
        for (_, a), (_, b) in zip(out, expected):
            _assert_same(a, b, topic)
        assert [t for t, _ in read_extra(run, topic)] == [t for t, _ in expected]  # nistbench's own read-back
    config = json.loads(run.attachments["source_config.json"])
    assert config["extras"] == run.extra_topics and "4 topic(s) copied as extra channels" in run.info.notes
    if kind == "ros1":
        output = _rerun_check(run.path)
        assert all(topic in output for topic in UNKNOWN)
    # the suggested map copies them too, and says so
    result = _import(bag, "--suggest-map")
    (line,) = [x for x in result.stdout.splitlines() if x.startswith("extras:")]
    assert yaml.safe_load(line) == {"extras": "all"} and ": /contact_point, /gripper/state, /gripper/width" in line


def test_a_tf_lookup_puts_the_sensor_and_the_camera_on_the_runs_end_effector(tmp_path):
    """The pose is world -> tool0 through the bag's tree: the run's /tf is that pose (world -> end_effector),
    and its /tf_static the bag's fixed tool0 -> ft_sensor and -> camera_optical, now from end_effector."""
    bag = write_bag(tmp_path / "b-mcap", "mcap", BagSpec(duration_s=0.3))
    result = _import(bag, "--map", _write_map(tmp_path / "m.yaml", MAP), "--out", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    run = read_run(tmp_path / "ds" / "runs" / "b-mcap.mcap")
    static = run.transforms("tf_static").set_index("child")
    assert sorted(static.index) == ["camera_optical", "ft_sensor"] and set(static.parent) == {"end_effector"}
    for child in static.index:
        parent, translation, quat = STATIC[child]
        assert parent == "tool0"
        assert np.allclose(static.loc[child, ["x_m", "y_m", "z_m"]].astype(float), translation, atol=1e-12)
        assert np.allclose(static.loc[child, ["qx", "qy", "qz", "qw"]].astype(float), quat, atol=1e-12)
    tf = run.transforms("tf")
    cols = ["x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"]
    assert set(tf.parent) == {"world"} and set(tf.child) == {"end_effector"}
    assert np.array_equal(tf[cols].to_numpy(), run.pose[cols].to_numpy())
    assert "/tf_static from the bag's TF: end_effector -> camera_optical, end_effector -> ft_sensor" in run.info.notes


def test_tf_joins_the_runs_tree_when_the_pose_is_a_topic(tmp_path):
    """No TF lookup reads the bag's tree: its /tf messages join the run's /tf (beside the pose's board ->
    end_effector) unchanged, and its /tf_static edges are the run's /tf_static, once at the run's start."""
    bag = write_bag(tmp_path / "p.bag", "ros1", BagSpec(duration_s=0.3, pose_topic=True, joint_states=False))
    m = {k: v for k, v in MAP.items() if k != "joint_states"} | {"pose": "/ee_pose"}
    result = _import(bag, "--map", _write_map(tmp_path / "m.yaml", m), "--out", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    run = read_run(tmp_path / "ds" / "runs" / "p.mcap")
    assert run.extra_topics == {}
    src = rosbags_messages(bag)
    out = [(t, d) for t, d in _decoded(run.path, "/tf") if d.transforms[0].child_frame_id != "end_effector"]
    assert [t for t, _ in out] == [t for t, _ in src["/tf"]]  # a TFMessage has no header: the log times
    for (_, a), (_, b) in zip(out, src["/tf"]):
        _assert_same(a, b, "/tf")
    ours = run.transforms("tf")
    assert len(ours[ours.child == "end_effector"]) == len(run.pose)
    ((t0, static),) = _decoded(run.path, "/tf_static")
    assert t0 == run.info.start_time_ns
    expected = {x.child_frame_id: x for _, msg in src["/tf_static"] for x in msg.transforms}
    assert sorted(x.child_frame_id for x in static.transforms) == sorted(expected)
    for x in static.transforms:
        y = expected[x.child_frame_id]
        assert x.header.frame_id == y.header.frame_id
        _assert_same(x.transform, y.transform, x.child_frame_id)


def test_extras_none_a_list_and_a_topic_not_in_the_bag(tmp_path):
    bag = write_bag(tmp_path / "b-mcap", "mcap", BagSpec(duration_s=0.3, unknown_topics=True))
    m = {k: v for k, v in MAP.items() if k != "joint_states"}
    for extras, expected in (("none", {}), (["/gripper/width"], {"/gripper/width": "std_msgs/msg/Float64"})):
        out = tmp_path / f"ds-{len(expected)}"
        result = _import(bag, "--map", _write_map(tmp_path / "m.yaml", {**m, "extras": extras}), "--out", out)
        assert result.exit_code == 0, result.output
        assert read_run(out / "runs" / "b-mcap.mcap").extra_topics == expected
    (line,) = _refused(tmp_path, bag, {**m, "extras": ["/gripper/width", "/gripper/force"]})
    assert "extras: topic /gripper/force is not in the bag (its topics: /camera/camera_info " in line
    assert "/gripper/width (std_msgs/msg/Float64)" in line
    (line,) = _refused(tmp_path, bag, {**m, "extras": ["/ft_sensor/wrench"]})
    assert "extras: topic /ft_sensor/wrench is read by the map" in line
    (line,) = _refused(tmp_path, bag, {**m, "extras": "some"})
    assert "extras: all (every topic the map does not read), none, or a list of topics" in line
    assert not (tmp_path / "out").exists()


# --- runs cut from a bag ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["mcap", "ros1"])
def test_a_bag_cut_in_two_by_time(work, tmp_path, kind):
    """`runs: {by: time}`: each range one run of exactly the source's samples inside it (seconds from the bag's
    start, start inclusive, end exclusive); the TF lookup and the derived twist are the whole bag's;
    outcomes by run id; import.json records each run's span."""
    root, bags = work
    ranges = [[0.25, 0.9], [1.0, 1.75]]
    m = {**MAP, "runs": {"by": "time", "ranges": ranges}, "outcome": {f"b-{kind}-001": "success"}}
    result = _import(bags[kind], "--map", _write_map(tmp_path / "m.yaml", m), "--out", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    assert "imported 2 run(s)" in result.stdout
    src = rosbags_messages(bags[kind])
    assert min(t for messages in src.values() for t, _ in messages) == T0_NS  # the bag's start
    whole = read_run(root / "ds" / "runs" / f"b-{kind}.mcap")
    record = json.loads((tmp_path / "ds" / "import.json").read_text())["runs"]
    assert sorted(record) == [f"b-{kind}-000", f"b-{kind}-001"]
    for i, (a, b) in enumerate(ranges):
        run_id = f"b-{kind}-{i:03d}"
        lo, hi = T0_NS + round(a * 1e9), T0_NS + round(b * 1e9)
        run = read_run(tmp_path / "ds" / "runs" / f"{run_id}.mcap")
        wrench = [msg for _, msg in src["/ft_sensor/wrench"] if lo <= stamp_ns(msg) < hi]
        assert run.wrench["t_ns"].tolist() == [stamp_ns(msg) for msg in wrench]
        np.testing.assert_array_equal(run.wrench[["fx_n", "tz_nm"]].to_numpy(),
                                      [[msg.wrench.force.x, msg.wrench.torque.z] for msg in wrench])
        images = [msg for _, msg in src["/camera/image/compressed"] if lo <= stamp_ns(msg) < hi]
        assert [bytes(d) for d in run.images["data"]] == [msg.data.tobytes() for msg in images]
        joints = [stamp_ns(msg) for _, msg in src["/joint_states"] if lo <= stamp_ns(msg) < hi]
        assert [t for t, _ in read_extra(run, "/joint_states")] == joints
        changes = [(t, n) for t, n in zip(whole.primitive["t_ns"], whole.primitive["name"]) if lo <= t < hi]
        assert list(zip(run.primitive["t_ns"], run.primitive["name"])) == changes
        for stream in ("pose", "twist"):
            part = whole.streams[stream][whole.streams[stream]["t_ns"].between(lo, hi - 1)]
            pd.testing.assert_frame_equal(run.streams[stream].reset_index(drop=True), part.reset_index(drop=True))
        assert record[run_id]["span"] == {"start_ns": lo, "end_ns": hi, "start_s": a, "end_s": b, "index": i,
                                          "runs": 2}
        assert run.info.outcome == ("success" if i == 1 else "unknown") and run.info.task == "round-12mm"
        assert f"run {i + 1} of 2 cut from the bag: {a:.3f} to {b:.3f} s" in run.info.notes
    result = _import(bags[kind], "--map", tmp_path / "m.yaml", "--out", tmp_path / "ds")
    assert result.exit_code == 0 and "kept 2" in result.stdout, result.output


@pytest.mark.parametrize("on, off", [("start", "stop"), (True, False)])
def test_runs_by_a_marker_topic(tmp_path, on, off):
    """`runs: {by: topic}`: a String start/stop or Bool true/false topic read as a level: a run from a start to the
    next stop (repeats change nothing), the last one open to the bag's end; the marker topic is not copied."""
    markers = ((0.1, on), (0.3, on), (0.8, off), (0.9, off), (1.2, on))
    bag = write_bag(tmp_path / "k-mcap", "mcap", BagSpec(duration_s=1.5, markers=markers))
    m = {**MAP, "runs": {"by": "topic", "topic": "/task/active"}}
    result = _import(bag, "--map", _write_map(tmp_path / "m.yaml", m), "--out", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    src = rosbags_messages(bag)
    marks = [t for t, _ in src["/task/active"]]  # a String / Bool has no header: its log time
    for run_id, (lo, hi) in (("k-mcap-000", (marks[0], marks[2])), ("k-mcap-001", (marks[4], 2**63))):
        run = read_run(tmp_path / "ds" / "runs" / f"{run_id}.mcap")
        assert run.wrench["t_ns"].tolist() == [stamp_ns(msg) for _, msg in src["/ft_sensor/wrench"]
                                               if lo <= stamp_ns(msg) < hi]
        assert run.extra_topics == {"/joint_states": "sensor_msgs/msg/JointState"}
    assert sorted(p.name for p in (tmp_path / "ds" / "runs").iterdir()) == ["k-mcap-000.mcap", "k-mcap-001.mcap"]


def test_bad_runs_are_one_line_each(work, tmp_path):
    _, bags = work
    bag = bags["mcap"]

    def runs(value) -> str:
        (line,) = _refused(tmp_path, bag, {**MAP, "runs": value})
        return line

    line = runs({"by": "time", "ranges": [[0, 1], [5, 6]]})
    assert "runs.ranges[1]: [5, 6] s is outside the bag, whose samples end at 1.990 s" in line
    assert "runs.ranges: [0, 1] and [0.5, 1.5] overlap" in runs({"by": "time", "ranges": [[0, 1], [0.5, 1.5]]})
    assert "runs.ranges[0]: start 1 s is not before its end 1 s" in runs({"by": "time", "ranges": [[1, 1]]})
    assert "runs.ranges[0]: [-1, 1] starts before the bag" in runs({"by": "time", "ranges": [[-1, 1]]})
    line = runs({"by": "time", "ranges": [[0, 0.002]]})
    assert "run b-mcap-000 (0.000 to 0.002 s of the bag): twist: no samples in its span" in line  # derived: from 10 ms
    assert "runs: topic /task/active is not in the bag" in runs({"by": "topic", "topic": "/task/active"})
    assert "runs: {by: time, ranges:" in runs({"by": "phase"})
    marked = write_bag(tmp_path / "b-mcap", "mcap", BagSpec(duration_s=0.3, markers=((0.1, "go"),)))
    (line,) = _refused(tmp_path, marked, {**MAP, "runs": {"by": "topic", "topic": "/task/active"}})
    assert "runs: topic /task/active message 0" in line and "is 'go'; a run marker is 'start' or 'stop'" in line
    assert not (tmp_path / "out").exists()


# --- bad input: one line each, nothing written -----------------------------------------------------------------


def _refused(tmp_path, bag, data: dict, out: Path | None = None) -> list[str]:
    out = out or tmp_path / "out"
    result = _import(bag, "--map", _write_map(tmp_path / "bad.yaml", data), "--out", out)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert all(line.startswith("error: ") for line in lines), lines
    runs = out / "runs"
    assert not runs.exists() or not [p for p in runs.iterdir() if p.name.startswith("b-mcap")], "half-written"
    return lines


def test_bad_maps_and_bags_are_one_line_each(work, tmp_path):
    _, bags = work
    bag = bags["mcap"]
    (line,) = _refused(tmp_path, bag, {**MAP, "wrench": "/force"})
    assert "wrench: topic /force is not in the bag" in line and "/ft_sensor/wrench (geometry_msgs/msg/WrenchStamped)" in line
    (line,) = _refused(tmp_path, bag, {**MAP, "wrench": "/camera/camera_info"})
    assert "is sensor_msgs/msg/CameraInfo; wrench reads geometry_msgs/msg/WrenchStamped or" in line
    (line,) = _refused(tmp_path, bag, {**MAP, "pose": {"tf": {"parent": "world", "child": "gripper"}}})
    assert "'gripper' is not in /tf or /tf_static" in line and "tool0" in line
    lines = _refused(tmp_path, bag, {k: v for k, v in MAP.items() if k not in ("twist", "primitive")} |
                     {"colour": 1, "time": "wall"})
    assert len(lines) == 4 and any("twist: missing" in x for x in lines) and any("primitive: missing" in x
                                                                                 for x in lines)
    assert not (tmp_path / "out").exists()


def test_tf_without_a_path_names_both_frames_and_the_roots(tmp_path):
    bag = write_bag(tmp_path / "b-mcap", "mcap", BagSpec(duration_s=0.3, second_tree=True))
    (line,) = _refused(tmp_path, bag, {**MAP, "pose": {"tf": {"parent": "marker", "child": "tool0"}}})
    assert "no TF path from 'marker' to 'tool0'" in line and "roots: odom, world" in line


def test_nan_sample_is_refused_before_anything_is_written(tmp_path):
    bag = write_bag(tmp_path / "b-mcap", "mcap", BagSpec(duration_s=0.3, nan_at=7))
    (line,) = _refused(tmp_path, bag, MAP)
    assert "wrench: topic /ft_sensor/wrench message 7" in line and "NaN" in line
    assert not (tmp_path / "out").exists()


def test_folder_of_another_dataset_is_refused(work, tmp_path):
    root, bags = work
    sim = tmp_path / "sim"
    (sim / "runs").mkdir(parents=True)
    (sim / "definition.yaml").write_text("name: nist-sim-v1\n")
    (line,) = _refused(tmp_path, bags["mcap"], MAP, out=sim)
    assert "simulated dataset" in line
    other = tmp_path / "other"
    (other / "runs").mkdir(parents=True)
    shutil.copy(root / "ds" / "runs" / "b-ros1.mcap", other / "runs" / "x.mcap")
    (line,) = _refused(tmp_path, bags["mcap"], MAP, out=other)
    assert "nistbench import did not write (x)" in line
    assert sorted(p.name for p in (other / "runs").iterdir()) == ["x.mcap"]


def test_log_times_tf_times_unstamped_wrench_and_renamed_primitives(tmp_path):
    spec = BagSpec(duration_s=0.5, unstamped_wrench=True, joint_states=False,
                   primitive_names=("approach", "touch", "spiral", "push"))
    bag = write_bag(tmp_path / "b-mcap", "mcap", spec)
    m = {**MAP, "time": "log", "wrench": {"topic": "/ft_sensor/wrench", "frame": "ati_mini45"},
         "pose": {"tf": {"parent": "world", "child": "ft_sensor"}, "at": "tf"},
         "primitive": {"topic": "/controller/phase", "names": {"approach": "Prepare", "touch": "MakeContact",
                                                                "spiral": "Search", "push": "Insert"}}}
    m.pop("joint_states")
    result = _import(bag, "--map", _write_map(tmp_path / "m.yaml", m), "--out", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    run = read_run(tmp_path / "ds" / "runs" / "b-mcap.mcap")
    src = rosbags_messages(bag)
    assert run.wrench["t_ns"].tolist() == [t for t, _ in src["/ft_sensor/wrench"]]  # the bag's log times
    assert set(run.wrench["frame_id"]) == {"ati_mini45"}
    np.testing.assert_array_equal(run.wrench["fz_n"].to_numpy(), [w.force.z for _, w in src["/ft_sensor/wrench"]])
    # at the times of the moving transform (log times here), through the static tool0 -> ft_sensor edge
    tf = src["/tf"]
    assert run.pose["t_ns"].tolist() == [t for t, _ in tf]
    _, p_wb, q_wb = STATIC["base_link"]
    _, p_ts, q_ts = STATIC["ft_sensor"]
    for row, (_, msg) in zip(run.pose.itertuples(), tf):  # at a knot: the message's transform itself
        tr = msg.transforms[0].transform
        p_bt = [tr.translation.x, tr.translation.y, tr.translation.z]
        q_bt = [tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w]
        p = np.asarray(p_wb) + qrot(q_wb, np.asarray(p_bt) + qrot(q_bt, p_ts))
        q = qmul(qmul(q_wb, q_bt), q_ts)
        np.testing.assert_allclose([row.x_m, row.y_m, row.z_m], p, atol=1e-12)
        got = np.array([row.qx, row.qy, row.qz, row.qw])
        assert min(np.abs(got - q).max(), np.abs(got + q).max()) < 1e-9
    assert list(run.primitive["name"]) == list(PRIMITIVES)
    assert runner.invoke(app, ["doctor", str(run.path)]).exit_code == 0


def test_primitive_names_outside_the_domain_are_refused(tmp_path):
    bag = write_bag(tmp_path / "b-mcap", "mcap", BagSpec(duration_s=0.3, primitive_names=("approach", "Search")))
    (line,) = _refused(tmp_path, bag, MAP)
    assert "primitive: topic /controller/phase holds 'approach', not actions of domain" in line
    assert "primitive.names" in line


def test_an_image_refused_while_writing_leaves_nothing(tmp_path):
    bag = write_bag(tmp_path / "b-mcap", "mcap", BagSpec(duration_s=0.3, camera_info_size=(32, 24)))
    (line,) = _refused(tmp_path, bag, MAP)
    assert "image: topic /camera/image/compressed message 0" in line and "64x48 pixels, its camera_info 32x24" in line
    assert not (tmp_path / "out").exists()


def test_map_round_trips_and_lists_every_mistake():
    from nistbench.io.bagmap import BagMap, MapError

    m = BagMap.from_dict({"wrench": "/w", "pose": {"tf": {"parent": "board", "child": "tool0"}, "at": "tf"},
                          "twist": {"topic": "/t", "frame": "board"}, "image": {"topic": "/i", "jpeg_quality": 80},
                          "joint_states": "/j", "primitive": {"topic": "/p", "names": {"a": "Prepare"}},
                          "outcome": {"r": "success"}, "task": "usb", "time": "log", "extras": ["/a", "/b"],
                          "runs": {"by": "time", "ranges": [[0, 1.5], [2, 3]]}})
    assert BagMap.from_dict(m.to_dict()) == m
    m = BagMap.from_dict({**m.to_dict(), "extras": "none", "runs": {"by": "topic", "topic": "/task/active"}})
    assert BagMap.from_dict(m.to_dict()) == m and m.extras == "none" and m.runs.topic == "/task/active"
    with pytest.raises(MapError) as caught:
        BagMap.from_dict({"wrench": 3, "pose": {"tf": {"parent": "a"}}, "twist": "derive", "image": "camera",
                          "primitive": "none", "outcome": "won", "version": 2, "jpeg": 1})
    problems = caught.value.problems
    assert len(problems) == 6, problems
    for expected in ("unknown key 'jpeg'", "version:", "wrench: a topic name or a mapping", "pose.tf:",
                     "image.topic:", "outcome:"):
        assert any(expected in p for p in problems), (expected, problems)


@pytest.mark.parametrize("kind", KINDS)
def test_a_truncated_bag_is_one_line(work, tmp_path, kind):
    """A bag cut short loses what rosbags opens it by (the MCAP summary and footer, the ROS 1 index, SQLite's pages
    of the messages table): every kind is refused when it opens, with nothing written (a bag whose reader fails
    part-way imports its intact part: test_a_bag_damaged_part_way_imports_its_intact_part)."""
    _, bags = work
    source = bags[kind]
    bag = tmp_path / source.name
    if source.is_dir():
        shutil.copytree(source, bag)
        data = next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    else:
        shutil.copy(source, bag)
        data = bag
    with open(data, "r+b") as f:
        f.truncate(data.stat().st_size // 2)
    (line,) = _refused(tmp_path, bag, MAP)
    assert f"{bag}: rosbags cannot open the bag" in line
    assert not (tmp_path / "out").exists()


def _damage_mcap_chunk(bag: Path, k: int) -> int:
    """Give chunk ``k`` of the bag's MCAP file a wrong checksum (rosbags' writer leaves 0, none; a reader checks any
    other value); returns the chunk's first log time."""
    from mcap.reader import make_reader

    data = next(bag.glob("*.mcap"))
    with open(data, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 2, "the bag should span two chunks"
    with open(data, "r+b") as f:
        f.seek(chunks[k].chunk_start_offset + 1 + 8 + 8 + 8 + 8)  # opcode, length, start, end, uncompressed size
        f.write((1).to_bytes(4, "little"))  # the uncompressed CRC
    return chunks[k].message_start_time


def _damage_ros1_record(bag: Path) -> int:
    """Make the middle message record of a ROS 1 bag an index record (the reader refuses it where its index names
    a message); returns that message's log time."""
    raw = bytearray(bag.read_bytes())
    marks = [m.start() for m in re.finditer(re.escape(b"\x04\x00\x00\x00op=\x02"), raw)]
    i = marks[len(marks) // 2]
    raw[i + 7] = 0x04  # IDXDATA
    j = raw.index(b"time=", i) + 5  # the header's next fields: conn, then time (sec, nsec: uint32 each)
    t_ns = int.from_bytes(raw[j:j + 4], "little") * 10**9 + int.from_bytes(raw[j + 4:j + 8], "little")
    bag.write_bytes(bytes(raw))
    return t_ns


@pytest.mark.parametrize("kind", ["mcap", "ros1"])
def test_a_bag_damaged_part_way_imports_its_intact_part(tmp_path, kind):
    """Where rosbags' reader fails part-way (an MCAP chunk that fails its checksum, a ROS 1 record that is not the
    message its index names), the run holds exactly the source's messages before it, the import says in one line
    what was lost, and so do the run's notes and import.json. (A damaged SQLite3 file is refused when it opens.)"""
    spec = BagSpec(duration_s=3.0, raw_images="rgb8", width=160, height=120)  # over rosbags' 1 MiB MCAP chunks
    source = write_bag(tmp_path / _bag_name(kind, "src"), kind, spec)
    src = rosbags_messages(source)
    total = sum(len(v) for v in src.values())
    bag = tmp_path / _bag_name(kind)
    if kind == "mcap":
        shutil.copytree(source, bag)
        cut_ns = _damage_mcap_chunk(bag, 1)
    else:
        shutil.copy(source, bag)
        cut_ns = _damage_ros1_record(bag)
    m = {**MAP, "image": "/camera/image_raw"}
    result = _import(bag, "--map", _write_map(tmp_path / "m.yaml", m), "--out", tmp_path / "ds")
    assert result.exit_code == 0, result.output
    intact = sum(t < cut_ns for v in src.values() for t, _ in v)
    assert 0 < intact < total
    (warning,) = [line for line in result.stdout.splitlines() if line.startswith("warning:")]
    assert f"{bag}: the bag cannot be read after" in warning
    assert f"{total - intact} of its {total} messages after that are unreadable" in warning
    run = read_run(tmp_path / "ds" / "runs" / f"b-{kind}.mcap")
    wrench = [m_ for t, m_ in src["/ft_sensor/wrench"] if t < cut_ns]
    assert run.wrench["t_ns"].tolist() == [stamp_ns(m_) for m_ in wrench]
    np.testing.assert_array_equal(run.wrench["fx_n"].to_numpy(), [m_.wrench.force.x for m_ in wrench])
    assert run.images["t_ns"].tolist() == [stamp_ns(m_) for t, m_ in src["/camera/image_raw"] if t < cut_ns]
    joints = [stamp_ns(m_) for t, m_ in src["/joint_states"] if t < cut_ns]
    assert [t for t, _ in read_extra(run, "/joint_states")] == joints
    line = warning.split(": ", 2)[2]
    assert line in run.info.notes
    assert json.loads((tmp_path / "ds" / "import.json").read_text())["runs"][f"b-{kind}"]["damage"] == line
    assert runner.invoke(app, ["doctor", str(run.path)]).exit_code == 0


def test_a_bag_damaged_before_its_first_message_is_one_line(tmp_path):
    source = write_bag(tmp_path / "src-mcap", "mcap", BagSpec(duration_s=3.0, raw_images="rgb8", width=160,
                                                              height=120))
    bag = tmp_path / "b-mcap"
    shutil.copytree(source, bag)
    _damage_mcap_chunk(bag, 0)
    (line,) = _refused(tmp_path, bag, {**MAP, "image": "/camera/image_raw"})
    assert f"{bag}: rosbags cannot read the bag's messages: Chunk checksum mismatch." in line
    assert not (tmp_path / "out").exists()


def test_info_and_doctor_name_the_import_for_a_foreign_bag(work):
    """A ROS bag is not a nistbench run: info and doctor say so in one line, with its topics and the import
    command; the imported runs themselves still pass."""
    root, bags = work
    mcap_file = next(bags["mcap"].glob("*.mcap"))
    cases = [("info", bags[k]) for k in KINDS] + [("doctor", bags["ros1"]), ("doctor", mcap_file),
                                                  ("info", mcap_file)]
    for command, path in cases:
        result = runner.invoke(app, [command, str(path)])
        assert result.exit_code == 2, (command, path, result.output)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "not a nistbench run but a " in lines[0], (command, path, lines)
        assert "7 topic(s): /ft_sensor/wrench (geometry_msgs/msg/WrenchStamped)" in lines[0]
        assert f"nistbench import {path} --suggest-map" in lines[0]
    run = next((root / "ds" / "runs").glob("*.mcap"))
    assert runner.invoke(app, ["info", str(run)]).exit_code == 0
    assert runner.invoke(app, ["doctor", str(run)]).exit_code == 0
