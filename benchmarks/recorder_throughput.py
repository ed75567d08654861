"""MCAP write throughput of nistbench's Recorder against the bare ``mcap`` Writer, on the same messages.

The workload (built once, before any timing): ``--duration`` seconds of pose, twist and wrench at 500 Hz each and
128x128 JPEG wrist-camera frames at 10 Hz, serialized with nistbench's CDR codecs and interleaved in time order,
plus one ``primitive`` message at t0 (a required channel of format v1, so that the Recorder's file passes
``read_run``). Every variant writes a ZSTD-compressed, CRC-checked MCAP file with 1 MiB chunks into a temporary
directory; the variants are interleaved in each repeat and the files are deleted as soon as they are timed.

Variants:
  bare              mcap.writer.Writer: open, start, register, add_message each message, finish, close.
  bare+flush1s      the same, plus writer.flush() every 1 s of log time (the Recorder's crash-safety policy).
  bare+flush1s+fsync  the same, plus fsync before close (the Recorder fsyncs in close()).
  recorder          Recorder(clock="stamp") + write_serialized() for each message + close().
  recorder typed    Recorder pose()/twist()/wrench()/image()/primitive(), serialization included (informative).
  mcap-ros2         mcap_ros2.writer.Writer.write_message() on message dicts (informative; skipped if it fails).

The goal (project): ``recorder`` within 1.3x of ``bare`` (median wall time); a ratio over it prints a WARNING
line (timings on a shared machine vary; the exit status does not depend on them). Exit status 1 when a written
file fails its read-back check (the message names the file and the check), 0 otherwise.

    python benchmarks/recorder_throughput.py [--repeats 5] [--quick]
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import mcap
import numpy as np
from mcap.writer import CompressionType, Writer
from rich.console import Console
from rich.table import Table

from nistbench import __version__ as nistbench_version
from nistbench.recording import Recorder, RunInfo, read_run
from nistbench.recording.cdr import encode_compressed_image, encode_primitive, encode_stamped, split_stamp
from nistbench.recording.schema import (
    BOARD_FRAME,
    CAMERA_FRAME,
    CHANNEL_BY_STREAM,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    SENSOR_FRAME,
    message_definition,
)

T0_NS = 1_700_000_000_000_000_000
CHUNK_SIZE = 1 << 20
FLUSH_INTERVAL_NS = 1_000_000_000
GOAL = 1.3
STREAMS = ("primitive", "pose", "twist", "wrench", "image")  # registration order of the bare writers
PRIMITIVE_NAME = "Prepare"


# --- workload ------------------------------------------------------------------------------------------------


@dataclass
class Workload:
    duration_s: float
    # (stream, t_ns, cdr bytes, sequence within the stream), in time order
    serialized: list[tuple[str, int, bytes, int]] = field(default_factory=list)
    # (stream, args of the Recorder's typed method), same order
    typed: list[tuple[str, tuple]] = field(default_factory=list)
    # (stream, message dict for mcap-ros2-support, t_ns), same order
    dicts: list[tuple[str, dict, int]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    payload_bytes: int = 0
    jpeg_sizes: list[int] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.serialized)


def _synthetic_jpegs(count: int = 4, size: int = 128) -> list[bytes]:
    """A few 128x128 RGB frames (gradient, a moving disc, sensor-like noise), JPEG quality 90, encoded once."""
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    out = []
    for k in range(count):
        r = 80 + 100 * xx / size
        g = 60 + 120 * yy / size
        b = np.full_like(r, 90.0)
        cx, cy = 40 + 12 * k, 64 + 6 * k
        disc = (xx - cx) ** 2 + (yy - cy) ** 2 < 20**2
        r[disc], g[disc], b[disc] = 200, 200, 210
        rgb = np.stack([r, g, b], axis=-1) + rng.normal(0, 6, (size, size, 3))
        rgb = np.clip(rgb, 0, 255).astype(np.uint8)
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        out.append(jpeg.tobytes())
    return out


def _header(t_ns: int, frame_id: str) -> dict:
    sec, nsec = split_stamp(t_ns)
    return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id}


def _xyz(v) -> dict:
    return {"x": v[0], "y": v[1], "z": v[2]}


def build_workload(duration_s: float) -> Workload:
    wl = Workload(duration_s)
    jpegs = _synthetic_jpegs()
    wl.jpeg_sizes = [len(j) for j in jpegs]
    n_fast = int(round(duration_s * 500))
    period_fast = 2_000_000  # 500 Hz
    period_image = 100_000_000  # 10 Hz
    fast_per_image = period_image // period_fast

    s = np.arange(n_fast) * (period_fast / 1e9)
    pos = np.stack([0.45 + 0.05 * np.sin(0.5 * s), 0.02 * np.cos(0.3 * s), 0.12 - 0.001 * s], axis=1)
    half = 0.05 * np.sin(0.2 * s) / 2  # half the angle of a small rotation about z
    zero = np.zeros_like(s)
    quat = np.stack([zero, zero, np.sin(half), np.cos(half)], axis=1)  # x, y, z, w
    vel = np.gradient(pos, axis=0) / (period_fast / 1e9)
    ang = np.stack([zero, zero, 0.05 * 0.2 * np.cos(0.2 * s)], axis=1)
    rng = np.random.default_rng(1)
    force = np.stack([0.3 * np.sin(3 * s), 0.2 * np.cos(2 * s), -5.0 - 2 * np.sin(0.7 * s)], axis=1)
    force += rng.normal(0, 0.05, force.shape)
    torque = 0.05 * force[:, [1, 0, 2]] + rng.normal(0, 0.002, force.shape)
    pos, quat, vel, ang, force, torque = (a.tolist() for a in (pos, quat, vel, ang, force, torque))

    seq = {name: 0 for name in STREAMS}

    def add(stream: str, t_ns: int, data: bytes, typed_args: tuple, msg: dict) -> None:
        wl.serialized.append((stream, t_ns, data, seq[stream]))
        wl.typed.append((stream, typed_args))
        wl.dicts.append((stream, msg, t_ns))
        seq[stream] += 1
        wl.payload_bytes += len(data)

    add("primitive", T0_NS, encode_primitive(T0_NS, BOARD_FRAME, PRIMITIVE_NAME, 0, {}),
        (T0_NS, PRIMITIVE_NAME, {}),
        {"header": _header(T0_NS, BOARD_FRAME), "name": PRIMITIVE_NAME, "index": 0,
         "param_names": [], "param_values": []})
    for i in range(n_fast):
        t = T0_NS + i * period_fast
        p, q = tuple(pos[i]), tuple(quat[i])
        add("pose", t, encode_stamped(t, BOARD_FRAME, (*p, *q)), (t, p, q),
            {"header": _header(t, BOARD_FRAME),
             "pose": {"position": _xyz(p), "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}})
        v, w = tuple(vel[i]), tuple(ang[i])
        add("twist", t, encode_stamped(t, BOARD_FRAME, (*v, *w)), (t, v, w),
            {"header": _header(t, BOARD_FRAME), "twist": {"linear": _xyz(v), "angular": _xyz(w)}})
        f, tq = tuple(force[i]), tuple(torque[i])
        add("wrench", t, encode_stamped(t, SENSOR_FRAME, (*f, *tq)), (t, f, tq),
            {"header": _header(t, SENSOR_FRAME), "wrench": {"force": _xyz(f), "torque": _xyz(tq)}})
        if i % fast_per_image == 0:
            jpeg = jpegs[(i // fast_per_image) % len(jpegs)]
            add("image", t, encode_compressed_image(t, CAMERA_FRAME, "jpeg", jpeg), (t, jpeg),
                {"header": _header(t, CAMERA_FRAME), "format": "jpeg", "data": jpeg})
    wl.counts = dict(seq)
    return wl


# --- variants (each returns its wall time in seconds, from opening the file to the file closed) ---------------


def _register(writer: Writer) -> dict[str, int]:
    ids = {}
    for stream in STREAMS:
        spec = CHANNEL_BY_STREAM[stream]
        schema_id = writer.register_schema(spec.schema, SCHEMA_ENCODING, message_definition(spec.schema).encode())
        ids[stream] = writer.register_channel(spec.topic, MESSAGE_ENCODING, schema_id,
                                              {"offered_qos_profiles": spec.qos})
    return ids


def _bare(path: Path, wl: Workload, *, flush: bool, fsync: bool) -> float:
    start = time.perf_counter()
    f = open(path, "wb")
    writer = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD, enable_crcs=True,
                    enable_data_crcs=True)
    writer.start(profile="ros2")
    ids = _register(writer)
    add = writer.add_message
    if not flush:
        for stream, t_ns, data, sequence in wl.serialized:
            add(ids[stream], t_ns, data, t_ns, sequence)
    else:  # the Recorder's data-time policy: end the chunk and flush every FLUSH_INTERVAL_NS of log time
        last_flush = None
        for stream, t_ns, data, sequence in wl.serialized:
            add(ids[stream], t_ns, data, t_ns, sequence)
            if last_flush is None:
                last_flush = t_ns
            elif t_ns - last_flush >= FLUSH_INTERVAL_NS:
                writer.flush()
                last_flush = t_ns
    writer.finish()
    if fsync:
        f.flush()
        os.fsync(f.fileno())
    f.close()
    return time.perf_counter() - start


def bare(path: Path, wl: Workload) -> float:
    return _bare(path, wl, flush=False, fsync=False)


def bare_flush(path: Path, wl: Workload) -> float:
    return _bare(path, wl, flush=True, fsync=False)


def bare_flush_fsync(path: Path, wl: Workload) -> float:
    return _bare(path, wl, flush=True, fsync=True)


def _run_info(path: Path) -> RunInfo:
    return RunInfo(run_id=path.stem, task="bench", source="scripted", start_time_ns=T0_NS)


_last_stats = None  # RecorderStats of the last recorder() run, read after timing


def recorder(path: Path, wl: Workload) -> float:
    global _last_stats
    start = time.perf_counter()
    rec = Recorder(path, run=_run_info(path), clock="stamp")
    write = rec.write_serialized
    for stream, t_ns, data, _ in wl.serialized:
        write(stream, t_ns, data)
    rec.close()
    elapsed = time.perf_counter() - start
    _last_stats = rec.stats
    return elapsed


def recorder_typed(path: Path, wl: Workload) -> float:
    start = time.perf_counter()
    rec = Recorder(path, run=_run_info(path), clock="stamp")
    methods = {"pose": rec.pose, "twist": rec.twist, "wrench": rec.wrench, "image": rec.image,
               "primitive": rec.primitive}
    for stream, args in wl.typed:
        methods[stream](*args)
    rec.close()
    return time.perf_counter() - start


def mcap_ros2(path: Path, wl: Workload) -> float:
    from mcap_ros2.writer import Writer as Ros2Writer

    start = time.perf_counter()
    f = open(path, "wb")
    writer = Ros2Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD, enable_crcs=True)
    schemas = {}
    for stream in STREAMS:
        spec = CHANNEL_BY_STREAM[stream]
        schemas[stream] = (spec.topic, writer.register_msgdef(spec.schema, message_definition(spec.schema)))
    write = writer.write_message
    for stream, msg, t_ns in wl.dicts:
        topic, schema = schemas[stream]
        write(topic, schema, msg, log_time=t_ns, publish_time=t_ns)
    writer.finish()
    f.close()
    return time.perf_counter() - start


@dataclass
class Variant:
    name: str
    fn: Callable[[Path, Workload], float]
    note: str
    times: list[float] = field(default_factory=list)


# --- checks (outside timing) ----------------------------------------------------------------------------------


def _mcap_counts(path: Path) -> dict[str, int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.id: c.topic for c in summary.channels.values()}
    stream_of = {spec.topic: name for name, spec in CHANNEL_BY_STREAM.items()}
    return {stream_of[topics[cid]]: n for cid, n in summary.statistics.channel_message_counts.items()}


def verify(tmp: Path, wl: Workload, console: Console) -> dict:
    """Write each kind of file once, untimed, and check that it reads back with the expected content."""
    info = {}
    for name, fn in (("recorder", recorder), ("recorder-typed", recorder_typed)):
        path = tmp / f"verify-{name}.mcap"
        fn(path, wl)
        if name == "recorder":
            info["recorder_stats"] = _last_stats
        run = read_run(path)
        got = {s: len(df) for s, df in run.streams.items() if len(df)}
        if name == "recorder-typed":  # format v1.1: pose() also writes the pose on /tf
            if got.pop("tf", None) != wl.counts["pose"]:
                raise SystemExit(f"ERROR: {name} file has no /tf message per pose")
        if got != wl.counts:
            raise SystemExit(f"ERROR: {name} file reads back with {got}, expected {wl.counts}")
        pose_times = [t for stream, t, _, _ in wl.serialized if stream == "pose"]
        if (int(run.pose["t_ns"].iloc[0]), int(run.pose["stamp_ns"].iloc[-1])) != (pose_times[0], pose_times[-1]):
            raise SystemExit(f"ERROR: {name} file has wrong pose times")
        first_jpeg = next(args[1] for stream, args in wl.typed if stream == "image")
        if run.images["data"].iloc[0] != first_jpeg:
            raise SystemExit(f"ERROR: {name} file has a different first JPEG")
        info[name] = path.stat().st_size
        path.unlink()
    path = tmp / "verify-bare.mcap"
    bare_flush(path, wl)
    if _mcap_counts(path) != wl.counts:
        raise SystemExit(f"ERROR: bare writer file has counts {_mcap_counts(path)}, expected {wl.counts}")
    info["bare+flush1s"] = path.stat().st_size
    path.unlink()
    bare(path, wl)
    info["bare"] = path.stat().st_size
    path.unlink()
    try:
        mcap_ros2(path, wl)
        if _mcap_counts(path) != wl.counts:
            raise RuntimeError(f"counts {_mcap_counts(path)}, expected {wl.counts}")
        info["mcap-ros2"] = path.stat().st_size
    except Exception as exc:  # informative variant only
        console.print(f"NOTE: mcap-ros2-support writer skipped: {type(exc).__name__}: {exc}")
    finally:
        path.unlink(missing_ok=True)
    return info


# --- main -----------------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=None, help="timed runs of each variant (default 5)")
    parser.add_argument("--duration", type=float, default=None, help="seconds of data (default 60)")
    parser.add_argument("--quick", action="store_true", help="10 s of data, 2 repeats")
    parser.add_argument("--skip-informative", action="store_true",
                        help="time only bare, bare+flush1s(+fsync) and recorder")
    args = parser.parse_args(argv)
    repeats = max(1, args.repeats or (2 if args.quick else 5))
    duration = max(1.0, args.duration or (10.0 if args.quick else 60.0))
    console = Console(width=max(Console().width, 132))  # the table fits when piped to a file

    build_start = time.perf_counter()
    wl = build_workload(duration)
    gc.collect()
    gc.freeze()  # keep the (large, immortal) workload out of the cyclic GC's scans in every variant alike
    console.print(
        f"workload: {duration:g} s, {wl.n} messages ({', '.join(f'{k} {v}' for k, v in wl.counts.items())}), "
        f"{wl.payload_bytes / 1e6:.2f} MB CDR payload, JPEG {min(wl.jpeg_sizes)}-{max(wl.jpeg_sizes)} B; "
        f"built in {time.perf_counter() - build_start:.1f} s")
    console.print(f"python {platform.python_version()}, {os.cpu_count()} CPUs, mcap {mcap.__version__}, "
                  f"nistbench {nistbench_version}, {repeats} repeats, load average "
                  f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")

    variants = [
        Variant("bare", bare, "mcap Writer, add_message, finish"),
        Variant("bare+flush1s", bare_flush, "+ flush() every 1 s of log time"),
        Variant("bare+flush1s+fsync", bare_flush_fsync, "+ fsync before close"),
        Variant("recorder", recorder, "Recorder.write_serialized"),
    ]
    if not args.skip_informative:
        variants += [Variant("recorder typed", recorder_typed, "pose()/twist()/wrench()/image(), incl. CDR"),
                     Variant("mcap-ros2", mcap_ros2, "mcap_ros2 write_message(dict), incl. CDR")]

    with tempfile.TemporaryDirectory(prefix="nistbench-bench-") as tmpdir:
        tmp = Path(tmpdir)
        sizes = verify(tmp, wl, console)
        if "mcap-ros2" not in sizes:
            variants = [v for v in variants if v.name != "mcap-ros2"]
        stats = sizes.pop("recorder_stats")
        console.print("verified: Recorder files (write_serialized and typed) read back with read_run with the "
                      "expected message counts; bare files have the expected counts; Recorder made "
                      f"{stats.flushes} flushes, max backlog {stats.max_backlog} messages")
        for r in range(repeats):
            order = variants[r % len(variants):] + variants[: r % len(variants)]  # rotate to spread drift
            for k, v in enumerate(order):
                path = tmp / f"r{r}-{k}.mcap"
                gc.collect()
                v.times.append(v.fn(path, wl))
                path.unlink()
            console.print(f"repeat {r + 1}/{repeats}: " + ", ".join(f"{v.name} {v.times[-1]:.3f} s" for v in variants))

    base = statistics.median(next(v for v in variants if v.name == "bare").times)
    table = Table(title=f"MCAP write throughput, {duration:g} s of data, {wl.n} msgs, "
                        f"{wl.payload_bytes / 1e6:.1f} MB, median/min of {repeats}")
    for col in ("variant", "median s", "min s", "msgs/s median", "msgs/s best", "MB/s median", "MB/s best",
                "time/bare", "file MB"):
        table.add_column(col, justify="left" if col == "variant" else "right")
    for v in variants:
        med, best = statistics.median(v.times), min(v.times)
        size = sizes.get(v.name) or sizes.get("recorder" if v.name.startswith("recorder") else "bare+flush1s")
        table.add_row(v.name, f"{med:.3f}", f"{best:.3f}", f"{wl.n / med:,.0f}", f"{wl.n / best:,.0f}",
                      f"{wl.payload_bytes / 1e6 / med:.1f}", f"{wl.payload_bytes / 1e6 / best:.1f}",
                      f"{med / base:.2f}x", f"{size / 1e6:.2f}" if size else "")
    console.print(table)

    rec_med = statistics.median(next(v for v in variants if v.name == "recorder").times)
    flush_med = statistics.median(next(v for v in variants if v.name == "bare+flush1s").times)
    ratio = rec_med / base
    print(f"ratio recorder/bare+flush1s: {rec_med / flush_med:.2f}x (same flush policy, informative)")
    print(f"ratio recorder/bare: {ratio:.2f}x (goal <= {GOAL}x)")
    if not math.isfinite(ratio) or ratio > GOAL:
        print(f"WARNING: Recorder is {ratio:.2f}x slower than the bare mcap Writer, over the {GOAL}x goal")
    return 0


if __name__ == "__main__":
    sys.exit(main())  # a failed check raises SystemExit(message): the message on stderr, exit status 1
