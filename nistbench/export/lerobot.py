"""``nistbench export DATASET --to lerobot``: the runs of a dataset as a LeRobot dataset, format v3.0.

What a LeRobot v3.0 reader (``codebase_version: "v3.0"``) finds under the output folder:

    meta/info.json                            fps, features (dtype, shape, names), path templates, totals, splits
    meta/stats.json                           per feature min, max, mean, std, count (images: per channel, in [0, 1])
    meta/tasks.parquet                        task text (the index) -> task_index
    meta/episodes/chunk-000/file-000.parquet  per episode: tasks, length, its data file and rows, its video file and
                                              time range in it, its own stats (stats/<feature>/<stat>), the run id
    data/chunk-XXX/file-YYY.parquet           one row per frame, episodes one after another (a row group each)
    videos/observation.images.wrist/chunk-XXX/file-YYY.mp4   the camera frames, episodes one after another
    meta/nistbench.json                       what was exported: dataset, label set, episode -> run, encoder

One episode per run and one frame per camera frame: the rows of the frames table (``nistbench.dataset.frames``,
no look-ahead). ``observation.state`` is the latest pose (position, orientation), twist and wrench sample at the
frame (float32, named per element); an episode starts at the run's first camera frame that has all three. ``action``
is the controller primitive active at the frame as an index into its ``names`` (the domain's actions; -1 before the
first primitive); ``annotation.state`` the labelled symbolic state, an index into its ``names`` (the domain's
states); ``t_ns`` the frame's log time. ``timestamp`` is ``frame_index / fps``, the frame's time in its episode's
video, and ``fps`` the camera rate rounded to whole frames per second (every run must have the same).

Files are split as LeRobot splits them: a data file is closed past 100 MB and a video file past 200 MB, at most
1000 files a chunk. Videos are H.264 (yuv420p, constant rate, a keyframe every 2 frames and at each episode's first
frame) from PyAV's bundled libx264: it installs with the package, and OpenCV, PyAV, torchcodec and browsers decode
it. Statistics follow LeRobot's ``compute_episode_stats``/``aggregate_stats``: numbers over every frame of an
episode, images over up to 100 evenly spaced frames of it (more in long episodes), downsampled past 300 pixels,
divided by 255; the dataset's are the episodes' pooled (count-weighted mean, pooled variance).

Everything is written into a temporary folder beside the output and renamed into place at the end, so an export
is whole or absent; an existing export (``meta/nistbench.json``) is replaced, any other folder refused.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench import __version__
from nistbench.atomic import write_atomic
from nistbench.dataset import Dataset, run_frames
from nistbench.dataset.frames import SIGNALS
from nistbench.errors import NistbenchError
from nistbench.export.parquet import ORIENTATION, with_orientation
from nistbench.progress import track

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO_PATH, STATS_PATH, TASKS_PATH = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
RECORD_PATH = "meta/nistbench.json"
RECORD_FORMAT = "nistbench-lerobot/1"

CAMERA_KEY = "observation.images.wrist"
STATE_NAMES = (*SIGNALS["pose"], *ORIENTATION, *SIGNALS["twist"], *SIGNALS["wrench"])
NO_LABELS = "none"  # --labels none: no annotation column
VIDEO = {"codec": "libx264", "pix_fmt": "yuv420p", "crf": 23, "g": 2, "preset": "medium"}


class ExportError(NistbenchError):
    """An export cannot be written: its output folder, its labels, or runs that do not make episodes."""


@dataclass
class LeRobotInfo:
    """``meta/info.json`` of LeRobot's format v3.0: its typed twin, checked when made."""

    fps: int
    features: dict
    total_episodes: int
    total_frames: int
    total_tasks: int
    robot_type: str | None = None
    codebase_version: str = CODEBASE_VERSION
    chunks_size: int = CHUNKS_SIZE
    data_files_size_in_mb: int = DATA_FILES_SIZE_IN_MB
    video_files_size_in_mb: int = VIDEO_FILES_SIZE_IN_MB
    splits: dict = field(default_factory=dict)
    data_path: str = DATA_PATH
    video_path: str | None = VIDEO_PATH

    def __post_init__(self) -> None:
        if self.codebase_version != CODEBASE_VERSION:
            raise ExportError(f"info.json has codebase_version {self.codebase_version!r}, not {CODEBASE_VERSION!r}")
        if not (isinstance(self.fps, int) and self.fps > 0):
            raise ExportError(f"info.json fps must be a whole number of frames per second, got {self.fps!r}")
        for name, ft in self.features.items():
            if "/" in name or not {"dtype", "shape", "names"} <= set(ft):
                raise ExportError(f"info.json feature {name!r} needs dtype, shape and names and no '/' in its name")

    def to_dict(self) -> dict:
        keys = ("codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
                "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path",
                "features")  # the order LeRobot writes
        return {k: getattr(self, k) for k in keys}

    @classmethod
    def from_dict(cls, data: dict) -> LeRobotInfo:
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise ExportError(f"info.json has unknown keys: {', '.join(sorted(unknown))}")
        return cls(**data)


@dataclass
class ExportRecord:
    """``meta/nistbench.json``: what an export holds, so a later export knows the folder is one to replace."""

    dataset: str
    labels: str
    episodes: list  # [{"episode_index", "run_id", "task", "first_frame"}]: first_frame, the run's frame it starts at
    video: dict
    format: str = RECORD_FORMAT
    nistbench: str = __version__

    def __post_init__(self) -> None:
        if self.format != RECORD_FORMAT:
            raise ExportError(f"{RECORD_PATH} has format {self.format!r}, not {RECORD_FORMAT!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ExportRecord:
        names = {f.name for f in fields(cls)}
        if not isinstance(data, dict) or set(data) - names:
            raise ExportError(f"{RECORD_PATH} is not a nistbench export record")
        return cls(**data)


@dataclass(frozen=True)
class LeRobotExport:
    """What ``export_lerobot`` wrote."""

    path: Path
    episodes: int
    frames: int
    fps: int
    labels: str
    seconds: float
    skipped_frames: int  # leading camera frames left out because a stream had no sample yet


# --- statistics, as LeRobot computes them ---------------------------------------------------------------------

def feature_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """min, max, mean, std (population) and count of a (T,) or (T, D) feature over its T frames: (1,) or (D,)."""
    v = np.asarray(values).reshape(len(values), -1)
    return {"min": v.min(axis=0), "max": v.max(axis=0), "mean": v.mean(axis=0, dtype=np.float64),
            "std": v.std(axis=0, dtype=np.float64), "count": np.array([len(v)])}


def image_sample(n: int) -> np.ndarray:
    """The frames of an n-frame episode that image statistics read: all of them up to 100, then n ** 0.75 (at
    least 100, at most 10 000), evenly spaced."""
    count = n if n < 100 else max(100, min(int(n**0.75), 10_000))
    return np.round(np.linspace(0, n - 1, count)).astype(int)


def image_stats(images: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Per-channel statistics of (H, W, 3) uint8 frames, in [0, 1], shaped (3, 1, 1); count = the frames read. An
    image of 300 pixels or more on its long side is read every ``long side // 150``-th pixel."""
    h, w = images[0].shape[:2]
    step = 1 if max(h, w) < 300 else max(h, w) // 150
    pixels = np.stack([im[::step, ::step] for im in images]).reshape(-1, 3)
    levels = np.arange(256, dtype=np.float64) / 255.0
    out: dict[str, list] = {"min": [], "max": [], "mean": [], "std": []}
    for c in range(3):  # from each channel's histogram of levels: exact, without a float copy of the pixels
        hist = np.bincount(pixels[:, c], minlength=256).astype(np.float64)
        seen = np.flatnonzero(hist)
        mean = hist @ levels / hist.sum()
        out["min"].append(levels[seen[0]])
        out["max"].append(levels[seen[-1]])
        out["mean"].append(mean)
        out["std"].append(np.sqrt(max(hist @ (levels - mean) ** 2 / hist.sum(), 0.0)))
    return {k: np.array(v).reshape(3, 1, 1) for k, v in out.items()} | {"count": np.array([len(images)])}


def aggregate_stats(stats: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The statistics of episodes together: min of mins, max of maxes, count-weighted mean, pooled variance."""
    counts = np.array([s["count"][0] for s in stats], dtype=np.float64)
    shape = (-1,) + (1,) * np.ndim(stats[0]["mean"])
    w = counts.reshape(shape)
    means = np.stack([s["mean"] for s in stats])
    mean = (means * w).sum(axis=0) / counts.sum()
    var = ((np.stack([s["std"] for s in stats]) ** 2 + (means - mean) ** 2) * w).sum(axis=0) / counts.sum()
    return {"min": np.min([s["min"] for s in stats], axis=0), "max": np.max([s["max"] for s in stats], axis=0),
            "mean": mean, "std": np.sqrt(var), "count": np.array([int(counts.sum())])}


def _lists(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, list]]:
    return {key: {name: np.asarray(v).tolist() for name, v in s.items()} for key, s in stats.items()}


# --- the output folder --------------------------------------------------------------------------------------------

def check_target(out: Path) -> None:
    """Refuse an output that exists and is not a nistbench LeRobot export (an empty folder is fine)."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ExportError("the export target exists and is not a folder", path=out)
    if not any(out.iterdir()):
        return
    try:
        ExportRecord.from_dict(json.loads((out / RECORD_PATH).read_text()))
    except (OSError, ValueError, TypeError, ExportError):
        raise ExportError(f"the folder exists and is not a nistbench LeRobot export (no valid {RECORD_PATH}); it "
                          "would be replaced: move it away or give another --out", path=out) from None


def _install(tmp: Path, out: Path) -> None:
    """Put the finished export ``tmp`` at ``out``, replacing what ``check_target`` allowed there."""
    if out.exists():
        old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old-"))
        os.replace(out, old / "export")
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def _next_file(chunk: int, file: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)


# --- labels ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Labels:
    name: str  # "truth", an annotator or a folder, or "none"
    segments: dict[str, pd.DataFrame] | None  # run id -> label segments; None: the runs' ground truth or no labels
    folder: Path | None = None


def resolve_labels(dataset: Dataset, labels: str, root: Path) -> _Labels:
    """The label set to export: ``none``; an annotator under ``root/<dataset>/`` or a folder, labelling every run;
    or ``truth`` (the label set ``labels from-truth`` writes, else the runs' own ``/truth/state``)."""
    from nistbench.labels import LabelSet
    from nistbench.labels.labelset import TRUTH, label_folder

    if labels == NO_LABELS:
        return _Labels(NO_LABELS, None)
    folder = label_folder(labels, dataset.name, root)
    if not folder.is_dir():
        if labels == TRUTH:
            return _Labels(TRUTH, None)
        parent = Path(root) / dataset.name
        known = sorted(p.name for p in parent.iterdir() if p.is_dir()) if parent.is_dir() else []
        raise ExportError(f"no label set {labels!r} for dataset {dataset.name} (no folder {folder}); label sets "
                          f"there: {', '.join(known) or 'none'} (or --labels truth, --labels none)")
    labelset = LabelSet(folder)
    missing = sorted(set(dataset.run_ids) - set(labelset.run_ids()))
    if missing:
        raise ExportError(f"{len(missing)} run(s) of {dataset.name} have no labels in {folder}: "
                          f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    return _Labels(labels, {r: labelset.read(r).segments for r in dataset.run_ids}, folder)


# --- one run as an episode ------------------------------------------------------------------------------------

@dataclass
class _Episode:
    run_id: str
    task: str
    table: pd.DataFrame  # the frames exported: columns of the data file but the dataset-wide indices
    first_frame: int  # the run's camera frame the episode starts at
    fps: float  # the run's camera rate (nan with one frame)


def _index(names: pd.Series, vocabulary: tuple[str, ...], what: str, run_id: str, missing: int | None) -> np.ndarray:
    """Each name's index in ``vocabulary``; ``missing`` for None (None: refused). ``names`` keeps the run's frame
    numbers as its index, for the message."""
    lookup = {name: i for i, name in enumerate(vocabulary)}
    out = np.empty(len(names), dtype=np.int64)
    for k, (frame, name) in enumerate(names.items()):
        if name is None or name is pd.NA:
            if missing is None:
                raise ExportError(f"run {run_id}: camera frame {frame} has no {what} (a label set must cover every "
                                  "frame; `nistbench labels check` shows where)")
            out[k] = missing
        elif name not in lookup:
            raise ExportError(f"run {run_id}: {what} {name!r} at camera frame {frame} is not one of the domain's "
                              f"({', '.join(vocabulary)})")
        else:
            out[k] = lookup[name]
    return out


def _episode(run, domain, labels: _Labels) -> _Episode:
    segments = None if labels.segments is None else labels.segments[run.run_id]
    table = with_orientation(run_frames(run, labels=segments), run.streams["pose"])
    if labels.name != NO_LABELS and labels.segments is None and "truth_state" not in table:
        raise ExportError(f"run {run.run_id} has no ground truth (/truth/state) and there is no label set 'truth' "
                          f"for it; give --labels ANNOTATOR (a label set) or --labels none")
    state = table[list(STATE_NAMES)].to_numpy(np.float64)
    complete = np.flatnonzero(np.isfinite(state).all(axis=1))
    if not len(complete):
        raise ExportError(f"run {run.run_id} has no camera frame with a pose, twist and wrench sample at or before it")
    first = int(complete[0])
    t_ns = table["t_ns"].to_numpy(np.int64)
    fps = 1e9 / float(np.median(np.diff(t_ns))) if len(t_ns) > 1 else float("nan")
    out = {"observation.state": list(state[first:].astype(np.float32)),
           "action": _index(table["action"].iloc[first:], domain.actions, "action", run.run_id, -1)}
    if labels.name != NO_LABELS:
        column = "label" if labels.segments is not None else "truth_state"
        out["annotation.state"] = _index(table[column].iloc[first:], domain.state_names, "label", run.run_id, None)
    out["t_ns"] = t_ns[first:]
    task = run.task.description if run.task is not None and run.task.description else run.info.task
    return _Episode(run.run_id, task, pd.DataFrame(out), first, fps)


def _same_domain(a, b) -> bool:
    return (a.name, a.version, a.actions, a.state_names) == (b.name, b.version, b.actions, b.state_names)


# --- writers ----------------------------------------------------------------------------------------------------

class _Files:
    """The chunk/file position of one kind of file, and when to move on to the next."""

    def __init__(self, template: str, limit_mb: int, **keys) -> None:
        self.template, self.limit_bytes, self.keys = template, limit_mb * 2**20, keys
        self.chunk = self.file = 0
        self.open = False

    def path(self, root: Path) -> Path:
        return root / self.template.format(chunk_index=self.chunk, file_index=self.file, **self.keys)

    def full(self, root: Path) -> bool:
        return self.open and self.path(root).stat().st_size >= self.limit_bytes

    def advance(self) -> None:
        self.chunk, self.file = _next_file(self.chunk, self.file)


class _Video:
    """One mp4 file of the camera: frames at ``pts = n / fps``, a keyframe at each episode's first frame."""

    def __init__(self, path: Path, fps: int, width: int, height: int) -> None:
        import av

        path.parent.mkdir(parents=True, exist_ok=True)
        self.container = av.open(str(path), "w")
        self.stream = self.container.add_stream(VIDEO["codec"], rate=fps)
        self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, VIDEO["pix_fmt"]
        self.stream.options = {"crf": str(VIDEO["crf"]), "g": str(VIDEO["g"]), "preset": VIDEO["preset"],
                               "forced-idr": "1"}
        self.fps, self.frames = fps, 0

    def add(self, rgb: np.ndarray, *, key: bool) -> None:
        from fractions import Fraction

        import av

        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts, frame.time_base = self.frames, Fraction(1, self.fps)
        if key:
            frame.pict_type = av.video.frame.PictureType.I
        self.container.mux(self.stream.encode(frame))
        self.frames += 1

    def close(self) -> None:
        self.container.mux(self.stream.encode(None))
        self.container.close()


def _features(fps: int, size: tuple[int, int], domain, labelled: bool) -> dict:
    width, height = size
    features = {
        "observation.state": {"dtype": "float32", "shape": [len(STATE_NAMES)], "names": list(STATE_NAMES)},
        "action": {"dtype": "int64", "shape": [1], "names": list(domain.actions)},
    }
    if labelled:
        features["annotation.state"] = {"dtype": "int64", "shape": [1], "names": list(domain.state_names)}
    features[CAMERA_KEY] = {
        "dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
        "info": {"video.height": height, "video.width": width, "video.codec": "h264",
                 "video.pix_fmt": VIDEO["pix_fmt"], "video.is_depth_map": False, "video.fps": fps,
                 "video.channels": 3, "has_audio": False}}
    features["t_ns"] = {"dtype": "int64", "shape": [1], "names": None}
    for name, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                        ("index", "int64"), ("task_index", "int64")):
        features[name] = {"dtype": dtype, "shape": [1], "names": None}
    return features


def _arrow(table: pd.DataFrame):
    import pyarrow as pa

    columns = {}
    for name in table.columns:
        if name == "observation.state":
            flat = pa.array(np.concatenate(table[name].to_list()).astype(np.float32), type=pa.float32())
            columns[name] = pa.FixedSizeListArray.from_arrays(flat, len(STATE_NAMES))
        elif name == "timestamp":
            columns[name] = pa.array(table[name].to_numpy(np.float32), type=pa.float32())
        else:
            columns[name] = pa.array(table[name].to_numpy(np.int64), type=pa.int64())
    return pa.table(columns)


def export_lerobot(dataset: Dataset, out: str | Path, *, labels: str = "truth", labels_root: str | Path = "labels",
                   progress: bool = False) -> LeRobotExport:
    """Write ``dataset`` to ``out`` as a LeRobot v3.0 dataset (see the module docstring); ``labels``: ``truth``,
    an annotator under ``labels_root/<dataset>/`` or a label set folder, or ``none``."""
    out = Path(out)
    check_target(out)
    chosen = resolve_labels(dataset, labels, Path(labels_root))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.partial-"))
    try:
        result = _write(dataset, tmp, chosen, progress)
        write_atomic(tmp / RECORD_PATH, json.dumps(result.pop("record").to_dict(), indent=2) + "\n")
        _install(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return LeRobotExport(path=out, labels=chosen.name, **result)


def _write(dataset: Dataset, root: Path, labels: _Labels, progress: bool) -> dict:
    import pyarrow.parquet as pq

    t0 = time.perf_counter()
    data_files, video_files = _Files(DATA_PATH, DATA_FILES_SIZE_IN_MB), \
        _Files(VIDEO_PATH, VIDEO_FILES_SIZE_IN_MB, video_key=CAMERA_KEY)
    writer = video = domain = fps = size = None
    tasks: dict[str, int] = {}
    rows, episode_stats, record_episodes = [], [], []
    total = skipped = video_frames_before = 0
    try:
        for e, run_id in enumerate(track(dataset.run_ids, "exporting runs to LeRobot", total=len(dataset.run_ids),
                                         enabled=progress)):
            run = dataset.read(run_id)
            if run.domain is None:
                raise ExportError(f"run {run_id} has no domain attached (domain.yaml): its actions and states "
                                  "cannot be named")
            if domain is None:
                domain = run.domain
            elif not _same_domain(domain, run.domain):
                raise ExportError(f"run {run_id} has domain {run.domain.name} v{run.domain.version}, the export's "
                                  f"first run {domain.name} v{domain.version}: one export holds one domain")
            ep = _episode(run, domain, labels)
            n = len(ep.table)
            if fps is None:
                if not np.isfinite(ep.fps):
                    raise ExportError(f"run {run_id} has one camera frame: the export's frame rate is read from "
                                      "its first run's frames")
                fps = max(1, round(ep.fps))
            elif np.isfinite(ep.fps) and round(ep.fps) != fps:
                raise ExportError(f"run {run_id}'s camera runs at {ep.fps:.2f} Hz, the export's first run at "
                                  f"{fps} Hz: a LeRobot dataset has one frame rate")
            task_index = tasks.setdefault(ep.task, len(tasks))
            table = ep.table
            frame_index = np.arange(n)
            table["timestamp"] = (frame_index / fps).astype(np.float32)
            table["frame_index"], table["episode_index"] = frame_index, e
            table["index"], table["task_index"] = total + frame_index, task_index

            if writer is not None and data_files.full(root):
                writer.close()
                writer = None
                data_files.advance()
            arrow = _arrow(table)
            if writer is None:
                data_files.path(root).parent.mkdir(parents=True, exist_ok=True)
                writer = pq.ParquetWriter(data_files.path(root), arrow.schema, compression="snappy")
                data_files.open = True
            writer.write_table(arrow, row_group_size=max(n, 1))

            if video is not None and video_files.full(root):
                video.close()
                video = None
                video_files.advance()
            sampled, sample = [], set(image_sample(n).tolist())
            for k in range(n):  # decoded, encoded and let go one at a time: a long run need not fit in memory
                rgb = run.image(ep.first_frame + k)
                shape = rgb.shape[1], rgb.shape[0]
                if size is None:
                    if shape[0] % 2 or shape[1] % 2:
                        raise ExportError(f"run {run_id}'s camera frames are {shape[0]}x{shape[1]} pixels; H.264 "
                                          "(yuv420p) needs even sizes")
                    size = shape
                elif shape != size:
                    raise ExportError(f"run {run_id}'s camera frame {ep.first_frame + k} is {shape[0]}x{shape[1]} "
                                      f"pixels, the export's first frame {size[0]}x{size[1]}: a LeRobot video "
                                      "feature has one size")
                if video is None:
                    video = _Video(video_files.path(root), fps, *size)
                    video_files.open, video_frames_before = True, 0
                video.add(rgb, key=k == 0)
                if k in sample:
                    sampled.append(rgb)

            stats = {name: feature_stats(np.stack(table[name].to_list()) if name == "observation.state"
                                         else table[name].to_numpy()) for name in table.columns}
            stats[CAMERA_KEY] = image_stats(sampled)
            episode_stats.append(stats)
            row = {"episode_index": e, "tasks": [ep.task], "length": n,
                   "data/chunk_index": data_files.chunk, "data/file_index": data_files.file,
                   "dataset_from_index": total, "dataset_to_index": total + n,
                   f"videos/{CAMERA_KEY}/chunk_index": video_files.chunk,
                   f"videos/{CAMERA_KEY}/file_index": video_files.file,
                   f"videos/{CAMERA_KEY}/from_timestamp": video_frames_before / fps,
                   f"videos/{CAMERA_KEY}/to_timestamp": (video_frames_before + n) / fps,
                   "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0, "run_id": run_id}
            row.update({f"stats/{key}/{name}": v for key, s in _lists(stats).items() for name, v in s.items()})
            rows.append(row)
            record_episodes.append({"episode_index": e, "run_id": run_id, "task": ep.task,
                                    "first_frame": ep.first_frame})
            video_frames_before += n
            total += n
            skipped += ep.first_frame
    finally:
        if writer is not None:
            writer.close()
        if video is not None:
            video.close()

    import pyarrow as pa

    episodes_path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows), episodes_path)
    pd.DataFrame({"task_index": list(tasks.values())}, index=pd.Index(list(tasks), name="task")) \
        .to_parquet(root / TASKS_PATH)
    keys = episode_stats[0].keys()
    write_atomic(root / STATS_PATH, json.dumps(
        _lists({k: aggregate_stats([s[k] for s in episode_stats]) for k in keys}), indent=4) + "\n")
    info = LeRobotInfo(fps=fps, features=_features(fps, size, domain, labels.name != NO_LABELS),
                       total_episodes=len(rows), total_frames=total, total_tasks=len(tasks),
                       chunks_size=CHUNKS_SIZE, data_files_size_in_mb=DATA_FILES_SIZE_IN_MB,
                       video_files_size_in_mb=VIDEO_FILES_SIZE_IN_MB, splits={"train": f"0:{len(rows)}"})
    write_atomic(root / INFO_PATH, json.dumps(info.to_dict(), indent=4) + "\n")
    record = ExportRecord(dataset=dataset.name, labels=labels.name if labels.folder is None else str(labels.folder),
                          episodes=record_episodes, video={**VIDEO, "key": CAMERA_KEY})
    return {"episodes": len(rows), "frames": total, "fps": fps, "seconds": time.perf_counter() - t0,
            "skipped_frames": skipped, "record": record}
