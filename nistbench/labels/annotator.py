"""A simulated annotator: the labels a careful person would give a run, made from its exact ground truth.

A person places each boundary a little off and now and then takes a state for its neighbour. The model, with
the parameters of docs/simulator-v2-references.md (§7 estimate 12, from §6's measurements of human labels):

* **Boundary jitter.** Boundary j, from state a into state b at frame time t_j, is placed at

      t'_j = t_j + s · (β + σ(a, b) · z_j),      z_j ~ N(0, 1) per boundary,
      β ~ U(-bias_s, +bias_s), once per annotator (its seed),

  with s the ``noise_scale``. σ(a, b) is ``ambiguous_sigma_s`` = 0.25 s when {a, b} is a pair of
  ``neighbours`` (SEARCHING/ALIGNED, INSERTED/FULLYINSERTED: no crisp event marks them), else
  ``crisp_sigma_s`` = 0.1 s (contact events: into ONSURFACE, into FALLEN; BEOID annotators with a written rule
  per boundary, the "Rubicon Boundaries", agree to a start SD of 0.14 s, L2). ``bias_s`` = 0.05 s. At the 10 Hz
  frame rate that is 1 to 2.5 frames. The spreads of coarser, looser actions, Breakfast's 1.5 s (L1) and
  unguided BEOID's 0.62 s (L2), set the upper end of a ``noise_scale`` sweep: s = 6 and s = 2.4 put the
  ambiguous σ there.
* **Quantization and order.** t'_j goes to the nearest frame: labels stay on the run's frame times. A boundary
  moves at most into the middle of either segment beside it (a first or last segment lends its one boundary all
  its frames but one), so boundaries keep their order and every segment keeps at least one frame: a segment
  shrinks, it never vanishes. Near those limits the offsets are cut off (short ALIGNED segments, 0.1-0.4 s).
* **Neighbour confusions.** Each segment whose state has a neighbour (a pair of ``neighbours``) is labelled as
  that neighbour with probability ``confusion_rate`` = 0.03, where the domain allows the transitions into it
  (from the label before, as already decided) and out of it (into the next truth segment); segments where it
  does not are never confused, so the share of all segments confused is lower than the rate. A confused
  segment the same state as a segment beside it merges with it: the person missed a state (SEARCHING taken for
  ALIGNED from the start of the search, FULLYINSERTED never marked). Confusions come first, then the jitter of
  the boundaries that remain; ``noise_scale`` leaves the confusions as they are.

Randomness: the bias from ``SeedSequence(seed)``; a run's confusions and jitter from two children of
``SeedSequence([seed, *words])``, ``words`` four 32-bit words of the SHA-256 of the run id (UTF-8), so a run's
labels depend only on (seed, run id, model), not on the other runs or the order they are made in.

The labels are written as a label set of their own (``labels/<dataset>/<name>/``, annotator ``name``), each
file with an edit log (:mod:`nistbench.labels.editlog`) of the changes to the truth labels in the labeler's
terms: a ``set`` per confusion, a ``move`` per boundary moved, and an ``accept`` holding the seed, the bias and
the model; each change carries ``"simulated": true``. So ``labels check`` counts the set as labelled, and the
log tells these files from a person's: :func:`simulate` never replaces a file whose log has a person's change.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nistbench.domain import Domain
from nistbench.labels import editlog
from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import TRUTH, LabelSet, RunLabels, log_path, segments_from_frames, write

NAME = "sim-annotator"
NEIGHBOURS = (("SEARCHING", "ALIGNED"), ("INSERTED", "FULLYINSERTED"))


class AnnotatorParameterError(LabelError, ValueError):
    """A parameter of the simulated annotator is outside its range."""


@dataclass(frozen=True)
class AnnotatorModel:
    """The simulated annotator's parameters (docs/simulator-v2-references.md §7 estimate 12); times in s."""

    crisp_sigma_s: float = 0.1  # SD of a boundary's offset between states that are not neighbours
    ambiguous_sigma_s: float = 0.25  # SD of a boundary's offset between neighbours
    bias_s: float = 0.05  # the annotator's constant offset is drawn from U(-bias_s, +bias_s)
    confusion_rate: float = 0.03  # probability that a segment that can be is labelled as its neighbour
    noise_scale: float = 1.0  # multiplies both SDs and the bias (not the confusions)
    neighbours: tuple[tuple[str, str], ...] = NEIGHBOURS  # pairs of states a person tells apart poorly

    def __post_init__(self) -> None:
        for name in ("crisp_sigma_s", "ambiguous_sigma_s", "bias_s", "noise_scale"):
            _check(name, getattr(self, name), 0.0, math.inf, " s" if name.endswith("_s") else "")
        _check("confusion_rate", self.confusion_rate, 0.0, 1.0, "")
        pairs = self.neighbours
        if not isinstance(pairs, tuple) or not all(
                isinstance(p, tuple) and len(p) == 2 and all(isinstance(s, str) for s in p) and p[0] != p[1]
                for p in pairs):
            raise AnnotatorParameterError(f"neighbours must be pairs of two different state names, got {pairs!r}")

    def sigma_s(self, a: str, b: str) -> float:
        """The SD of the offset of a boundary from ``a`` into ``b``, noise scale included."""
        ambiguous = (a, b) in self.neighbours or (b, a) in self.neighbours
        return self.noise_scale * (self.ambiguous_sigma_s if ambiguous else self.crisp_sigma_s)

    def partners(self, state: str) -> list[str]:
        """The states ``state`` can be taken for."""
        return [b if a == state else a for a, b in self.neighbours if state in (a, b)]

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "neighbours": [list(p) for p in self.neighbours]}


def _check(name: str, value, low: float, high: float, unit: str) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) \
        and low <= value <= high
    if not ok:
        upper = f"{high:g}]" if math.isfinite(high) else "inf)"
        raise AnnotatorParameterError(f"{name} must be in [{low:g}, {upper}{unit}, got {value!r}")


def _check_seed(seed) -> int:
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise AnnotatorParameterError(f"seed must be a whole number in [0, inf), got {seed!r}")
    return int(seed)


def annotator_bias_s(model: AnnotatorModel, seed: int) -> float:
    """The annotator's constant boundary offset β · noise_scale in s (one per seed, the same for every run)."""
    rng = np.random.default_rng(np.random.SeedSequence(_check_seed(seed)))
    return float(model.noise_scale * model.bias_s * rng.uniform(-1.0, 1.0))


def run_seed(seed: int, run_id: str) -> np.random.SeedSequence:
    """The SeedSequence of one run: the seed and four 32-bit words of the SHA-256 of the run id."""
    words = np.frombuffer(hashlib.sha256(run_id.encode("utf-8")).digest()[:16], dtype="<u4")
    return np.random.SeedSequence([_check_seed(seed), *(int(w) for w in words)])


@dataclass(frozen=True)
class SimulatedRun:
    """One run as the simulated annotator labels it."""

    labels: RunLabels
    states: np.ndarray  # (T,) object: the state at each frame
    changes: tuple[dict, ...]  # the edit log's changes to the truth labels: set, move, accept
    bias_s: float
    truth_segments: int
    confused: int  # truth segments labelled as a neighbour
    moved: int  # boundaries placed on another frame than the truth's


def simulate_run(run_id: str, frame_t_ns: np.ndarray, truth: np.ndarray, domain: Domain,
                 model: AnnotatorModel = AnnotatorModel(), *, seed: int = 0, annotator: str = NAME
                 ) -> SimulatedRun:
    """The simulated annotator's labels of one run from its truth state at each frame (module docstring).

    ``frame_t_ns`` (T,) int64, strictly increasing: the frame times the labels must cover; ``truth`` (T,): the
    truth state at each frame, every one a state of ``domain``, as are the states of ``model.neighbours``."""
    t = np.asarray(frame_t_ns)
    truth = np.asarray(truth, dtype=object)
    if t.ndim != 1 or len(t) == 0 or truth.shape != t.shape:
        raise LabelError(f"run {run_id}: frame times (T,) and truth states (T,) with T >= 1 expected, got "
                         f"{t.shape} and {truth.shape}")
    t = t.astype(np.int64)
    if np.any(np.diff(t) <= 0):
        raise LabelError(f"run {run_id}: frame times must be strictly increasing")
    for a, b in model.neighbours:
        domain.state(a), domain.state(b)  # a DomainError naming a state the domain lacks
    unknown = sorted({str(s) for s in truth} - set(domain.state_names))
    if unknown:
        raise LabelError(f"run {run_id}: truth state(s) {', '.join(unknown)} not in domain {domain.name!r}")
    bias = annotator_bias_s(model, seed)
    confusion_seq, jitter_seq = run_seed(seed, run_id).spawn(2)
    changes: list[dict] = []

    # Confusions, segment by segment over the truth segments.
    start = np.flatnonzero(np.concatenate([[True], truth[1:] != truth[:-1]]))
    end = np.append(start[1:], len(t))
    was = truth[start]
    state = was.copy()
    rng = np.random.default_rng(confusion_seq)
    draw, pick = rng.random(len(start)), rng.random(len(start))
    for i in range(len(start)):
        options = [o for o in model.partners(was[i]) if (i == 0 or domain.allows(state[i - 1], o))
                   and (i + 1 == len(start) or domain.allows(o, was[i + 1]))]
        if options and draw[i] < model.confusion_rate:
            state[i] = options[int(pick[i] * len(options))]
            changes.append({"op": "set", "from_frame": int(start[i]), "to_frame": int(end[i] - 1),
                            "state": str(state[i]), "was": str(was[i]), "simulated": True})
    labelled = np.repeat(state, end - start)

    # Jitter of the boundaries left, each within the middle of the segments beside it.
    k = np.flatnonzero(labelled[1:] != labelled[:-1]) + 1  # (m,) first frame of each segment but the first
    length = np.diff(np.concatenate([[0], k, [len(t)]]))  # (m + 1,) frames per segment
    m = len(k)
    half = (length - 1) // 2
    later = np.where(np.arange(1, m + 1) == m, length[1:] - 1, half[1:])  # into the segment after boundary j
    earlier = np.where(np.arange(m) == 0, length[:-1] - 1, (length[:-1] - 1) - half[:-1])  # into the one before
    sigma = np.array([model.sigma_s(labelled[j - 1], labelled[j]) for j in k])
    z = np.random.default_rng(jitter_seq).standard_normal(m)
    target = t[k] + np.round((bias + sigma * z) * 1e9).astype(np.int64)
    after = np.clip(np.searchsorted(t, target), 1, len(t) - 1)  # nearest frame: after[j] - 1 or after[j]
    nearest = np.where(target - t[after - 1] <= t[after] - target, after - 1, after)
    moved_to = k + np.clip(nearest - k, -earlier, later)
    final = np.repeat(labelled[np.concatenate([[0], k])], np.diff(np.concatenate([[0], moved_to, [len(t)]])))
    for j in np.flatnonzero(moved_to != k):
        changes.append({"op": "move", "from_frame": int(k[j]), "to_frame": int(moved_to[j]),
                        "between": [str(labelled[k[j] - 1]), str(labelled[k[j]])], "simulated": True})
    changes.append({"op": "accept", "segments": m + 1, "simulated": True, "seed": int(seed), "bias_s": bias,
                    "model": model.to_dict()})
    labels = RunLabels(run_id=run_id, annotator=annotator, domain=(domain.name, domain.version),
                       segments=segments_from_frames(t, final))
    return SimulatedRun(labels=labels, states=final, changes=tuple(changes), bias_s=bias,
                        truth_segments=len(start), confused=sum(c["op"] == "set" for c in changes),
                        moved=sum(c["op"] == "move" for c in changes))


def is_simulated(log: list[dict]) -> bool:
    """Whether every change of an edit log was made by the simulated annotator (an empty log: no person's)."""
    return all(entry["change"].get("simulated") is True for entry in log)


def write_run(labelset: LabelSet, run: SimulatedRun) -> Path:
    """Write one run's label file (the previous one kept as ``.bak``) and its edit log (a previous log kept as
    ``.edits.jsonl.bak``: the new one describes the new file)."""
    path = write(labelset.path(run.labels.run_id), run.labels)
    log = log_path(path)
    if log.exists():
        os.replace(log, log.with_name(log.name + ".bak"))
    for change in run.changes:
        editlog.append(log, annotator=run.labels.annotator, run_id=run.labels.run_id, change=change)
    return path


@dataclass(frozen=True)
class Simulation:
    """What :func:`simulate` wrote."""

    written: tuple[Path, ...]
    bias_s: float
    truth_segments: int
    confused: int  # truth segments labelled as a neighbour
    boundaries: int  # boundaries of the labels written
    moved: int  # of them, placed on another frame than the truth's


def simulate(dataset, folder: str | Path, model: AnnotatorModel = AnnotatorModel(), *, seed: int = 0,
             overwrite: bool = False, progress: bool = False) -> Simulation:
    """Write the simulated annotator's label set of a simulated dataset into ``folder`` (annotator: the
    folder's name), from each run's ground truth (``/truth/state``) at its camera frames.

    Refused (a LabelError, nothing written): the name ``truth``; existing files without ``overwrite``; with it,
    any existing file whose edit log holds a person's change. The folder is locked while it is written."""
    from nistbench.labels.labelset import frame_times
    from nistbench.lock import folder_lock
    from nistbench.progress import track

    seed = _check_seed(seed)
    labelset = LabelSet(folder)
    if labelset.annotator == TRUTH:
        raise LabelError(f"{labelset.folder}: {TRUTH!r} is the ground truth's label set; give the simulated "
                         f"annotator another name")
    with folder_lock(labelset.folder):
        existing = [r for r in dataset.run_ids if labelset.path(r).exists()]
        if existing and not overwrite:
            raise LabelError(f"{labelset.folder} already labels {len(existing)} run(s) (e.g. {existing[0]}); pass "
                             f"--overwrite to replace them (the old files are kept as .bak)")
        for run_id in existing:
            log = log_path(labelset.path(run_id))
            if not is_simulated(editlog.read(log)):
                raise LabelError(f"{labelset.path(run_id)} holds a person's labels ({log.name} has their changes); "
                                 f"it is never replaced: simulate under another name")
        written, totals = [], np.zeros(4, dtype=int)
        for run_id in track(dataset.run_ids, "simulated annotator", total=len(dataset.run_ids), enabled=progress):
            run = dataset.read(run_id, streams=("truth",))
            truth = run.streams.get("truth")
            if truth is None or truth.empty:
                raise LabelError(f"run {run_id} has no ground truth (/truth/state); only simulated runs do")
            if run.domain is None:
                raise LabelError(f"run {run_id} has no domain attached; its truth states cannot be checked")
            t = frame_times(dataset, run_id)
            exact = RunLabels(run_id, TRUTH, (run.domain.name, run.domain.version),
                              segments_from_frames(truth["t_ns"].to_numpy(), truth["state"].to_numpy()))
            states = exact.states_at(t)
            if any(s is None for s in states):
                raise LabelError(f"run {run_id}: {sum(s is None for s in states)} camera frame(s) outside its "
                                 f"ground truth")
            sim = simulate_run(run_id, t, states, run.domain, model, seed=seed, annotator=labelset.annotator)
            written.append(write_run(labelset, sim))
            totals += (sim.truth_segments, sim.confused, len(sim.labels.segments) - 1, sim.moved)
    return Simulation(tuple(written), annotator_bias_s(model, seed), *(int(v) for v in totals))
