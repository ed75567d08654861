"""Format v1.1 as ROS 2 tooling sees it: the TF tree, the channels' type hashes and the ``rosbag2`` record.

References: ROS 2's published type description hashes (REP 2011) of three standard types, as ROS 2 Jazzy and
later generate them; rosbags' own type store for the other standard types; MuJoCo's kinematics of the scene for
where the simulated camera and force/torque sensor are; rosbags' rosbag2 reader for the record.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from scipy.spatial.transform import Rotation

from nistbench.recording import Recorder, RunInfo, Transform, read_run
from nistbench.recording.doctor import recover
from nistbench.recording.rosbag2 import METADATA_KEY, METADATA_NAME
from nistbench.recording.schema import CHANNELS, EE_FRAME, type_hash
from nistbench.sim.scene import mounted_frames
from nistbench.tasks import task

# ROS 2's generated hashes (rosidl, Jazzy and later), as published in ROS 2 client libraries' type tables
PUBLISHED = {
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "sensor_msgs/msg/CameraInfo": "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
}


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    """One quick simulated usb run (format v1.1, written by `nistbench record`'s code path)."""
    from nistbench.sim.dataset import DatasetDefinition, quick, record_dataset

    out = tmp_path_factory.mktemp("v11") / "d"
    record_dataset(out, quick(DatasetDefinition()).replace(tasks=("usb",), runs_per_task=1), jobs=1)
    (path,) = sorted((out / "runs").glob("*.mcap"))
    return path


def _summary(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, records


def test_every_channel_carries_ros2s_type_hash(sim_run):
    from rosbags.typesys import Stores, get_typestore

    ros = get_typestore(Stores.LATEST)
    summary, _ = _summary(sim_run)
    schemas = {s.id: s.name for s in summary.schemas.values()}
    hashes = {schemas[c.schema_id]: c.metadata["topic_type_hash"] for c in summary.channels.values()}
    assert set(hashes) == {c.schema for c in CHANNELS if not c.closed_loop}
    for name, value in hashes.items():
        if name in PUBLISHED:
            assert value == PUBLISHED[name], name
        elif not name.startswith("nistbench_msgs/"):  # the standard types: our .msg copies hash as ROS 2's
            assert value == ros.hash_rihs01(name), name
        else:
            assert value.startswith("RIHS01_") and len(value) == 7 + 64 and value == type_hash(name)


def test_the_rosbag2_record_opens_with_rosbags_rosbag2_reader(sim_run, tmp_path):
    """The record, written out as the bag's metadata.yaml beside the file, is a bag rosbags reads: its topics,
    types, hashes, counts and time range are the file's."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ros = get_typestore(Stores.LATEST)
    summary, records = _summary(sim_run)
    info = yaml.safe_load(records[METADATA_NAME][METADATA_KEY])
    assert info["relative_file_paths"] == [sim_run.name] and info["storage_identifier"] == "mcap"
    bag = tmp_path / "bag"
    bag.mkdir()
    shutil.copy(sim_run, bag / sim_run.name)
    (bag / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}))
    stats = summary.statistics
    counts = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
    with Reader(bag) as reader:
        assert reader.message_count == stats.message_count == sum(counts.values())
        assert reader.start_time == stats.message_start_time and reader.end_time == stats.message_end_time + 1
        by_topic = {c.topic: c for c in reader.connections}
        assert set(by_topic) == {c.topic for c in summary.channels.values()}
        for topic, c in by_topic.items():
            assert c.msgcount == counts.get(topic, 0), topic
            assert c.digest == type_hash(c.msgtype)
        tf = [ros.deserialize_cdr(raw, "tf2_msgs/msg/TFMessage")
              for conn, _, raw in reader.messages(connections=[by_topic["/tf"]])]
    run = read_run(sim_run)
    assert len(tf) == len(run.pose)
    last = tf[-1].transforms[0]
    assert (last.header.frame_id, last.child_frame_id) == ("board", EE_FRAME)
    assert last.transform.translation.x == run.pose["x_m"].iloc[-1]


def test_the_tf_tree_places_the_sensor_and_the_camera_where_mujoco_has_them(sim_run):
    """/tf_static's end_effector -> ft_sensor and -> wrist_camera_optical, against MuJoCo's own poses of the
    scene's ``ft`` site and ``wrist`` camera (the optical frame is the MuJoCo camera's with y and z turned
    over), at a configuration away from zero; /tf is the pose stream, sample by sample."""
    from nistbench.sim.plant import Plant

    spec = task("usb")
    plant = Plant(spec, image_px=32)
    mj, m, d = plant.mujoco, plant.model, plant.data
    d.qpos[:6] = (0.01, -0.02, 0.03, 0.2, -0.1, 0.3)
    mj.mj_forward(m, d)
    ee_rot = d.xmat[plant.ee].reshape(3, 3)
    ee_pos = d.xpos[plant.ee]

    run = read_run(sim_run)
    static = run.transforms("tf_static").set_index("child")
    assert set(static.index) == {"ft_sensor", "wrist_camera_optical"} and set(static.parent) == {EE_FRAME}
    for child, (translation, quat) in mounted_frames(spec).items():
        row = static.loc[child]
        assert np.allclose(row[["x_m", "y_m", "z_m"]].astype(float), translation, atol=0)
        assert np.allclose(row[["qx", "qy", "qz", "qw"]].astype(float), quat, atol=0)
    site = mj.mj_name2id(m, mj.mjtObj.mjOBJ_SITE, "ft")

    def placed(child):
        row = static.loc[child]
        rot = Rotation.from_quat(row[["qx", "qy", "qz", "qw"]].astype(float).to_numpy()).as_matrix()
        return ee_pos + ee_rot @ row[["x_m", "y_m", "z_m"]].astype(float).to_numpy(), ee_rot @ rot

    pos, rot = placed("ft_sensor")
    assert np.allclose(pos, d.site_xpos[site], atol=1e-12)
    assert np.allclose(rot, d.site_xmat[site].reshape(3, 3), atol=1e-9)
    pos, rot = placed("wrist_camera_optical")
    camera = d.cam_xmat[plant.camera].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    assert np.allclose(pos, d.cam_xpos[plant.camera], atol=1e-12)
    assert np.allclose(rot, camera, atol=1e-4)  # the scene's camera axes are given to 4 decimals

    tf = run.transforms("tf")
    assert len(tf) == len(run.pose) and set(tf.parent) == {"board"} and set(tf.child) == {EE_FRAME}
    cols = ["x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"]
    assert np.array_equal(tf[cols].to_numpy(), run.pose[cols].to_numpy())
    assert np.array_equal(tf["t_ns"].to_numpy(), run.pose["t_ns"].to_numpy())


def test_a_run_keeps_the_outcome_it_was_created_with_and_says_incomplete_until_closed(tmp_path):
    t0 = 1_767_225_600_000_000_000
    path = tmp_path / "r.mcap"
    rec = Recorder(path, run=RunInfo(run_id="r", task="usb", source="robot", outcome="failure", start_time_ns=t0,
                                     notes="dropped"), clock="stamp")
    rec.wrench(t0, (0, 0, 1), (0, 0, 0))
    rec.close()
    _, records = _summary(path)
    run = read_run(path)
    assert run.info.outcome == "failure" and run.info.notes == "dropped" and run.info.format_version == "1.1"
    with open(path, "rb") as f:
        firsts = [m.metadata["outcome"] for m in make_reader(f).iter_metadata() if m.name == "run"]
    assert firsts == ["incomplete", "failure"]  # a file never closed says it was not finished


@pytest.mark.parametrize("transform, message", [
    (Transform("end_effector", "end_effector", (0, 0, 0), (0, 0, 0, 1)), "two different"),
    (Transform("end_effector", "cam", (0, 0, float("nan")), (0, 0, 0, 1)), "finite"),
    (Transform("end_effector", "cam", (0, 0, 0), (0, 0, 0, 2)), "unit quaternion"),
])
def test_a_bad_static_transform_is_refused_before_a_file_is_written(tmp_path, transform, message):
    from nistbench.errors import RecorderError

    with pytest.raises(RecorderError, match=message):
        Recorder(tmp_path / "r.mcap", run=RunInfo(run_id="r", task="usb", source="robot"),
                 static_transforms=[transform])
    assert list(tmp_path.iterdir()) == []


def test_recovery_writes_a_fresh_rosbag2_record_of_what_it_kept(sim_run, tmp_path):
    """A file cut in the middle of its data: the recovered file's record counts the messages it holds."""
    data = sim_run.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    out = recover(cut, tmp_path / "rec.mcap")
    summary, records = _summary(out.target)
    info = yaml.safe_load(records[METADATA_NAME][METADATA_KEY])
    kept = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    assert info["message_count"] == sum(kept.values()) < yaml.safe_load(
        _summary(sim_run)[1][METADATA_NAME][METADATA_KEY])["message_count"]
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]
            if t["message_count"]} == {k: v for k, v in kept.items() if v}
    assert info["relative_file_paths"] == ["rec.mcap"]
    assert read_run(out.target).info.format_version == "1.1"
