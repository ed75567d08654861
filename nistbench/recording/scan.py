"""A linear pass over an MCAP file's records, with CRC checks and exact locations of damage.

Used by the reader (strict: the first problem raises) and by the doctor (tolerant: problems are collected, damaged
chunks are skipped and a truncated tail is cut off, so ``--recover`` keeps everything that is intact).
Record parsing is the ``mcap`` library's; this module only walks the record framing so it knows where each record
starts and whether it fits in the file.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from nistbench.errors import CorruptError, FileMissingError, NotMcapError, RecordingError, TruncatedError

MAGIC = b"\x89MCAP0\r\n"


@dataclass
class Problem:
    """One thing wrong with a file; ``error`` is the exception class the strict reader raises for it."""

    error: type[RecordingError]
    message: str


@dataclass
class Scan:
    """Everything a pass over the file found, in file order."""

    path: Path
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: dict[int, list[Message]] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    complete: bool = False  # the footer was reached
    chunks: int = 0
    chunks_skipped: int = 0
    problems: list[Problem] = field(default_factory=list)


class Strict:
    """Raises the first problem."""

    def __init__(self, scan: Scan) -> None:
        self.scan = scan

    def report(self, error: type[RecordingError], message: str) -> None:
        raise error(message, path=self.scan.path)


class Tolerant(Strict):
    def report(self, error: type[RecordingError], message: str) -> None:
        self.scan.problems.append(Problem(error, message))


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def scan_file(path: str | Path, *, tolerant: bool = False) -> Scan:
    """Read every record of ``path``. Strict mode raises a :class:`RecordingError` at the first problem."""
    path = Path(path)
    if not path.exists():
        raise FileMissingError("no such file", path=path)
    if path.is_dir():
        raise NotMcapError("is a folder, not an MCAP file", path=path)
    data = path.read_bytes()
    scan = Scan(path)
    sink = Tolerant(scan) if tolerant else Strict(scan)
    if data[:8] != MAGIC:
        raise NotMcapError("not an MCAP file (no MCAP magic at the start)", path=path)
    size, pos = len(data), 8
    data_end_seen = False
    while True:
        if size - pos < 9:
            sink.report(TruncatedError, f"file ends at byte {size} before its footer: the recording was "
                                        f"interrupted; `nistbench doctor {path.name} --recover` rebuilds it")
            return scan
        opcode, length = struct.unpack_from("<BQ", data, pos)
        body_start = pos + 9
        if body_start + length > size:
            sink.report(TruncatedError, f"record at byte {pos} runs past the end of the file ({size} bytes): "
                                        f"the recording was interrupted; `nistbench doctor {path.name} --recover` "
                                        "rebuilds it")
            return scan
        body = data[body_start : body_start + length]
        next_pos = body_start + length
        try:
            if opcode == Opcode.FOOTER:
                if data[next_pos : next_pos + 8] != MAGIC:
                    sink.report(CorruptError, "footer not followed by the closing MCAP magic")
                scan.complete = True
                return scan
            if opcode == Opcode.DATA_END:
                data_end_seen = True
                (crc,) = struct.unpack_from("<I", body, 0)
                if crc and crc != zlib.crc32(data[:pos]) and not scan.problems:
                    sink.report(CorruptError, "data section CRC does not match: a record outside the chunks "
                                              "(metadata, schema, channel) is damaged")
            elif data_end_seen:
                # summary section: its repeated schemas and channels stand in for ones lost with a damaged chunk
                if opcode == Opcode.SCHEMA:
                    schema = Schema.read(_stream(body))
                    scan.schemas.setdefault(schema.id, schema)
                elif opcode == Opcode.CHANNEL:
                    channel = Channel.read(_stream(body))
                    scan.channels.setdefault(channel.id, channel)
            elif opcode == Opcode.HEADER:
                scan.header = Header.read(_stream(body))
            elif opcode == Opcode.SCHEMA:
                schema = Schema.read(_stream(body))
                scan.schemas[schema.id] = schema
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(_stream(body))
                scan.channels[channel.id] = channel
            elif opcode == Opcode.MESSAGE:
                message = Message.read(_stream(body), length)
                scan.messages.setdefault(message.channel_id, []).append(message)
            elif opcode == Opcode.METADATA:
                scan.metadata.append(Metadata.read(_stream(body)))
            elif opcode == Opcode.ATTACHMENT:
                (crc,) = struct.unpack_from("<I", body, length - 4)
                attachment = Attachment.read(_stream(body))
                if crc and crc != zlib.crc32(body[:-4]):
                    sink.report(CorruptError, f"attachment {attachment.name!r} at byte {pos}: CRC does not match")
                else:
                    scan.attachments.append(attachment)
            elif opcode == Opcode.CHUNK:
                _read_chunk(scan, sink, Chunk.read(_stream(body)), pos)
        except RecordingError:
            raise
        except Exception as exc:  # a record whose framing is intact but whose content does not parse
            sink.report(CorruptError, f"record at byte {pos} (opcode {opcode:#04x}) does not parse: {exc}")
        pos = next_pos


def _read_chunk(scan: Scan, sink: Strict, chunk: Chunk, pos: int) -> None:
    scan.chunks += 1
    span = f"chunk at byte {pos} (log time {chunk.message_start_time}..{chunk.message_end_time} ns)"
    try:
        records = breakup_chunk(chunk, validate_crc=True)
    except Exception as exc:
        scan.chunks_skipped += 1
        reason = "CRC does not match" if "crc" in str(exc).lower() else f"does not decompress ({exc})"
        sink.report(CorruptError, f"{span}: {reason}; its messages are lost")
        return
    for record in records:
        if isinstance(record, Message):
            scan.messages.setdefault(record.channel_id, []).append(record)
        elif isinstance(record, Channel):
            scan.channels[record.id] = record
        elif isinstance(record, Schema):
            scan.schemas[record.id] = record
