"""Label sets: a person's (or the ground truth's) state for every frame of a dataset's runs, as time segments.

A label set is a folder ``labels/<dataset>/<annotator>/`` with one small YAML file per run, ``<run_id>.yaml``.
Each file holds a header and one segment per line, so a change of one boundary is a one-line diff:

    format: nistbench-labels/1
    run_id: usb-001
    annotator: truth
    domain: {name: insertion, version: 1}
    segments:                              # [start_ns, end_ns, state]: [start, end), the last one [start, end]
    - [1767225600000000000, 1767225602300000000, FREE]
    - [1767225602300000000, 1767225603400000000, ONSURFACE]

Segments are in time order and contiguous: each starts where the previous one ends (no gaps, no overlaps).
They cover the run's camera frames from the first to the last. Files are written through a temp file and a
rename; a file that would be replaced is kept as ``<run_id>.yaml.bak``. Files are UTF-8 (a byte-order mark and
CRLF line ends are accepted); every way a file can be bad is a :class:`LabelError` naming it, in one line.
"""

from __future__ import annotations

import os
import reprlib
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from nistbench.atomic import write_atomic
from nistbench.domain import Domain
from nistbench.labels import editlog
from nistbench.labels.errors import LabelError

FORMAT = "nistbench-labels/1"
SUFFIX = ".yaml"
MAX_NS = 2**63 - 1  # segment times are int64 log times, from 0 (MCAP log times are unsigned)

# Values quoted in error lines: short whatever the file holds (a YAML alias can nest a list millions deep)
_quote = reprlib.Repr()
_quote.maxlevel, _quote.maxlist, _quote.maxstring, _quote.maxlong, _quote.maxother = 2, 4, 60, 40, 60


def log_path(label_path: str | Path) -> Path:
    """The edit log beside ``label_path`` (``<run_id>.yaml`` -> ``<run_id>.edits.jsonl``)."""
    label_path = Path(label_path)
    return label_path.with_name(label_path.name.removesuffix(SUFFIX) + editlog.LOG_SUFFIX)


class LabelProblems(LabelError):
    """Label files with problems, found before anything used them: ``lines`` holds one ``path: problem`` each;
    the message is the first line and how many more there are."""

    def __init__(self, lines: list[str]) -> None:
        self.lines = list(lines)
        more = f" (and {len(lines) - 1} more problem(s))" if len(lines) > 1 else ""
        super().__init__(f"{lines[0]}{more}")


class _Loader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a key given twice in one mapping (SafeLoader keeps the last one silently,
    so a second ``segments:`` would drop the first one's labels)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *base` merges keys; overriding them is allowed
                continue
            key = self.construct_object(key_node, deep=deep)
            try:
                duplicate = key in seen
            except TypeError:  # an unhashable key: the base class refuses it with its own message
                break
            if duplicate:
                raise yaml.constructor.ConstructorError(None, None, f"key {_quote.repr(key)} is given twice",
                                                        key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


@dataclass(frozen=True)
class RunLabels:
    run_id: str
    annotator: str
    domain: tuple[str, int]  # (name, version)
    segments: pd.DataFrame  # start_ns, end_ns (int64), state (str)

    def states_at(self, t_ns: np.ndarray) -> np.ndarray:
        from nistbench.dataset.frames import expand_segments

        return expand_segments(self.segments, np.asarray(t_ns, dtype=np.int64))


def segments_from_frames(t_ns: np.ndarray, states: np.ndarray) -> pd.DataFrame:
    """Segments of per-frame states: a new segment at each change, ending where the next begins; the last
    segment ends at the last frame (inclusive)."""
    t_ns, states = np.asarray(t_ns, dtype=np.int64), np.asarray(states, dtype=object)
    if len(t_ns) == 0:
        return pd.DataFrame({"start_ns": np.array([], np.int64), "end_ns": np.array([], np.int64), "state": []})
    change = np.flatnonzero(np.concatenate([[True], states[1:] != states[:-1]]))
    starts = t_ns[change]
    ends = np.concatenate([starts[1:], [t_ns[-1]]])
    return pd.DataFrame({"start_ns": starts, "end_ns": ends, "state": states[change]})


def validate(labels: RunLabels, domain: Domain | None = None, *, frame_t: np.ndarray | None = None,
             label: str = "") -> list[str]:
    """Problems of one run's labels, each a sentence with the time in seconds from the first segment; empty if
    valid. Checks order and contiguity, coverage of ``frame_t``, known states and allowed transitions."""
    where = f"{label}: " if label else ""
    seg = labels.segments
    problems: list[str] = []
    if seg.empty:
        return [f"{where}no segments"]
    t0 = int(seg["start_ns"].iloc[0])
    at = lambda t: f"{(int(t) - t0) / 1e9:.2f} s"  # noqa: E731
    starts, ends = seg["start_ns"].to_numpy(np.int64), seg["end_ns"].to_numpy(np.int64)
    for i in np.flatnonzero(ends < starts):
        problems.append(f"{where}segment {i} ends before it starts (at {at(starts[i])})")
    for i in np.flatnonzero(starts[1:] > ends[:-1]):
        problems.append(f"{where}gap from {at(ends[i])} to {at(starts[i + 1])}")
    for i in np.flatnonzero(starts[1:] < ends[:-1]):
        problems.append(f"{where}overlap from {at(starts[i + 1])} to {at(ends[i])}")
    if frame_t is not None and len(frame_t):
        if frame_t[0] < starts[0] or frame_t[-1] > ends[-1]:
            problems.append(f"{where}segments cover {at(starts[0])}-{at(ends[-1])}, not every frame "
                            f"({at(frame_t[0])}-{at(frame_t[-1])})")
    if domain is not None:
        if labels.domain != (domain.name, domain.version):
            problems.append(f"{where}labelled for domain {_quote.repr(labels.domain[0])} v{labels.domain[1]}, not "
                            f"{domain.name!r} v{domain.version}")
        known = set(domain.state_names)
        for i, s in enumerate(seg["state"]):
            if s not in known:
                problems.append(f"{where}unknown state {_quote.repr(s)} at {at(starts[i])}")
        states = seg["state"].tolist()
        for i in range(1, len(states)):
            a, b = states[i - 1], states[i]
            if a in known and b in known and not domain.allows(a, b):
                problems.append(f"{where}transition {a} -> {b} at {at(starts[i])} is not allowed by the domain")
    return problems


def to_text(labels: RunLabels) -> str:
    head = yaml.safe_dump({"format": FORMAT, "run_id": labels.run_id, "annotator": labels.annotator,
                           "domain": {"name": labels.domain[0], "version": labels.domain[1]}}, sort_keys=False)
    lines = [f"- [{int(a)}, {int(b)}, {s}]" for a, b, s in labels.segments.itertuples(index=False)]
    return head + "segments:  # [start_ns, end_ns, state]\n" + "\n".join(lines) + "\n"


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def parse(text: str, *, path: str | Path = "<labels>") -> RunLabels:
    try:
        data = yaml.load(text, Loader=_Loader)  # _Loader is a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None)
        raise LabelError(f"not valid YAML{line}" + (f" ({problem})" if problem else ""), path=path) from None
    except (ValueError, TypeError, AttributeError, OverflowError) as exc:
        # SafeLoader's constructors raise these on a tagged or implicit value they cannot build (`!!int x`,
        # `!!timestamp x`, a date with month 13)
        raise LabelError(f"not valid YAML (a value cannot be read: {exc})", path=path) from None
    except RecursionError:
        raise LabelError("not valid YAML (nested too deeply)", path=path) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise LabelError(f"not a label file (format must be {FORMAT!r})", path=path)
    unknown = sorted(str(k) for k in set(data) - {"format", "run_id", "annotator", "domain", "segments"})
    if unknown:
        raise LabelError(f"unknown key(s) {', '.join(unknown)}", path=path)
    domain = data.get("domain") or {}
    if not isinstance(domain, dict) or not isinstance(domain.get("name"), str) \
            or not _is_int(domain.get("version")):
        raise LabelError("domain must be {name: ..., version: N}", path=path)
    rows = data.get("segments")
    if not isinstance(rows, list) or not rows:
        raise LabelError("segments must be a non-empty list of [start_ns, end_ns, state]", path=path)
    for i, row in enumerate(rows):
        if not (isinstance(row, list) and len(row) == 3 and all(_is_int(v) for v in row[:2])
                and isinstance(row[2], str)):
            raise LabelError(f"segment {i} must be [start_ns, end_ns, state], got {_quote.repr(row)}", path=path)
        for name, v in zip(("start_ns", "end_ns"), row[:2]):
            if not 0 <= v <= MAX_NS:
                raise LabelError(f"segment {i}: {name} {_quote.repr(v)} is not a log time (0 to 2^63-1 ns)",
                                 path=path)
    for key in ("run_id", "annotator"):
        if not isinstance(data.get(key, ""), str):
            raise LabelError(f"{key} must be text (quoted if it looks like a number), got "
                             f"{_quote.repr(data[key])}", path=path)
    segments = pd.DataFrame(rows, columns=["start_ns", "end_ns", "state"]).astype(
        {"start_ns": np.int64, "end_ns": np.int64})
    return RunLabels(run_id=data.get("run_id", ""), annotator=data.get("annotator", ""),
                     domain=(domain["name"], domain["version"]), segments=segments)


def read(path: str | Path) -> RunLabels:
    path = Path(path)
    try:
        mode = path.stat().st_mode
        if stat.S_ISDIR(mode):
            raise LabelError("is a folder, not a label file", path=path)
        if not stat.S_ISREG(mode):  # a FIFO would block the read, a device never end it
            raise LabelError("is not a regular file", path=path)
        data = path.read_bytes()
    except FileNotFoundError:
        raise LabelError("label file not found", path=path) from None
    except OSError as exc:
        raise LabelError(f"cannot be read ({exc.strerror or exc})", path=path) from None
    try:
        text = data.decode("utf-8-sig")  # a byte-order mark (some Windows editors write one) is dropped
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise LabelError(f"not UTF-8 text (byte 0x{data[exc.start]:02x} at line {line}); save it as UTF-8",
                         path=path) from None
    labels = parse(text, path=path)
    if labels.run_id != path.name[: -len(SUFFIX)]:
        raise LabelError(f"run_id {_quote.repr(labels.run_id)} does not match the file name", path=path)
    return labels


def write(path: str | Path, labels: RunLabels) -> Path:
    """Write atomically; an existing file with other content is kept as ``.bak`` first."""
    path = Path(path)
    text = to_text(labels)
    if path.exists():
        old = path.read_text()
        if old == text:
            return path
        write_atomic(path.with_name(path.name + ".bak"), old)
    return write_atomic(path, text)


class LabelSet:
    """A folder of run label files (``labels/<dataset>/<annotator>/``)."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)

    @classmethod
    def open(cls, folder: str | Path) -> LabelSet:
        """The label set in ``folder``, which must exist (a LabelError naming it if not)."""
        labelset = cls(folder)
        if not labelset.folder.is_dir():
            raise LabelError("no label set here (not a folder)", path=labelset.folder)
        return labelset

    @property
    def annotator(self) -> str:
        return self.folder.name

    def path(self, run_id: str) -> Path:
        return self.folder / f"{run_id}{SUFFIX}"

    def run_ids(self) -> list[str]:
        return sorted(p.name[: -len(SUFFIX)] for p in self.folder.glob(f"*{SUFFIX}"))

    def read(self, run_id: str) -> RunLabels:
        return read(self.path(run_id))

    def segments(self) -> dict[str, pd.DataFrame]:
        """run id -> segments, for ``nistbench.dataset.frames(dataset, labels=...)``."""
        return {run_id: self.read(run_id).segments for run_id in self.run_ids()}


def label_folder(labels: str | Path, dataset_name: str, root: str | Path = "labels") -> Path:
    """Where a label set lives: ``labels`` itself if it is a folder, else the annotator ``labels`` of the dataset
    under ``root`` (``root/<dataset>/<annotator>/``)."""
    folder = Path(labels)
    return folder if folder.is_dir() else Path(root) / dataset_name / str(labels)


def is_path(annotator: str) -> bool:
    """Whether ``annotator`` names a folder rather than an annotator (it holds a path separator)."""
    return os.sep in annotator or "/" in annotator


def named_labelset(annotator: str, dataset: str | Path, root: str | Path = "labels") -> LabelSet:
    """The label set ``annotator`` of the dataset folder ``dataset``: the folder itself if ``annotator`` is a
    path (:func:`is_path`), else ``root/<dataset's folder name>/<annotator>/``. The labeling commands' rule: the
    folder need not exist yet (``labels from-truth`` creates it); ``fit`` and ``eval`` read :func:`label_folder`'s."""
    if is_path(annotator):
        return LabelSet(Path(annotator))
    return LabelSet(Path(root) / Path(dataset).resolve().name / annotator)


def from_truth(dataset, folder: str | Path, *, overwrite: bool = False, progress: bool = False) -> list[Path]:
    """Write the label set of a simulated dataset from its ground truth (``/truth/state`` at each frame)."""
    from nistbench.progress import track

    labelset = LabelSet(folder)
    existing = [r for r in dataset.run_ids if labelset.path(r).exists()]
    if existing and not overwrite:
        raise LabelError(f"{labelset.folder} already labels {len(existing)} run(s) (e.g. {existing[0]}); pass "
                         f"--overwrite to replace them (the old files are kept as .bak)")
    written = []
    for run_id in track(dataset.run_ids, "labels from ground truth", total=len(dataset.run_ids),
                        enabled=progress):
        run = dataset.read(run_id, streams=("truth",))
        truth = run.streams.get("truth")
        if truth is None or truth.empty:
            raise LabelError(f"run {run_id} has no ground truth (/truth/state); only simulated runs do")
        d = run.domain
        if d is None:
            raise LabelError(f"run {run_id} has no domain attached; its truth states cannot be checked")
        labels = RunLabels(run_id=run_id, annotator=labelset.annotator, domain=(d.name, d.version),
                           segments=segments_from_frames(truth["t_ns"].to_numpy(), truth["state"].to_numpy()))
        written.append(write(labelset.path(run_id), labels))
    return written


def frame_times(dataset, run_id: str) -> np.ndarray:
    """The camera frame times of a run: what its labels must cover."""
    return dataset.read(run_id, streams=("image",)).images["t_ns"].to_numpy(np.int64)


TRUTH = "truth"  # the label set `labels from-truth` writes: machine-made, no edit log


def person_problems(labels: RunLabels, log: list[dict], log_name: str) -> list[str]:
    """Problems of a person's labels given the run's edit log (:mod:`nistbench.labels.editlog`): no change by
    a person at all, or one state over the whole run not accepted since the last change."""
    if not log:
        return [f"never touched by a person (no edits in {log_name}): label it with `nistbench label`, or "
                f"review it there and accept it with `a`"]
    ops = [e["change"]["op"] for e in log]
    last_change = max((i for i, op in enumerate(ops) if op != "accept"), default=-1)
    accepted = any(op == "accept" for op in ops[last_change + 1:])
    if len(labels.segments) == 1 and not accepted:
        return [f"one state ({labels.segments['state'].iloc[0]}) over the whole run and not accepted since its "
                f"last change: label it, or accept it as it is with `a` in `nistbench label`"]
    return []


def check(dataset, folder: str | Path, domain: Domain) -> dict[Path, list[str]]:
    """label file -> problems (missing file, unreadable file, segment problems) for every run of the dataset and
    every file of the set; files without problems are left out. A set other than ``truth`` is a person's: the
    edit log of each valid file must show a person's change, and a run of one single state an explicit accept
    (:func:`person_problems`). Reads only."""
    labelset = LabelSet.open(folder)
    problems: dict[Path, list[str]] = {}
    labelled = set(labelset.run_ids())
    for run_id in dataset.run_ids:
        path = labelset.path(run_id)
        if run_id not in labelled:
            problems[path] = ["not labelled (no such file)"]
            continue
        try:
            labels = labelset.read(run_id)
        except LabelError as exc:
            problems[path] = [exc.message]
            continue
        found = validate(labels, domain, frame_t=frame_times(dataset, run_id))
        if not found and labelset.annotator != TRUTH:  # a valid file of a person's set: did a person make it?
            log = log_path(path)
            try:
                found += person_problems(labels, editlog.read(log), log.name)
            except LabelError as exc:
                found.append(exc.message)
        if found:
            problems[path] = found
    for run_id in sorted(labelled - set(dataset.run_ids)):
        problems[labelset.path(run_id)] = ["labels a run the dataset does not have"]
    return problems
