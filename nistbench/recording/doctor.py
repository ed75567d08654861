"""``nistbench doctor``: list everything wrong with a recording, and rebuild a readable file from what is intact.

Checking reads the whole file tolerantly (see :mod:`nistbench.recording.scan`), decodes every stream, checks every
image's header and then decodes it, checks the attachments and that the truth, primitive and belief names are the
attached domain's, and reports each problem instead of stopping at the first. Recovery keeps every record that is
intact — schemas, channels, metadata, attachments and the messages of every chunk whose CRC matches, also the
chunks after a damaged stretch, which the scan resynchronizes past — and writes them to a new file (temp file +
rename); the damaged original is never modified. What was lost is in :attr:`Recovery.lost` (byte ranges, log
times, chunks and messages) and in the recovered file's ``recovery`` metadata.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from nistbench.atomic import atomic_file
from nistbench.errors import DomainError, FormatError, ImageDecodeError, RecordingError, StreamError
from nistbench.recording import rosbag2
from nistbench.recording.reader import Run, decode
from nistbench.recording.scan import Loss, Problem, Scan, Tolerant, scan_file
from nistbench.recording.schema import CHANNEL_BY_STREAM, MAX_IMAGE_PIXELS, PROFILE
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
    _check_images(run, sink)
    _check_attachments(run, sink)
    return Report(Path(path), scan, run)


_MAX_IMAGE_PROBLEMS = 5  # then one line counts the rest


def _check_images(run: Run, sink: Tolerant) -> None:
    size = run.camera_size
    if size is not None and not 0 < size[0] * size[1] <= MAX_IMAGE_PIXELS:
        sink.report(StreamError, f"{CHANNEL_BY_STREAM['camera_info'].topic} says {size[0]}x{size[1]} pixels; a "
                                 f"format v1 frame has 1 to {MAX_IMAGE_PIXELS}")
    if "image" not in run.streams:
        return
    bad = 0
    for index in range(len(run.images)):
        try:
            run.image(index)
        except ImageDecodeError as exc:
            bad += 1
            if bad <= _MAX_IMAGE_PROBLEMS:
                sink.report(ImageDecodeError, exc.message)
    if bad > _MAX_IMAGE_PROBLEMS:
        sink.report(ImageDecodeError, f"{bad - _MAX_IMAGE_PROBLEMS} more of the {len(run.images)} images of "
                                      f"{CHANNEL_BY_STREAM['image'].topic} do not decode")


def _check_attachments(run: Run, sink: Tolerant) -> None:
    """The attached domain parses and names every truth state and predicate, primitive and belief state; the
    source configuration is JSON."""
    config = run.attachments.get("source_config.json")
    if config is not None:
        try:
            json.loads(config)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            sink.report(FormatError, f"attachment source_config.json is not JSON ({exc})")
    try:
        domain = run.domain
    except DomainError as exc:
        sink.report(FormatError, f"attachment domain.yaml does not parse: {exc}")
        return
    if domain is None:
        return
    where = f"(domain {domain.name!r} v{domain.version}, attached)"
    checks = []  # (stream, what, names found, names allowed)
    truth = run.streams.get("truth")
    if truth is not None and len(truth):
        predicates = [c for c in truth.columns if isinstance(truth[c].dtype, pd.BooleanDtype)]
        checks += [("truth", "states", set(truth["state"]), domain.state_names),
                   ("truth", "predicates", set(predicates), domain.predicate_names)]
        missing = sorted(set(domain.predicate_names) - set(predicates))
        if missing:
            sink.report(StreamError, f"{CHANNEL_BY_STREAM['truth'].topic} lacks predicates {missing} {where}")
    primitive = run.streams.get("primitive")
    if primitive is not None and len(primitive):
        checks.append(("primitive", "primitive names", set(primitive["name"]), domain.actions))
    belief = run.streams.get("belief")
    if belief is not None and len(belief):
        states = [c for c in belief.columns if c not in ("t_ns", "stamp_ns", "frame_id", "estimator", "estimate")]
        checks += [("belief", "estimates", set(belief["estimate"]), domain.state_names),
                   ("belief", "states", set(states), domain.state_names)]
    for stream, what, found, allowed in checks:
        unknown = sorted(found - set(allowed), key=str)
        if unknown:
            sink.report(StreamError, f"{CHANNEL_BY_STREAM[stream].topic} has {what} {unknown} that are not the "
                                     f"domain's {where}")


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
    """What :func:`recover` wrote: messages per topic, chunks kept and known lost, every problem of the source,
    and ``lost``: each byte range it could not use, with the log times, chunks and messages it held."""

    source: Path
    target: Path
    messages: dict[str, int]
    chunks_kept: int
    chunks_skipped: int
    problems: list[Problem]
    lost: list[Loss] = field(default_factory=list)
    messages_lost: int | None = None  # from the source's summary statistics, when its summary is intact


def _restore_lost_channels(scan: Scan) -> None:
    """nistbench registers every channel of its format up front, in format order (v1: ids 1..7, closed-loop runs
    8 and 9; v1.1: 1..9, closed-loop runs 10 and 11; schemas likewise): when a damaged first chunk took the
    channel records with it, and the summary does not repeat them intact (its CRC matches), rebuild them from
    the format of the file's ``run`` record, so the messages of the intact chunks are kept; likewise a format
    channel's schema that was lost or does not match the format's definition."""
    from mcap.records import Channel, Schema

    from nistbench.recording.schema import (
        CHANNEL_BY_TOPIC,
        MESSAGE_ENCODING,
        SCHEMA_ENCODING,
        channels_of,
        matches_definition,
        message_definition,
        type_hash,
    )

    if scan.header is None or not scan.header.library.startswith("nistbench"):
        return
    if not scan.summary_ok:  # a damaged summary's stand-ins are not to be trusted: the format's are
        for kind, record_id in scan.from_summary:
            (scan.schemas if kind == "schema" else scan.channels).pop(record_id, None)

    def schema(schema_id: int, name: str) -> Schema:
        return Schema(id=schema_id, name=name, encoding=SCHEMA_ENCODING, data=message_definition(name).encode())

    version = _format_version(scan)
    for channel_id, spec in enumerate(channels_of(version, closed_loop=True), start=1):
        if channel_id in scan.channels or (spec.closed_loop and channel_id not in scan.messages):
            continue  # every run has its format's channels (registered first); closed-loop ones if they have data
        scan.schemas.pop(channel_id, None)
        metadata = {"offered_qos_profiles": spec.qos}
        if version != "1":
            metadata["topic_type_hash"] = type_hash(spec.schema)
        scan.channels[channel_id] = Channel(id=channel_id, topic=spec.topic, message_encoding=MESSAGE_ENCODING,
                                            schema_id=channel_id, metadata=metadata)
    for channel in scan.channels.values():
        spec = CHANNEL_BY_TOPIC.get(channel.topic)
        have = scan.schemas.get(channel.schema_id)
        if spec is not None and (have is None or have.name != spec.schema or have.encoding != SCHEMA_ENCODING
                                 or not matches_definition(spec.schema, have.data)):
            scan.schemas[channel.schema_id] = schema(channel.schema_id, spec.schema)


def _format_version(scan: Scan) -> str:
    """The format version of the file's last ``run`` record that parses (a file without one: the current)."""
    from nistbench.recording.metadata import RunInfo
    from nistbench.recording.schema import FORMAT_VERSION

    for m in reversed(scan.metadata):
        if m.name == RunInfo.metadata_name:
            try:
                return RunInfo.from_metadata(m.metadata).format_version
            except FormatError:
                continue
    return FORMAT_VERSION


def _rosbag2_record(scan: Scan, target: Path, channel_ids: dict[int, int], counts: dict[int, int]) -> dict:
    """A fresh ``rosbag2`` record of the recovered file (the original's counted what was written, not what was
    kept)."""
    from nistbench.recording.schema import QOS_VOLATILE

    topics = [rosbag2.Topic(c.topic, scan.schemas[c.schema_id].name if c.schema_id in scan.schemas else "",
                            c.metadata.get("offered_qos_profiles", QOS_VOLATILE), c.metadata.get("topic_type_hash", ""),
                            counts.get(cid, 0))
              for cid, c in sorted(scan.channels.items()) if cid in channel_ids]
    times = [m.log_time for cid, ms in scan.messages.items() if cid in channel_ids for m in ms]
    return rosbag2.metadata_record(target.name, topics, min(times, default=0), max(times, default=0))


def _valid_metadata(scan: Scan) -> list:
    """The metadata records to keep: a ``run`` or ``task`` record that does not parse (damage the data-section
    CRC sees but cannot place) is left out, and said so; the ``rosbag2`` record is written afresh."""
    from nistbench.recording.metadata import RunInfo, TaskInfo

    kinds = {cls.metadata_name: cls for cls in (RunInfo, TaskInfo)}
    kept = []
    for m in scan.metadata:
        if m.name == rosbag2.METADATA_NAME:
            continue
        cls = kinds.get(m.name)
        if cls is not None:
            try:
                cls.from_metadata(m.metadata)
            except FormatError as exc:
                scan.problems.append(Problem(FormatError, f"metadata record {m.name!r} is damaged ({exc.message}); "
                                                          "left out"))
                continue
        kept.append(m)
    return kept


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
        for m in _valid_metadata(scan):
            writer.add_metadata(m.name, m.metadata)
        for a in scan.attachments:
            writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        messages = sorted(
            ((m.log_time, cid, k, m) for cid, ms in scan.messages.items() if cid in channel_ids
             for k, m in enumerate(ms)),
            key=lambda item: item[:3],
        )
        seen = set()  # a duplicated stretch of the file holds the same messages twice: keep them once
        per_channel: dict[int, int] = {}
        for _, cid, _, m in messages:
            key = (cid, m.sequence, m.log_time, m.publish_time, m.data)
            if key in seen:
                continue
            seen.add(key)
            writer.add_message(channel_ids[cid], m.log_time, m.data, m.publish_time, m.sequence)
            topic = scan.channels[cid].topic
            counts[topic] = counts.get(topic, 0) + 1
            per_channel[cid] = per_channel.get(cid, 0) + 1
        if scan.header.library.startswith("nistbench") or any(m.name == rosbag2.METADATA_NAME
                                                               for m in scan.metadata):
            writer.add_metadata(rosbag2.METADATA_NAME, _rosbag2_record(scan, target, channel_ids, per_channel))
        stats = scan.statistics if scan.summary_ok else None
        lost_count = None if stats is None else max(0, stats.message_count - sum(counts.values()))
        writer.add_metadata("recovery", {
            "source": path.name,
            "complete": str(scan.complete).lower(),
            "chunks_kept": str(scan.chunks),
            "chunks_skipped": str(scan.chunks_skipped),
            "messages_lost": "unknown" if lost_count is None else str(lost_count),
            "lost": "; ".join(loss.describe() for loss in scan.lost),
            "problems": "; ".join(p.message for p in scan.problems),
        })
        writer.finish()
    return Recovery(path, target, counts, scan.chunks, scan.chunks_skipped, scan.problems, scan.lost, lost_count)
