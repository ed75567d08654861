"""The Recorder: writes one run as a format-v1.1 MCAP file from a live control loop, a simulator or a replay.

The caller's thread only validates and serializes a sample (a few microseconds) and appends it to a queue; a
writer thread compresses, writes and flushes. Crash safety: the file is written as ``RUN.mcap.partial`` and
renamed to ``RUN.mcap`` when closed. With the receive clock (a live robot) a kill -9 loses at most
``flush_interval_s`` of data: the writer ends a chunk and flushes it to the OS once it spans ``FLUSH_LEAD`` x
``flush_interval_s`` of log time, of wall time or of any stream's sample times, which leaves the rest of the
interval for compressing and writing the chunk before the data not yet in the file spans ``flush_interval_s``. With the stamp clock (simulation,
replay) a chunk ends every ``flush_interval_s`` of data exactly, so chunk boundaries, and the bytes, depend on
the data alone. ``nistbench doctor RUN.mcap.partial --recover`` rebuilds a readable file from what was flushed.
"""

from __future__ import annotations

import collections
import json
import math
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
from mcap.writer import CompressionType, Writer

from nistbench import __version__
from nistbench.errors import RecorderError
from nistbench.recording import cdr, jpeg, rosbag2
from nistbench.recording.metadata import OUTCOMES, RunInfo, TaskInfo
from nistbench.recording.schema import (
    BOARD_FRAME,
    CAMERA_FRAME,
    CHANNELS,
    EE_FRAME,
    FORMAT_VERSION,
    MAX_IMAGE_PIXELS,
    MESSAGE_ENCODING,
    PROFILE,
    SCHEMA_ENCODING,
    QOS_VOLATILE,
    SENSOR_FRAME,
    channels_of,
    message_definition,
    type_hash,
)

PARTIAL_SUFFIX = ".partial"
# With the receive clock a chunk covers this fraction of flush_interval_s: 0.2 s of the default 1 s for ending,
# compressing and writing it (a few ms, tens on a loaded machine) before the unflushed data spans the interval.
FLUSH_LEAD = 0.8
Clock = Literal["receive", "stamp"]
_encoders_ready = False


def prepare_encoders() -> None:
    """Import and warm the JPEG encoder (OpenCV) in the calling thread, once per process.

    The writer thread encodes image arrays; if it were the first to ``import cv2`` (0.1 s warm, seconds on a
    cold disk or a busy machine) the first chunk's flush would wait that long behind it, and a kill -9 in that
    time would lose more than ``flush_interval_s``. The Recorder calls this before its writer thread starts."""
    global _encoders_ready
    if _encoders_ready:
        return
    try:
        jpeg.encode(np.zeros((8, 8, 3), np.uint8), 90)
    except ImportError:  # no OpenCV: JPEG bytes still record; an array image fails when encoded, as before
        pass
    _encoders_ready = True


def start_writer(stream, *, chunk_size: int = 1 << 20, profile: str = PROFILE, note: str = "") -> Writer:
    """An mcap Writer with the options of format v1 (zstd chunks, chunk and data-section CRCs, every index and
    the summary), started with the ``ros2`` profile."""
    writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_crcs=True,
                    enable_data_crcs=True)
    writer.start(profile=profile, library=f"nistbench {__version__}{note}")
    return writer


def partial_path(path: str | Path) -> Path:
    """Where a recording lives while it is being written."""
    path = Path(path)
    return path.with_name(path.name + PARTIAL_SUFFIX)


@dataclass(frozen=True)
class Transform:
    """A fixed transform of the TF tree: the pose of frame ``child`` in frame ``parent``, translation (m) and
    unit quaternion (x, y, z, w). A run's are written once, on ``/tf_static``, when recording starts."""

    parent: str
    child: str
    translation_m: Sequence[float]
    rotation_xyzw: Sequence[float]

    def row(self, t_ns: int) -> tuple:
        values = (*map(float, self.translation_m), *map(float, self.rotation_xyzw))
        if not self.parent or not self.child or self.parent == self.child:
            raise RecorderError(f"transform {self.parent!r} -> {self.child!r}: two different, non-empty frames")
        if len(values) != 7 or not _finite(values):
            raise RecorderError(f"transform {self.parent} -> {self.child} needs 3 finite translation and 4 "
                                f"quaternion values, got {list(values)}")
        if abs(math.hypot(*values[3:]) - 1.0) > 1e-6:
            raise RecorderError(f"transform {self.parent} -> {self.child}: the rotation is not a unit quaternion "
                                f"(norm {math.hypot(*values[3:]):.9g})")
        return (int(t_ns), self.parent, self.child, *values)


@dataclass(frozen=True)
class RecorderStats:
    """Counters of a recording: messages accepted per stream, the most messages that waited for the writer
    thread at once, and how many chunks were flushed to the OS."""

    messages: dict[str, int]
    max_backlog: int
    flushes: int


class _Channel:
    __slots__ = ("first_log_ns", "last_log_ns", "last_stamp_ns", "sequence")

    def __init__(self) -> None:
        self.first_log_ns = -(2**63)
        self.last_log_ns = -(2**63)
        self.last_stamp_ns = -(2**63)
        self.sequence = 0


def _finite(values: Sequence[float]) -> bool:
    return all(map(math.isfinite, values))


class Recorder:
    """Writes a run to ``path`` (``.mcap``); use as a context manager or call :meth:`close`.

    ``clock="receive"`` sets each message's MCAP log_time to the wall clock when the call arrives (a live
    robot); ``clock="stamp"`` sets it to the sample's own time (simulation, replay), which keeps files
    reproducible. Every sample time ``t_ns`` is the source time in ns since the Unix epoch; it becomes the
    header stamp. All sample methods are thread-safe, refuse NaN/inf and times going backwards within a
    stream (:class:`RecorderError`; a truth sample that does not fit the domain: :class:`DomainError`), and
    raise :class:`RecorderError` if the writer thread has failed. An exception inside ``with Recorder(...)``
    leaves a finished file at ``RUN.mcap.partial``: readable, but never mistaken for a completed run.

    ``static_transforms`` are the fixed transforms of the run's TF tree (:class:`Transform`: e.g. the end-effector
    to its force/torque sensor and camera), written once on ``/tf_static`` when recording starts; every pose is
    also written on ``/tf`` as ``frame_id -> end_effector``. The outcome ``run`` is created with is written at
    close unless :meth:`set_outcome` sets another; the ``rosbag2`` metadata record is written at close.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        run: RunInfo,
        task: TaskInfo | None = None,
        domain=None,
        source_config: Mapping | None = None,
        overwrite: bool = False,
        clock: Clock = "receive",
        chunk_size: int = 1 << 20,
        flush_interval_s: float = 1.0,
        jpeg_quality: int = 90,
        closed_loop: bool = False,
        extra_channels: Mapping[str, tuple[str, str]] | None = None,
        static_transforms: Sequence[Transform] = (),
    ) -> None:
        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise RecorderError("a recording's file name must end in .mcap", path=self.path)
        self._partial = partial_path(self.path)
        for existing in (self.path, self._partial):
            if existing.exists() and not overwrite:
                raise RecorderError("file exists; pass overwrite=True to replace it", path=existing)
        if clock not in ("receive", "stamp"):
            raise RecorderError(f"clock must be 'receive' or 'stamp', got {clock!r}")
        self.run = run
        self.task = task
        self.domain = domain
        self._stamp_clock = clock == "stamp"
        self._wall_minus_mono = time.time_ns() - time.monotonic_ns()
        self._jpeg_quality = int(jpeg_quality)
        self._flush_interval_ns = int(flush_interval_s * 1e9)
        self._specs = list(channels_of(FORMAT_VERSION, closed_loop=closed_loop))
        self._channels = {spec.stream: _Channel() for spec in self._specs}
        self._lock = threading.Lock()
        self._queue: collections.deque = collections.deque()
        self._closing = False
        self._closed = False
        self._error: BaseException | None = None
        self._primitive_index = 0
        self._outcome: str | None = None if run.outcome == "incomplete" else run.outcome  # kept unless set again
        self._notes = run.notes
        self._last_stamp_ns = -(2**63)
        self._extra_types: dict[str, str] = {}
        self._max_backlog = 0
        self._flushes = 0
        self._frame_size: tuple[int, int] | None = None  # (width, height) of every frame, once one is known
        self._frame_size_from = ""

        rows = [t.row(0) for t in static_transforms]  # refused before anything is written
        children = [r[2] for r in rows]
        if len(set(children)) != len(children):
            raise RecorderError(f"static transforms name a child frame twice: {children}")

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self._partial, "wb")
        self._writer = start_writer(self._file, chunk_size=chunk_size)
        # the first ``run`` record says incomplete whatever the run says: a file that is never closed was not
        # finished (the outcome given is written at close)
        self._writer.add_metadata(RunInfo.metadata_name, replace(run, outcome="incomplete").to_metadata())
        if task is not None:
            self._writer.add_metadata(TaskInfo.metadata_name, task.to_metadata())
        now = run.start_time_ns if self._stamp_clock else time.time_ns()  # stamp clock: no wall time in the file
        if domain is not None:
            self._writer.add_attachment(now, now, "domain.yaml", "application/yaml", domain.source_text.encode())
        if source_config is not None:
            self._writer.add_attachment(now, now, "source_config.json", "application/json",
                                        json.dumps(source_config, indent=2, sort_keys=True).encode())
        self._file.flush()
        # Every channel is registered up front, in format order, so channel ids are the same in every file and
        # recovery can rebuild a channel record that was lost with a damaged chunk: v1's seven, the TF tree's two
        # (ids 8 and 9), then a closed-loop recording's belief and decision channels (10 and 11).
        self._channel_ids = {spec.stream: self._register(spec) for spec in self._specs}

        # Extra channels (an imported bag's other topics) follow the format's, in the order given.
        for topic, (schema_name, schema_text) in (extra_channels or {}).items():
            self._add_extra_channel(topic, schema_name, schema_text)
        if rows:
            self._put("tf_static", now, cdr.encode_tf_message([(now, *r[1:]) for r in rows]))
        prepare_encoders()  # no lazy import in the writer thread holds back its first flush
        self._thread = threading.Thread(target=self._drain, name=f"nistbench-recorder-{run.run_id}", daemon=True)
        self._thread.start()

    @property
    def stats(self) -> RecorderStats:
        return RecorderStats({name: c.sequence for name, c in self._channels.items()}, self._max_backlog,
                             self._flushes)

    # --- context manager ---------------------------------------------------------------------------------

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # An exception in the recording loop: the file is finished (readable, outcome as set or "incomplete")
        # but keeps its .partial name, so a dataset never mistakes an interrupted run for a finished one.
        self.close(keep_partial=exc_type is not None)

    # --- samples -----------------------------------------------------------------------------------------

    def pose(self, t_ns: int, position_m: Sequence[float], orientation_xyzw: Sequence[float],
             *, frame_id: str = BOARD_FRAME) -> None:
        """End-effector pose in the board frame: position (m) and unit quaternion (x, y, z, w); written on
        ``/robot/ee_pose`` and, as the transform ``frame_id -> end_effector``, on ``/tf``."""
        values = (*map(float, position_m), *map(float, orientation_xyzw))
        if len(values) != 7:
            raise RecorderError("pose needs 3 position and 4 quaternion values")
        self._check_finite("pose", values)
        self._put("pose", t_ns, cdr.encode_stamped(t_ns, frame_id, values))
        self._put("tf", t_ns, cdr.encode_tf_single(int(t_ns), frame_id, EE_FRAME, values))

    def twist(self, t_ns: int, linear_mps: Sequence[float], angular_radps: Sequence[float],
              *, frame_id: str = BOARD_FRAME) -> None:
        """End-effector velocity in the board frame: linear (m/s) and angular (rad/s)."""
        values = (*map(float, linear_mps), *map(float, angular_radps))
        if len(values) != 6:
            raise RecorderError("twist needs 3 linear and 3 angular values")
        self._check_finite("twist", values)
        self._put("twist", t_ns, cdr.encode_stamped(t_ns, frame_id, values))

    def wrench(self, t_ns: int, force_n: Sequence[float], torque_nm: Sequence[float],
               *, frame_id: str = SENSOR_FRAME) -> None:
        """Wrist force/torque sensor reading in the sensor frame: force (N) and torque (N m)."""
        values = (*map(float, force_n), *map(float, torque_nm))
        if len(values) != 6:
            raise RecorderError("wrench needs 3 force and 3 torque values")
        self._check_finite("wrench", values)
        self._put("wrench", t_ns, cdr.encode_stamped(t_ns, frame_id, values))

    def image(self, t_ns: int, image: bytes | np.ndarray, *, frame_id: str = CAMERA_FRAME) -> None:
        """A wrist camera frame: JPEG bytes, or an (H, W, 3) uint8 RGB array that the writer thread encodes.

        Refused (:class:`RecorderError`) unless the reader will decode it: JPEG bytes must carry a colour
        (3-component) baseline or progressive frame header that fits its size (``jpeg.check``), at most
        ``MAX_IMAGE_PIXELS`` (4096 x 4096), and every frame of a run has one size, its camera_info's (or, before
        one is recorded, the first frame's). The header is read, the image is not decoded."""
        if isinstance(image, (bytes, bytearray, memoryview)):
            data = bytes(image)
            try:
                header = jpeg.check(data)
            except ValueError as exc:
                raise RecorderError(f"image bytes are not a camera frame of format v1: {exc}") from None
            self._put("image", t_ns, cdr.encode_compressed_image(t_ns, frame_id, "jpeg", data),
                      frame_size=(header.width, header.height))
            return
        array = np.asarray(image)
        if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3 or array.size == 0:
            raise RecorderError(f"image must be an (H, W, 3) uint8 RGB array, got {array.dtype} {array.shape}")
        height, width = array.shape[:2]
        if width * height > MAX_IMAGE_PIXELS:
            raise RecorderError(f"image is {width}x{height} pixels, more than the {MAX_IMAGE_PIXELS} (4096 x 4096) "
                                "of a format v1 frame")
        array = array.copy()  # the caller may reuse its buffer
        quality = self._jpeg_quality

        def encode() -> bytes:
            data = jpeg.encode(array, quality)
            if data is None:
                raise RecorderError("OpenCV failed to encode an image")
            return cdr.encode_compressed_image(t_ns, frame_id, "jpeg", data)

        self._put("image", t_ns, encode, frame_size=(width, height))

    def camera_info(self, t_ns: int, *, width: int, height: int, k: Sequence[float],
                    d: Sequence[float] = (), distortion_model: str = "plumb_bob",
                    frame_id: str = CAMERA_FRAME) -> None:
        """Wrist camera intrinsics: 3x3 matrix ``k`` (row-major, pixels) and distortion ``d``; ``width`` x
        ``height`` is the size of every frame of the run (1 to ``MAX_IMAGE_PIXELS`` pixels)."""
        k = [float(v) for v in np.asarray(k, dtype=float).reshape(-1)]
        if len(k) != 9:
            raise RecorderError("camera_info needs a 3x3 intrinsic matrix k")
        self._check_finite("camera_info", [*k, *map(float, d)])
        width, height = int(width), int(height)
        if width < 1 or height < 1 or width * height > MAX_IMAGE_PIXELS:
            raise RecorderError(f"camera_info says {width}x{height} pixels; a format v1 frame has 1 to "
                                f"{MAX_IMAGE_PIXELS} (4096 x 4096)")
        p = [k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0]
        r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        self._put("camera_info", t_ns, cdr.encode_camera_info(
            t_ns, frame_id, height=height, width=width, distortion_model=distortion_model,
            d=[float(v) for v in d], k=k, r=r, p=p), frame_size=(width, height))

    def primitive(self, t_ns: int, name: str, params: Mapping[str, float] | None = None,
                  *, frame_id: str = BOARD_FRAME) -> None:
        """The controller primitive active from ``t_ns`` on, with its parameters (SI units in their names)."""
        params = {str(k): float(v) for k, v in (params or {}).items()}
        if self.domain is not None and name not in self.domain.actions:
            raise RecorderError(f"primitive {name!r} is not an action of domain {self.domain.name!r} "
                                f"({', '.join(self.domain.actions)})")
        self._check_finite("primitive", list(params.values()))
        with self._lock:
            index = self._primitive_index
            self._primitive_index += 1
        self._put("primitive", t_ns, cdr.encode_primitive(t_ns, frame_id, name, index, params))

    def truth(self, t_ns: int, state: str, predicates: Mapping[str, bool],
              measures: Mapping[str, float] | None = None, *, frame_id: str = BOARD_FRAME) -> None:
        """Ground-truth symbolic state and predicate values (simulation), with the measures behind them."""
        predicates = {str(k): bool(v) for k, v in predicates.items()}
        measures = {str(k): float(v) for k, v in (measures or {}).items()}
        if self.domain is not None:
            self.domain.check_truth(state, predicates)
        self._check_finite("truth", list(measures.values()))
        self._put("truth", t_ns, cdr.encode_symbolic_state(t_ns, frame_id, state, predicates, measures))

    def belief(self, t_ns: int, probabilities: Sequence[float], *, estimator: str,
               states: Sequence[str] | None = None, frame_id: str = BOARD_FRAME) -> None:
        """A state estimator's belief (closed-loop recordings): one probability per state, in ``states`` (by
        default the domain's states), summing to 1; the most likely state is written as the estimate."""
        self._closed_loop_only("belief")
        if states is None:
            if self.domain is None:
                raise RecorderError("belief needs its state names (states=...) when the recorder has no domain")
            states = self.domain.state_names
        p = [float(v) for v in np.asarray(probabilities, dtype=float).reshape(-1)]
        if len(p) != len(states):
            raise RecorderError(f"belief has {len(p)} probabilities for {len(states)} states")
        self._check_finite("belief", p)
        if min(p) < 0 or abs(sum(p) - 1.0) > 1e-6:
            raise RecorderError(f"belief is not a distribution (sum {sum(p):.6g}, min {min(p):.3g})")
        estimate = states[int(np.argmax(p))]
        self._put("belief", t_ns, cdr.encode_belief(t_ns, frame_id, str(estimator), estimate, list(states), p))

    def decision(self, t_ns: int, source: str, target: str, reason: str, *, frame_id: str = BOARD_FRAME) -> None:
        """A switch of the state machine (closed-loop recordings): the primitive that ended (``""`` at the
        start), the one that starts (or ``success`` / ``time-out``), and why."""
        self._closed_loop_only("decision")
        self._put("decision", t_ns, cdr.encode_decision(t_ns, frame_id, str(source), str(target), str(reason)))

    def _closed_loop_only(self, stream: str) -> None:
        if stream not in self._channels:
            raise RecorderError(f"{stream} samples need a closed-loop recording: Recorder(..., closed_loop=True)")

    def write_serialized(self, stream: str, t_ns: int, data: bytes, *, log_time_ns: int | None = None) -> None:
        """Write an already CDR-serialized message of ``stream`` (e.g. replayed from a ROS 2 bag); ``stream`` is
        a format stream or the topic of one of the ``extra_channels``."""
        if stream not in self._channels:
            raise RecorderError(f"unknown stream {stream!r}; streams are {', '.join(self._channels)}")
        self._put(stream, t_ns, bytes(data), log_time_ns)

    # --- outcome and closing -----------------------------------------------------------------------------

    def set_outcome(self, outcome: str, notes: str | None = None) -> None:
        """The run's outcome (and, if given, its ``notes``, e.g. why it failed), written to the ``run`` metadata
        when the recorder closes."""
        if outcome not in OUTCOMES:
            raise RecorderError(f"outcome must be one of {OUTCOMES}, got {outcome!r}")
        self._outcome = outcome
        if notes is not None:
            self._notes = str(notes)

    def close(self, outcome: str | None = None, *, keep_partial: bool = False) -> Path:
        """Finish the file (summary, indexes, final ``run`` metadata) and move it to its final name, or leave it
        at ``RUN.mcap.partial`` with ``keep_partial``. Returns where the file is."""
        if outcome is not None:
            self.set_outcome(outcome)
        if self._closed:
            return self._final
        with self._lock:
            self._closing = True
        self._thread.join()
        if self._error is not None:
            self._file.close()
            raise RecorderError(f"recording failed, partial file kept: {self._error}", path=self._partial)
        end = self._last_stamp_ns if self._last_stamp_ns > -(2**63) else None
        final = replace(self.run, outcome=self._outcome or "incomplete", end_time_ns=end, notes=self._notes)
        self._writer.add_metadata(RunInfo.metadata_name, final.to_metadata())
        self._writer.add_metadata(rosbag2.METADATA_NAME, self._rosbag2_record())
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self._final = self._partial if keep_partial else self.path
        if not keep_partial:
            os.replace(self._partial, self.path)
        self._closed = True
        return self._final

    # --- internals ---------------------------------------------------------------------------------------

    def _check_finite(self, stream: str, values: Sequence[float]) -> None:
        if not _finite(values):
            raise RecorderError(f"{stream} sample has NaN or inf values: {list(values)}")

    def _put(self, stream: str, t_ns: int, payload: bytes | Callable[[], bytes],
             log_time_ns: int | None = None, *, frame_size: tuple[int, int] | None = None) -> None:
        if self._error is not None:
            raise RecorderError(f"the writer thread failed: {self._error}", path=self._partial)
        t_ns = int(t_ns)  # numpy integers would leak into the metadata's JSON
        channel = self._channels[stream]
        with self._lock:
            if self._closing:
                raise RecorderError("the recorder is closed", path=self.path)
            if log_time_ns is None:
                if self._stamp_clock:
                    log_time_ns = t_ns
                else:  # monotonic wall clock: never steps back, even when NTP adjusts the system clock
                    log_time_ns = max(self._wall_minus_mono + time.monotonic_ns(), channel.last_log_ns)
            if t_ns < channel.last_stamp_ns or log_time_ns < channel.last_log_ns:
                raise RecorderError(f"{stream} time went backwards: stamp {t_ns} ns after {channel.last_stamp_ns} "
                                    f"ns, log time {log_time_ns} ns after {channel.last_log_ns} ns")
            if frame_size is not None:
                self._check_frame_size(stream, frame_size)
            channel.last_stamp_ns = t_ns
            channel.last_log_ns = log_time_ns
            sequence = channel.sequence
            if not sequence:
                channel.first_log_ns = log_time_ns
            channel.sequence = sequence + 1
            if t_ns > self._last_stamp_ns:
                self._last_stamp_ns = t_ns
            self._queue.append((stream, log_time_ns, t_ns, sequence, payload))

    def _check_frame_size(self, stream: str, size: tuple[int, int]) -> None:
        """One frame size per run (the reader checks every frame against the run's camera_info); under the lock."""
        if self._frame_size is None:
            self._frame_size, self._frame_size_from = size, stream
        elif size != self._frame_size:
            first = "camera_info" if self._frame_size_from == "camera_info" else "first image"
            raise RecorderError(f"{stream} is {size[0]}x{size[1]} pixels, but this run's frames are "
                                f"{self._frame_size[0]}x{self._frame_size[1]} (its {first}): every frame of a run "
                                "has one size")

    def _add_extra_channel(self, topic: str, schema_name: str, schema_text: str) -> None:
        """Register a channel outside format v1: ``topic`` with the ROS 2 type ``schema_name`` whose ``ros2msg``
        text is ``schema_text``; its messages come through :meth:`write_serialized` (readers keep them
        undecoded, ``Run.extra_topics``)."""
        if not topic.startswith("/") or topic in self._channels or any(c.topic == topic for c in CHANNELS):
            raise RecorderError(f"extra channel {topic!r}: a topic starting with '/' that is not a format v1 "
                                "topic nor given twice")
        schema_id = self._writer.register_schema(schema_name, SCHEMA_ENCODING, schema_text.encode())
        self._channel_ids[topic] = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id,
                                                                 {"offered_qos_profiles": QOS_VOLATILE})
        self._channels[topic] = _Channel()
        self._extra_types[topic] = schema_name

    def _register(self, spec) -> int:
        schema_id = self._writer.register_schema(spec.schema, SCHEMA_ENCODING,
                                                 message_definition(spec.schema).encode())
        return self._writer.register_channel(spec.topic, MESSAGE_ENCODING, schema_id,
                                             {"offered_qos_profiles": spec.qos,
                                              "topic_type_hash": type_hash(spec.schema)})

    def _rosbag2_record(self) -> dict[str, str]:
        """The ``rosbag2`` metadata record of the file as closed (every message written)."""
        topics = [rosbag2.Topic(spec.topic, spec.schema, spec.qos, type_hash(spec.schema),
                                self._channels[spec.stream].sequence) for spec in self._specs]
        topics += [rosbag2.Topic(topic, schema, QOS_VOLATILE, "", self._channels[topic].sequence)
                   for topic, schema in self._extra_types.items()]
        used = [c for c in self._channels.values() if c.sequence]  # log times never go back within a channel
        start = min((c.first_log_ns for c in used), default=0)
        end = max((c.last_log_ns for c in used), default=0)
        # the file as a dataset names it (RUN.mcap), so the bytes do not depend on where the file was written
        return rosbag2.metadata_record(f"{self.run.run_id}.mcap", topics, start, end)

    def _drain(self) -> None:
        queue, writer = self._queue, self._writer
        popleft, add_message, ids = queue.popleft, writer.add_message, self._channel_ids
        # With the stamp clock, chunk boundaries depend on the data alone (one chunk per flush interval of data),
        # so a simulated run's file is the same bytes every time. With the receive clock, a chunk ends once it
        # spans FLUSH_LEAD of the interval of log time, of wall time or of any stream's own stamps: a control loop
        # catching up after a stall hands over seconds of samples within a fraction of a second, and what a
        # kill -9 loses is counted in the samples' time.
        live = not self._stamp_clock
        interval = int(self._flush_interval_ns * FLUSH_LEAD) if live else self._flush_interval_ns
        last_flush_log: int | None = None
        last_flush_wall = time.monotonic_ns()
        chunk_first_stamp: dict[str, int] = {}  # stream -> header stamp of its first message in this chunk (live)
        try:
            while True:
                closing = self._closing  # read before looking at the queue: a sample put before close() is kept
                if queue:
                    self._max_backlog = max(self._max_backlog, len(queue))
                    if last_flush_log is None:
                        last_flush_log = queue[0][1]
                    while queue:
                        stream, log_ns, stamp_ns, sequence, payload = popleft()
                        if type(payload) is not bytes:
                            payload = payload()  # deferred work (JPEG encoding), off the caller's thread
                        add_message(ids[stream], log_ns, payload, stamp_ns, sequence)
                        if log_ns - last_flush_log >= interval or \
                                live and stamp_ns - chunk_first_stamp.setdefault(stream, stamp_ns) >= interval:
                            writer.flush()  # at most one interval of data per chunk
                            self._flushes += 1
                            last_flush_log, last_flush_wall = log_ns, time.monotonic_ns()
                            chunk_first_stamp.clear()
                elif closing:
                    return
                else:
                    time.sleep(0.002)
                if live and time.monotonic_ns() - last_flush_wall >= interval:
                    writer.flush()
                    self._flushes += 1
                    last_flush_wall = time.monotonic_ns()
                    chunk_first_stamp.clear()
        except BaseException as exc:  # surfaced to the caller on its next call and at close
            self._error = exc
