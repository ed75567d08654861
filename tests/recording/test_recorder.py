"""Recorder -> file -> read_run gives back exactly what was written; the Recorder refuses bad calls."""

import threading

import numpy as np
import pytest

from nistbench.errors import RecorderError
from nistbench.recording import Recorder, RunInfo, partial_path, read_run
from tests.conftest import T0, TASK


def test_round_trip(make_run, domain):
    path, s = make_run(n=300, every=10)
    run = read_run(path)
    assert run.info.run_id == "run-0000" and run.info.outcome == "success" and run.info.seed == 0
    assert run.task == TASK
    assert run.domain.state_names == domain.state_names
    assert run.attachments["source_config.json"]
    np.testing.assert_array_equal(run.pose["t_ns"], s["t"])
    np.testing.assert_array_equal(run.pose["stamp_ns"], s["t"])
    np.testing.assert_array_equal(run.pose[["x_m", "y_m", "z_m"]].to_numpy(), s["pos"])
    np.testing.assert_array_equal(run.twist[["wx_radps", "wy_radps", "wz_radps"]].to_numpy(), s["ang"])
    np.testing.assert_array_equal(run.wrench[["fx_n", "fy_n", "fz_n"]].to_numpy(), s["force"])
    np.testing.assert_array_equal(run.wrench[["tx_nm", "ty_nm", "tz_nm"]].to_numpy(), s["torque"])
    assert run.wrench["frame_id"].unique().tolist() == ["ft_sensor"]
    assert len(run.images) == 30
    decoded = run.image(3)
    assert decoded.shape == (24, 32, 3)
    assert np.abs(decoded.astype(int) - s["images"][3]).mean() < 4  # JPEG is lossy
    assert run.primitive["name"].tolist() == ["Prepare", "MakeContact", "Search"]
    assert run.primitive["params"].iloc[1] == {"speed_mps": 1.0}
    assert run.truth["state"].iloc[:3].tolist() == list(domain.state_names[:3])
    assert run.truth["motion-force-in-contact"].iloc[1]  # ONSURFACE
    assert run.truth["depth_m"].iloc[2] == pytest.approx(20 * 1e-4)
    assert run.streams["camera_info"]["k"].iloc[0][0] == 30
    assert run.duration_s == pytest.approx(2.99)


def test_jpeg_bytes_pass_through(tmp_path):
    import cv2

    ok, jpeg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    path = tmp_path / "j.mcap"
    with _minimal(path) as rec:
        rec.image(T0 + 5, jpeg.tobytes())
    assert read_run(path).images["data"].iloc[-1] == jpeg.tobytes()


def _minimal(path, **kwargs):
    rec = Recorder(path, run=RunInfo(run_id=path.stem, task="t", source="robot"), clock="stamp", **kwargs)
    rec.pose(T0, (0, 0, 0), (0, 0, 0, 1))
    rec.twist(T0, (0, 0, 0), (0, 0, 0))
    rec.wrench(T0, (0, 0, 0), (0, 0, 0))
    rec.primitive(T0, "Prepare")
    rec.image(T0, np.zeros((8, 8, 3), np.uint8))
    return rec


def test_refuses_existing_file_unless_asked(tmp_path):
    path = tmp_path / "a.mcap"
    _minimal(path).close()
    before = path.read_bytes()
    with pytest.raises(RecorderError, match="exists"):
        Recorder(path, run=RunInfo(run_id="a", task="t", source="robot"))
    assert path.read_bytes() == before
    _minimal(path, overwrite=True).close(outcome="failure")
    assert read_run(path).info.outcome == "failure"


def test_writes_partial_then_renames(tmp_path):
    path = tmp_path / "p.mcap"
    rec = _minimal(path)
    assert partial_path(path).exists() and not path.exists()
    rec.close()
    assert path.exists() and not partial_path(path).exists()


@pytest.mark.parametrize("call", [
    lambda r: r.wrench(T0 + 1, (float("nan"), 0, 0), (0, 0, 0)),
    lambda r: r.pose(T0 + 1, (0, 0, float("inf")), (0, 0, 0, 1)),
    lambda r: r.pose(T0 + 1, (0, 0), (0, 0, 0, 1)),
    lambda r: r.wrench(T0 - 1, (0, 0, 0), (0, 0, 0)),  # backwards
    lambda r: r.image(T0 + 1, np.zeros((8, 8), np.uint8)),
    lambda r: r.image(T0 + 1, np.zeros((0, 8, 3), np.uint8)),
    lambda r: r.image(T0 + 1, b"not a jpeg"),
    lambda r: r.primitive(T0 + 1, "Dance"),  # not an action of the domain
    lambda r: r.truth(T0 + 1, "FLYING", {}),
    lambda r: r.write_serialized("nope", T0 + 1, b""),
])
def test_refuses_bad_samples(tmp_path, domain, call):
    rec = _minimal(tmp_path / "bad.mcap", domain=domain)
    with pytest.raises(Exception) as info:
        call(rec)
    assert info.type.__module__.startswith("nistbench")
    rec.close()
    assert len(read_run(tmp_path / "bad.mcap").wrench) == 1  # nothing bad was written, the rest was kept


def test_closed_recorder_refuses(tmp_path):
    rec = _minimal(tmp_path / "c.mcap")
    rec.close()
    with pytest.raises(RecorderError, match="closed"):
        rec.pose(T0 + 10, (0, 0, 0), (0, 0, 0, 1))


def test_exception_in_loop_leaves_a_readable_partial_file(tmp_path):
    """An interrupted run is finished (readable) but keeps its .partial name: never mistaken for a full run."""
    path = tmp_path / "e.mcap"
    with pytest.raises(KeyError):
        with _minimal(path):
            raise KeyError("controller crashed")
    assert not path.exists() and partial_path(path).exists()
    run = read_run(partial_path(path))
    assert run.info.outcome == "incomplete" and len(run.wrench) == 1


def test_write_serialized_accepts_any_bytes_like(tmp_path):
    from nistbench.recording import cdr

    path = tmp_path / "b.mcap"
    with _minimal(path) as rec:
        rec.write_serialized("wrench", T0 + 1, bytearray(cdr.encode_stamped(T0 + 1, "ft_sensor", (1, 2, 3, 0, 0, 0))))
    assert read_run(path).wrench["fz_n"].tolist() == [0, 3]


def test_thread_safe_concurrent_streams(tmp_path):
    path = tmp_path / "threads.mcap"
    rec = _minimal(path)
    n = 2000

    def writer(method, count):
        for i in range(count):
            t = T0 + 1 + i * 1_000_000
            if method == "pose":
                rec.pose(t, (i, 0, 0), (0, 0, 0, 1))
            elif method == "twist":
                rec.twist(t, (i, 0, 0), (0, 0, 0))
            else:
                rec.wrench(t, (i, 0, 0), (0, 0, 0))

    threads = [threading.Thread(target=writer, args=(m, n)) for m in ("pose", "twist", "wrench")]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    rec.close()
    run = read_run(path)
    for table, column in ((run.pose, "x_m"), (run.twist, "vx_mps"), (run.wrench, "fx_n")):
        assert len(table) == n + 1
        np.testing.assert_array_equal(table[column].to_numpy()[1:], np.arange(n))


def test_stamp_clock_files_are_reproducible(tmp_path):
    """clock="stamp": no wall time reaches the file and chunks follow the data, so the bytes repeat exactly."""
    from nistbench.sim.scripted import record_scripted_run

    a = record_scripted_run(tmp_path / "a" / "r.mcap", run_id="r", seed=5).read_bytes()
    b = record_scripted_run(tmp_path / "b" / "r.mcap", run_id="r", seed=5).read_bytes()
    assert a == b


def test_closed_loop_channels_round_trip_after_the_formats_nine(tmp_path, domain):
    from mcap.reader import make_reader

    path = tmp_path / "loop.mcap"
    with _minimal(path, domain=domain, closed_loop=True) as rec:
        b = np.full(len(domain.states), 0.1)
        b[domain.state_index("ALIGNED")] = 1.0
        rec.belief(T0 + 100, b / b.sum(), estimator="Pred")
        rec.decision(T0 + 100, "Search", "Insert", "estimate ALIGNED")
        with pytest.raises(RecorderError, match="not a distribution"):
            rec.belief(T0 + 200, b, estimator="Pred")
        with pytest.raises(RecorderError, match="probabilities for"):
            rec.belief(T0 + 200, b[:3], estimator="Pred")
    run = read_run(path)
    assert run.belief["estimate"].tolist() == ["ALIGNED"] and run.belief["estimator"].tolist() == ["Pred"]
    assert list(run.belief.columns[-len(domain.states):]) == list(domain.state_names)
    assert run.belief["ALIGNED"].iloc[0] == pytest.approx(1.0 / b.sum())
    assert run.decisions[["source", "target", "reason"]].values.tolist() == [["Search", "Insert", "estimate ALIGNED"]]
    with open(path, "rb") as f:
        channels = make_reader(f).get_summary().channels
    topics = [channels[i].topic for i in sorted(channels)]
    assert topics[7:] == ["/tf_static", "/tf", "/estimator/belief", "/controller/decision"]
    assert sorted(channels)[-1] == 11

    plain = _minimal(tmp_path / "open.mcap", domain=domain)  # an open-loop recording has neither channel
    with pytest.raises(RecorderError, match="closed-loop recording"):
        plain.belief(T0 + 1, b / b.sum(), estimator="Pred")
    plain.close()
    assert "belief" not in read_run(tmp_path / "open.mcap").streams


# --- frames the reader would refuse are refused at the call ---------------------------------------------------


def _jpeg(array: np.ndarray) -> bytes:
    import cv2

    ok, data = cv2.imencode(".jpg", array)
    assert ok
    return data.tobytes()


def _declaring(data: bytes, width: int, height: int) -> bytes:
    """``data`` with its baseline frame header (SOF0) declaring ``width`` x ``height``."""
    pos = data.index(b"\xff\xc0")
    return data[:pos + 5] + height.to_bytes(2, "big") + width.to_bytes(2, "big") + data[pos + 9:]


def _png(array: np.ndarray) -> bytes:
    import cv2

    return cv2.imencode(".png", array)[1].tobytes()


# each against a run whose camera_info and first frame are 8 x 8
REFUSED_FRAMES = {
    "grayscale JPEG": (lambda: _jpeg(np.zeros((8, 8), np.uint8)), "grayscale"),
    "PNG": (lambda: _png(np.zeros((8, 8, 3), np.uint8)), "PNG"),
    "not an image": (lambda: b"\xff\xd8 not a jpeg", "marker"),
    "JPEG over 4096 x 4096": (lambda: _declaring(_jpeg(np.zeros((8, 8, 3), np.uint8)), 5000, 5000), "5000x5000"),
    "JPEG of another size than the camera_info": (lambda: _jpeg(np.zeros((16, 24, 3), np.uint8)), "24x16"),
    "array of another size than the camera_info": (lambda: np.zeros((16, 24, 3), np.uint8), "24x16"),
}


def _camera_run(path):
    rec = _minimal_without_image(path)
    rec.camera_info(T0, width=8, height=8, k=np.eye(3))
    rec.image(T0, np.zeros((8, 8, 3), np.uint8))
    return rec


def _minimal_without_image(path):
    rec = Recorder(path, run=RunInfo(run_id=path.stem, task="t", source="robot"), clock="stamp")
    rec.pose(T0, (0, 0, 0), (0, 0, 0, 1))
    rec.twist(T0, (0, 0, 0), (0, 0, 0))
    rec.wrench(T0, (0, 0, 0), (0, 0, 0))
    rec.primitive(T0, "Prepare")
    return rec


@pytest.mark.parametrize("name", list(REFUSED_FRAMES))
def test_refuses_a_frame_the_reader_refuses(tmp_path, name):
    from nistbench.errors import ImageDecodeError
    from nistbench.recording import cdr, jpeg
    from nistbench.recording.schema import CAMERA_FRAME

    make, says = REFUSED_FRAMES[name]
    frame = make()
    path = tmp_path / "refused.mcap"
    with _camera_run(path) as rec:
        with pytest.raises(RecorderError) as info:
            rec.image(T0 + 1, frame)
        assert says in str(info.value) and len(str(info.value).splitlines()) == 1, str(info.value)
        rec.image(T0 + 2, np.full((8, 8, 3), 9, np.uint8))  # the recording goes on
    run = read_run(path)
    assert len(run.images) == 2 and run.image(1).shape == (8, 8, 3)

    # the independent check: the same frame written past the Recorder's checks is one the reader refuses
    data = frame if isinstance(frame, bytes) else jpeg.encode(frame, 90)
    bypass = tmp_path / "bypass.mcap"
    with _camera_run(bypass) as rec:
        rec.write_serialized("image", T0 + 1, cdr.encode_compressed_image(T0 + 1, CAMERA_FRAME, "jpeg", data))
    with pytest.raises(ImageDecodeError):
        read_run(bypass).image(1)


@pytest.mark.parametrize("call, says", [
    (lambda r: r.image(T0 + 1, np.broadcast_to(np.uint8(0), (4097, 4096, 3))), "4096x4097"),  # no 50 MB array
    (lambda r: r.camera_info(T0 + 1, width=0, height=8, k=np.eye(3)), "0x8"),
    (lambda r: r.camera_info(T0 + 1, width=5000, height=5000, k=np.eye(3)), "5000x5000"),
    (lambda r: r.camera_info(T0 + 1, width=16, height=8, k=np.eye(3)), "first image"),  # after an 8 x 8 frame
])
def test_refuses_frame_sizes_the_reader_refuses(tmp_path, call, says):
    path = tmp_path / "sizes.mcap"
    with _minimal(path) as rec:
        with pytest.raises(RecorderError, match=says) as info:
            call(rec)
        assert len(str(info.value).splitlines()) == 1
    run = read_run(path)
    assert len(run.images) == 1 and len(run.streams.get("camera_info", ())) == 0


def test_frames_of_the_camera_info_size_are_kept(tmp_path):
    """Colour JPEG bytes (baseline and progressive) and arrays of the camera_info's size all record and decode."""
    import cv2

    rgb = np.random.default_rng(0).integers(0, 256, (8, 8, 3), dtype=np.uint8)
    progressive = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    path = tmp_path / "kept.mcap"
    with _camera_run(path) as rec:
        rec.image(T0 + 1, _jpeg(rgb))
        rec.image(T0 + 2, progressive)
        rec.image(T0 + 3, rgb)
    run = read_run(path)
    assert [run.image(i).shape for i in range(len(run.images))] == [(8, 8, 3)] * 4


def test_live_chunks_follow_the_samples_time_too(tmp_path):
    """clock="receive": a loop catching up after a stall hands over 2 s of samples at once; each chunk still spans
    at most FLUSH_LEAD x flush_interval_s of every stream's header stamps (plus the sample that crossed it), so a
    kill -9 loses at most flush_interval_s of samples."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    from nistbench.recording.writer import FLUSH_LEAD

    path = tmp_path / "burst.mcap"
    period = 2_000_000
    with Recorder(path, run=RunInfo(run_id="burst", task="t", source="robot"), clock="receive") as rec:
        for i in range(1000):  # 2 s of 500 Hz samples, as fast as the loop goes
            t = T0 + i * period
            rec.pose(t, (0, 0, i), (0, 0, 0, 1))
            rec.twist(t, (0, 0, 0), (0, 0, 0))
            rec.wrench(t, (0, 0, i), (0, 0, 0))
            if i == 0:
                rec.primitive(t, "Prepare")
            if i % 50 == 0:
                rec.image(t, np.zeros((8, 8, 3), np.uint8))
    spans = []
    with open(path, "rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                stamps: dict[int, list[int]] = {}
                for m in breakup_chunk(record):
                    if isinstance(m, Message):
                        stamps.setdefault(m.channel_id, []).append(m.publish_time)  # the header stamp
                spans.append(max(max(s) - min(s) for s in stamps.values()))
    assert len(spans) >= 2 and max(spans) <= FLUSH_LEAD * 1e9 + period, spans
    assert len(read_run(path).wrench) == 1000
