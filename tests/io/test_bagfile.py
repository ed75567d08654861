"""The import's modules called directly on bags written by rosbags' own writers (rosbag2 MCAP, rosbag2 SQLite3,
ROS 1): a bag's kind, opening it, its topics, the run id its name gives and the line for a bag that is not a
nistbench run (``bagfile``); a message's times (``messages``); an image as JPEG (``images``); the spans of the runs
a map cuts from a bag and each run's samples (``runs``), checked against what rosbags decodes from the source."""

from __future__ import annotations

import dataclasses
import shutil

import cv2
import numpy as np
import pytest

from nistbench.io.bagdata import BagData, BagRun, Span
from nistbench.io.bagfile import bag_kind, bag_topics, foreign_hint, open_bag, run_id_of
from nistbench.io.bagmap import BagError, BagMap
from nistbench.io.images import jpeg_of
from nistbench.io.messages import stamp_ns, time_of
from nistbench.io.reading import read_bag
from nistbench.io.runs import cut_run, read_runs, run_spans
from tests.io.bagfactory import MAP, T0_NS, BagSpec, rosbags_messages, write_bag

KINDS = ("mcap", "sqlite3", "ros1")
KIND_OF = {"mcap": "rosbag2-mcap", "sqlite3": "rosbag2-sqlite3", "ros1": "ros1"}
TOPICS = {
    "/ft_sensor/wrench": "geometry_msgs/msg/WrenchStamped",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/camera/image/compressed": "sensor_msgs/msg/CompressedImage",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/controller/phase": "std_msgs/msg/String",
}


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("bagfile")
    names = {"mcap": "b-mcap", "sqlite3": "b-sqlite3", "ros1": "b ros1.bag"}  # a space: the run id has a '-'
    return {kind: write_bag(root / names[kind], kind, BagSpec(duration_s=1.0)) for kind in KINDS}


def _read(bag, m: dict, domain) -> BagData:
    with open_bag(bag) as reader:
        return read_bag(reader, bag, BagMap.from_dict(m), domain=domain)


# --- a bag on disk ---------------------------------------------------------------------------------------------


def test_bag_kind_from_the_path(bags, tmp_path):
    for kind in KINDS:
        assert bag_kind(bags[kind]) == KIND_OF[kind]
    assert bag_kind(next(bags["mcap"].glob("*.mcap"))) == "rosbag2-mcap"  # a file of a rosbag2 folder
    assert bag_kind(next(bags["sqlite3"].glob("*.db3"))) == "rosbag2-sqlite3"
    assert bag_kind(tmp_path / "later.bag") == "ros1"  # by its suffix alone
    (tmp_path / "notes.txt").write_text("not a bag")
    for path in (tmp_path / "notes.txt", tmp_path, bags["mcap"] / "metadata.yaml"):
        with pytest.raises(BagError, match="not a bag: a ROS 1 .bag file, a rosbag2 folder") as caught:
            bag_kind(path)
        assert caught.value.path == path


@pytest.mark.parametrize("kind", KINDS)
def test_open_bag_gives_every_topic_and_closes(bags, kind):
    with open_bag(bags[kind]) as reader:
        topics = bag_topics(reader)
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert topics == TOPICS
    assert list(topics) == list(TOPICS)  # in the bag's order of connections
    assert counts["/ft_sensor/wrench"] == 100 and counts["/camera/image/compressed"] == 10
    assert not reader.connections  # closed after the block
    if kind == "sqlite3":  # a bare .db3: opened by its folder
        with open_bag(next(bags[kind].glob("*.db3"))) as reader:
            assert bag_topics(reader) == TOPICS


def test_open_bag_refuses_a_missing_or_truncated_bag(bags, tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        with open_bag(tmp_path / "gone.bag"):
            pass
    bag = tmp_path / "cut.bag"
    shutil.copy(bags["ros1"], bag)
    with open(bag, "r+b") as f:
        f.truncate(bag.stat().st_size // 2)
    with pytest.raises(BagError, match="rosbags cannot open the bag") as caught:
        with open_bag(bag):
            pass
    assert caught.value.path == bag


def test_run_id_of_the_bag_name(bags, tmp_path):
    assert run_id_of(bags["mcap"]) == "b-mcap"
    assert run_id_of(bags["ros1"]) == "b-ros1"
    assert run_id_of(next(bags["sqlite3"].glob("*.db3"))) == "b-sqlite3"  # inside a rosbag2 folder: the folder
    assert run_id_of(next(bags["mcap"].glob("*.mcap"))) == "b-mcap"
    assert run_id_of(tmp_path / "x y.mcap") == "x-y"  # a bare MCAP: its own name
    assert run_id_of("a/b/run#1 (left).bag") == "run-1-left"
    assert run_id_of("keep_these.+-.db3") == "keep_these.+"
    with pytest.raises(BagError, match="cannot make a run id of the bag's name"):
        run_id_of("@@@.bag")


@pytest.mark.parametrize("kind", KINDS)
def test_foreign_hint_names_a_bag_and_the_import(bags, kind):
    path = bags[kind]
    hint = foreign_hint(path)
    assert hint.startswith(f"not a nistbench run but a {KIND_OF[kind]} bag with 7 topic(s): "
                           "/ft_sensor/wrench (geometry_msgs/msg/WrenchStamped), /tf_static (")
    assert "/joint_states (sensor_msgs/msg/JointState) and 1 more;" in hint
    assert "/controller/phase" not in hint  # the seventh topic: only counted
    assert hint.endswith(f"`nistbench import {path} --suggest-map` (a topic map to check), then "
                         f"`nistbench import {path} --map MAP.yaml --out DATASET`")


def test_foreign_hint_is_none_for_a_run_or_what_is_no_bag(bags, make_run, tmp_path):
    assert foreign_hint(next(bags["mcap"].glob("*.mcap"))).startswith("not a nistbench run but a rosbag2-mcap bag")
    run, _ = make_run("run-0000")
    assert foreign_hint(run) is None  # an MCAP with the `run` metadata record
    (tmp_path / "notes.txt").write_text("not a bag")
    (tmp_path / "empty").mkdir()
    for path in (tmp_path / "notes.txt", tmp_path / "empty", tmp_path / "gone.bag"):
        assert foreign_hint(path) is None


def test_message_times_on_either_clock(bags):
    src = rosbags_messages(bags["mcap"])
    log_ns, wrench = src["/ft_sensor/wrench"][3]
    assert stamp_ns(wrench) == T0_NS + 30_000_000 and log_ns == stamp_ns(wrench) + 1000  # the factory's offset
    assert time_of(wrench, log_ns, True) == stamp_ns(wrench)
    assert time_of(wrench, log_ns, False) == log_ns
    log_ns, phase = src["/controller/phase"][0]
    assert time_of(phase, log_ns, True) == log_ns  # a String has no header: its log time


def test_jpeg_of_keeps_jpeg_and_encodes_raw_frames(bags, tmp_path):
    _, msg = rosbags_messages(bags["mcap"])["/camera/image/compressed"][0]
    data, encoded = jpeg_of(msg, 90, topic="/camera/image/compressed", index=0, t_ns=0, bag=bags["mcap"])
    assert (data, encoded) == (msg.data.tobytes(), 0)
    for encoding in ("rgb8", "bgr8", "mono8"):
        bag = write_bag(tmp_path / f"raw-{encoding}", "mcap", BagSpec(duration_s=0.1, raw_images=encoding))
        (_, raw), = rosbags_messages(bag)["/camera/image_raw"]
        data, encoded = jpeg_of(raw, 95, topic="/camera/image_raw", index=0, t_ns=0, bag=bag)
        assert encoded == 1 and data[:2] == b"\xff\xd8"
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        assert rgb.shape == (48, 64, 3)
        pixels = raw.data.reshape(48, 64, -1).astype(float)
        expected = {"rgb8": pixels, "bgr8": pixels[:, :, ::-1], "mono8": np.repeat(pixels, 3, axis=2)}[encoding]
        assert np.abs(rgb - expected).mean() < 10, encoding  # JPEG keeps noisy pixels to ~5 levels (swapped: ~28)
        if encoding == "rgb8":
            with pytest.raises(BagError, match="image: topic /camera/image_raw message 7 .* has encoding 'rgba8'"):
                jpeg_of(dataclasses.replace(raw, encoding="rgba8"), 95, topic="/camera/image_raw", index=7,
                        t_ns=5, bag=bag)


# --- the runs cut from a bag -----------------------------------------------------------------------------------


def test_without_runs_the_whole_bag_is_one_run(bags, domain):
    data = _read(bags["mcap"], MAP, domain)
    assert data.origin_ns == T0_NS  # the first message: /tf_static at T0
    (span,) = run_spans(data, BagMap.from_dict(MAP), "b-mcap")
    assert span == Span("b-mcap", data.start_ns, data.end_ns + 1, T0_NS)
    assert span.index is None and span.count == 1 and data.start_ns == T0_NS
    run = cut_run(data, span)
    assert isinstance(run, BagRun) and run.span is span and run.frames == 0
    for stream in ("wrench", "pose", "twist"):
        np.testing.assert_array_equal(getattr(run, stream).t_ns, getattr(data, stream).t_ns)
        np.testing.assert_array_equal(getattr(run, stream).values, getattr(data, stream).values)
    assert run.primitives == data.primitives and len(run.primitives) == 4


@pytest.mark.parametrize("kind", ["mcap", "ros1"])
def test_runs_by_time_get_the_source_samples_inside_their_spans(bags, domain, kind):
    bag = bags[kind]
    ranges = [[0.2, 0.5], [0.6, 2.0]]  # the second ends after the bag: it ends with the bag
    bag_map = BagMap.from_dict({**MAP, "runs": {"by": "time", "ranges": ranges}})
    data = _read(bag, bag_map.to_dict(), domain)
    spans = run_spans(data, bag_map, run_id_of(bag))
    name = run_id_of(bag)
    assert spans == [Span(f"{name}-000", T0_NS + 200_000_000, T0_NS + 500_000_000, T0_NS, 0, 2),
                     Span(f"{name}-001", T0_NS + 600_000_000, T0_NS + 2_000_000_000, T0_NS, 1, 2)]
    assert spans[0].seconds() == (0.2, 0.5)
    assert spans[1].to_dict() == {"start_ns": T0_NS + 600_000_000, "end_ns": T0_NS + 2_000_000_000, "start_s": 0.6,
                                  "end_s": 2.0, "index": 1, "runs": 2}
    src = rosbags_messages(bag)
    for span in spans:
        run = cut_run(data, span)
        a, b = span.start_ns, span.end_ns
        wrench = [msg for _, msg in src["/ft_sensor/wrench"] if a <= stamp_ns(msg) < b]
        assert run.wrench.t_ns.tolist() == [stamp_ns(msg) for msg in wrench]
        np.testing.assert_array_equal(run.wrench.values[:, 0], [msg.wrench.force.x for msg in wrench])
        assert run.images.t_ns.tolist() == [stamp_ns(m) for _, m in src["/camera/image/compressed"]
                                            if a <= stamp_ns(m) < b]
        assert run.extras["/joint_states"].times.t_ns.tolist() == [stamp_ns(m) for _, m in src["/joint_states"]
                                                                   if a <= stamp_ns(m) < b]
        assert [t for t, _ in run.primitives] == [t for t, _ in data.primitives if a <= t < b]
        for stream in ("pose", "twist"):  # the whole bag's, cut
            whole = getattr(data, stream)
            keep = (whole.t_ns >= a) & (whole.t_ns < b)
            np.testing.assert_array_equal(getattr(run, stream).values, whole.values[keep])
        assert run.start_ns == int(run.wrench.t_ns[0])  # a run starts at its first sample
    with open_bag(bag) as reader:
        again, runs = read_runs(reader, bag, bag_map, domain=domain)
    assert again.origin_ns == data.origin_ns and again.end_ns == data.end_ns
    assert [r.span for r in runs] == spans
    assert [r.wrench.t_ns.tolist() for r in runs] == [cut_run(data, s).wrench.t_ns.tolist() for s in spans]


def test_runs_by_a_marker_topic(tmp_path, domain):
    markers = ((0.1, "start"), (0.3, "start"), (0.6, "stop"), (0.7, "stop"), (0.8, "start"))
    bag = write_bag(tmp_path / "k-mcap", "mcap", BagSpec(duration_s=1.0, markers=markers))
    bag_map = BagMap.from_dict({**MAP, "runs": {"by": "topic", "topic": "/task/active"}})
    data = _read(bag, bag_map.to_dict(), domain)
    marks = [t for t, _ in rosbags_messages(bag)["/task/active"]]  # a String has no header: its log time
    assert [t for t, _ in data.markers] == marks
    spans = run_spans(data, bag_map, "k-mcap")
    assert spans == [Span("k-mcap-000", marks[0], marks[2], T0_NS, 0, 2),
                     Span("k-mcap-001", marks[4], data.end_ns + 1, T0_NS, 1, 2)]
    assert cut_run(data, spans[1]).wrench.t_ns.tolist() == [t for t in data.wrench.t_ns.tolist() if t >= marks[4]]


def test_spans_and_cuts_refused(bags, tmp_path, domain):
    data = _read(bags["mcap"], MAP, domain)
    outside = BagMap.from_dict({**MAP, "runs": {"by": "time", "ranges": [[0, 0.5], [5, 6]]}})
    with pytest.raises(BagError, match=r"runs.ranges\[1\]: \[5, 6\] s is outside the bag, whose samples end at "
                                       r"0.990 s"):
        run_spans(data, outside, "b-mcap")
    with pytest.raises(BagError, match=r"run gap \(0.000 to 0.000 s of the bag\): wrench: no samples in its span"):
        cut_run(data, Span("gap", T0_NS + 1, T0_NS + 2, T0_NS, 0, 1))  # between two wrench samples
    marked = write_bag(tmp_path / "g-mcap", "mcap", BagSpec(duration_s=0.3, markers=((0.1, "go"),)))
    bag_map = BagMap.from_dict({**MAP, "runs": {"by": "topic", "topic": "/task/active"}})
    with pytest.raises(BagError, match="runs: topic /task/active message 0 .* is 'go'; a run marker is 'start'"):
        run_spans(_read(marked, bag_map.to_dict(), domain), bag_map, "g-mcap")
