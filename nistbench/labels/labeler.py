"""``nistbench label``: label runs in the Rerun viewer with keys pressed in the terminal.

The viewer shows the run (wrist image, force, velocity and position, the active primitive, the labels as a
coloured state lane, and the pre-label's states and beliefs); the person moves the time cursor there and
presses keys here. Labels live in Python (``LabelSession``) and are saved after every change.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nistbench.domain import Domain
from nistbench.labels.labelset import LabelError, LabelSet
from nistbench.labels.session import LabelSession

RECORDED = "recorded"  # --prelabel recorded: the belief a closed-loop run recorded
UNCERTAIN = 0.6  # a pre-label belief below this on its most likely state is "uncertain"
COMMANDS = {"x": "remove the boundary nearest the cursor", "u": "undo", "r": "redo",
            "n": "jump to the next boundary", "p": "jump to the previous boundary",
            "c": "jump to the next frame where the pre-label is uncertain", "]": "next run", "[": "previous run",
            "s": "save", "q": "quit", "?": "help"}


def state_keys(domain: Domain) -> dict[str, str]:
    """Keys 1..9 for the domain's states, in its order."""
    if len(domain.states) > 9:
        raise LabelError(f"the labeler has keys for 9 states; domain {domain.name!r} has {len(domain.states)}")
    return {str(i + 1): s for i, s in enumerate(domain.state_names)}


def help_text(domain: Domain) -> str:
    keys = "  ".join(f"{k} {s}" for k, s in state_keys(domain).items())
    return (f"state from the cursor to the next boundary: {keys}\n"
            + "\n".join(f"  {k}  {v}" for k, v in COMMANDS.items()))


@dataclass
class Prelabel:
    states: np.ndarray | None  # (T,) state names
    beliefs: np.ndarray | None  # (T, S), a model's


class Labeler:
    def __init__(self, dataset, labelset: LabelSet, domain: Domain, viewer, *, run_ids: list[str],
                 prelabel: str | None = None, say: Callable[[str], None] = print) -> None:
        self.dataset, self.labelset, self.domain, self.viewer = dataset, labelset, domain, viewer
        self.run_ids, self.prelabel, self.say = run_ids, prelabel, say
        self.keys = state_keys(domain)
        self.model = None
        if prelabel not in (None, "truth", RECORDED):
            from nistbench.estimation.base import Estimator

            self.model = Estimator.load(prelabel)
        self.index = -1
        self.session: LabelSession | None = None

    # --- runs -------------------------------------------------------------------------------------------------

    def open_run(self, index: int) -> float:
        """Show run ``index`` and start its session; returns the seconds it took."""
        from nistbench.dataset.frames import run_frames
        from nistbench.labels.viewer import send_labels, stream_run

        t0 = time.perf_counter()
        self.index = index % len(self.run_ids)
        run_id = self.run_ids[self.index]
        run = self.dataset.read(run_id)
        table = run_frames(run)
        if table.empty:
            raise LabelError(f"run {run_id} has no camera frames to label")
        pre = self._prelabel(table, run)
        self.offsets = table["t_ns"].to_numpy(np.int64) - run.start_ns
        self.session = LabelSession.open(self.labelset.path(run_id), run_id=run_id,
                                         frame_t_ns=table["t_ns"].to_numpy(np.int64), domain=self.domain,
                                         annotator=self.labelset.annotator, prelabel=pre.states)
        self.pre, self.version = pre, 0
        self.visits = getattr(self, "visits", 0) + 1
        self.recording_id = f"{run_id}.{self.visits}"  # a fresh store each visit: no earlier lane versions in it
        self.rec = self.viewer.recording(self.recording_id)
        stream_run(self.rec, run, table, self.domain, prelabel_states=pre.states, beliefs=pre.beliefs)
        send_labels(self.rec, self.session.states, self.offsets, 0, self.domain, prelabel=pre.states is not None)
        self.viewer.set_frame(0, self.recording_id)
        seconds = time.perf_counter() - t0
        self.say(f"{run_id} ({self.index + 1}/{len(self.run_ids)}): {self.session.n_frames} frames, "
                 f"{len(self.session.boundaries()) + 1} segment(s); labels in {self.session.path}; ? for help")
        return seconds

    def _prelabel(self, table, run) -> Prelabel:
        if self.prelabel is None:
            return Prelabel(None, None)
        if self.prelabel == RECORDED:  # a closed-loop run's own estimator belief, frame by frame
            belief = run.belief
            if belief is None or belief.empty:
                raise LabelError(f"run {run.run_id} has no /estimator/belief: only closed-loop runs "
                                 f"(`nistbench online`, not its Manual trials) record one")
            at = belief.drop_duplicates("t_ns", keep="last").set_index("t_ns")
            t = table["t_ns"].to_numpy(np.int64)
            missing = np.setdiff1d(t, at.index.to_numpy(np.int64))
            if missing.size:
                raise LabelError(f"run {run.run_id}: {missing.size} camera frame(s) have no recorded belief")
            beliefs = at.loc[t, list(self.domain.state_names)].to_numpy(float)
            names = np.array(self.domain.state_names, dtype=object)
            return Prelabel(names[np.argmax(beliefs, axis=1)], beliefs)
        if self.prelabel == "truth":
            if "truth_state" not in table or table["truth_state"].isna().any():
                raise LabelError("--prelabel truth needs runs with ground truth (simulated ones)")
            return Prelabel(table["truth_state"].to_numpy(object), None)
        frames = table
        if "visual" in getattr(self.model, "modalities", ()):
            from nistbench.estimation.embeddings import with_embeddings

            frames = with_embeddings(table, self.dataset, backbone=self.model.backbone)
        beliefs = self.model.predict_proba(frames)
        names = np.array(self.model._domain().state_names, dtype=object)
        return Prelabel(names[np.argmax(beliefs, axis=1)], beliefs)

    # --- keys -------------------------------------------------------------------------------------------------

    def cursor(self) -> int | None:
        """The frame under the viewer's cursor on this run, or None if it is not on one of its timelines."""
        return self.viewer.cursor_frame(self.offsets, self.recording_id)

    def handle(self, key: str) -> bool:
        """Act on one key; False to quit."""
        s = self.session
        if key in ("q", "\x03", "\x04"):
            return False
        if key in ("?", "h"):
            self.say(help_text(self.domain))
            return True
        if key in ("\n", "\r", " "):
            return True
        frame = self.cursor()
        if frame is None:
            self.say("the viewer's time cursor is not on this run's frame or time timeline; click in its time panel")
            return True
        changed = False
        if key in self.keys:
            changed = s.set_state(frame, self.keys[key])
            self.say(f"frame {frame}: {self.keys[key]}" + ("" if changed else " (already)"))
        elif key == "x":
            at = s.remove_boundary(frame)
            changed = at is not None
            self.say(f"removed the boundary at frame {at}" if changed else "no boundary to remove")
        elif key in ("u", "r"):
            changed = s.undo() if key == "u" else s.redo()
            self.say(("undone" if key == "u" else "redone") if changed else f"nothing to {'undo' if key == 'u' else 'redo'}")
        elif key in ("n", "p"):
            to = s.next_boundary(frame) if key == "n" else s.previous_boundary(frame)
            if to is None:
                self.say("no boundary " + ("after" if key == "n" else "before") + f" frame {frame}")
            else:
                self.viewer.set_frame(to, self.recording_id)
                self.say(f"frame {to}: boundary {s.states[to - 1]} -> {s.states[to]}")
        elif key == "c":
            self._next_uncertain(frame)
        elif key in ("]", "["):
            self.open_run(self.index + (1 if key == "]" else -1))
        elif key == "s":
            self.say(f"saved {s.save()}")
        else:
            self.say(f"unknown key {key!r}; ? for help")
        if changed:
            self.version += 1
            from nistbench.labels.viewer import send_labels

            send_labels(self.rec, s.states, self.offsets, self.version, self.domain,
                        prelabel=self.pre.states is not None)
        return True

    def _next_uncertain(self, frame: int) -> None:
        if self.pre.beliefs is None:
            self.say("no pre-label beliefs: pass --prelabel MODEL_PATH (a saved estimator)")
            return
        low = np.flatnonzero(self.pre.beliefs.max(axis=1) < UNCERTAIN)
        after = low[low > frame]
        if not len(after):
            self.say(f"no uncertain frame after {frame}")
            return
        self.viewer.set_frame(int(after[0]), self.recording_id)
        self.say(f"frame {after[0]}: pre-label {self.pre.states[after[0]]} at "
                 f"{self.pre.beliefs[after[0]].max():.2f}")

    def run(self, keys: Iterable[str]) -> None:
        for key in keys:
            if not self.handle(key):
                break


def terminal_keys(stream=None) -> Iterator[str]:
    """Single key presses from the terminal (raw mode while reading), or characters of a non-terminal stream."""
    stream = stream or sys.stdin
    if not stream.isatty():
        while ch := stream.read(1):
            yield ch
        return
    import termios
    import tty

    fd = stream.fileno()
    old = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        while ch := stream.read(1):
            yield ch
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


@contextmanager
def _stopped_by_signals(say: Callable[[str], None]) -> Iterator[None]:
    """SIGTERM and SIGHUP end the labeler like Ctrl-C does: the ``with`` block unwinds (its ``finally`` closes
    the viewer this spawned) and the process exits 128 + the signal (143, 129). Python's default for them is
    to die on the spot, leaving the viewer listening. Only in the main thread (where signals are handled)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    wanted = [s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None]

    def stop(signum, frame):
        for s in wanted:  # a second signal must not cut the viewer's shutdown short
            signal.signal(s, signal.SIG_IGN)
        try:
            say(f"stopped by {signal.Signals(signum).name}: every change was already saved")
        except OSError:  # the terminal is gone (SIGHUP)
            pass
        raise SystemExit(128 + signum)

    previous = {s: signal.signal(s, stop) for s in wanted}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def label(dataset_path: str | Path, *, annotator: str, root: str | Path = "labels", run: str | None = None,
          prelabel: str | None = None, connect: str | None = None, headless: bool = False,
          keys: Iterable[str] | None = None, say: Callable[[str], None] = print):
    """Open the viewer and label ``run`` (or every run, from the first without labels). The label folder is
    locked for the session (a second labeler on it stops with one line naming this one); SIGTERM or SIGHUP
    close the spawned viewer and exit 143 or 129."""
    from nistbench.dataset import Dataset
    from nistbench.domain import load_domain
    from nistbench.labels.viewer import Viewer
    from nistbench.lock import folder_lock

    ds = Dataset.open(dataset_path)
    if run is not None and run not in ds.run_ids:
        raise LabelError(f"run {run!r} is not in {ds.name} (runs: {', '.join(ds.run_ids[:5])}"
                         f"{', ...' if len(ds.run_ids) > 5 else ''})")
    labelset = LabelSet(Path(root) / ds.name / annotator)
    domain = load_domain()
    with folder_lock(labelset.folder), _stopped_by_signals(say):
        viewer = Viewer.connect(connect) if connect else Viewer.spawn(headless=headless)
        try:
            labeler = Labeler(ds, labelset, domain, viewer, run_ids=ds.run_ids, prelabel=prelabel, say=say)
            first = ds.run_ids.index(run) if run else next(
                (i for i, r in enumerate(ds.run_ids) if not labelset.path(r).exists()), 0)
            labeler.open_run(first)
            labeler.run(keys if keys is not None else terminal_keys())
        finally:
            if not connect:
                viewer.close()
    return labeler
