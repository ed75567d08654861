"""A linear pass over an MCAP file's records, with CRC checks, bounded decompression and exact locations of damage.

Used by the reader (strict: the first problem raises) and by the doctor (tolerant: problems are collected). After a
damaged record the tolerant pass resynchronizes: it looks for the next offset where a chain of well-framed records
starts (a known opcode, a length that fits, the next record likewise) and goes on from there, so ``--recover``
keeps every intact chunk after the damage. Each stretch of bytes it had to give up is a :class:`Loss`: its byte
range, what was there, and the log times (and, when the summary's indexes are intact, the chunks and messages) it
held. A chunk carries its own fields' lengths and a CRC of its records, so a chunk whose length field alone is
damaged is still recognized, checked and kept.

Decompression is bounded by the size the chunk declares (at most ``schema.MAX_CHUNK_BYTES``) and must give exactly
that size; record parsing is bounded by the chunk's compressed size (``schema.MAX_RECORDS_PER_COMPRESSED_BYTE``).
Record parsing is the ``mcap`` library's, except messages, which are unpacked here (they are most records).
"""

from __future__ import annotations

import io
import re
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    ChunkIndex,
    Header,
    Message,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
)

from nistbench.errors import CorruptError, FileMissingError, NotMcapError, RecordingError, TruncatedError
from nistbench.recording.schema import MAX_CHUNK_BYTES, MAX_RECORDS_PER_COMPRESSED_BYTE

MAGIC = b"\x89MCAP0\r\n"

# The least body length of each MCAP record (opcodes 0x01..0x0f); 0x80..0xff are private (skipped), others invalid.
MIN_BODY = {
    Opcode.HEADER: 8, Opcode.FOOTER: 20, Opcode.SCHEMA: 14, Opcode.CHANNEL: 16, Opcode.MESSAGE: 22,
    Opcode.CHUNK: 40, Opcode.MESSAGE_INDEX: 6, Opcode.CHUNK_INDEX: 56, Opcode.ATTACHMENT: 36,
    Opcode.ATTACHMENT_INDEX: 44, Opcode.STATISTICS: 46, Opcode.METADATA: 8, Opcode.METADATA_INDEX: 20,
    Opcode.SUMMARY_OFFSET: 17, Opcode.DATA_END: 4,
}
_NAMES = {
    Opcode.HEADER: "header", Opcode.FOOTER: "footer", Opcode.SCHEMA: "schema", Opcode.CHANNEL: "channel",
    Opcode.MESSAGE: "message", Opcode.CHUNK: "chunk", Opcode.MESSAGE_INDEX: "message index",
    Opcode.CHUNK_INDEX: "chunk index", Opcode.ATTACHMENT: "attachment", Opcode.ATTACHMENT_INDEX: "attachment index",
    Opcode.STATISTICS: "statistics", Opcode.METADATA: "metadata", Opcode.METADATA_INDEX: "metadata index",
    Opcode.SUMMARY_OFFSET: "summary offset", Opcode.DATA_END: "data end",
}
_FRAME = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQII")  # start time, end time, uncompressed size, uncompressed CRC, compression length
_DATA_ONLY = {Opcode.HEADER, Opcode.MESSAGE, Opcode.CHUNK, Opcode.MESSAGE_INDEX, Opcode.ATTACHMENT, Opcode.METADATA,
              Opcode.DATA_END}  # records a summary section never holds
# where a record may start: an MCAP opcode, then a length below 4 GiB (its upper four bytes zero)
_CANDIDATE = re.compile(rb"(?=[\x01-\x0f][\x00-\xff]{4}\x00\x00\x00\x00)", re.DOTALL)


@dataclass
class Problem:
    """One thing wrong with a file; ``error`` is the exception class the strict reader raises for it."""

    error: type[RecordingError]
    message: str


@dataclass
class Loss:
    """Bytes ``start..end`` of the file that the tolerant pass could not use, and what they held."""

    start: int
    end: int
    what: str  # why: "chunk at byte 50740: CRC does not match"
    chunks: int = 0  # chunks known to lie in the range (from the summary's chunk index, or a chunk header read)
    messages: int | None = None  # messages those chunks held, when their message indexes are intact
    start_ns: int | None = None  # log times of what was lost: exact when ``exact``, otherwise the log times of
    end_ns: int | None = None  # the intact chunks on either side (what was lost lies strictly between)
    exact: bool = False
    tail: bool = False  # the range runs to the end of a file that has no footer: an interrupted recording
    record: int | None = None  # the opcode of the one record the range holds, when known

    def describe(self) -> str:
        held = []
        if self.chunks:
            held.append(f"{self.chunks} chunk{'s' if self.chunks > 1 else ''}")
        if self.messages is not None:
            held.append(f"{self.messages} messages" if self.messages else "no messages")
        if self.exact:
            held.append(f"log time {self.start_ns}..{self.end_ns} ns")
        elif self.start_ns is not None or self.end_ns is not None:
            bounds = [f"after {self.start_ns} ns" if self.start_ns is not None else "",
                      f"before {self.end_ns} ns" if self.end_ns is not None else ""]
            held.append("log time " + " and ".join(b for b in bounds if b))
        return (f"{self.what}; bytes {self.start}..{self.end} lost ({self.end - self.start} bytes)"
                + (f": {', '.join(held)}" if held else ""))


@dataclass
class Scan:
    """Everything a pass over the file found, in file order."""

    path: Path
    size: int = 0
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: dict[int, list[Message]] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    complete: bool = False  # the footer was reached
    chunks: int = 0  # chunks kept
    chunks_skipped: int = 0  # chunks known to be lost (see Loss.chunks)
    kept: list[tuple[int, int, int, int]] = field(default_factory=list)  # (start, end, first, last log time)
    lost: list[Loss] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    summary_start: int | None = None  # where the summary section starts (after the data end record)
    summary_ok: bool = False  # the footer's summary CRC is present and matches
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    statistics: Statistics | None = None
    from_summary: set[tuple[str, int]] = field(default_factory=set)  # ("schema" or "channel", id): the summary's

    @property
    def message_count(self) -> int:
        return sum(map(len, self.messages.values()))


class Strict:
    """Raises the first problem."""

    def __init__(self, scan: Scan) -> None:
        self.scan = scan

    def report(self, error: type[RecordingError], message: str) -> None:
        raise error(message, path=self.scan.path)


class Tolerant(Strict):
    def report(self, error: type[RecordingError], message: str) -> None:
        self.scan.problems.append(Problem(error, message))


def _record(opcode: int, pos: int) -> str:
    return f"{_NAMES.get(opcode, f'private record {opcode:#04x},')} record at byte {pos}"


class _Damage(Exception):
    """A record that cannot be used; the message says why (no path: the caller adds where)."""


def _stream(body) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def scan_file(path: str | Path, *, tolerant: bool = False) -> Scan:
    """Read every record of ``path``. Strict mode raises a :class:`RecordingError` at the first problem."""
    path = Path(path)
    if not path.exists():
        raise FileMissingError("no such file", path=path)
    if path.is_dir():
        raise NotMcapError("is a folder, not an MCAP file", path=path)
    data = path.read_bytes()
    scan = Scan(path, size=len(data))
    if data[:8] != MAGIC:
        raise NotMcapError("not an MCAP file (no MCAP magic at the start)", path=path)
    _Scanner(data, scan, tolerant).run()
    return scan


def decompress(compression: str, data: bytes, size: int) -> bytes:
    """The ``size`` bytes a chunk's records decompress to; never produces more than ``size + 1`` bytes.

    Raises :class:`_Damage` when the size is beyond format v1's limit, the compression unknown, or the data does
    not decompress to exactly ``size`` bytes.
    """
    if size > MAX_CHUNK_BYTES:
        raise _Damage(f"declares {size} bytes of records, more than the {MAX_CHUNK_BYTES >> 20} MiB a format v1 "
                      "chunk may hold")
    try:
        if compression == "zstd":
            import zstandard

            reader = zstandard.ZstdDecompressor(max_window_size=MAX_CHUNK_BYTES).stream_reader(
                data, read_across_frames=True)
            parts, got = [], 0
            while got <= size:
                part = reader.read(size + 1 - got)
                if not part:
                    break
                parts.append(part)
                got += len(part)
            raw = b"".join(parts)
        elif compression == "lz4":
            import lz4.frame

            decompressor = lz4.frame.LZ4FrameDecompressor()
            raw = decompressor.decompress(data, max_length=size + 1)
            if len(raw) <= size and not decompressor.eof:
                raise _Damage("does not decompress (the lz4 frame ends early)")
        elif compression == "":
            raw = bytes(data)
        else:
            raise _Damage(f"has compression {compression!r}, not zstd, lz4 or none")
    except _Damage:
        raise
    except Exception as exc:  # zstandard.ZstdError, RuntimeError of lz4: the compressed bytes are damaged
        raise _Damage(f"does not decompress ({exc})") from None
    if len(raw) > size:
        raise _Damage(f"decompresses to more than the {size} bytes it declares (stopped there)")
    if len(raw) < size:
        raise _Damage(f"decompresses to {len(raw)} bytes, not the {size} it declares")
    return raw


def chunk_records(raw: bytes, limit: int) -> list:
    """The schemas, channels and messages of a chunk's decompressed records, at most ``limit`` of them."""
    records: list = []
    pos, size = 0, len(raw)
    while pos < size:
        if size - pos < 9:
            raise _Damage(f"its records end inside a record header (at byte {pos} of {size})")
        opcode, length = _FRAME.unpack_from(raw, pos)
        end = pos + 9 + length
        if end > size:
            raise _Damage(f"its record at byte {pos} of {size} runs past the chunk's end")
        if len(records) >= limit:
            raise _Damage(f"holds more than {limit} records, more than one per byte of its compressed data")
        if opcode == Opcode.MESSAGE:
            if length < MIN_BODY[Opcode.MESSAGE]:
                raise _Damage(f"its message at byte {pos} is {length} bytes, shorter than a message record")
            channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(raw, pos + 9)
            records.append(Message(channel_id=channel_id, sequence=sequence, log_time=log_time,
                                   publish_time=publish_time, data=raw[pos + 31 : end]))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                records.append((Schema if opcode == Opcode.SCHEMA else Channel).read(_stream(raw[pos + 9 : end])))
            except Exception as exc:
                raise _Damage(f"its record at byte {pos} (opcode {opcode:#04x}) does not parse: {exc}") from None
        else:
            raise _Damage(f"holds a record of opcode {opcode:#04x} at byte {pos}; chunks hold only schemas, "
                          "channels and messages")
        pos = end
    return records


class _Scanner:
    def __init__(self, data: bytes, scan: Scan, tolerant: bool) -> None:
        self.data, self.scan, self.tolerant = data, scan, tolerant
        self.size = len(data)
        self.sink = Tolerant(scan) if tolerant else Strict(scan)
        # a file that ends with the closing magic was finished: a record that runs past its end is damaged,
        # not cut short by a crash
        self.closed = self.size >= 16 and data[-8:] == MAGIC
        self.loss_problems: list[tuple[Loss, Problem]] = []
        self.chunked = False  # a chunk record was seen
        self.damaged_headers: dict[int, tuple[int, int]] = {}  # loss start -> (start, end time) a chunk header said

    # --- the pass ----------------------------------------------------------------------------------------------

    def run(self) -> None:
        pos: int | None = 8
        while pos is not None:
            pos = self.step(pos)
        if self.tolerant:
            self.describe_losses()

    def step(self, pos: int) -> int | None:
        data, size, scan = self.data, self.size, self.scan
        if pos == size:
            self.sink.report(TruncatedError, f"file ends at byte {size} before its footer: the recording was "
                                             f"interrupted; `nistbench doctor {scan.path.name} --recover` "
                                             "rebuilds it")
            return None
        if size - pos < 9:
            return self.damaged(pos, f"file ends inside a record header at byte {pos}", framing=True)
        opcode, length = _FRAME.unpack_from(data, pos)
        if opcode == Opcode.CHUNK:
            if scan.summary_start is not None:
                self.data_goes_on()  # a chunk after the data end: that data end was a stray copy
            return self.chunk(pos, length)
        if opcode not in MIN_BODY and opcode < 0x80:
            return self.damaged(pos, f"byte {pos} holds opcode {opcode:#04x}, which starts no MCAP record",
                                framing=True)
        body_start = pos + 9
        next_pos = body_start + length
        if next_pos > size:
            return self.damaged(pos, f"{_record(opcode, pos)} declares {length} bytes, past the end of the file "
                                     f"({size} bytes)", framing=True)
        if length < MIN_BODY.get(opcode, 0):
            return self.damaged(pos, f"{_record(opcode, pos)} is {length} bytes, shorter than such a record",
                                framing=True)
        if self.tolerant and opcode != Opcode.FOOTER and not self.chain(next_pos, cut=True):
            # only the records after it check this record's length: if none follows where it ends but some
            # start inside it, the length is wrong and must not hide them (else the damage is further on)
            inner = self.resync(pos + 1, next_pos)
            if inner is not None:
                return self.damaged(pos, f"{_record(opcode, pos)} declares {length} bytes, but records go on at "
                                         f"byte {inner}", resume=inner, opcode=opcode)
        if scan.summary_start is not None and opcode in _DATA_ONLY:
            # a data record after the data end: that data end was a stray copy, the data section goes on
            self.data_goes_on()
        body = data[body_start:next_pos]
        try:
            if opcode == Opcode.FOOTER:
                return self.footer(pos, body)
            if opcode == Opcode.DATA_END:
                (crc,) = struct.unpack_from("<I", body, 0)
                if crc and crc != zlib.crc32(data[:pos]) and not scan.problems and not scan.lost:
                    self.sink.report(CorruptError, "data section CRC does not match: a record outside the "
                                                   "chunks (metadata, attachment, index) is damaged")
                if scan.summary_start is None:
                    scan.summary_start = next_pos
            elif scan.summary_start is not None:
                self.summary_record(opcode, body)
            elif opcode == Opcode.HEADER:
                scan.header = Header.read(_stream(body))
            elif opcode == Opcode.SCHEMA:
                schema = Schema.read(_stream(body))
                scan.schemas[schema.id] = schema
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(_stream(body))
                scan.channels[channel.id] = channel
            elif opcode == Opcode.MESSAGE:
                channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(body, 0)
                scan.messages.setdefault(channel_id, []).append(Message(
                    channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=publish_time,
                    data=body[22:]))
            elif opcode == Opcode.METADATA:
                scan.metadata.append(Metadata.read(_stream(body)))
            elif opcode == Opcode.ATTACHMENT:
                (crc,) = struct.unpack_from("<I", body, length - 4)
                attachment = Attachment.read(_stream(body))
                if crc and crc != zlib.crc32(body[:-4]):
                    raise _Damage(f"attachment {attachment.name!r} at byte {pos}: CRC does not match")
                scan.attachments.append(attachment)
        except RecordingError:
            raise
        except _Damage as exc:
            return self.damaged(pos, str(exc), record_end=next_pos, opcode=opcode)
        except Exception as exc:  # a record whose framing is intact but whose content does not parse
            return self.damaged(pos, f"{_record(opcode, pos)} does not parse: {str(exc) or type(exc).__name__}",
                                record_end=next_pos, opcode=opcode)
        return next_pos

    def chunk(self, pos: int, length: int) -> int | None:
        """A chunk, whose fields say where it ends whatever its length field says (checked against it)."""
        data, size, scan = self.data, self.size, self.scan
        self.chunked = True
        span = f"chunk at byte {pos}"
        if size - pos < 9 + MIN_BODY[Opcode.CHUNK]:
            return self.damaged(pos, f"{span}: the file ends inside its header", framing=True)
        start_ns, end_ns, usize, crc, clen = _CHUNK.unpack_from(data, pos + 9)
        span = f"chunk at byte {pos} (log time {start_ns}..{end_ns} ns)"
        records_at = pos + 9 + _CHUNK.size + clen + 8
        if clen > 16 or records_at > size:
            return self.damaged(pos, f"{span}: its header is damaged (compression name of {clen} bytes)",
                                framing=True, chunk_times=(start_ns, end_ns))
        (rlen,) = struct.unpack_from("<Q", data, records_at - 8)
        end = records_at + rlen
        declared_end = pos + 9 + length
        if end > size:
            return self.damaged(pos, f"{span}: its records ({rlen} bytes) run past the end of the file "
                                     f"({size} bytes)", framing=True, chunk_times=(start_ns, end_ns))
        try:
            compression = data[records_at - 8 - clen : records_at - 8].decode()
            raw = decompress(compression, data[records_at:end], usize)
            if crc and zlib.crc32(raw) != crc:
                raise _Damage("CRC does not match")
            records = chunk_records(raw, max(64, rlen * MAX_RECORDS_PER_COMPRESSED_BYTE))
        except (_Damage, UnicodeDecodeError) as exc:
            reason = str(exc) if isinstance(exc, _Damage) else "its compression name is not text"
            return self.damaged(pos, f"{span}: {reason}",
                                record_end=declared_end if declared_end == end else None,
                                chunk_times=(start_ns, end_ns), opcode=Opcode.CHUNK)
        if declared_end != end:
            # a CRC-checked chunk's fields are right, so only its length field is damaged; without a CRC, only
            # if intact records follow where its fields end
            if not crc and not self.chain(end):
                return self.damaged(pos, f"{span}: its length field says {length} bytes, its fields take "
                                         f"{end - pos - 9}, and it has no CRC to tell which is right",
                                    framing=True, chunk_times=(start_ns, end_ns))
            self.sink.report(CorruptError, f"{span}: its length field says {length} bytes but its fields take "
                                           f"{end - pos - 9}: the length is damaged (its records are intact; "
                                           f"`nistbench doctor {scan.path.name} --recover` keeps them)")
        times = [r.log_time for r in records if isinstance(r, Message)]
        if times and (min(times), max(times)) != (start_ns, end_ns):
            self.sink.report(CorruptError, f"{span}: its header's log times do not match its messages' "
                                           f"({min(times)}..{max(times)} ns)")
        scan.chunks += 1
        scan.kept.append((pos, end, start_ns, end_ns))
        for record in records:
            if isinstance(record, Message):
                scan.messages.setdefault(record.channel_id, []).append(record)
            elif isinstance(record, Channel):
                scan.channels[record.id] = record
            else:
                scan.schemas[record.id] = record
        return end

    def summary_record(self, opcode: int, body: bytes) -> None:
        """The summary repeats schemas and channels (standing in for ones lost with a damaged chunk) and indexes
        the chunks (telling what a damaged range held)."""
        scan = self.scan
        if opcode == Opcode.SCHEMA:
            schema = Schema.read(_stream(body))
            if schema.id not in scan.schemas:
                scan.schemas[schema.id] = schema
                scan.from_summary.add(("schema", schema.id))
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(_stream(body))
            if channel.id not in scan.channels:
                scan.channels[channel.id] = channel
                scan.from_summary.add(("channel", channel.id))
        elif opcode == Opcode.CHUNK_INDEX:
            scan.chunk_indexes.append(ChunkIndex.read(_stream(body)))
        elif opcode == Opcode.STATISTICS:
            scan.statistics = Statistics.read(_stream(body))

    def data_goes_on(self) -> None:
        scan = self.scan
        scan.summary_start, scan.chunk_indexes, scan.statistics = None, [], None
        scan.complete = scan.summary_ok = False
        for kind, record_id in scan.from_summary:  # what that stray summary stood in for is lost again
            (scan.schemas if kind == "schema" else scan.channels).pop(record_id, None)
        scan.from_summary.clear()

    def footer(self, pos: int, body: bytes) -> int | None:
        """The footer ends the file; tolerant, one followed by more records was a stray copy: go on after it."""
        data, scan = self.data, self.scan
        summary_start, _, summary_crc = struct.unpack_from("<QQI", body, 0)
        end = pos + 9 + len(body)
        scan.complete = True
        if data[end : end + 8] != MAGIC:
            self.sink.report(CorruptError, "footer not followed by the closing MCAP magic")
        elif end + 8 != self.size:
            if self.tolerant:
                resume = end + 8 if self.chain(end + 8) else self.resync(end + 8)
                if resume is not None:
                    self.data_goes_on()
                    return self.damaged(pos, f"a footer at byte {pos} is followed by more records (a stray copy "
                                             "of the file's end)", resume=resume, opcode=Opcode.FOOTER)
            self.sink.report(CorruptError, f"{self.size - end - 8} bytes follow the closing MCAP magic")
        if summary_crc:
            begin = summary_start or pos
            if not 8 <= begin <= pos or zlib.crc32(data[begin : pos + 25]) != summary_crc:
                self.sink.report(CorruptError, f"summary section CRC does not match (bytes {begin}..{pos}): the "
                                               "summary `nistbench info` reads is damaged; `nistbench doctor "
                                               f"{scan.path.name} --recover` rewrites it")
            else:
                scan.summary_ok = summary_start != 0 and summary_start == scan.summary_start
        if summary_start and scan.summary_start is not None and summary_start != scan.summary_start:
            self.sink.report(CorruptError, f"footer says the summary starts at byte {summary_start}, but it "
                                           f"starts at byte {scan.summary_start}")
        return None

    # --- damage and resynchronization --------------------------------------------------------------------------

    def damaged(self, pos: int, what: str, *, framing: bool = False, record_end: int | None = None,
                chunk_times: tuple[int, int] | None = None, resume: int | None = None,
                opcode: int | None = None) -> int | None:
        """Report the record at ``pos``; tolerant: give up its bytes and return where intact records go on
        (``resume`` when known, else its end ``record_end`` when records follow there, else the next offset
        where records start)."""
        tail_error = TruncatedError if not self.closed else CorruptError
        if not self.tolerant:
            if framing and not self.closed:
                self.sink.report(TruncatedError, f"{what}: the recording was interrupted; "
                                                 f"`nistbench doctor {self.scan.path.name} --recover` rebuilds it")
            hint = f" (`nistbench doctor {self.scan.path.name} --recover` keeps the intact records)" if framing \
                else ""
            self.sink.report(CorruptError, what + hint)
        # the record's own length is trusted when intact records follow it there; else look from its next byte
        one = resume is not None  # the loss is this one record
        if resume is None and record_end is not None and self.chain(record_end, cut=True):
            resume, one = record_end, True
        elif resume is None:
            resume = self.resync(pos + 1)
        loss = Loss(pos, self.size if resume is None else resume, what,
                    tail=resume is None and not self.closed, record=opcode if one else None)
        if chunk_times is not None:
            loss.chunks = 1  # at least
            if one:  # the loss is that chunk: its header tells its times
                self.damaged_headers[pos] = chunk_times
        problem = Problem(tail_error if loss.tail else CorruptError, what)
        self.scan.lost.append(loss)
        self.scan.problems.append(problem)
        self.loss_problems.append((loss, problem))
        return resume

    def chain(self, pos: int, depth: int = 4, *, cut: bool = False) -> bool:
        """Whether well-framed records start at ``pos``: ``depth`` of them, or fewer up to the closing magic or
        the end of a file without a footer (where the last one may be cut short; with ``cut`` even the first:
        asked where a record's length leads, not where to resynchronize)."""
        data, size = self.data, self.size
        for n in range(depth):
            if pos == size:  # a file cut at a record boundary
                return not self.closed
            if size - pos < 9:
                return (n >= 1 or cut) and not self.closed
            opcode, length = _FRAME.unpack_from(data, pos)
            if opcode < 0x80 and (opcode not in MIN_BODY or length < MIN_BODY[opcode]):
                return False
            end = pos + 9 + length
            if end > size:
                return (n >= 1 or cut) and not self.closed
            if opcode == Opcode.FOOTER:
                return data[end : end + 8] == MAGIC
            pos = end
        return True

    def resync(self, start: int, stop: int | None = None) -> int | None:
        """The first offset in ``start..stop`` where well-framed records start. In a chunked file a lone message
        record does not count: the bytes of a damaged uncompressed chunk are not records of the file."""
        data, chunked = self.data, self.chunked
        stop = self.size if stop is None else stop
        for match in _CANDIDATE.finditer(data, start, min(self.size, stop + 8)):  # a record's first 9 bytes
            at = match.start()
            if at >= stop:
                break
            if chunked and data[at] == Opcode.MESSAGE:
                continue
            if self.chain(at):
                return at
        return None

    def describe_losses(self) -> None:
        """Give each loss its chunks, messages and log times, once the whole file (and its summary) was read."""
        scan = self.scan
        indexes = scan.chunk_indexes if scan.summary_ok else []
        kept = sorted(scan.kept)
        for loss, problem in self.loss_problems:
            if scan.summary_start is not None and loss.start >= scan.summary_start:
                loss.what += " (in the summary section, which --recover rewrites: no messages lost)"
                loss.messages = 0
                problem.message = loss.describe()
                continue
            if loss.record is not None and loss.record not in (Opcode.CHUNK, Opcode.MESSAGE):
                loss.messages = 0  # a metadata record, an attachment, an index: no messages
                problem.message = loss.describe()
                continue
            inside = [c for c in indexes if c.chunk_start_offset < loss.end
                      and c.chunk_start_offset + c.chunk_length > loss.start]
            if inside:
                loss.chunks, loss.exact = len(inside), True
                loss.start_ns = min(c.message_start_time for c in inside)
                loss.end_ns = max(c.message_end_time for c in inside)
                loss.messages = self.indexed_messages(inside, loss)
            else:
                before = [k for k in kept if k[1] <= loss.start]
                after = [k for k in kept if k[0] >= loss.end]
                loss.start_ns = before[-1][3] if before else None
                loss.end_ns = after[0][2] if after else None
                header = self.damaged_headers.get(loss.start)
                lo, hi = loss.start_ns, loss.end_ns
                if header is not None and header[0] <= header[1] and (lo is None or lo <= header[0]) \
                        and (hi is None or header[1] <= hi):
                    loss.start_ns, loss.end_ns = header  # the damaged chunk's own header, consistent with its
                    loss.exact = True  # neighbours
            scan.chunks_skipped += loss.chunks
            problem.message = loss.describe()
            if loss.tail:
                problem.message += (f": the recording was interrupted; `nistbench doctor {scan.path.name} "
                                    "--recover` rebuilds it")

    def indexed_messages(self, chunks: list[ChunkIndex], loss: Loss) -> int | None:
        """How many messages the message index records of ``chunks`` list, if all of them are outside ``loss``."""
        total = 0
        for chunk in chunks:
            for offset in chunk.message_index_offsets.values():
                if loss.start <= offset < loss.end or offset + 9 > self.size:
                    return None
                opcode, length = _FRAME.unpack_from(self.data, offset)
                if opcode != Opcode.MESSAGE_INDEX or offset + 9 + length > self.size:
                    return None
                try:
                    total += len(MessageIndex.read(_stream(self.data[offset + 9 : offset + 9 + length])).records)
                except Exception:
                    return None
        return total
