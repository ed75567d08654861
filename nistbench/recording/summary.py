"""What a recording holds, from its summary section alone (no message is decoded): fast enough for a manifest.

:func:`format_problems` checks what the summary shows against format v1 (``schema.CHANNELS``): the shape problems
``read_run`` refuses, without the content checks (decoding, CRCs, timestamps) that are the doctor's.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import SeekingReader

from nistbench.errors import CorruptError, FileMissingError, FormatError, NotMcapError, RecordingError, TruncatedError
from nistbench.recording.metadata import RunInfo, TaskInfo
from nistbench.recording.scan import MAGIC
from nistbench.recording.schema import CHANNEL_BY_STREAM, CHANNEL_BY_TOPIC, CHANNELS, MESSAGE_ENCODING, SCHEMA_ENCODING

_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
_DATA_END_LEN = 1 + 8 + 4


@dataclass(frozen=True)
class ChannelSummary:
    topic: str
    schema: str  # "?" when the channel's schema id names no schema
    messages: int
    schema_encoding: str = "?"
    message_encoding: str = "?"


@dataclass(frozen=True)
class RunSummary:
    path: Path
    info: RunInfo
    task: TaskInfo | None
    start_ns: int
    end_ns: int
    channels: tuple[ChannelSummary, ...]
    size_bytes: int
    content_key: str  # changes whenever the file's content does

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def count(self, stream: str) -> int:
        topic = CHANNEL_BY_STREAM[stream].topic
        return sum(c.messages for c in self.channels if c.topic == topic)

    @property
    def frames(self) -> int:
        return self.count("image")


def content_key(path: Path) -> str:
    """File size plus the data-section and summary CRCs the writer stored: a content hash read in two seeks.

    Files written without a data-section CRC (other tools) fall back to hashing the file.
    """
    size = path.stat().st_size
    if size < 2 * len(MAGIC) + _FOOTER_LEN + _DATA_END_LEN:
        raise TruncatedError("too short to be a complete MCAP file", path=path)
    with open(path, "rb") as f:
        f.seek(size - len(MAGIC) - _FOOTER_LEN)
        tail = f.read()
        if len(tail) != len(MAGIC) + _FOOTER_LEN or tail[-8:] != MAGIC:
            raise TruncatedError("no footer: the file is incomplete", path=path)
        summary_start, _, summary_crc = struct.unpack_from("<QQI", tail, 9)
        data_end_at = (summary_start or size - len(MAGIC) - _FOOTER_LEN) - _DATA_END_LEN
        if not len(MAGIC) <= data_end_at < size:
            raise TruncatedError("footer points outside the file", path=path)
        f.seek(data_end_at)
        data_end = f.read(_DATA_END_LEN)
    data_crc = struct.unpack_from("<I", data_end, 9)[0] if data_end[:1] == b"\x0f" else 0
    if data_crc == 0:
        import hashlib

        return f"{size}-sha256-{hashlib.sha256(path.read_bytes()).hexdigest()[:32]}"
    return f"{size}-{data_crc:08x}-{summary_crc:08x}"


def check_summary_crc(path: Path) -> None:
    """Refuse a summary section whose CRC (in the footer) does not match: a damaged summary shows wrong schema
    names and counts. Reads the summary and the footer only."""
    size = path.stat().st_size
    footer_at = size - len(MAGIC) - _FOOTER_LEN
    with open(path, "rb") as f:
        f.seek(footer_at)
        footer = f.read(_FOOTER_LEN)
        summary_start, _, summary_crc = struct.unpack_from("<QQI", footer, 9)
        if not summary_crc:
            return
        begin = summary_start or footer_at
        if not len(MAGIC) <= begin <= footer_at:
            raise CorruptError(f"footer says the summary starts at byte {summary_start}, outside the file; run "
                               f"`nistbench doctor {path}`", path=path)
        f.seek(begin)
        summary = f.read(footer_at - begin)
    if zlib.crc32(footer[:-4], zlib.crc32(summary)) != summary_crc:
        raise CorruptError(f"summary section CRC does not match: the summary is damaged; `nistbench doctor {path} "
                           "--recover` rewrites it", path=path)


def summarize(path: str | Path) -> RunSummary:
    """Metadata, channel counts and time range of a recording, from its summary. Raises RecordingError."""
    path = Path(path)
    if not path.is_file():
        raise FileMissingError("no such file", path=path)
    with open(path, "rb") as f:
        if f.read(8) != MAGIC:
            raise NotMcapError("not an MCAP file (no MCAP magic at the start)", path=path)
    key = content_key(path)
    check_summary_crc(path)
    try:
        with open(path, "rb") as f:
            reader = SeekingReader(f)
            summary = reader.get_summary()
            records = {m.name: m.metadata for m in reader.iter_metadata()}
    except RecordingError:
        raise
    except Exception as exc:
        raise RecordingError(f"summary section unreadable ({exc}); run `nistbench doctor`", path=path) from None
    if summary is None or summary.statistics is None:
        raise FormatError("no summary statistics; run `nistbench doctor --recover` to rewrite it", path=path)
    if "run" not in records:
        raise FormatError("metadata record 'run' is missing", path=path)
    try:
        info = RunInfo.from_metadata(records["run"])
        task = TaskInfo.from_metadata(records["task"]) if "task" in records else None
    except FormatError as exc:
        raise FormatError(exc.message, path=path) from None
    stats = summary.statistics
    channels = tuple(
        ChannelSummary(c.topic, schema.name if schema else "?", stats.channel_message_counts.get(cid, 0),
                       schema.encoding if schema else "?", c.message_encoding)
        for cid, c in sorted(summary.channels.items())
        for schema in (summary.schemas.get(c.schema_id),)
    )
    return RunSummary(path, info, task, stats.message_start_time, stats.message_end_time, channels,
                      path.stat().st_size, key)


def format_problems(s: RunSummary) -> list[str]:
    """What ``read_run`` would refuse that the summary section already shows: a channel without its schema, a v1
    topic with another schema or encoding, a required channel missing. Empty when the shape is v1.

    The format version is checked when the ``run`` metadata is read (:class:`RunInfo`), so a summary of another
    version never gets here. The messages follow the reader's (`reader.decode`), which could call this.
    """
    problems: list[str] = []
    present: set[str] = set()
    for c in s.channels:
        spec = CHANNEL_BY_TOPIC.get(c.topic)
        if c.schema == "?":
            problems.append(f"channel {c.topic} has no schema")
        elif spec is None:
            continue  # an extra topic (an imported bag's): kept, not checked
        elif (c.schema, c.schema_encoding, c.message_encoding) != (spec.schema, SCHEMA_ENCODING, MESSAGE_ENCODING):
            problems.append(f"channel {c.topic} has schema {c.schema!r} ({c.schema_encoding}, {c.message_encoding}); "
                            f"format v1 expects {spec.schema!r} ({SCHEMA_ENCODING}, {MESSAGE_ENCODING})")
        else:
            present.add(spec.stream)
    missing = [c.topic for c in CHANNELS if c.required and c.stream not in present]
    if missing:
        problems.append(f"required channel{'s' if len(missing) > 1 else ''} missing: {', '.join(missing)}")
    return problems
