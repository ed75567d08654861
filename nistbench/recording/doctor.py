"""``nistbench doctor``: list everything wrong with a recording, and rebuild a readable file from what is intact.

Checking reads the whole file tolerantly (see :mod:`nistbench.recording.scan`), decodes every stream and every
image, and reports each problem instead of stopping at the first. Recovery keeps every record that is intact —
schemas, channels, metadata, attachments and the messages of every chunk whose CRC matches — and writes them to a
new file (temp file + rename); the damaged original is never modified.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from nistbench.atomic import atomic_file
from nistbench.errors import ImageDecodeError, RecordingError
from nistbench.recording.reader import Run, decode
from nistbench.recording.scan import Problem, Scan, Tolerant, scan_file
from nistbench.recording.schema import PROFILE
from nistbench.recording.writer import PARTIAL_SUFFIX, start_writer


@dataclass
class Report:
    path: Path
    scan: Scan
    run: Run

    @property
    def problems(self) -> list[Problem]:
        return self.scan.problems

    @property
    def ok(self) -> bool:
        return not self.problems


def check(path: str | Path) -> Report:
    """Every problem of ``path``. Raises only when the file is missing or not MCAP at all."""
    scan = scan_file(path, tolerant=True)
    sink = Tolerant(scan)
    run = decode(scan, sink)
    if "image" in run.streams:
        for index in range(len(run.images)):
            try:
                run.image(index)
            except ImageDecodeError as exc:
                scan.problems.append(Problem(ImageDecodeError, exc.message))
    return Report(Path(path), scan, run)


def default_recovered_path(path: Path) -> Path:
    """``RUN.mcap.partial`` -> ``RUN.mcap`` (if free), otherwise ``RUN.recovered.mcap``."""
    if path.name.endswith(PARTIAL_SUFFIX):
        target = path.with_name(path.name.removesuffix(PARTIAL_SUFFIX))
        if not target.exists():
            return target
        path = target
    return path.with_name(path.name.removesuffix(".mcap") + ".recovered.mcap")


@dataclass
class Recovery:
    source: Path
    target: Path
    messages: dict[str, int]
    chunks_kept: int
    chunks_skipped: int
    problems: list[Problem]


def _restore_lost_channels(scan: Scan) -> None:
    """nistbench registers every v1 channel up front, in format order (ids 1..7, schemas likewise): when a
    damaged first chunk took the channel records with it, rebuild them from the format, so the messages of the
    intact chunks are kept."""
    from mcap.records import Channel, Schema

    from nistbench.recording.schema import CHANNELS, MESSAGE_ENCODING, SCHEMA_ENCODING, message_definition

    if scan.header is None or not scan.header.library.startswith("nistbench"):
        return
    for channel_id, spec in enumerate(CHANNELS, start=1):
        if channel_id in scan.channels or channel_id not in scan.messages:
            continue
        scan.schemas.setdefault(channel_id, Schema(id=channel_id, name=spec.schema, encoding=SCHEMA_ENCODING,
                                                   data=message_definition(spec.schema).encode()))
        scan.channels[channel_id] = Channel(id=channel_id, topic=spec.topic, message_encoding=MESSAGE_ENCODING,
                                            schema_id=channel_id, metadata={"offered_qos_profiles": spec.qos})


def recover(path: str | Path, out: str | Path | None = None, *, overwrite: bool = False) -> Recovery:
    """Write the intact part of ``path`` as a complete MCAP file at ``out`` (default: see
    :func:`default_recovered_path`). Messages are rewritten in log-time order per channel, as recorded."""
    path = Path(path)
    scan = scan_file(path, tolerant=True)
    target = Path(out) if out is not None else default_recovered_path(path)
    if target.resolve() == path.resolve():
        raise RecordingError("refusing to overwrite the file being recovered; pass another --out", path=path)
    if target.exists() and not overwrite:
        raise RecordingError("file exists; pass --overwrite to replace it", path=target)
    if scan.header is None:
        raise RecordingError("nothing to recover: the file has no MCAP header", path=path)
    if target.is_dir() or not target.parent.is_dir():
        raise RecordingError("--out must be a file in an existing folder", path=target)
    _restore_lost_channels(scan)

    counts: dict[str, int] = {}
    with atomic_file(target) as f:
        writer = start_writer(f, profile=scan.header.profile or PROFILE, note=" (recovered)")
        # in id order, so a recovered nistbench file keeps channel ids 1..7 (see _restore_lost_channels)
        schema_ids = {sid: writer.register_schema(s.name, s.encoding, s.data)
                      for sid, s in sorted(scan.schemas.items())}
        channel_ids = {}
        for cid, c in sorted(scan.channels.items()):
            if c.schema_id != 0 and c.schema_id not in schema_ids:
                continue  # its schema was lost: the channel cannot be decoded
            channel_ids[cid] = writer.register_channel(c.topic, c.message_encoding,
                                                       schema_ids.get(c.schema_id, 0), c.metadata)
        for m in scan.metadata:
            writer.add_metadata(m.name, m.metadata)
        for a in scan.attachments:
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        messages = sorted(
            ((m.log_time, cid, k, m) for cid, ms in scan.messages.items() if cid in channel_ids
             for k, m in enumerate(ms)),
            key=lambda item: item[:3],
        )
        for _, cid, _, m in messages:
            writer.add_message(channel_ids[cid], m.log_time, m.data, m.publish_time, m.sequence)
            topic = scan.channels[cid].topic
            counts[topic] = counts.get(topic, 0) + 1
        writer.add_metadata("recovery", {
            "source": path.name,
            "complete": str(scan.complete).lower(),
            "chunks_kept": str(scan.chunks - scan.chunks_skipped),
            "chunks_skipped": str(scan.chunks_skipped),
            "problems": "; ".join(p.message for p in scan.problems),
        })
        writer.finish()
    return Recovery(path, target, counts, scan.chunks - scan.chunks_skipped, scan.chunks_skipped, scan.problems)
