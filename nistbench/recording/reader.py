"""Reading a format-v1 or v1.1 recording into a :class:`Run`: metadata plus one pandas DataFrame per stream.

Every table has ``t_ns`` (MCAP log time: when the sample was received, int64 ns) and ``stamp_ns`` (header
stamp: source time, int64 ns), sorted as written, then the message's fields in SI units (names say which).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.errors import CorruptError, DomainError, FormatError, ImageDecodeError, StreamError
from nistbench.recording.cdr import DECODERS
from nistbench.recording.metadata import RunInfo, TaskInfo
from nistbench.recording.scan import Scan, Strict, scan_file
from nistbench.recording.schema import (
    CHANNEL_BY_STREAM,
    CHANNEL_BY_TOPIC,
    CHANNELS,
    MAX_IMAGE_PIXELS,
    MAX_RUN_SPAN_NS,
    MESSAGE_ENCODING,
    PROFILE,
    SCHEMA_ENCODING,
    matches_definition,
)


@dataclass
class Run:
    """One recorded run. ``streams`` maps a stream name (``pose``, ``twist``, ``wrench``, ``image``,
    ``camera_info``, ``primitive``, ``truth``; v1.1 files also ``tf_static`` and ``tf``; closed-loop runs also
    ``belief`` and ``decision``) to its table; absent optional streams are absent keys.
    Images stay JPEG in ``streams["image"]["data"]`` until :meth:`image` decodes one."""

    path: Path
    info: RunInfo
    task: TaskInfo | None
    streams: dict[str, pd.DataFrame]
    attachments: dict[str, bytes] = field(default_factory=dict)
    extra_topics: dict[str, str] = field(default_factory=dict)  # topic -> schema of channels not in format v1

    @property
    def run_id(self) -> str:
        return self.info.run_id

    @property
    def pose(self) -> pd.DataFrame:
        return self.streams["pose"]

    @property
    def twist(self) -> pd.DataFrame:
        return self.streams["twist"]

    @property
    def wrench(self) -> pd.DataFrame:
        return self.streams["wrench"]

    @property
    def images(self) -> pd.DataFrame:
        return self.streams["image"]

    @property
    def primitive(self) -> pd.DataFrame:
        return self.streams["primitive"]

    @property
    def truth(self) -> pd.DataFrame | None:
        return self.streams.get("truth")

    @property
    def belief(self) -> pd.DataFrame | None:
        """A closed-loop run's estimator beliefs: ``estimator``, ``estimate`` and one column per state."""
        return self.streams.get("belief")

    @property
    def decisions(self) -> pd.DataFrame | None:
        """A closed-loop run's state-machine switches: ``source``, ``target``, ``reason``."""
        return self.streams.get("decision")

    def transforms(self, stream: str = "tf") -> pd.DataFrame:
        """The transforms of ``/tf`` (``stream="tf"``) or ``/tf_static`` (``"tf_static"``), one row each:
        ``t_ns`` (the message's log time), ``stamp_ns``, ``parent``, ``child``, ``x_m`` .. ``z_m``, ``qx`` ..
        ``qw`` (the child frame's pose in the parent frame). Empty for a v1 file, which has no TF tree."""
        columns = ["t_ns", "stamp_ns", "parent", "child", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"]
        table = self.streams.get(stream)
        rows = [] if table is None else [(t, *tr) for t, trs in zip(table["t_ns"], table["transforms"]) for tr in trs]
        df = pd.DataFrame.from_records(rows, columns=columns)
        return df.astype({"t_ns": np.int64, "stamp_ns": np.int64, **{c: float for c in columns[4:]}})

    @property
    def start_ns(self) -> int:
        """The first log time of any stream (a run without messages: its start time)."""
        return int(min((df["t_ns"].iloc[0] for df in self.streams.values() if len(df)),
                       default=self.info.start_time_ns))

    @property
    def end_ns(self) -> int:
        return int(max((df["t_ns"].iloc[-1] for df in self.streams.values() if len(df)), default=self.start_ns))

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    @cached_property
    def domain(self):
        """The domain spec attached to the recording (``domain.yaml``), or None."""
        import yaml

        from nistbench.domain import parse_domain

        raw = self.attachments.get("domain.yaml")
        if raw is None:
            return None
        try:
            text = raw.decode()
        except UnicodeDecodeError as exc:
            raise DomainError(f"attachment domain.yaml is not UTF-8 text (byte {exc.start} is {raw[exc.start]:#04x})",
                              path=self.path) from None
        try:
            try:
                return _parse_domain(text)  # the runs of a dataset attach the same text
            except DomainError:
                return parse_domain(text, label=f"{self.path.name}:domain.yaml")  # the error, naming the file
        except yaml.YAMLError as exc:  # yaml's reader refuses control characters before parsing starts
            raise DomainError(f"attachment domain.yaml is not a domain: {' '.join(str(exc).split())}",
                              path=self.path) from None

    @cached_property
    def camera_size(self) -> tuple[int, int] | None:
        """(width, height) of the camera frames as the run's camera_info says, or None without one."""
        info = self.streams.get("camera_info")
        if info is None or not len(info):
            return None
        return int(info["width"].iloc[0]), int(info["height"].iloc[0])

    def image(self, index: int) -> np.ndarray:
        """Decode camera frame ``index`` to an (H, W, 3) uint8 RGB array.

        The JPEG header is checked first (:func:`nistbench.recording.jpeg.check`: colour, the camera_info's size,
        bounded), so a damaged or forged frame raises :class:`ImageDecodeError` without being decoded."""
        from nistbench.recording import jpeg

        row = self.images.iloc[index]
        where = f"image {index} of {CHANNEL_BY_STREAM['image'].topic} (t={row['t_ns']} ns)"
        if "jpeg" not in str(row["format"]).lower():
            raise ImageDecodeError(f"{where} has format {row['format']!r}, not jpeg", path=self.path)
        size = self.camera_size
        if size is not None and not 0 < size[0] * size[1] <= MAX_IMAGE_PIXELS:
            size = None  # the doctor reports the camera_info itself
        try:
            header = jpeg.check(row["data"], size)
        except ValueError as exc:
            raise ImageDecodeError(f"{where} does not decode as JPEG: {exc}", path=self.path) from None
        array = jpeg.decode(row["data"])
        if array is None:
            raise ImageDecodeError(f"{where} does not decode as {row['format']}", path=self.path)
        if array.shape != (header.height, header.width, 3):
            raise ImageDecodeError(f"{where} decodes to {array.shape[1]}x{array.shape[0]} pixels, not the "
                                   f"{header.width}x{header.height} its header declares", path=self.path)
        return array


@lru_cache(maxsize=8)
def _parse_domain(text: str):
    from nistbench.domain import parse_domain

    return parse_domain(text)


def read_run(path: str | Path, *, streams: tuple[str, ...] | None = None) -> Run:
    """Read and validate a recording. ``streams`` limits decoding to those streams (all by default).

    Raises a :class:`~nistbench.errors.RecordingError` subclass naming the file and the problem.
    """
    scan = scan_file(path)
    return decode(scan, Strict(scan), streams=streams)


def decode(scan: Scan, sink: Strict, *, streams: tuple[str, ...] | None = None) -> Run:
    """Turn a scan into a Run, reporting format and content problems to ``sink``."""
    path = scan.path
    if not scan.complete:
        sink.report(CorruptError, "file has no footer")
    if scan.header is None or scan.header.profile != PROFILE:
        profile = None if scan.header is None else scan.header.profile
        sink.report(FormatError, f"MCAP profile is {profile!r}, not {PROFILE!r}: not a nistbench recording")

    info, task = _metadata(scan, sink)
    by_stream: dict[str, int] = {}
    extra: dict[str, str] = {}
    for cid, channel in scan.channels.items():
        schema = scan.schemas.get(channel.schema_id)
        spec = CHANNEL_BY_TOPIC.get(channel.topic)
        if schema is None:
            sink.report(FormatError, f"channel {channel.topic} has no schema (schema id {channel.schema_id})")
            continue
        if spec is None:
            extra[channel.topic] = schema.name
            continue
        if schema.name != spec.schema or schema.encoding != SCHEMA_ENCODING \
                or channel.message_encoding != MESSAGE_ENCODING:
            sink.report(FormatError, f"channel {channel.topic} has schema {schema.name!r} ({schema.encoding}, "
                                     f"{channel.message_encoding}); format v1 expects {spec.schema!r} "
                                     f"({SCHEMA_ENCODING}, {MESSAGE_ENCODING})")
            continue
        if not matches_definition(spec.schema, schema.data):
            sink.report(FormatError, f"channel {channel.topic}: the text of schema {spec.schema!r} is not format "
                                     "v1's definition (recordings_schema/msg)")
            continue
        if spec.stream in by_stream:
            sink.report(FormatError, f"two channels have topic {channel.topic} (ids {by_stream[spec.stream]} "
                                     f"and {cid})")
            continue
        by_stream[spec.stream] = cid
    missing = [c.topic for c in CHANNELS if c.required and c.stream not in by_stream]
    if missing:
        sink.report(FormatError, f"required channel{'s' if len(missing) > 1 else ''} missing: {', '.join(missing)}")
    undeclared = sorted(set(scan.messages) - set(scan.channels))
    if undeclared:
        count = sum(len(scan.messages[cid]) for cid in undeclared)
        sink.report(CorruptError, f"{count} messages on channel id{'s' if len(undeclared) > 1 else ''} "
                                  f"{', '.join(map(str, undeclared))}, which no channel record declares")
    _time_span(sink, {stream: scan.messages.get(cid, []) for stream, cid in by_stream.items()})

    tables = {}
    for stream, cid in by_stream.items():
        if streams is not None and stream not in streams:
            continue
        tables[stream] = _table(scan, sink, stream, scan.messages.get(cid, []))
    attachments = {a.name: a.data for a in scan.attachments}
    if info is None:
        info = RunInfo(run_id=path.stem.removesuffix(".mcap"), task="unknown", source="robot")
    return Run(path, info, task, tables, attachments, extra)


def _metadata(scan: Scan, sink: Strict) -> tuple[RunInfo | None, TaskInfo | None]:
    records: dict[str, dict[str, str]] = {}
    for m in scan.metadata:
        records[m.name] = m.metadata  # the last record of a name wins (``run`` is rewritten on close)
    info = task = None
    for cls in (RunInfo, TaskInfo):
        if cls.metadata_name not in records:
            if cls is RunInfo:
                sink.report(FormatError, "metadata record 'run' is missing")
            continue
        try:
            value = cls.from_metadata(records[cls.metadata_name])
        except FormatError as exc:
            sink.report(FormatError, exc.message)
            continue
        if cls is RunInfo:
            info = value
        else:
            task = value
    return info, task


def _table(scan: Scan, sink: Strict, stream: str, messages: list) -> pd.DataFrame:
    spec = CHANNEL_BY_STREAM[stream]
    codec = DECODERS[spec.schema]
    late = next((k for k, m in enumerate(messages) if m.log_time > _INT64_MAX), None)
    if late is not None:  # t_ns is int64 ns since 1970: it ends in 2262
        sink.report(StreamError, f"message {late} of {spec.topic} has log time {messages[late].log_time} ns, past "
                                 "the int64 nanoseconds of year 2262")
        return _empty(codec)
    rows = []
    for k, message in enumerate(messages):
        try:
            rows.append(codec.decode(message.data))
        except (ValueError, UnicodeDecodeError, struct.error) as exc:
            sink.report(CorruptError, f"message {k} of {spec.topic} (t={message.log_time} ns) does not decode: {exc}")
            return _empty(codec)
    extra = _payload_excess(spec.schema, rows, messages)
    if extra is not None:
        k, n = extra
        sink.report(CorruptError, f"message {k} of {spec.topic} (t={messages[k].log_time} ns) has {n} bytes after "
                                  "its CDR payload" if n > 0 else
                                  f"message {k} of {spec.topic} (t={messages[k].log_time} ns) does not decode: its "
                                  f"CDR payload is {-n} bytes longer than the message")
    columns = ["stamp_ns", "frame_id", *codec.columns]
    df = pd.DataFrame.from_records(rows, columns=columns) if rows else _empty(codec)
    df.insert(0, "t_ns", np.array([m.log_time for m in messages[: len(df)]], dtype=np.int64))
    df["stamp_ns"] = df["stamp_ns"].astype(np.int64)
    times = {"log time": df["t_ns"].to_numpy(), "header stamp": df["stamp_ns"].to_numpy(),
             "publish time": np.array([m.publish_time for m in messages[: len(df)]], dtype=np.uint64)}
    for kind, values in times.items():
        back = np.flatnonzero(values[1:] < values[:-1])
        if back.size:
            k = int(back[0]) + 1
            sink.report(StreamError, f"{kind}s go backwards in {spec.topic} at message {k} "
                                     f"({values[k]} ns after {values[k - 1]} ns)")
    numeric = df.select_dtypes(include="number")
    if not numeric.empty:
        bad = ~np.isfinite(numeric.to_numpy(dtype=float))
        if bad.any():
            k, j = map(int, np.argwhere(bad)[0])
            sink.report(StreamError, f"non-finite value in {spec.topic} field {numeric.columns[j]} at message {k} "
                                     f"(t={df['t_ns'].iloc[k]} ns)")
    for column in ("params", "measures", "probabilities"):
        if column in df and not all(all(map(math.isfinite, d.values())) for d in df[column]):
            sink.report(StreamError, f"non-finite value in {spec.topic} {column}")
    if "transforms" in df and not all(math.isfinite(v) for trs in df["transforms"] for tr in trs for v in tr[3:]):
        sink.report(StreamError, f"non-finite value in {spec.topic} transforms")
    if stream == "truth" and len(df):
        # one bool column per predicate and one float column per measure, in the order written
        predicates = pd.DataFrame.from_records(list(df.pop("predicates")), index=df.index)
        measures = pd.DataFrame.from_records(list(df.pop("measures")), index=df.index)
        df = pd.concat([df, predicates.astype("boolean"), measures.astype(float)], axis=1)  # missing: <NA>
    if stream == "belief" and len(df):  # one float column per state, in the order written
        df = pd.concat([df, pd.DataFrame.from_records(list(df.pop("probabilities")), index=df.index)
                        .astype(float)], axis=1)
    return df


_YEAR_NS = 365.25 * 24 * 3600e9
_INT64_MAX = 2**63 - 1


def _time_span(sink: Strict, messages: dict[str, list]) -> None:
    """The log times of all streams lie within ``MAX_RUN_SPAN_NS``; otherwise name the stream that is off."""
    ranges = {s: (ms[0].log_time, ms[-1].log_time) for s, ms in messages.items() if ms}
    if not ranges or max(r[1] for r in ranges.values()) - min(r[0] for r in ranges.values()) <= MAX_RUN_SPAN_NS:
        return
    for stream, (first, last) in ranges.items():
        if last - first > MAX_RUN_SPAN_NS:
            sink.report(StreamError, f"log times of {CHANNEL_BY_STREAM[stream].topic} span "
                                     f"{(last - first) / 3600e9:.1f} h ({first}..{last} ns); the streams of a run "
                                     f"lie within {MAX_RUN_SPAN_NS / 3600e9:.0f} h")
            return
    median = float(np.median([r[0] for r in ranges.values()]))
    stream = max(ranges, key=lambda s: abs(ranges[s][0] - median))
    first, last = ranges[stream]
    others = [r for s, r in ranges.items() if s != stream]
    lo, hi = min(r[0] for r in others), max(r[1] for r in others)
    gap = first - hi if first > hi else lo - last
    sink.report(StreamError, f"log times of {CHANNEL_BY_STREAM[stream].topic} ({first}..{last} ns) are "
                             f"{gap / _YEAR_NS:.1f} years ({gap / 3600e9:.0f} h) from the other streams' "
                             f"({lo}..{hi} ns); the streams of a run lie within {MAX_RUN_SPAN_NS / 3600e9:.0f} h")


# CDR sizes from a decoded row: ``o`` is the offset after the encapsulation header, where alignment counts from.
def _string(o: int, s: str) -> int:
    return o + (-o) % 4 + 4 + len(s.encode()) + 1


def _u32(o: int) -> int:
    return o + (-o) % 4 + 4


def _f64s(o: int, n: int) -> int:
    return o + (-o) % 8 + 8 * n if n else o


def _strings(o: int, values) -> int:
    o = _u32(o)
    for s in values:
        o = _string(o, s)
    return o


def _head(frame_id: str) -> int:  # builtin_interfaces/Time, then the frame id
    return _string(8, frame_id)


def _camera_info_size(r: tuple) -> int:
    o = _string(_u32(_u32(_head(r[1]))), r[4])
    o = _f64s(_f64s(_f64s(_f64s(_u32(o), len(r[5])), 9), 9), 12)
    for _ in range(6):  # binning x, y; roi x, y, height, width
        o = _u32(o)
    return o + 1  # roi do_rectify


def _symbolic_state_size(r: tuple) -> int:
    o = _strings(_string(_head(r[1]), r[2]), r[3])
    o = _u32(o) + len(r[3])
    return _f64s(_u32(_strings(o, r[4])), len(r[4]))


def _tf_message_size(transforms) -> int:
    o = _u32(0)
    for t in transforms:
        o = _f64s(_string(_string(o + (-o) % 4 + 8, t[1]), t[2]), 7)
    return o


# The bytes after the encapsulation header of a message whose decoded row is ``r`` (stamp, frame id, *fields).
_CDR_SIZE = {
    "geometry_msgs/msg/PoseStamped": lambda r: _f64s(_head(r[1]), 7),
    "geometry_msgs/msg/TwistStamped": lambda r: _f64s(_head(r[1]), 6),
    "geometry_msgs/msg/WrenchStamped": lambda r: _f64s(_head(r[1]), 6),
    "sensor_msgs/msg/CompressedImage": lambda r: _u32(_string(_head(r[1]), r[2])) + len(r[3]),
    "sensor_msgs/msg/CameraInfo": _camera_info_size,
    "nistbench_msgs/msg/Primitive": lambda r: _f64s(_u32(_strings(_u32(_string(_head(r[1]), r[2])), r[4])),
                                                    len(r[4])),
    "nistbench_msgs/msg/SymbolicState": _symbolic_state_size,
    "nistbench_msgs/msg/Belief": lambda r: _f64s(_u32(_strings(_string(_string(_head(r[1]), r[2]), r[3]), r[4])),
                                                 len(r[4])),
    "nistbench_msgs/msg/Decision": lambda r: _string(_string(_string(_head(r[1]), r[2]), r[3]), r[4]),
    "tf2_msgs/msg/TFMessage": lambda r: _tf_message_size(r[2]),
}


def _payload_excess(schema: str, rows: list[tuple], messages: list) -> tuple[int, int] | None:
    """(index, bytes) of the first message whose bytes go on after its CDR payload, else None.

    A decoder reads the fields it knows and stops; the size of those fields follows from the row it gave."""
    size = _CDR_SIZE.get(schema)
    if size is None:
        return None
    stamped = schema.startswith("geometry_msgs/")  # the size depends on the frame id alone
    sizes: dict[str, int] = {}
    for k, (row, message) in enumerate(zip(rows, messages, strict=True)):
        if stamped:
            expected = sizes.get(row[1])
            if expected is None:
                expected = sizes[row[1]] = 4 + size(row)
        else:
            expected = 4 + size(row)
        if len(message.data) != expected:
            return k, len(message.data) - expected
    return None


def _empty(codec) -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=object) for c in ("stamp_ns", "frame_id", *codec.columns)})

