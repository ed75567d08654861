"""Each kind of bad input gives one clear error naming the file and the problem (exit code 2), and loses nothing."""

import hashlib
import shutil

import pytest
from mcap.writer import Writer
from typer.testing import CliRunner

from nistbench import errors
from nistbench.cli import app
from nistbench.recording import RunInfo, cdr, read_run
from nistbench.recording.schema import CHANNEL_BY_STREAM, message_definition
from tests.conftest import T0

runner = CliRunner()


def write_raw(path, *, schemas=None, drop=(), wrench=None, image=None):
    """A v1-shaped file written with the bare mcap Writer, so the test can put in what the Recorder refuses."""
    schemas = schemas or {}
    wrench = wrench or [(T0 + i * 10_000_000, (0.0, 0.0, float(i))) for i in range(20)]
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        w.add_metadata("run", RunInfo(run_id=path.stem, task="t", source="robot", start_time_ns=T0).to_metadata())
        ids = {}
        for stream in ("pose", "twist", "wrench", "image", "primitive"):
            if stream in drop:
                continue
            spec = CHANNEL_BY_STREAM[stream]
            name = schemas.get(stream, spec.schema)
            text = message_definition(spec.schema) if name == spec.schema else "float64 x\n"
            sid = w.register_schema(name, "ros2msg", text.encode())
            ids[stream] = w.register_channel(spec.topic, "cdr", sid, {"offered_qos_profiles": spec.qos})
        for k, (t, force) in enumerate(wrench):
            if "wrench" in ids:
                w.add_message(ids["wrench"], t, cdr.encode_stamped(t, "ft_sensor", (*force, 0, 0, 0)), t, k)
            if "pose" in ids:
                w.add_message(ids["pose"], t, cdr.encode_stamped(T0 + k, "board", (0, 0, 0, 0, 0, 0, 1)), T0 + k, k)
            w.add_message(ids["twist"], t, cdr.encode_stamped(T0 + k, "board", (0,) * 6), T0 + k, k)
        if "primitive" in ids:
            w.add_message(ids["primitive"], T0, cdr.encode_primitive(T0, "board", "Prepare", 0, {}), T0, 0)
        jpeg = image if image is not None else _jpeg()
        w.add_message(ids["image"], T0, cdr.encode_compressed_image(T0, "cam", "jpeg", jpeg), T0, 0)
        w.finish()
    return path


def _jpeg():
    import cv2
    import numpy as np

    return cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))[1].tobytes()


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def expect(path, error, pattern, *, strict_read=True):
    """read_run raises ``error`` naming the file; ``nistbench doctor`` exits 2 with that line; file unchanged."""
    before = digest(path) if path.exists() else None
    if strict_read:
        with pytest.raises(error, match=pattern) as info:
            run = read_run(path)
            if error is errors.ImageDecodeError:
                run.image(0)
        assert str(path) in str(info.value)
    result = runner.invoke(app, ["doctor", str(path)])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert lines and any(str(path) in line for line in lines), result.output
    assert (digest(path) if path.exists() else None) == before


def test_missing_file(tmp_path):
    expect(tmp_path / "nope.mcap", errors.FileMissingError, "no such file")


def test_not_an_mcap(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("hello, I am a text file\n")
    expect(path, errors.NotMcapError, "not an MCAP file")


def test_truncated(make_run, tmp_path):
    path, _ = make_run()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    expect(cut, errors.TruncatedError, "recover")


def test_bit_flipped_chunk(make_run, tmp_path):
    from mcap.reader import make_reader

    path, _ = make_run()
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x10
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(data))
    expect(flipped, errors.CorruptError, "chunk at byte")


def test_required_channel_missing(tmp_path):
    expect(write_raw(tmp_path / "nowrench.mcap", drop=("wrench",)), errors.FormatError,
           "required channel missing: /robot/wrench")


def test_unknown_schema(tmp_path):
    expect(write_raw(tmp_path / "schema.mcap", schemas={"wrench": "foo_msgs/msg/Bar"}), errors.FormatError,
           "/robot/wrench has schema 'foo_msgs/msg/Bar'")


def test_timestamps_backwards(tmp_path):
    wrench = [(T0 + i * 10_000_000, (0.0, 0.0, 1.0)) for i in range(10)]
    wrench[6] = (T0 + 2 * 10_000_000, (0.0, 0.0, 1.0))
    expect(write_raw(tmp_path / "back.mcap", wrench=wrench), errors.StreamError, "log times go backwards in /robot/")


def test_nan_in_stream(tmp_path):
    wrench = [(T0 + i * 10_000_000, (0.0, float("nan") if i == 4 else 0.0, 1.0)) for i in range(10)]
    expect(write_raw(tmp_path / "nan.mcap", wrench=wrench), errors.StreamError, "non-finite value in /robot/wrench")


def test_image_that_does_not_decode(tmp_path):
    path = write_raw(tmp_path / "img.mcap", image=b"\xff\xd8 this is not really a jpeg")
    expect(path, errors.ImageDecodeError, "does not decode")


def test_info_on_bad_input_is_one_line(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("nope")
    result = runner.invoke(app, ["info", str(path)])
    assert result.exit_code == 2 and result.output.strip().count("\n") == 0
    assert result.output.startswith("error:") and str(path) in result.output


def test_recover_bit_flipped_keeps_other_chunks(make_run, tmp_path):
    from mcap.reader import make_reader

    path, s = make_run(n=1000)
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 5
    data = bytearray(path.read_bytes())
    data[chunks[2].chunk_start_offset + chunks[2].chunk_length // 2] ^= 0x01
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(data))
    before = digest(flipped)
    result = runner.invoke(app, ["doctor", str(flipped), "--recover"])
    assert digest(flipped) == before
    target = tmp_path / "flipped.recovered.mcap"
    assert target.exists(), result.output
    run = read_run(target)
    lost = len(s["t"]) - len(run.wrench)
    assert 0 < lost < len(s["t"]) / 3  # one chunk (about a second of data) lost, the rest kept
    shutil.rmtree(tmp_path / "unused", ignore_errors=True)


def test_too_short_file(tmp_path):
    path = tmp_path / "magic.mcap"
    path.write_bytes(b"\x89MCAP0\r\n")
    result = runner.invoke(app, ["info", str(path)])
    assert result.exit_code == 2 and result.output.startswith("error:") and "Traceback" not in result.output
    expect(path, errors.TruncatedError, "before its footer")


def test_recover_when_the_first_chunk_is_damaged(make_run, tmp_path):
    """The first chunk holds the channel records; losing it must not lose the messages of every other chunk."""
    from mcap.reader import make_reader

    from nistbench.recording.doctor import recover

    path, s = make_run(n=1000)
    with open(path, "rb") as f:
        first = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(path.read_bytes())
    data[first.chunk_start_offset + first.chunk_length - 20] ^= 0x04
    for name, blob in (("complete.mcap", bytes(data)),  # summary section present
                       ("cut.mcap", bytes(data[: len(data) * 3 // 4]))):  # no summary: a crashed recording
        damaged = tmp_path / name
        damaged.write_bytes(blob)
        run = read_run(recover(damaged).target)
        assert 0 < len(run.wrench) < len(s["t"]), name
