"""The hand-written CDR codecs agree with mcap-ros2-support in both directions."""

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from nistbench.recording import cdr
from nistbench.recording.schema import CHANNELS, message_definition

T = 1_700_000_123_456_789_012


def ros2_decode(type_name, data):
    return generate_dynamic(type_name, message_definition(type_name))[type_name](data)


def ros2_encode(type_name, msg):
    return serialize_dynamic(type_name, message_definition(type_name))[type_name](msg)


@pytest.mark.parametrize("frame_id", ["", "a", "board", "ft_sensor", "wrist_camera_optical"])
def test_pose_matches_ros2(frame_id):
    values = (0.1, -0.2, 0.3, 0.0, 0.7071, 0.0, 0.7071)
    data = cdr.encode_stamped(T, frame_id, values)
    msg = ros2_decode("geometry_msgs/msg/PoseStamped", data)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(T, 10**9)
    assert msg.header.frame_id == frame_id
    p, q = msg.pose.position, msg.pose.orientation
    assert (p.x, p.y, p.z, q.x, q.y, q.z, q.w) == values
    back = ros2_encode("geometry_msgs/msg/PoseStamped", {
        "header": {"stamp": {"sec": msg.header.stamp.sec, "nanosec": msg.header.stamp.nanosec},
                   "frame_id": frame_id},
        "pose": {"position": {"x": p.x, "y": p.y, "z": p.z}, "orientation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w}}})
    assert back == data


def test_wrench_and_twist_match_ros2():
    data = cdr.encode_stamped(T, "ft_sensor", (1, 2, 3, 4, 5, 6))
    msg = ros2_decode("geometry_msgs/msg/WrenchStamped", data)
    assert (msg.wrench.force.z, msg.wrench.torque.x) == (3, 4)
    assert cdr.decode_stamped(data, 6) == (T, "ft_sensor", 1, 2, 3, 4, 5, 6)
    msg = ros2_decode("geometry_msgs/msg/TwistStamped", cdr.encode_stamped(T, "board", (1, 2, 3, 4, 5, 6)))
    assert (msg.twist.linear.y, msg.twist.angular.z) == (2, 6)


def test_compressed_image_matches_ros2():
    payload = bytes(range(256)) * 3
    data = cdr.encode_compressed_image(T, "cam", "jpeg", payload)
    msg = ros2_decode("sensor_msgs/msg/CompressedImage", data)
    assert msg.format == "jpeg" and bytes(msg.data) == payload
    assert cdr.decode_compressed_image(data) == (T, "cam", "jpeg", payload)


def test_camera_info_matches_ros2():
    k = [100.0, 0, 64, 0, 100, 64, 0, 0, 1]
    p = [100.0, 0, 64, 0, 0, 100, 64, 0, 0, 0, 1, 0]
    r = [1.0, 0, 0, 0, 1, 0, 0, 0, 1]
    data = cdr.encode_camera_info(T, "cam", height=96, width=128, distortion_model="plumb_bob",
                                  d=[0.1, 0.01, 0, 0, 0], k=k, r=r, p=p, roi=(1, 2, 3, 4, True))
    msg = ros2_decode("sensor_msgs/msg/CameraInfo", data)
    assert (msg.height, msg.width, msg.distortion_model) == (96, 128, "plumb_bob")
    assert list(msg.k) == k and list(msg.p) == p and list(msg.d) == [0.1, 0.01, 0, 0, 0]
    assert (msg.roi.x_offset, msg.roi.width, msg.roi.do_rectify) == (1, 4, True)
    decoded = cdr.decode_camera_info(data)
    assert decoded[2:5] == (96, 128, "plumb_bob") and decoded[-1] == (1, 2, 3, 4, True)


def test_primitive_and_state_match_ros2():
    data = cdr.encode_primitive(T, "board", "Search", 3, {"amplitude_m": 0.002, "frequency_hz": 0.3})
    msg = ros2_decode("nistbench_msgs/msg/Primitive", data)
    assert (msg.name, msg.index, list(msg.param_names)) == ("Search", 3, ["amplitude_m", "frequency_hz"])
    assert list(msg.param_values) == [0.002, 0.3]
    assert cdr.decode_primitive(data)[2:] == ("Search", 3, {"amplitude_m": 0.002, "frequency_hz": 0.3})

    preds = {"a": True, "b": False, "c": True}
    data = cdr.encode_symbolic_state(T, "board", "ALIGNED", preds, {"depth_m": 0.001})
    msg = ros2_decode("nistbench_msgs/msg/SymbolicState", data)
    assert msg.state == "ALIGNED" and list(msg.predicate_values) == [True, False, True]
    assert list(msg.measure_values) == [0.001]
    # and the other direction: bytes from mcap-ros2-support decode with ours
    ours = ros2_encode("nistbench_msgs/msg/SymbolicState", {
        "header": {"stamp": {"sec": 5, "nanosec": 7}, "frame_id": "x"}, "state": "FREE",
        "predicate_names": ["p"], "predicate_values": [True], "measure_names": [], "measure_values": []})
    assert cdr.decode_symbolic_state(ours) == (5 * 10**9 + 7, "x", "FREE", {"p": True}, {})


def test_every_channel_schema_parses():
    for spec in CHANNELS:
        text = message_definition(spec.schema)
        assert spec.schema in generate_dynamic(spec.schema, text)


def test_short_buffer_is_an_error():
    data = cdr.encode_stamped(T, "board", tuple(np.arange(7.0)))
    with pytest.raises(ValueError):
        cdr.decode_stamped(data[:-3], 7)


def test_belief_and_decision_match_ros2():
    states = ["FREE", "ALIGNED", "FALLEN"]
    data = cdr.encode_belief(T, "board", "Pred", "ALIGNED", states, [0.25, 0.7, 0.05])
    msg = ros2_decode("nistbench_msgs/msg/Belief", data)
    assert (msg.estimator, msg.estimate, list(msg.state_names)) == ("Pred", "ALIGNED", states)
    assert list(msg.probabilities) == [0.25, 0.7, 0.05]
    assert cdr.decode_belief(data)[2:] == ("Pred", "ALIGNED", dict(zip(states, [0.25, 0.7, 0.05])))
    back = ros2_encode("nistbench_msgs/msg/Belief", {
        "header": {"stamp": {"sec": msg.header.stamp.sec, "nanosec": msg.header.stamp.nanosec}, "frame_id": "board"},
        "estimator": "Pred", "estimate": "ALIGNED", "state_names": states, "probabilities": [0.25, 0.7, 0.05]})
    assert back == data

    data = cdr.encode_decision(T, "board", "Search", "Insert", "estimate ALIGNED")
    msg = ros2_decode("nistbench_msgs/msg/Decision", data)
    assert (msg.source, msg.target, msg.reason) == ("Search", "Insert", "estimate ALIGNED")
    assert cdr.decode_decision(data) == (T, "board", "Search", "Insert", "estimate ALIGNED")
    ours = ros2_encode("nistbench_msgs/msg/Decision", {
        "header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": ""}, "source": "", "target": "Prepare",
        "reason": "start"})
    assert cdr.decode_decision(ours) == (10**9 + 2, "", "", "Prepare", "start")


@pytest.mark.parametrize("frames", [[("board", "end_effector")], [("", "a"), ("end_effector", "ft_sensor"),
                                                                  ("end_effector", "wrist_camera_optical")], []])
def test_tf_message_matches_ros2(frames):
    """TFMessage both ways against mcap-ros2-support, and the one-transform fast path against the general one."""
    rows = [(T + k, parent, child, 0.1 * k, -0.2, 0.3, 0.0, 0.6, 0.0, 0.8)
            for k, (parent, child) in enumerate(frames)]
    data = cdr.encode_tf_message(rows)
    msg = ros2_decode("tf2_msgs/msg/TFMessage", data)
    assert [(x.header.stamp.sec * 10**9 + x.header.stamp.nanosec, x.header.frame_id, x.child_frame_id,
             x.transform.translation.x, x.transform.translation.y, x.transform.translation.z,
             x.transform.rotation.x, x.transform.rotation.y, x.transform.rotation.z, x.transform.rotation.w)
            for x in msg.transforms] == rows
    stamp, parent = (rows[0][0], rows[0][1]) if rows else (0, "")
    assert cdr.decode_tf_message(data) == (stamp, parent, tuple(rows))
    back = ros2_encode("tf2_msgs/msg/TFMessage", {"transforms": [
        {"header": {"stamp": {"sec": r[0] // 10**9, "nanosec": r[0] % 10**9}, "frame_id": r[1]},
         "child_frame_id": r[2], "transform": {"translation": dict(zip("xyz", r[3:6])),
                                               "rotation": dict(zip("xyzw", r[6:10]))}} for r in rows]})
    assert back == data
    if len(rows) == 1:
        assert cdr.encode_tf_single(rows[0][0], rows[0][1], rows[0][2], rows[0][3:]) == data
