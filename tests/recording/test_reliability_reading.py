"""Reading is bounded, recovery resynchronizes after damage and says what it lost, and the doctor checks what
format v1 promises. Every damaged or forged file gives one line naming it (a RecordingError), in bounded time."""

from __future__ import annotations

import dataclasses
import re
import struct
import time
import zlib

import cv2
import numpy as np
import pandas as pd
import pytest
import zstandard
from mcap.reader import make_reader
from typer.testing import CliRunner

from nistbench import errors
from nistbench.cli import app
from nistbench.recording import cdr, read_run
from nistbench.recording.doctor import check, recover
from nistbench.recording.scan import scan_file
from nistbench.recording.schema import CHANNEL_BY_STREAM, MAX_CHUNK_BYTES
from nistbench.recording.writer import start_writer

runner = CliRunner()
POSE = CHANNEL_BY_STREAM["pose"].topic


def summary(path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def same_run(a, b) -> None:
    """Two runs hold the same data: metadata, attachments and every table."""
    assert (a.info, a.task, a.attachments, a.extra_topics) == (b.info, b.task, b.attachments, b.extra_topics)
    assert set(a.streams) == set(b.streams)
    for stream in a.streams:
        pd.testing.assert_frame_equal(a.streams[stream], b.streams[stream])


def one_line(path, error, pattern, *, strict=True):
    """read_run raises ``error`` naming the file, and ``nistbench doctor`` exits 2 with ``pattern`` in an
    ``error:`` line and no traceback."""
    if strict:
        with pytest.raises(error, match=re.escape(pattern)) as info:
            read_run(path)
        assert str(path) in str(info.value) and "\n" not in str(info.value)
    result = runner.invoke(app, ["doctor", str(path)])
    assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert any(line.startswith("error:") and pattern in line for line in result.output.splitlines()), result.output


def rewrite(src, dst, *, message=None, schema=None, attachment=None, extra=()):
    """``src`` written again with the Writer options of format v1, through edits the Recorder refuses:
    ``message(topic, m)`` returns the message to write (or None), ``schema(name, data)`` and
    ``attachment(name, data)`` the bytes to write; ``extra`` messages are added as they are."""
    scan = scan_file(src)
    with open(dst, "wb") as f:
        w = start_writer(f)
        sids = {sid: w.register_schema(s.name, s.encoding, schema(s.name, s.data) if schema else s.data)
                for sid, s in sorted(scan.schemas.items())}
        cids = {cid: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id], c.metadata)
                for cid, c in sorted(scan.channels.items())}
        for m in scan.metadata:
            w.add_metadata(m.name, m.metadata)
        for a in scan.attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type,
                             attachment(a.name, a.data) if attachment else a.data)
        messages = sorted(((m.log_time, cid, k, m) for cid, ms in scan.messages.items() for k, m in enumerate(ms)),
                          key=lambda item: item[:3])
        for _, cid, _, m in messages:
            m = message(scan.channels[cid].topic, m) if message else m
            if m is not None:
                w.add_message(cids[cid], m.log_time, m.data, m.publish_time, m.sequence)
        for m in extra:
            w.add_message(m.channel_id, m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return dst


# --- bounded decompression -----------------------------------------------------------------------------------


def chunk_record(start_ns, end_ns, records: bytes, *, declared=None, compressed=None, compression="zstd", crc=None):
    """A chunk record holding ``records`` (or ``compressed``, said to decompress to ``declared`` bytes)."""
    if compressed is None:
        compressed = zstandard.ZstdCompressor().compress(records)
    declared = len(records) if declared is None else declared
    crc = zlib.crc32(records) if crc is None else crc
    body = (struct.pack("<QQQII", start_ns, end_ns, declared, crc, len(compression)) + compression.encode()
            + struct.pack("<Q", len(compressed)) + compressed)
    return b"\x06" + struct.pack("<Q", len(body)) + body


def with_chunk(path, out, k, record: bytes):
    """``path`` with its chunk ``k`` replaced by ``record``."""
    chunk = summary(path).chunk_indexes[k]
    data = path.read_bytes()
    start, end = chunk.chunk_start_offset, chunk.chunk_start_offset + chunk.chunk_length
    out.write_bytes(data[:start] + record + data[end:])
    return out, chunk


def timed_refusal(path, pattern, limit_s):
    """read_run and doctor refuse ``path`` with ``pattern`` within ``limit_s`` each; recovery keeps the other
    chunks. Returns read_run's time in ms."""
    t = time.perf_counter()
    with pytest.raises(errors.CorruptError, match=re.escape(pattern)) as info:
        read_run(path)
    elapsed = time.perf_counter() - t
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    assert elapsed < limit_s, f"read_run took {elapsed:.2f} s"
    t = time.perf_counter()
    report = check(path)
    assert time.perf_counter() - t < limit_s + 1.0
    assert any(pattern in p.message for p in report.problems)
    result = recover(path, path.with_name("recovered.mcap"), overwrite=True)
    assert result.chunks_skipped == 1 and result.chunks_kept >= 2 and result.lost
    return 1000 * elapsed


def test_zstd_bomb_is_refused_before_it_decompresses(make_run, tmp_path):
    """A 32 KB chunk that expands to 1 GiB of zeros: its declared size is beyond the format's limit."""
    path, _ = make_run(n=400)
    frame = zstandard.ZstdCompressor(level=19).compress(bytes(16 << 20))
    bomb = frame * 64  # 64 frames of 16 MiB: 1 GiB
    assert len(bomb) < 40_000
    damaged, _ = with_chunk(path, tmp_path / "bomb.mcap", 1,
                            chunk_record(0, 0, b"", declared=1 << 30, compressed=bomb, crc=0))
    ms = timed_refusal(damaged, f"more than the {MAX_CHUNK_BYTES >> 20} MiB", 0.5)
    print(f"1 GiB zstd bomb refused in {ms:.1f} ms")


def test_zstd_bomb_that_declares_a_small_size(make_run, tmp_path):
    """The same bomb declaring 1 MiB: decompression stops one byte past the declared size."""
    path, _ = make_run(n=400)
    bomb = zstandard.ZstdCompressor(level=19).compress(bytes(16 << 20)) * 64
    damaged, _ = with_chunk(path, tmp_path / "bomb.mcap", 1,
                            chunk_record(0, 0, b"", declared=1 << 20, compressed=bomb, crc=0))
    timed_refusal(damaged, "decompresses to more than the 1048576 bytes it declares", 0.5)


def test_lz4_bomb_that_declares_a_small_size(make_run, tmp_path):
    import lz4.frame

    path, _ = make_run(n=400)
    bomb = lz4.frame.compress(bytes(64 << 20))
    damaged, _ = with_chunk(path, tmp_path / "bomb.mcap", 1,
                            chunk_record(0, 0, b"", declared=1 << 20, compressed=bomb, compression="lz4", crc=0))
    timed_refusal(damaged, "decompresses to more than the 1048576 bytes it declares", 0.5)


def test_chunk_of_zeros_within_the_limit(make_run, tmp_path):
    """64 MiB of zeros with a valid CRC: decompressed (bounded), then refused at its first record."""
    path, _ = make_run(n=400)
    zeros = bytes(MAX_CHUNK_BYTES)
    damaged, _ = with_chunk(path, tmp_path / "zeros.mcap", 1, chunk_record(0, 0, zeros))
    timed_refusal(damaged, "holds a record of opcode 0x00", 2.0)


def test_chunk_of_tiny_messages(make_run, tmp_path):
    """64 MiB of valid messages compressing 4000:1: more records than compressed bytes, refused while parsing."""
    path, _ = make_run(n=400)
    payload = cdr.encode_stamped(0, "board", (0, 0, 0, 0, 0, 0, 1))
    record = b"\x05" + struct.pack("<QHIQQ", 22 + len(payload), 1, 0, 0, 0) + payload
    records = record * (MAX_CHUNK_BYTES // len(record))
    damaged, _ = with_chunk(path, tmp_path / "tiny.mcap", 1, chunk_record(0, 0, records))
    timed_refusal(damaged, "more than one per byte of its compressed data", 3.0)


# --- images: the header is checked before decoding -----------------------------------------------------------


def with_sof(jpeg: bytes, width: int, height: int) -> bytes:
    at = jpeg.find(b"\xff\xc0")
    return jpeg[: at + 5] + struct.pack(">HH", height, width) + jpeg[at + 9 :]


def with_images(src, dst, image, *, camera_info=True):
    """``src`` with every camera frame's JPEG bytes replaced by ``image(jpeg)``."""
    def edit(topic, m):
        if topic == CHANNEL_BY_STREAM["camera_info"].topic and not camera_info:
            return None
        if topic != CHANNEL_BY_STREAM["image"].topic:
            return m
        stamp, frame, fmt, jpeg = cdr.decode_compressed_image(m.data)
        return dataclasses.replace(m, data=cdr.encode_compressed_image(stamp, frame, fmt, image(jpeg)))

    return rewrite(src, dst, message=edit)


@pytest.mark.parametrize("camera_info, pattern", [(True, "the camera_info 32x24"),
                                                  (False, "more than the 16777216 of a format v1 frame")])
def test_image_bomb_is_refused_from_its_header(make_run, tmp_path, monkeypatch, camera_info, pattern):
    """A frame whose header says 20000 x 20000 (a 1.2 GB array) is refused without being decoded."""
    from nistbench.recording import jpeg

    path, _ = make_run(n=100)
    forged = with_images(path, tmp_path / "forged.mcap", lambda b: with_sof(b, 20000, 20000),
                         camera_info=camera_info)
    monkeypatch.setattr(jpeg, "decode", lambda data: pytest.fail("a forged frame was decoded"))
    run = read_run(forged)
    with pytest.raises(errors.ImageDecodeError, match=pattern):
        run.image(0)
    problems = [p for p in check(forged).problems if p.error is errors.ImageDecodeError]
    assert problems and pattern in problems[0].message and len(problems) <= 6  # five, then one line of the rest
    one_line(forged, errors.ImageDecodeError, pattern, strict=False)


def test_truncated_frame_promising_more_than_its_bytes_hold(make_run, tmp_path):
    path, _ = make_run(n=100)
    forged = with_images(path, tmp_path / "forged.mcap", lambda b: with_sof(b, 4000, 4000)[:2000],
                         camera_info=False)
    one_line(forged, errors.ImageDecodeError, "it is truncated or forged", strict=False)


@pytest.mark.parametrize("kind, pattern", [("png", "it is PNG, not JPEG"), ("gray", "it is a grayscale JPEG")])
def test_png_and_grayscale_frames_in_the_jpeg_stream(make_run, tmp_path, kind, pattern):
    path, _ = make_run(n=100)
    gray = np.zeros((24, 32), np.uint8)
    data = cv2.imencode(".png" if kind == "png" else ".jpg", gray)[1].tobytes()
    damaged = with_images(path, tmp_path / f"{kind}.mcap", lambda b: data)
    one_line(damaged, errors.ImageDecodeError, pattern, strict=False)


# --- recovery resynchronizes ---------------------------------------------------------------------------------


def damage(path, out, edit):
    data = bytearray(path.read_bytes())
    edit(data)
    out.write_bytes(bytes(data))
    return out


def chunk_messages(path, chunk):
    """The messages of one chunk (its index record from the summary)."""
    from nistbench.recording.scan import chunk_records, decompress

    data = path.read_bytes()[chunk.chunk_start_offset + 9 : chunk.chunk_start_offset + chunk.chunk_length]
    clen = struct.unpack_from("<I", data, 28)[0]
    raw = decompress(chunk.compression, data[32 + clen + 8 :], chunk.uncompressed_size)
    return [r for r in chunk_records(raw, len(raw)) if hasattr(r, "sequence")]


@pytest.mark.parametrize("bit", [3, 11, 20, 45])
def test_a_flipped_bit_in_a_chunk_length_loses_nothing(make_run, tmp_path, bit):
    """The chunk's own fields say where it ends and its CRC says they are right: recovery keeps every message."""
    path, _ = make_run(n=1600)
    total = summary(path).statistics.message_count
    chunk = summary(path).chunk_indexes[2]

    def flip(data):
        data[chunk.chunk_start_offset + 1 + bit // 8] ^= 1 << (bit % 8)

    damaged = damage(path, tmp_path / "flip.mcap", flip)
    one_line(damaged, errors.CorruptError, f"chunk at byte {chunk.chunk_start_offset}")
    result = recover(damaged)
    assert sum(result.messages.values()) == total and result.chunks_skipped == 0 and not result.lost
    assert "length field" in result.problems[0].message
    same_run(read_run(result.target), read_run(recover(path, tmp_path / "clean.mcap").target))


@pytest.mark.parametrize("where", ["before a chunk", "inside a chunk"])
def test_4kb_of_zeros_lose_one_chunk_and_say_which(make_run, tmp_path, where):
    path, _ = make_run(n=1600)
    stats, chunks = summary(path).statistics, summary(path).chunk_indexes
    chunk = chunks[4]
    at = chunk.chunk_start_offset - 1000 if where == "before a chunk" else chunk.chunk_start_offset + 2000

    def zero(data):
        data[at : at + 4096] = bytes(4096)

    damaged = damage(path, tmp_path / "zeros.mcap", zero)
    one_line(damaged, errors.CorruptError, "byte" if where == "before a chunk" else "does not decompress")
    result = recover(damaged)
    (loss,) = result.lost
    kept = sum(result.messages.values())
    assert result.chunks_skipped == 1 and result.chunks_kept == len(chunks) - 1
    assert kept + loss.messages == stats.message_count == kept + result.messages_lost
    assert loss.start <= max(at, chunk.chunk_start_offset) and loss.end >= chunk.chunk_start_offset + \
        chunk.chunk_length
    assert (loss.start_ns, loss.end_ns, loss.exact) == (chunk.message_start_time, chunk.message_end_time, True)
    # what was kept is exactly the messages outside the lost chunk
    original, run, scan = read_run(path), read_run(result.target), scan_file(path)
    lost = {(m.channel_id, m.sequence) for m in chunk_messages(path, chunk)}
    assert len(lost) == loss.messages
    for stream in ("pose", "wrench", "image", "truth"):
        cid = {c.topic: cid for cid, c in scan.channels.items()}[CHANNEL_BY_STREAM[stream].topic]
        keep = [(cid, m.sequence) not in lost for m in scan.messages[cid]]
        pd.testing.assert_frame_equal(run.streams[stream], original.streams[stream][keep].reset_index(drop=True))
    meta = {m.name: m.metadata for m in scan_file(result.target).metadata}["recovery"]
    assert f"bytes {loss.start}..{loss.end} lost" in meta["lost"] and meta["messages_lost"] == str(loss.messages)
    cli = runner.invoke(app, ["doctor", str(damaged), "--recover", "--out", str(tmp_path / "cli.mcap")])
    said = " ".join(cli.output.split())  # the log handler wraps long lines
    assert f"bytes {loss.start}..{loss.end} lost" in said and f"{loss.messages} messages" in said, cli.output
    assert "Traceback" not in cli.output


def test_damage_in_a_crashed_file_is_bounded_by_its_neighbours(make_run, tmp_path):
    """Without a summary (a crash), the lost log times are bounded by the intact chunks on either side."""
    path, _ = make_run(n=1600)
    chunks = summary(path).chunk_indexes
    chunk = chunks[3]

    def zero_and_cut(data):
        data[chunk.chunk_start_offset + 100 : chunk.chunk_start_offset + 4196] = bytes(4096)
        del data[chunks[8].chunk_start_offset + 50 :]

    result = recover(damage(path, tmp_path / "crash.mcap.partial", zero_and_cut))
    first, tail = result.lost
    assert (first.start_ns, first.end_ns, first.exact) == (chunk.message_start_time, chunk.message_end_time, True)
    assert first.messages is None and result.messages_lost is None  # no summary to count them
    assert tail.tail and tail.start == chunks[8].chunk_start_offset and tail.start_ns == chunks[7].message_end_time
    assert "interrupted" in result.problems[-1].message
    assert result.chunks_kept == 7


def test_duplicated_chunk_is_kept_once(make_run, tmp_path):
    path, _ = make_run(n=1000)
    chunk = summary(path).chunk_indexes[2]
    start, end = chunk.chunk_start_offset, chunk.chunk_start_offset + chunk.chunk_length

    def duplicate(data):
        data[end:end] = data[start:end]

    damaged = damage(path, tmp_path / "dup.mcap", duplicate)
    with pytest.raises(errors.RecordingError):
        read_run(damaged)
    result = recover(damaged)
    same_run(read_run(result.target), read_run(recover(path, tmp_path / "clean.mcap").target))


# --- the doctor checks what the format promises --------------------------------------------------------------


def test_summary_crc(make_run, tmp_path):
    """A flipped bit in the summary's schema name: info and doctor refuse instead of showing a wrong name."""
    path, _ = make_run()
    data = path.read_bytes()
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]  # the footer's first field
    at = data.rfind(b"geometry_msgs/msg/PoseStamped") + len("geometry_msgs/msg/PoseStampe")
    assert at > summary_start  # the schema record the summary repeats

    def flip(d):
        d[at] ^= 0x20  # PoseStamped -> PoseStampeD

    damaged = damage(path, tmp_path / "summary.mcap", flip)
    one_line(damaged, errors.CorruptError, "summary section CRC does not match")
    info = runner.invoke(app, ["info", str(damaged)])
    assert info.exit_code == 2 and "summary section CRC does not match" in info.output, info.output
    assert "PoseStampeD" not in info.output
    result = recover(damaged)
    assert sum(result.messages.values()) == summary(path).statistics.message_count
    assert check(result.target).ok


def test_schema_text_is_format_v1s(make_run, tmp_path):
    path, _ = make_run()
    edited = rewrite(path, tmp_path / "schema.mcap", schema=lambda name, data: data.replace(b"float64 x", b"float32 x"))
    one_line(edited, errors.FormatError, "the text of schema 'geometry_msgs/msg/PoseStamped' is not format v1's")


def test_messages_on_an_undeclared_channel(make_run, tmp_path):
    path, _ = make_run()
    stray = [scan_file(path).messages[1][0]]
    stray = [dataclasses.replace(stray[0], channel_id=42)]
    one_line(rewrite(path, tmp_path / "stray.mcap", extra=stray), errors.CorruptError,
             "1 messages on channel id 42, which no channel record declares")


@pytest.mark.parametrize("stream", ["wrench", "image", "truth"])
def test_bytes_after_the_cdr_payload(make_run, tmp_path, stream):
    path, _ = make_run()
    topic = CHANNEL_BY_STREAM[stream].topic
    count = [0]

    def pad(t, m):
        count[0] += t == topic
        return dataclasses.replace(m, data=m.data + b"\x00" * 4) if t == topic and count[0] == 3 else m

    one_line(rewrite(path, tmp_path / "pad.mcap", message=pad), errors.CorruptError,
             f"message 2 of {topic} (t=")
    assert "4 bytes after its CDR payload" in check(tmp_path / "pad.mcap").problems[0].message


def test_publish_time_going_backwards(make_run, tmp_path):
    path, _ = make_run()
    topic = CHANNEL_BY_STREAM["wrench"].topic

    def edit(t, m):
        return dataclasses.replace(m, publish_time=0) if t == topic and m.sequence == 5 else m

    one_line(rewrite(path, tmp_path / "pub.mcap", message=edit), errors.StreamError,
             f"publish times go backwards in {topic} at message 5")


def test_one_stream_far_off_the_others(make_run, tmp_path):
    path, _ = make_run()
    topic = CHANNEL_BY_STREAM["truth"].topic
    years = int(200 * 365.25 * 24 * 3600 * 1e9)

    def edit(t, m):
        return dataclasses.replace(m, log_time=m.log_time + years) if t == topic else m

    one_line(rewrite(path, tmp_path / "far.mcap", message=edit), errors.StreamError,
             f"log times of {topic} (")
    message = [p.message for p in check(tmp_path / "far.mcap").problems]
    assert any("200.0 years" in m for m in message), message


def test_log_time_past_2262_is_one_line(make_run, tmp_path):
    path, _ = make_run()
    topic = CHANNEL_BY_STREAM["wrench"].topic

    def edit(t, m):
        return dataclasses.replace(m, log_time=2**64 - 1) if t == topic and m.sequence == 299 else m

    one_line(rewrite(path, tmp_path / "late.mcap", message=edit), errors.StreamError, "log time")


def test_names_that_are_not_the_domains(make_run, tmp_path):
    path, _ = make_run()
    truth, primitive = CHANNEL_BY_STREAM["truth"].topic, CHANNEL_BY_STREAM["primitive"].topic

    def rename(t, m):
        if t == truth and m.sequence == 1:
            stamp, frame, _, predicates, measures = cdr.decode_symbolic_state(m.data)
            return dataclasses.replace(m, data=cdr.encode_symbolic_state(stamp, frame, "Flying", predicates, measures))
        if t == primitive and m.sequence == 0:
            stamp, frame, _, index, params = cdr.decode_primitive(m.data)
            return dataclasses.replace(m, data=cdr.encode_primitive(stamp, frame, "Dance", index, params))
        return m

    renamed = rewrite(path, tmp_path / "names.mcap", message=rename)
    read_run(renamed)  # the reader does not parse the domain
    problems = [p.message for p in check(renamed).problems]
    assert any(f"{truth} has states ['Flying']" in p for p in problems), problems
    assert any(f"{primitive} has primitive names ['Dance']" in p for p in problems), problems
    one_line(renamed, errors.StreamError, "that are not the domain's", strict=False)


@pytest.mark.parametrize("text, pattern", [(b"states: [unclosed\n", "domain.yaml does not parse"),
                                           (b"name: \xff\xfe broken\n", "domain.yaml is not UTF-8 text")])
def test_a_garbage_domain_attachment(make_run, tmp_path, text, pattern):
    from nistbench.dataset.frames import run_frames

    path, _ = make_run()
    damaged = rewrite(path, tmp_path / "domain.mcap", attachment=lambda name, data: text if name == "domain.yaml"
                      else data)
    run = read_run(damaged)
    with pytest.raises(errors.DomainError):
        _ = run.domain
    with pytest.raises(errors.DomainError):  # the frames table (and export) read the domain: one line too
        run_frames(run)
    one_line(damaged, errors.FormatError, pattern, strict=False)


def test_a_garbage_source_config(make_run, tmp_path):
    path, _ = make_run()
    damaged = rewrite(path, tmp_path / "config.mcap", attachment=lambda name, data: b"{not json"
                      if name == "source_config.json" else data)
    one_line(damaged, errors.FormatError, "source_config.json is not JSON", strict=False)
