"""``nistbench label``: label runs from the terminal alone, with the run shown in the Rerun viewer.

The viewer shows the run (wrist image, force, velocity and position, the active primitive, the labels as a
coloured state lane, and the pre-label's states and beliefs). Every key works in the terminal: the arrows,
Home/End and ``n``/``p`` move the cursor (the labeler's and the viewer's with it), the number keys set states,
and a status line always shows the run, the frame, its time, the state there and the segments. The cursor
can also be moved in the viewer's window; the labeler picks that up at the next key. Labels live in Python
(``LabelSession``) and are saved after every change, with each change appended to the run's edit log.
"""

from __future__ import annotations

import secrets
import shutil
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nistbench.domain import Domain
from nistbench.labeler.bindings import MOVES, NUDGES, help_text, state_keys
from nistbench.labeler.keys import terminal
from nistbench.labeler.session import LabelSession
from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import LabelSet

RECORDED = "recorded"  # --prelabel recorded: the belief a closed-loop run recorded
UNCERTAIN = 0.6  # a pre-label belief below this on its most likely state is "uncertain"
RUNS_KEPT = 4  # runs kept read (with their frames table and pre-label) for going back and forth
def short_name(state: str) -> str:
    """A state's name in the status line's segment list: its first four letters."""
    return state[:4]


@dataclass
class Prelabel:
    states: np.ndarray | None  # (T,) state names
    beliefs: np.ndarray | None  # (T, S), a model's


def _changes(values: np.ndarray | None) -> np.ndarray:
    """Frames where ``values`` (T,) differs from the frame before (empty for None)."""
    if values is None or len(values) < 2:
        return np.array([], dtype=np.int64)
    values = np.asarray(values, dtype=object)
    return np.flatnonzero(values[1:] != values[:-1]) + 1


class Labeler:
    """Label runs of ``dataset`` into ``labelset``, showing each in ``viewer``. ``handle(key)`` acts on one key
    name (:mod:`nistbench.labeler.keys`); ``say`` receives one line per message and ``show`` the status line
    after every key (by default ``say`` too)."""

    def __init__(self, dataset, labelset: LabelSet, domain: Domain, viewer, *, run_ids: list[str],
                 prelabel: str | None = None, say: Callable[[str], None] = print,
                 show: Callable[[str], None] | None = None, review: dict | None = None) -> None:
        """``review`` (run id -> :class:`nistbench.labeler.review.ReviewRun`, the review queue): a run opens at
        its first flagged frame and ``c`` jumps through its flagged frames, saying why each is."""
        self.dataset, self.labelset, self.domain, self.viewer = dataset, labelset, domain, viewer
        self.run_ids, self.prelabel, self.say = run_ids, prelabel, say
        self.review = review or {}
        self.show = show or (lambda line: None)
        self.keys = state_keys(domain)
        self.model = None
        if prelabel not in (None, "truth", RECORDED):
            from nistbench.estimation.base import Estimator

            self.model = Estimator.load(prelabel)
        self.index = -1
        self.session: LabelSession | None = None
        self.frame = 0
        self.viewer_lost = False
        self._token = secrets.token_hex(3)  # one recording per run and labeler: no other session's lanes in it
        self._recordings: dict[str, object] = {}  # run id -> its RecordingStream, reused on every visit
        self._versions: dict[str, int] = {}  # run id -> the last labels version sent
        self._lane_frames: dict[str, np.ndarray] = {}  # run id -> frames its labels lane has rows at
        self._sent: deque[int] = deque(maxlen=64)  # frames the viewer may still show from this one's moves
        self._read: dict[str, tuple] = {}  # run id -> (run, frames table, pre-label) of the last runs opened

    # --- runs -------------------------------------------------------------------------------------------------

    def open_run(self, index: int) -> float:
        """Show run ``index`` and start its session; returns the seconds it took. A run seen before in this
        labeler is not sent again: its recording is reused, with the labels as they are now (and one of the
        last :data:`RUNS_KEPT` opened is not read again)."""
        from nistbench.dataset.frames import run_frames
        from nistbench.labeler.viewer import stream_run

        t0 = time.perf_counter()
        self.index = index % len(self.run_ids)
        run_id = self.run_ids[self.index]
        if run_id in self._read:
            run, table, pre = self._read.pop(run_id)
        else:
            run = self.dataset.read(run_id)
            table = run_frames(run)
            if table.empty:
                raise LabelError(f"run {run_id} has no camera frames to label")
            pre = self._prelabel(table, run)
        self._read[run_id] = (run, table, pre)  # newest last
        while len(self._read) > RUNS_KEPT:
            self._read.pop(next(iter(self._read)))
        self.offsets = table["t_ns"].to_numpy(np.int64) - run.start_ns
        self.session = LabelSession.open(self.labelset.path(run_id), run_id=run_id,
                                         frame_t_ns=table["t_ns"].to_numpy(np.int64), domain=self.domain,
                                         annotator=self.labelset.annotator, prelabel=pre.states)
        self.pre = pre
        self.primitives = table["action"].fillna("(none)").astype(str).to_numpy(object)
        self.primitive_changes = _changes(self.primitives)
        self.prelabel_changes = _changes(pre.states)
        self.recording_id = f"{run_id}.{self._token}"
        self.rec = self._recordings.get(run_id)
        if self.rec is None or not self._viewer(self.viewer.has, self.recording_id, default=False):
            if self.rec is not None:  # the viewer lost it (a person closed it there): stream it again
                self._viewer(self.rec.disconnect)
            self.rec = self.viewer.recording(self.recording_id, name=f"{run_id} ({self.labelset.annotator})")
            self._lane_frames.pop(run_id, None)
            self._recordings[run_id] = self.rec
            source = self.prelabel if self.prelabel in (None, "truth", RECORDED) else Path(self.prelabel).name
            stream_run(self.rec, run, table, self.domain, prelabel_states=pre.states, beliefs=pre.beliefs,
                       annotator=self.labelset.annotator, prelabel=source)
        else:
            self._viewer(self.viewer.activate, self.recording_id)
        self._versions.setdefault(run_id, -1)
        self.version = self._versions[run_id]
        self._send_labels()
        self._sent.clear()
        self.frame = 0
        queued = self.review.get(run_id)
        flagged = queued.frames[queued.frames < self.session.n_frames] if queued is not None else np.zeros(0)
        self._goto(int(flagged[0]) if len(flagged) else 0)
        seconds = time.perf_counter() - t0
        review = ""
        if queued is not None:
            review = f"; review score {queued.score:.3f}, " + (
                f"{len(flagged)} flagged frame(s) from {self.frame}, c for the next" if len(flagged)
                else "no flagged frame")
        self.say(f"{run_id} ({self.index + 1}/{len(self.run_ids)}): {self.session.n_frames} frames, "
                 f"{len(self.session.boundaries()) + 1} segment(s); labels in {self.session.path}{review}; "
                 f"? for help")
        self.show(self.status())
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
        from nistbench.estimation.inputs import model_frames

        beliefs = self.model.predict_proba(model_frames(self.model, table, self.dataset))
        names = np.array(self.model._domain().state_names, dtype=object)
        return Prelabel(names[np.argmax(beliefs, axis=1)], beliefs)

    # --- the cursor -------------------------------------------------------------------------------------------

    def cursor(self) -> int | None:
        """The frame under the viewer's cursor on this run, or None if it is not on one of its timelines (or
        the viewer does not answer)."""
        return self._viewer(self.viewer.cursor_frame, self.offsets, self.recording_id)

    def _viewer(self, call, *args, default=None):
        """``call(*args)`` on the viewer. A viewer that stops answering (closed, killed) is said once, in one
        line, and labeling goes on in the terminal alone; every change is saved either way."""
        try:
            result = call(*args)
        except (ConnectionError, RuntimeError) as exc:  # the SDK's stream raises RuntimeError once severed
            if not self.viewer_lost:
                self.viewer_lost = True
                self.say(f"the viewer does not answer ({exc}); labeling goes on here, every change saved")
            return default
        self.viewer_lost = False
        return result

    def current_frame(self) -> int:
        """The labeler's cursor, taking a move made in the viewer's window: the viewer's cursor on another
        frame, unless it is one this sent it to before it caught up with the last (the viewer applies cursor
        moves asynchronously, so a quick key can still read an earlier one)."""
        seen = self.cursor()
        if seen == self.frame:  # caught up: from now on another frame there is a person's move
            self._sent.clear()
            self._sent.append(seen)
        elif seen is not None and seen not in self._sent:
            self.frame = seen
            self._sent.clear()
            self._sent.append(seen)  # until the next move shows, the viewer may still report this frame
        return self.frame

    def _goto(self, frame: int) -> None:
        """Move the labeler's cursor and the viewer's to ``frame`` (clipped to the run)."""
        self.frame = int(np.clip(frame, 0, self.session.n_frames - 1))
        self._sent.append(self.frame)
        self._viewer(self.viewer.set_frame, self.frame, self.recording_id)

    def stops(self, key: str = "n") -> np.ndarray:
        """Frames ``key`` jumps between: for ``n``/``p`` the labels' boundaries and the pre-label's changes,
        for ``N``/``P`` the primitive's changes."""
        if key in ("N", "P"):
            return self.primitive_changes
        return np.unique(np.concatenate([self.session.boundaries(), self.prelabel_changes]).astype(np.int64))

    def status(self) -> str:
        """One line: run, frame, time, the state at the cursor (and the pre-label's where it differs), the
        segments (the one under the cursor in brackets) and any transition the domain does not allow."""
        s, f = self.session, self.frame
        starts = np.concatenate([[0], s.boundaries()]).astype(int)
        here = int(np.searchsorted(starts, f, side="right") - 1)
        segs = " ".join((f"[{short_name(s.states[a])} {a}]" if i == here else f"{short_name(s.states[a])} {a}")
                        for i, a in enumerate(starts))
        pre = ""
        if self.pre.states is not None and self.pre.states[f] != s.states[f]:
            pre = f" (pre-label {self.pre.states[f]})"
        bad = s.forbidden()
        flag = f" | not allowed: {bad[0][1]} -> {bad[0][2]} at {bad[0][0]}" + (
            f" (+{len(bad) - 1})" if len(bad) > 1 else "") if bad else ""
        return (f"{s.run_id} {self.index + 1}/{len(self.run_ids)} | frame {f}/{s.n_frames - 1} "
                f"{self.offsets[f] / 1e9:.2f} s | {s.states[f]}{pre} | {segs}{flag}")

    # --- keys -------------------------------------------------------------------------------------------------

    def handle(self, key: str) -> bool:
        """Act on one key name (a character, or ``"left"``, ``"shift-right"``, ``"home"``, ...); False to quit."""
        go_on = self._act(key)
        if go_on:
            self.show(self.status())
        return go_on

    def _act(self, key: str) -> bool:
        s = self.session
        if key in ("q", "\x03", "\x04"):
            self._leaving()
            return False
        if key in ("?", "h"):
            self.say(help_text(self.domain))
            return True
        if key in ("\n", "\r", " ", "esc"):
            return True
        frame = self.current_frame()
        changed = False
        if key in MOVES:
            self._goto(frame + MOVES[key])
        elif key in ("home", "end"):
            self._goto(0 if key == "home" else s.n_frames - 1)
        elif key in self.keys:
            before = set(s.forbidden())
            changed = s.set_state(frame, self.keys[key])
            self.say(f"frame {frame}: {self.keys[key]}" + ("" if changed else " (already)"))
            self._flag(before)
        elif key in NUDGES:
            self.move_boundary(frame, NUDGES[key])
        elif key == "x":
            before = set(s.forbidden())
            at = s.remove_boundary(frame)
            changed = at is not None
            self.say(f"removed the boundary at frame {at}" if changed else "no boundary to remove")
            self._flag(before)
        elif key == "a":
            path = s.accept()
            self.say(f"accepted {s.run_id} as it stands ({len(s.boundaries()) + 1} segment(s)): {path}")
            self._flag(set())
        elif key in ("u", "r"):
            what = s.undo() if key == "u" else s.redo()
            changed = what is not None
            self.say((f"undone: {what}" if key == "u" else f"redone: {what}") if changed
                     else f"nothing to {'undo' if key == 'u' else 'redo'}")
        elif key in ("n", "p", "N", "P"):
            stops = self.stops(key)
            ahead = stops[stops > frame] if key in ("n", "N") else stops[stops < frame][::-1]
            if not len(ahead):
                what = "primitive change" if key in ("N", "P") else "boundary or pre-label change"
                self.say(f"no {what} {'after' if key in ('n', 'N') else 'before'} frame {frame}")
            else:
                to = int(ahead[0])
                self._goto(to)
                self.say(f"frame {to}: {self._stop_reason(to)}")
        elif key == "c":
            self._next_uncertain(frame)
        elif key in ("]", "["):
            self.switch_run(self.index + (1 if key == "]" else -1))
        elif key == "s":
            self.say(f"saved {s.save()}")
        else:
            self.say(f"unknown key {key!r}; ? for help")
        if changed:
            self._send_labels()
        return True

    def move_boundary(self, frame: int, by: int) -> tuple[int, int] | None:
        """Move the boundary nearest ``frame`` by ``by`` frames (``,`` ``.`` ``<`` ``>``; the web page's boundary
        fields), the cursor following it; saved and sent. Returns (from, to), or None if none could move."""
        s = self.session
        before = set(s.forbidden())
        moved = s.move_boundary(frame, by)
        if moved is None:
            self.say("no boundary to move that way")
            return None
        self.say(f"boundary {s.states[min(moved) - 1]} -> {s.states[max(moved)]}: frame {moved[0]} -> {moved[1]}")
        self._goto(moved[1])
        self._flag(before)
        self._send_labels()
        return moved

    def switch_run(self, index: int) -> float:
        """Leave this run for run ``index`` (``]`` ``[``; the web page's run list), saying so if this run has
        no label file yet; returns the seconds the open took."""
        self._leaving()
        return self.open_run(index)

    def _leaving(self) -> None:
        s = self.session
        if s is not None and not s.path.exists():
            self.say(f"{s.run_id}: nothing saved (no change, not accepted); `a` accepts its labels as they stand")

    def _send_labels(self) -> None:
        from nistbench.labeler.viewer import send_labels

        run_id = self.session.run_id
        self.version += 1
        self._versions[run_id] = self.version
        frames = np.union1d(self._lane_frames.get(run_id, np.zeros(1, np.int64)), self.session.boundaries())
        self._lane_frames[run_id] = frames
        self._viewer(send_labels, self.rec, self.session.states, self.offsets, self.version, frames)

    def _flag(self, before: set) -> None:
        """One line per transition the last key made that the domain does not allow."""
        for frame, a, b in self.session.forbidden():
            if (frame, a, b) not in before:
                self.say(f"not allowed by the domain: {a} -> {b} at frame {frame} (u undoes it; "
                         f"{a} may become {', '.join(self.domain.state(a).next) or 'nothing'})")

    def _stop_reason(self, frame: int) -> str:
        s, why = self.session, []
        if frame in s.boundaries():
            why.append(f"boundary {s.states[frame - 1]} -> {s.states[frame]}")
        if frame in self.prelabel_changes:
            why.append(f"pre-label {self.pre.states[frame - 1]} -> {self.pre.states[frame]}")
        if frame in self.primitive_changes:
            why.append(f"primitive {self.primitives[frame - 1]} -> {self.primitives[frame]}")
        return ", ".join(why)

    def _next_uncertain(self, frame: int) -> None:
        queued = self.review.get(self.session.run_id)
        if queued is not None:  # the review queue's flagged frames
            after = queued.frames[(queued.frames > frame) & (queued.frames < self.session.n_frames)]
            if not len(after):
                self.say(f"no flagged frame after {frame} ({len(queued.frames)} in this run); ] for the next run")
                return
            self._goto(int(after[0]))
            self.say(f"frame {after[0]}: {queued.note(int(after[0]))}")
            return
        if self.pre.beliefs is None:
            self.say("no pre-label beliefs: pass --prelabel MODEL_PATH (a saved estimator)")
            return
        low = np.flatnonzero(self.pre.beliefs.max(axis=1) < UNCERTAIN)
        after = low[low > frame]
        if not len(after):
            self.say(f"no uncertain frame after {frame}")
            return
        self._goto(int(after[0]))
        self.say(f"frame {after[0]}: pre-label {self.pre.states[after[0]]} at "
                 f"{self.pre.beliefs[after[0]].max():.2f}")

    def run(self, keys: Iterable[str]) -> None:
        for key in keys:
            if not self.handle(key):
                break

    def close(self) -> None:
        """Flush and disconnect every recording stream, so the viewer closing after this sees no broken
        connection (and the stream no write error)."""
        for rec in self._recordings.values():
            try:
                rec.flush()
                rec.disconnect()
            except Exception:  # noqa: BLE001 - the viewer may already be gone; nothing is left to send
                pass
        self._recordings.clear()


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


class StatusLine:
    """The labeler's output on a terminal: messages scroll as plain lines, the status line stays at the bottom,
    redrawn in place (cut to the terminal's width). Off a terminal, messages go to ``say`` and each status
    line is one more line."""

    def __init__(self, say: Callable[[str], None] = print, stream=None) -> None:
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self._say, self._last = say, ""

    def say(self, line: str) -> None:
        if not self.tty:
            self._say(line)
            return
        self.stream.write("\r\x1b[2K" + line + "\n")
        if self._last:
            self._draw(self._last)
        else:
            self.stream.flush()

    def show(self, line: str) -> None:
        self._last = line
        if self.tty:
            self._draw(line)
        else:
            self._say(line)

    def end(self) -> None:
        if self.tty and self._last:
            self.stream.write("\n")
            self.stream.flush()

    def _draw(self, line: str) -> None:
        width = shutil.get_terminal_size((120, 24)).columns
        self.stream.write("\r\x1b[2K" + (line if len(line) < width else line[: width - 2] + "…"))
        self.stream.flush()


def label(dataset_path: str | Path, *, annotator: str, root: str | Path = "labels", run: str | None = None,
          prelabel: str | None = None, connect: str | None = None, headless: bool = False, web: bool = False,
          port: int | None = None, keys: Iterable[str] | None = None, say: Callable[[str], None] = print,
          on_page: Callable[[object], None] | None = None, run_ids: list[str] | None = None,
          review: dict | None = None):
    """Open the viewer and label ``run`` (or every run, from the first without labels), keys read from the
    terminal (or ``keys``, key names). The label folder is locked for the session (a second labeler on it
    stops with one line naming this one); SIGTERM or SIGHUP close the spawned viewer and exit 143 or 129.

    With ``web``, the labeling happens in one browser page instead (:mod:`nistbench.labeler.web`), served on
    127.0.0.1:``port`` (else a free port) and opened in the desktop's browser unless ``headless``; the
    labeler is the same, and so are its files. ``on_page`` receives the page once it serves; this returns when
    the page quits (``q``). ``run_ids`` are the runs to visit, in this order (default: the dataset's), starting
    from the first; ``review`` is the review queue's runs (:class:`Labeler`)."""
    from contextlib import ExitStack

    from nistbench.dataset import Dataset
    from nistbench.domain import load_domain
    from nistbench.labeler.viewer import Viewer
    from nistbench.lock import folder_lock

    if web and connect:
        raise LabelError("--connect is for the native viewer; --web serves the web viewer itself (give one of them)")
    if port is not None and not web:
        raise LabelError("--port is the web page's port: give it with --web")
    ds = Dataset.open(dataset_path)
    if run_ids is not None:
        unknown = [r for r in run_ids if r not in ds.run_ids]
        if unknown or not run_ids:
            raise LabelError(f"no run to label: {', '.join(unknown) or 'none given'} not in {ds.name}")
    if run is not None and run not in ds.run_ids:
        raise LabelError(f"run {run!r} is not in {ds.name} (runs: {', '.join(ds.run_ids[:5])}"
                         f"{', ...' if len(ds.run_ids) > 5 else ''})")
    labelset = LabelSet(Path(root) / ds.name / annotator)
    domain = load_domain()
    lines = StatusLine(say)
    with ExitStack() as stack:
        page = None
        if web:
            from nistbench.labeler.web import LabelPage, PageViewer, open_browser, viewer_assets

            page = LabelPage(viewer_assets(), port=port, say=say)  # bound now: a port in use stops here
            stack.callback(page.close)
        stack.enter_context(folder_lock(labelset.folder))
        stack.enter_context(_stopped_by_signals(say))
        # cbreak mode from the start: keys typed while the first run opens are kept, not echoed
        typed = stack.enter_context(nullcontext(keys) if keys is not None or web else terminal())
        if web:
            viewer = PageViewer.spawn(allow_origin=page.origin)
        else:
            viewer = Viewer.connect(connect) if connect else Viewer.spawn(headless=headless)
        labeler = None
        try:
            order = list(run_ids) if run_ids is not None else ds.run_ids
            labeler = Labeler(ds, labelset, domain, viewer, run_ids=order, prelabel=prelabel,
                              say=page.say if page else lines.say, show=None if page else lines.show, review=review)
            if run:
                if run not in order:
                    raise LabelError(f"run {run} is not among the runs to label ({len(order)})")
                first = order.index(run)
            elif run_ids is not None:
                first = 0
            else:
                first = next((i for i, r in enumerate(order) if not labelset.path(r).exists()), 0)
            labeler.open_run(first)
            if page is None:
                labeler.run(typed)
            else:
                page.attach(labeler, viewer)
                page.start()
                opened = not headless and open_browser(page.url)
                say(f"labeling in the browser at {page.url}{' (opened)' if opened else ''}: every key works "
                    f"there; q there or Ctrl-C here ends the session")
                if on_page is not None:
                    on_page(page)
                page.wait()
        finally:
            if page is not None:
                page.close()  # no request acts on the labeler from here on
            lines.end()
            if labeler is not None:
                labeler.close()
            if not connect:
                viewer.close()
    return labeler
