"""The second pass over a bag, once per run (:func:`write_run`): it reads, checks and encodes the run's images and
copies its extra topics as it hands every message to the :class:`~nistbench.recording.Recorder` with the stamp
clock, at its sample time, so the Recorder's writer thread compresses while the bag is read and no image or copied
message is held in memory; any error removes the half-written file. The run's notes (:func:`notes_of`) and
``source_config.json`` (:func:`source_config`) say where it came from and what was derived, encoded, copied or
lost. The outcome and task come from the map (the task defaults to the bag's name)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from nistbench.io.bagdata import BagRun
from nistbench.io.bagfile import run_id_of
from nistbench.io.bagmap import TF_TOPICS, BagError, BagMap, TfLookup
from nistbench.io.images import jpeg_of
from nistbench.io.messages import stamp_ns, time_of

_END = 2**63 - 1  # after every sample time


def source_config(run: BagRun, bag_map: BagMap) -> dict:
    """What ``source_config.json`` of an imported run holds: the bag, the map, the run's span, what was derived,
    encoded or copied, what was lost."""
    return {
        "source": "import",
        "bag": run.bag.name,
        "bag_kind": run.kind,
        "map": bag_map.to_dict(),
        "span": run.span.to_dict(),
        "twist": "derived: backward differences of the pose" if run.twist_derived else f"topic {run.twist.topic}",
        "pose": (f"TF lookup {bag_map.pose.parent} -> {bag_map.pose.child} at the {bag_map.pose.at} times"
                 if isinstance(bag_map.pose, TfLookup) else f"topic {run.pose.topic}"),
        "primitive": None if bag_map.primitive is None else bag_map.primitive.topic,
        "image": (f"topic {run.image_topic}: JPEG frames kept as they are, other frames encoded once to JPEG at "
                  f"quality {bag_map.jpeg_quality} (the run's notes count them)"),
        "extras": {topic: e.msgtype for topic, e in run.extras.items()},
        "extras_not_copied": run.skipped,
        "damage": run.damage.line() if run.damage else None,
    }


def notes_of(run: BagRun, bag_map: BagMap) -> str:
    parts = [f"imported from {run.bag.name} ({run.kind})"]
    if run.span.index is not None:
        start_s, end_s = run.span.seconds()
        parts.append(f"run {run.span.index + 1} of {run.span.count} cut from the bag: {start_s:.3f} to "
                     f"{end_s:.3f} s")
    if run.twist_derived:
        parts.append("twist derived from the pose (backward differences)")
    if bag_map.primitive is None:
        parts.append("no primitive")
    if run.mounted:
        parts.append(f"/tf_static from the bag's TF: {', '.join(f'{t.parent} -> {t.child}' for t in run.mounted)}")
    if run.images_encoded:
        parts.append(f"{run.images_encoded} image(s) encoded to JPEG")
    merged = [t for t in run.extras if t in TF_TOPICS]
    if merged:
        parts.append(f"the bag's {' and '.join(merged)} merged into the run's")
    if len(run.extras) > len(merged):
        parts.append(f"{len(run.extras) - len(merged)} topic(s) copied as extra channels")
    if run.skipped:
        parts.append(f"not copied: {', '.join(run.skipped)}")
    if run.damage:
        parts.append(run.damage.line())
    return "; ".join(parts)


def write_run(reader, run: BagRun, path: str | Path, *, bag_map: BagMap, domain, overwrite: bool = False) -> Path:
    """The second pass: write ``run`` through the Recorder to ``path`` (``RUN.mcap``), reading the run's images
    and copied messages from the opened bag ``reader`` as they come (the images checked and encoded), so that
    the Recorder's writer thread compresses while the bag is read. The wrench, pose, twist and primitive go in
    time order, each image and copied message in the bag's order after every one of them up to its time (by
    stream within one time: wrench, pose, twist, image, primitive, extras). On any error no file is left."""
    from nistbench.recording import Recorder, RunInfo, jpeg, partial_path
    from nistbench.recording.schema import CAMERA_FRAME

    path = Path(path)
    run_id = run.span.run_id
    info = RunInfo(run_id=run_id, task=bag_map.task or run_id_of(run.bag),
                   source="robot" if run.kind == "ros1" else "ros2bag", start_time_ns=run.start_ns,
                   notes=notes_of(run, bag_map))
    # the bag's /tf (copied where no lookup reads it) goes into the format's /tf; its /tf_static is in run.mounted
    merged = {topic: topic.lstrip("/") for topic in run.extras if topic in TF_TOPICS}
    extra_channels = {topic: (e.msgtype, e.definition) for topic, e in run.extras.items() if topic not in merged}
    events = [(s.t_ns, k) for k, s in enumerate((run.wrench, run.pose, run.twist))]
    events.append((np.array([t for t, _ in run.primitives], dtype=np.int64), 4))
    t_all = np.concatenate([t for t, _ in events])
    kind_all = np.concatenate([np.full(len(t), k, dtype=np.int64) for t, k in events])
    index_all = np.concatenate([np.arange(len(t), dtype=np.int64) for t, _ in events])
    order = np.lexsort((kind_all, t_all))
    times, kinds, indices = t_all[order].tolist(), kind_all[order].tolist(), index_all[order].tolist()
    ros2, start, end = run.ros2, run.span.start_ns, run.span.end_ns
    stamped = {topic: run.use_header and ros2.has_header(e.msgtype) for topic, e in run.extras.items()}
    conns = [c for c in reader.connections if c.topic == run.image_topic or c.topic in run.extras]
    deserialize, is2 = reader.deserialize, reader.is2
    try:
        with Recorder(path, run=info, domain=domain, clock="stamp", overwrite=overwrite,
                      jpeg_quality=bag_map.jpeg_quality, source_config=source_config(run, bag_map),
                      extra_channels=extra_channels or None, static_transforms=run.mounted) as rec:
            if run.camera_info is not None:
                rec.write_serialized("camera_info", run.start_ns, run.camera_info)
            w, p, tw = run.wrench.values.tolist(), run.pose.values.tolist(), run.twist.values.tolist()
            w_frames, p_frames, tw_frames = run.wrench.frames, run.pose.frames, run.twist.frames
            done = 0

            def write_until(t_ns: int, before: int) -> None:
                """Every sample before ``t_ns`` and, at ``t_ns``, those of the streams numbered below ``before``."""
                nonlocal done
                while done < len(times) and (times[done] < t_ns or (times[done] == t_ns and kinds[done] < before)):
                    t, k, i = times[done], kinds[done], indices[done]
                    if k == 0:
                        rec.wrench(t, w[i][:3], w[i][3:], frame_id=w_frames[i])
                    elif k == 1:
                        rec.pose(t, p[i][:3], p[i][3:], frame_id=p_frames[i])
                    elif k == 2:
                        rec.twist(t, tw[i][:3], tw[i][3:], frame_id=tw_frames[i])
                    else:
                        rec.primitive(t, run.primitives[i][1])
                    done += 1

            size, last = run.camera_size, None
            first_log, stop_log = run.log_range
            messages = reader.messages(connections=conns, start=first_log, stop=stop_log)
            while True:
                try:
                    conn, log_ns, raw = next(messages)
                    image = conn.topic == run.image_topic
                    msg = deserialize(raw, conn.msgtype) if image or not is2 or stamped[conn.topic] else None
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - a damaged bag: rosbags' errors, struct/zstd errors
                    raise BagError(f"rosbags cannot read the bag's messages: {exc}", path=run.bag) from None
                if not image:
                    t = stamp_ns(msg) if stamped[conn.topic] else int(log_ns)
                    if start <= t < end:
                        write_until(t, 5)
                        rec.write_serialized(merged.get(conn.topic, conn.topic), t, ros2.cdr(conn.msgtype, raw, msg))
                    continue
                t = time_of(msg, log_ns, run.use_header)
                if not start <= t < end:
                    continue
                where = f"image: topic {run.image_topic} message {run.frames} (t {t} ns)"
                if last is not None and t < last:
                    raise BagError(f"{where} goes back in time ({t} ns after {last} ns); `time: log` in the map "
                                   "imports by the bag's log times", path=run.bag)
                data, encoded = jpeg_of(msg, bag_map.jpeg_quality, topic=run.image_topic, index=run.frames,
                                        t_ns=t, bag=run.bag)
                header = jpeg.header(data)
                if size is None:
                    size = (header.width, header.height)
                elif (header.width, header.height) != size:
                    first = "camera_info" if run.camera_size is not None else "first image"
                    raise BagError(f"{where} is {header.width}x{header.height} pixels, its {first} "
                                   f"{size[0]}x{size[1]}: every frame of a run has one size", path=run.bag)
                write_until(t, 3)
                rec.image(t, data, frame_id=msg.header.frame_id or CAMERA_FRAME)
                run.frames += 1
                run.images_encoded += encoded
                last = t
            write_until(_END, 5)
            rec.set_outcome(bag_map.outcome_of(run_id), notes=notes_of(run, bag_map))
    except BaseException:
        partial_path(path).unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            path.parent.rmdir()  # the runs folder, if this run was to be its first
        raise
    return path


__all__ = [
    "notes_of",
    "source_config",
    "write_run",
]
