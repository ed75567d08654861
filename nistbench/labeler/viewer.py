"""The Rerun viewer of the labeler: spawn one (bound to 127.0.0.1) or connect to one, stream a run into it, and
read or move its time cursor.

The cursor is read through ``rerun.experimental.ViewerClient`` (gRPC, about 15 ms a call). That API is
experimental, so :class:`Viewer` is the only code that touches it. Everything is logged on two timelines: ``frame``
(the camera frame index, which the labeler works in) and ``time`` (seconds since the run's first message).
The cursor is snapped to the nearest frame on either timeline. The labels lane is also on a third timeline,
``edit``: the version of the labels each row belongs to, so a client can tell when the viewer has a version.

Runs are sent as columns (``send_columns``), not row by row; the row-by-row API is about 100x slower.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.domain import Domain
from nistbench.labels.errors import LabelError

FRAME, TIME, EDIT = "frame", "time", "edit"
APP_ID = "nistbench-label"
LABELS, PRIMITIVE, PRELABEL = "labels", "primitive", "pre-label"  # the state lanes' entities (their names)

# Okabe & Ito's colour-blind-safe palette, in the domain's state order (FREE grey, ONSURFACE sky blue,
# SEARCHING orange, ALIGNED yellow, INSERTED bluish green, FULLYINSERTED blue, FALLEN vermillion)
STATE_PALETTE = ("#999999", "#56b4e9", "#e69f00", "#f0e442", "#009e73", "#0072b2", "#d55e00", "#cc79a7",
                 "#000000")
# Paul Tol's muted palette for the primitives (no colour of STATE_PALETTE); "(none)" is pale grey
PRIMITIVE_PALETTE = ("#332288", "#44aa99", "#999933", "#882255", "#88ccee", "#ddcc77", "#aa4499", "#117733")
NO_PRIMITIVE, NO_PRIMITIVE_COLOR = "(none)", "#dddddd"


class ViewerUnavailable(LabelError):
    """No Rerun viewer to show the run in."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rerun_executable() -> str | None:
    """The viewer program: ``RERUN_CLI_PATH`` when set, else the binary rerun-sdk ships (``rerun_cli/rerun``),
    else a ``rerun`` beside this Python or on PATH.

    The venv's ``rerun`` script is a Python launcher that runs that binary as its own child; started directly,
    the binary is the labeler's child, which the kernel can end with the labeler (see :meth:`Viewer.spawn`)."""
    import importlib.util
    import os

    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return override
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        binary = Path(spec.origin).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if binary.is_file() and os.access(binary, os.X_OK):
            return str(binary)
    here = Path(sys.executable).parent / "rerun"
    return str(here) if here.exists() else shutil.which("rerun")


def start_rerun(args: list[str], port: int, *, ready: Callable[[], bool], timeout_s: float = 30.0,
                what: str = "the Rerun viewer") -> subprocess.Popen:
    """Start the ``rerun`` program listening on 127.0.0.1:``port`` only, with ``args``, and wait until
    ``ready()`` returns True (it may raise while the program is not listening yet), ``timeout_s`` at most.

    The program ends with this process, however it ends: :meth:`Viewer.close` (and the labeler on SIGTERM or
    SIGHUP) ends its process group, and on Linux the kernel sends it SIGKILL when the thread that spawned it dies
    (``PR_SET_PDEATHSIG``, set between fork and exec), ``kill -9`` included. Its stderr goes to a log file,
    named in the one line said if it exits at start or never gets ready."""
    import os
    import tempfile

    exe = _rerun_executable()
    if exe is None:
        raise ViewerUnavailable("the Rerun viewer is not installed: `pip install rerun-sdk==0.41.0` ships the "
                                "`rerun` binary; or start one elsewhere and pass --connect URL")
    cmd = [exe, "--bind", "127.0.0.1", "--port", str(port), *args]
    fd, name = tempfile.mkstemp(prefix="nistbench-viewer-", suffix=".log")
    log = Path(name)
    with os.fdopen(fd, "w") as err:  # the child keeps its own copy of the descriptor
        # its own session: ending it ends the whole group (a `rerun` launcher's child too)
        process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True,
                                   preexec_fn=_die_with(os.getpid()))  # noqa: PLW1509 - it only calls prctl
    deadline = time.monotonic() + timeout_s
    while True:
        if process.poll() is not None:
            tail = log.read_text()[-600:]
            hint = " (no graphics adapter: install Mesa's software Vulkan, `apt-get install mesa-vulkan-drivers`)" \
                if "adapter" in tail.lower() else ""
            raise ViewerUnavailable(f"{what} exited at start{hint}; its log: {log}")
        try:
            answered = ready()
        except Exception:  # noqa: BLE001 - not listening yet
            answered = False
        if answered:
            return process
        if time.monotonic() > deadline:
            stop_process(process)
            raise ViewerUnavailable(f"{what} did not answer on 127.0.0.1:{port} within {timeout_s:.0f} s; "
                                    f"its log: {log}")
        time.sleep(0.2)


def open_recording(url: str, recording_id: str, *, name: str | None = None):
    """A recording stream of this app to the gRPC server at ``url`` (a viewer's, or the web mode's), shown as
    ``name`` in the viewer's recordings list."""
    import rerun as rr

    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    rec.connect_grpc(url)
    if name:
        rec.send_recording_name(name)
    return rec


class Viewer:
    """A connection to a Rerun viewer (and the viewer process, when this spawned it)."""

    def __init__(self, url: str, process: subprocess.Popen | None = None) -> None:
        from rerun.experimental import ViewerClient

        self.url, self.process = url, process
        self.client = ViewerClient.connect(url)

    @classmethod
    def spawn(cls, *, headless: bool = False, port: int | None = None, timeout_s: float = 30.0) -> Viewer:
        """Start a viewer listening on 127.0.0.1 only; ``headless`` runs it without a window (CI).

        The viewer ends with this process, however it ends (see :func:`start_rerun`)."""
        port = port or free_port()
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        made: list[Viewer] = []

        def answers() -> bool:
            viewer = cls(url, None)
            viewer.client.get_state()
            made.append(viewer)
            return True

        process = start_rerun(["--hide-welcome-screen"] + (["--headless"] if headless else []), port,
                              ready=answers, timeout_s=timeout_s, what="the Rerun viewer")
        viewer = made[-1]
        viewer.process = process
        return viewer

    @classmethod
    def connect(cls, url: str) -> Viewer:
        try:
            viewer = cls(url)
            viewer.client.get_state()
        except Exception as exc:  # noqa: BLE001 - the client raises several types
            raise ViewerUnavailable(f"no Rerun viewer answers at {url} ({type(exc).__name__}); start one with "
                                    f"`rerun --bind 127.0.0.1`, or leave out --connect to spawn one") from None
        return viewer

    def recording(self, recording_id: str, *, name: str | None = None):
        """A recording stream to the viewer, shown as ``name`` in its recordings list."""
        return open_recording(self.url, recording_id, name=name)

    def activate(self, recording_id: str) -> None:
        """Show recording ``recording_id`` (the viewer shows the newest recording by itself, not a revisited one)."""
        for rec in self.client.get_state().recordings:
            if str(rec.store_id).endswith(f":{recording_id}"):
                self.client.set_location(rec.location)
                return

    def has(self, recording_id: str) -> bool:
        """Whether the viewer holds recording ``recording_id`` (a person may have closed it)."""
        return any(str(r.store_id).endswith(f":{recording_id}") for r in self.client.get_state().recordings)

    # --- the time cursor (the experimental API) ----------------------------------------------------------------

    def cursor_frame(self, frame_offsets_ns: np.ndarray, recording_id: str | None = None) -> int | None:
        """The frame under the time cursor, snapped to the nearest frame; None before the run is shown."""
        state = self.client.get_state()
        recs = [r for r in state.recordings
                if recording_id is None or str(r.store_id).endswith(f":{recording_id}")]
        rec = next((r for r in recs if r.store_id == state.active_recording), recs[0] if recs else None)
        if rec is None or rec.current_time is None:
            return None
        return snap_frame(rec.current_timeline, rec.current_time, frame_offsets_ns)

    def shown(self, recording_id: str, *, timeout_s: float = 60.0):
        """The viewer's store of ``recording_id`` once its ``frame`` timeline holds data.

        A recording appears in the viewer's state as soon as its first message lands, before its timelines do;
        this polls until the timeline has arrived, for ``timeout_s`` at most."""
        deadline = time.monotonic() + timeout_s
        while True:
            state = self.client.get_state()
            for rec in state.recordings:
                if str(rec.store_id).endswith(f":{recording_id}") and any(
                        t.name == FRAME and t.start is not None for t in rec.timelines):
                    return rec
            if time.monotonic() > deadline:
                raise ViewerUnavailable(f"the Rerun viewer at {self.url} did not show recording {recording_id} "
                                        f"within {timeout_s:.0f} s")
            time.sleep(0.05)

    def set_frame(self, frame: int, recording_id: str | None = None) -> None:
        """Move the cursor to ``frame``: on ``recording_id`` once the viewer has its timelines (waited for
        once per recording), else on the active recording."""
        store = None
        if recording_id is not None:
            shown = getattr(self, "_shown", {})
            self._shown = shown
            if recording_id not in shown:
                shown[recording_id] = self.shown(recording_id).store_id
            store = shown[recording_id]
        self.client.set_time(FRAME, sequence=int(frame), play_state="paused", recording=store)

    def edit_shown(self, recording_id: str) -> int | None:
        """The newest labels version (``edit`` timeline) the viewer holds of ``recording_id``; None if none."""
        for rec in self.client.get_state().recordings:
            if str(rec.store_id).endswith(f":{recording_id}"):
                return next((t.end for t in rec.timelines if t.name == EDIT and t.end is not None), None)
        return None

    def screenshot(self, path: str | Path) -> Path:
        self.client.save_screenshot(str(path))
        return Path(path)

    def close(self) -> None:
        if self.process is not None:
            stop_process(self.process)


def snap_frame(timeline: str | None, time: float, frame_offsets_ns: np.ndarray) -> int | None:
    """The frame nearest a viewer's time cursor at ``time`` on ``timeline``: a frame index on ``frame``, ns since
    the run's first message on ``time`` (``frame_offsets_ns``, (T,), each frame's); None on another timeline."""
    if timeline == FRAME:
        return int(np.clip(round(time), 0, len(frame_offsets_ns) - 1))
    if timeline == TIME:
        return int(np.argmin(np.abs(np.asarray(frame_offsets_ns) - time)))
    return None


def _die_with(parent_pid: int):
    """A ``preexec_fn`` that makes the viewer die with process ``parent_pid`` (None where the kernel cannot)."""
    import os

    from nistbench.workers import ORPHAN_EXIT, parent_death_signal_setter

    set_death_signal = parent_death_signal_setter()
    if set_death_signal is None:
        return None

    def preexec() -> None:
        set_death_signal()
        if os.getppid() != parent_pid:  # the parent died before the prctl took effect
            os._exit(ORPHAN_EXIT)

    return preexec


def stop_process(process: subprocess.Popen) -> None:
    """Terminate a spawned viewer and everything it started (its process group), then reap it."""
    import os
    import signal

    for sig, wait in ((signal.SIGTERM, 5), (signal.SIGKILL, 5)):
        try:
            os.killpg(process.pid, sig)
        except ProcessLookupError:
            break
        try:
            process.wait(wait)
            break
        except subprocess.TimeoutExpired:
            continue


# --- streaming a run ---------------------------------------------------------------------------------------------

def _indexes(rr, frames: np.ndarray, offsets_ns: np.ndarray):
    return [rr.TimeColumn(FRAME, sequence=frames), rr.TimeColumn(TIME, duration=offsets_ns / 1e9)]


def _rgb(color: str) -> tuple[int, int, int]:
    return tuple(int(color.lstrip("#")[i:i + 2], 16) for i in (0, 2, 4))


def state_colors(domain: Domain) -> list[tuple[int, int, int]]:
    """The state lanes' colours (RGB), in state order: :data:`STATE_PALETTE` for a domain of up to nine
    states, else the domain's own colours."""
    if len(domain.states) <= len(STATE_PALETTE):
        return [_rgb(c) for c in STATE_PALETTE[:len(domain.states)]]
    return [_rgb(s.color) for s in domain.states]


def primitive_colors(values: list[str]) -> list[tuple[int, int, int]]:
    """The primitive lane's colours (RGB) for ``values``: :data:`PRIMITIVE_PALETTE` in turn, pale grey for
    "(none)"; none of them is a state colour."""
    palette = iter(PRIMITIVE_PALETTE * (len(values) // len(PRIMITIVE_PALETTE) + 1))
    return [_rgb(NO_PRIMITIVE_COLOR) if v == NO_PRIMITIVE else _rgb(next(palette)) for v in values]


def _time_axis(rrb, n_frames: int):
    """The time axis every lane and plot shares: linked, frames 0..n-1."""
    whole = rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seq=0),
                          end=rrb.TimeRangeBoundary.absolute(seq=max(n_frames - 1, 1)))
    return rrb.TimeAxis(link="LinkToGlobal", view_range=whole)


def blueprint(domain: Domain, *, n_frames: int, annotator: str = "", prelabel: str | None = None,
              beliefs: bool = False):
    """The labeling layout: the wrist image beside one column of the state lanes (labels, pre-label when there
    is one, primitive) over the force, velocity and position plots (and the pre-label's belief plot when there
    are beliefs), every lane and plot on one time axis over the run's ``n_frames`` frames, so an event in a
    plot reads straight up onto the lanes."""
    import rerun.blueprint as rrb

    axis = _time_axis(rrb, n_frames)
    contents = [f"/{LABELS}"] + ([f"/{PRELABEL}"] if prelabel else []) + [f"/{PRIMITIVE}"]
    title = f"labels{f' ({annotator})' if annotator else ''}" + (f" | pre-label ({prelabel})" if prelabel else "") \
        + " | primitive"
    lanes = rrb.StateTimelineView(origin="/", contents=contents, name=title, time_view=axis)
    plots = [rrb.TimeSeriesView(origin="/force", name="force (N)", axis_x=axis),
             rrb.TimeSeriesView(origin="/velocity", name="velocity (m/s)", axis_x=axis),
             rrb.TimeSeriesView(origin="/position", name="position (m)", axis_x=axis)]
    if beliefs:
        plots.append(rrb.TimeSeriesView(origin="/belief", name="pre-label belief", axis_x=axis))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial2DView(origin="/camera", name="wrist camera"),
                       rrb.Vertical(lanes, *plots, row_shares=[len(contents) + 1] + [3] * len(plots)),
                       column_shares=[2, 3]),
        rrb.TimePanel(timeline=FRAME), collapse_panels=True)


def stream_run(rec, run, table: pd.DataFrame, domain: Domain, *, prelabel_states: np.ndarray | None = None,
               beliefs: np.ndarray | None = None, annotator: str = "", prelabel: str | None = None) -> None:
    """The run's frames into ``rec``: the wrist image, force/velocity/position per frame (interval means),
    the active primitive, the pre-label's states and belief curves, and the layout (:func:`blueprint`;
    ``prelabel`` names the pre-label's source in the lanes' title)."""
    import rerun as rr

    n = len(table)
    frames = np.arange(n)
    offsets = (table["t_ns"].to_numpy(np.int64) - run.start_ns)
    idx = _indexes(rr, frames, offsets)
    images = run.images
    rec.send_columns("camera", indexes=idx, columns=rr.EncodedImage.columns(
        blob=[bytes(b) for b in images["data"].iloc[:n]], media_type=["image/jpeg"] * n))
    for group, cols in (("force", ("fx_n_mean", "fy_n_mean", "fz_n_mean")),
                        ("velocity", ("vx_mps_mean", "vy_mps_mean", "vz_mps_mean")),
                        ("position", ("x_m", "y_m", "z_m"))):
        for c in cols:
            rec.send_columns(f"{group}/{c.split('_')[0]}", indexes=idx,
                             columns=rr.Scalars.columns(scalars=table[c].to_numpy(float)))
    colors = state_colors(domain)
    for lane in (LABELS, PRELABEL):
        rec.log(lane, rr.StateConfiguration(values=list(domain.state_names), colors=colors), static=True)
    actions = table["action"].fillna(NO_PRIMITIVE).astype(str).to_numpy()
    values = list(dict.fromkeys(actions))
    rec.log(PRIMITIVE, rr.StateConfiguration(values=values, colors=primitive_colors(values)), static=True)
    change = np.flatnonzero(np.concatenate([[True], actions[1:] != actions[:-1]]))
    rec.send_columns(PRIMITIVE, indexes=_indexes(rr, change, offsets[change]),
                     columns=rr.StateChange.columns(state=actions[change]))
    if prelabel_states is not None:
        rec.send_columns(PRELABEL, indexes=idx,
                         columns=rr.StateChange.columns(state=np.asarray(prelabel_states, dtype=str)))
    if beliefs is not None:
        for j, s in enumerate(domain.state_names):
            rec.send_columns(f"belief/{s}", indexes=idx, columns=rr.Scalars.columns(scalars=beliefs[:, j]))
    rec.send_blueprint(blueprint(domain, n_frames=n, annotator=annotator,
                                 prelabel=prelabel if prelabel_states is not None else None,
                                 beliefs=beliefs is not None), make_active=True)


def send_labels(rec, states: np.ndarray, offsets_ns: np.ndarray, version: int,
                frames: np.ndarray | None = None) -> None:
    """Version ``version`` of the labels (``states``, (T,)) into the labels lane, as one row per frame of
    ``frames`` (default: every frame), with ``version`` on the ``edit`` timeline (see :meth:`Viewer.edit_shown`).

    Rows of two versions at one time do not replace each other: the web viewer draws both (a state change at
    every such time), and a row of an older version at a time the newer one has none still shows. So
    ``frames`` must hold every frame at which any earlier version of the run had a row, and this version's
    boundaries (the labeler sends each version at the union of every version's boundaries and frame 0): at
    each of those times the newest row is the newest version's, and the state it starts lasts, in every
    version sent so far, up to the next of those times."""
    import rerun as rr

    states = np.asarray(states, dtype=object)
    frames = np.arange(len(states)) if frames is None else np.asarray(frames, dtype=np.int64)
    indexes = _indexes(rr, frames, np.asarray(offsets_ns)[frames]) + [
        rr.TimeColumn(EDIT, sequence=np.full(len(frames), version, dtype=np.int64))]
    rec.send_columns(LABELS, indexes=indexes, columns=rr.StateChange.columns(state=states[frames].astype(str)))
    rec.flush()
