"""``nistbench label --web``: label in one browser window, the Rerun web viewer beside the label panel.

The page (``nistbench/labeler/static/``) holds the Rerun web viewer and a panel: the state buttons with their
keys, the segments with editable boundaries, the runs (which are labelled) and the labeler's messages. Every
key of the terminal mode works in the page. The page sends each key to this server, which hands it to the
terminal mode's :class:`~nistbench.labeler.app.Labeler`: the same session, the same label files, atomic
writes, backups and edit log. Nothing about labels is decided in the browser.

* **The viewer.** rerun-notebook (the same version as rerun-sdk) ships the web viewer: ``static/widget.js``
  bundles the viewer's JS API (``WebViewer``: ``get_state``, ``set_time``, ``set_location``, the
  ``time_update`` events) and loads ``re_viewer_bg.wasm`` from beside itself. The module exports only the
  notebook's ``render``, so it is served with ``export { WebViewer };`` appended (:func:`viewer_assets`).
* **The data** goes the way it goes to the native viewer: the labeler's recording streams send each run to a
  gRPC server (``rerun --serve-grpc``, 127.0.0.1 only, spawned by :meth:`PageViewer.spawn`), which the page's
  viewer connects to. The server keeps what it was sent, so a reloaded page gets every run again.
* **The cursor, both ways.** A key that moves the cursor answers with where the viewer should be (a *seek*:
  recording, frame, sequence number); the page moves the viewer there once the viewer has the run's whole
  ``frame`` timeline. The viewer's ``time_update`` events are sent back (``/api/cursor``), so a cursor moved in
  the viewer moves the labeler's, as a click in the native viewer does (:meth:`Labeler.current_frame`).

The HTTP API, served on 127.0.0.1 only (JSON; every ``/api`` call carries the session's token, from the page,
in the ``X-Nistbench-Token`` header, or ``?token=`` for the event stream; a request whose ``Host`` is not this
server is refused, so another web site cannot drive it):

* ``GET /api/state``: the panel's state (:func:`page_state`);
* ``POST /api/key`` ``{"key": NAME}``: one key (:mod:`nistbench.labeler.keys` names);
* ``POST /api/cursor`` ``{"recording_id", "timeline", "time"}``: where the viewer's time cursor is;
* ``POST /api/boundary`` ``{"frame", "to"}``: move the boundary at ``frame`` to ``to``;
* ``POST /api/run`` ``{"index"}``: open another run;
* ``POST /api/problem`` ``{"message"}``: the page's viewer failed (said once, as one line);
* ``GET /api/events``: a heartbeat stream; when the last page's stream breaks, the page was closed.
"""

from __future__ import annotations

import http.server
import json
import secrets
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np

from nistbench.labeler.viewer import (
    ViewerUnavailable,
    free_port,
    open_recording,
    snap_frame,
    start_rerun,
    state_colors,
    stop_process,
)
from nistbench.labels.errors import LabelError

STATIC = Path(__file__).parent / "static"
VIEWER_PACKAGE = "rerun-notebook"
MAX_BODY = 64 * 1024  # bytes of a request body
HEARTBEAT_S = 1.0  # the event stream's heartbeat: a closed page is noticed within two
RELOAD_GRACE_S = 3.0  # a page gone for this long was closed, not reloaded
MESSAGES_KEPT = 200
_EXPORT = "\nexport { WebViewer };\n"


class PortInUse(LabelError):
    """The page's port is taken."""


@dataclass(frozen=True)
class ViewerAssets:
    """The Rerun web viewer, as served to the page: ``widget_js`` (with ``WebViewer`` exported) and the path of
    ``re_viewer_bg.wasm``, of rerun-notebook ``version``."""

    widget_js: bytes
    wasm: Path
    version: str


def viewer_assets(static_dir: str | Path | None = None) -> ViewerAssets:
    """The web viewer of the installed rerun-notebook (or of ``static_dir``, a folder holding ``widget.js`` and
    ``re_viewer_bg.wasm``); a :class:`ViewerUnavailable` naming what is missing and how to install it."""
    import importlib.metadata
    import importlib.util

    sdk = importlib.metadata.version("rerun-sdk")
    install = f"`pip install -c constraints.txt {VIEWER_PACKAGE}=={sdk}` (the README's install command does)"
    if static_dir is None:
        spec = importlib.util.find_spec("rerun_notebook")  # found, not imported: it imports Jupyter's widgets
        if spec is None or not spec.origin:
            raise ViewerUnavailable(f"the Rerun web viewer is not installed: {install}")
        version = importlib.metadata.version(VIEWER_PACKAGE)
        if version != sdk:
            raise ViewerUnavailable(f"the Rerun web viewer is {VIEWER_PACKAGE} {version}, not rerun-sdk's {sdk}: "
                                    f"{install}")
        static_dir = Path(spec.origin).parent / "static"
    else:
        version = sdk
    static_dir = Path(static_dir)
    widget, wasm = static_dir / "widget.js", static_dir / "re_viewer_bg.wasm"
    missing = [p.name for p in (widget, wasm) if not p.is_file()]
    if missing:
        raise ViewerUnavailable(f"the Rerun web viewer has no {' or '.join(missing)} in {static_dir}: {install}")
    js = widget.read_bytes()
    if js.count(b"\nvar WebViewer = class") != 1:
        raise ViewerUnavailable(f"{widget} does not define the web viewer's WebViewer class as "
                                f"{VIEWER_PACKAGE} {sdk} does: {install}")
    return ViewerAssets(widget_js=js + _EXPORT.encode(), wasm=wasm, version=version)


def _listening(port: int) -> bool:
    with socket.create_connection(("127.0.0.1", port), timeout=1):
        return True


class PageViewer:
    """The labeler's viewer when it runs in the web page (the calls of
    :class:`~nistbench.labeler.viewer.Viewer` that :class:`~nistbench.labeler.app.Labeler` makes): runs go to
    a gRPC server the page's viewer connects to; the cursor is the one the page last reported
    (:meth:`report`), and moves wait in :meth:`view` for the page to make them."""

    def __init__(self, url: str, process=None) -> None:
        self.url, self.process = url, process
        self._lock = threading.Lock()
        self._cursor: dict[str, tuple[str, float]] = {}  # recording id -> (timeline, time) the page reported
        self._seek = {"recording_id": None, "frame": 0, "seq": 0}

    @classmethod
    def spawn(cls, *, port: int | None = None, allow_origin: str | None = None,
              timeout_s: float = 30.0) -> PageViewer:
        """Start ``rerun --serve-grpc`` on 127.0.0.1 (``port``, else a free one), taking CORS requests from
        ``allow_origin`` (the page's origin) too; it ends with this process (see
        :func:`~nistbench.labeler.viewer.start_rerun`)."""
        port = port or free_port()
        args = ["--serve-grpc"] + (["--cors-allow-origin", allow_origin] if allow_origin else [])
        process = start_rerun(args, port, ready=lambda: _listening(port), timeout_s=timeout_s,
                              what="the Rerun gRPC server")
        return cls(f"rerun+http://127.0.0.1:{port}/proxy", process)

    def recording(self, recording_id: str, *, name: str | None = None):
        return open_recording(self.url, recording_id, name=name)

    def has(self, recording_id: str) -> bool:
        """Always: the gRPC server keeps every recording it was sent, for any page that connects."""
        return True

    def activate(self, recording_id: str) -> None:
        with self._lock:
            self._seek = {**self._seek, "recording_id": recording_id, "seq": self._seek["seq"] + 1}

    def set_frame(self, frame: int, recording_id: str | None = None) -> None:
        with self._lock:
            rid = recording_id or self._seek["recording_id"]
            self._seek = {"recording_id": rid, "frame": int(frame), "seq": self._seek["seq"] + 1}

    def cursor_frame(self, frame_offsets_ns: np.ndarray, recording_id: str | None = None) -> int | None:
        """The frame under the page's viewer's cursor on ``recording_id`` as last reported; None before any."""
        with self._lock:
            seen = self._cursor.get(recording_id or self._seek["recording_id"])
        return None if seen is None else snap_frame(seen[0], seen[1], frame_offsets_ns)

    def report(self, recording_id: str, timeline: str, time_value: float) -> None:
        """The page's viewer shows ``recording_id`` with its cursor at ``time_value`` on ``timeline``."""
        with self._lock:
            self._cursor[recording_id] = (timeline, float(time_value))

    def view(self) -> dict:
        """Where the page's viewer should be: ``recording_id``, ``frame``, and ``seq``, raised by every move."""
        with self._lock:
            return dict(self._seek)

    def close(self) -> None:
        if self.process is not None:
            stop_process(self.process)


def _hex(rgb) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


def web_keys(labeler) -> list[str]:
    """The key names the page hands to the labeler (every other key stays with the viewer)."""
    from nistbench.labeler.bindings import MOVES, NUDGES

    return [*MOVES, "home", "end", *labeler.keys, *NUDGES, *"nNpPxaurc][sq?"]


def page_state(labeler, viewer: PageViewer) -> dict:
    """The panel's state: the run, the cursor, the states with their keys and colours, the segments, the
    transitions the domain does not allow, the runs (which are labelled) and where the viewer should be."""
    s, f = labeler.session, labeler.frame
    starts = [0, *map(int, s.boundaries())]
    ends = [*starts[1:], s.n_frames]
    bad = {fr: (a, b) for fr, a, b in s.forbidden()}
    pre = labeler.pre.states
    runs = [{"id": r, "labelled": labeler.labelset.path(r).exists()} for r in labeler.run_ids]
    colors = dict(zip(labeler.domain.state_names, map(_hex, state_colors(labeler.domain))))
    return {
        "run": {"id": s.run_id, "index": labeler.index, "count": len(labeler.run_ids), "n_frames": s.n_frames,
                "recording_id": labeler.recording_id, "saved": s.path.exists(), "path": str(s.path)},
        "frame": f, "time_s": float(labeler.offsets[f] / 1e9), "state": str(s.states[f]),
        "prelabel": None if pre is None else str(pre[f]),
        "states": [{"key": k, "name": n, "color": colors[n]} for k, n in labeler.keys.items()],
        "segments": [{"start": a, "end": b - 1, "state": str(s.states[a]),
                      "forbidden": f"{bad[a][0]} -> {bad[a][1]}" if a in bad else None}
                     for a, b in zip(starts, ends)],
        "runs": runs, "labelled": sum(r["labelled"] for r in runs),
        "version": labeler.version, "status": labeler.status(), "keys": web_keys(labeler),
        "grpc_url": viewer.url, "view": viewer.view(),
    }


class LabelPage:
    """The web page of one labeling session: an HTTP server on 127.0.0.1 (``port``, else a free one) serving the
    page, the web viewer's assets and the API above, bound when made (so a port in use is one line before
    anything starts). :meth:`attach` gives it the labeler; :meth:`start` serves; :meth:`wait` returns when the
    page quits (``q``); :meth:`close` stops."""

    def __init__(self, assets: ViewerAssets, *, port: int | None = None,
                 say: Callable[[str], None] = print) -> None:
        self.assets, self._say = assets, say
        self.token = secrets.token_urlsafe(16)
        try:
            self.server = _Server(("127.0.0.1", port or 0), _Handler)
        except OSError as exc:
            if port and exc.errno in (98, 48, 10048):  # EADDRINUSE on Linux, macOS, Windows
                raise PortInUse(f"port {port} on 127.0.0.1 is in use; pass another --port, or leave it out to "
                                f"take a free one") from None
            raise LabelError(f"cannot serve the page on 127.0.0.1:{port or 0} ({exc.strerror or exc})") from None
        self.server.page = self
        self.port = self.server.server_address[1]
        self.origin = f"http://127.0.0.1:{self.port}"
        self.url = f"{self.origin}/"
        self.labeler = self.viewer = None
        self.lock = threading.Lock()  # one request at a time acts on the labeler
        self.ended = threading.Event()
        self.messages: deque[tuple[int, str]] = deque(maxlen=MESSAGES_KEPT)
        self._seq = 0
        self._say_lock = threading.Lock()
        self._pages = 0
        self._problems: set[str] = set()
        self._thread: threading.Thread | None = None

    # --- the labeler's output --------------------------------------------------------------------------------

    def say(self, line: str) -> None:
        """A message: kept for the page, and said (to the terminal) as one line."""
        with self._say_lock:
            self._seq += 1
            self.messages.append((self._seq, line))
        self._say(line)

    def attach(self, labeler, viewer: PageViewer) -> None:
        self.labeler, self.viewer = labeler, viewer

    def state(self) -> dict:
        out = page_state(self.labeler, self.viewer)
        out["messages"] = list(self.messages)[-50:]
        out["ended"] = self.ended.is_set()
        return out

    # --- lifecycle -------------------------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="nistbench-label-page", daemon=True)
        self._thread.start()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Until the page quits (True), or ``timeout_s`` passes (False). Wakes often, so Ctrl-C and SIGTERM stop
        it at once."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.ended.wait(0.25):
            if deadline is not None and time.monotonic() > deadline:
                return False
        return True

    def close(self) -> None:
        """Stop serving; returns once no request is acting on the labeler."""
        self.ended.set()
        if self._thread is not None:
            self.server.shutdown()
            self._thread.join(10)
        self.server.server_close()
        self.server.wait_answered(5.0)  # the answer to `q` reaches the page before its connection goes
        self.server.close_connections()
        with self.lock:  # a request already in a handler finishes first
            pass

    # --- what the handler calls ------------------------------------------------------------------------------

    def act(self, path: str, body: dict) -> dict:
        """One API call on the labeler (under the lock); returns the state after it."""
        with self.lock:
            lab = self.labeler
            if path == "/api/key":
                key = body.get("key")
                if not isinstance(key, str) or key not in web_keys(lab):
                    raise _BadRequest(f"not a key of the labeler: {key!r}")
                if not lab.handle(key):
                    self.ended.set()
            elif path == "/api/cursor":
                rid, timeline, at = body.get("recording_id"), body.get("timeline"), body.get("time")
                if not (isinstance(rid, str) and isinstance(timeline, str) and isinstance(at, int | float)):
                    raise _BadRequest("a cursor is {recording_id, timeline, time}")
                self.viewer.report(rid, timeline, at)
                if rid == lab.recording_id:
                    lab.current_frame()
            elif path == "/api/boundary":
                frame, to = body.get("frame"), body.get("to")
                if not (isinstance(frame, int) and isinstance(to, int)) or frame not in lab.session.boundaries():
                    raise _BadRequest(f"no boundary at frame {frame!r}")
                lab.move_boundary(frame, to - frame)
                lab.show(lab.status())
            elif path == "/api/run":
                index = body.get("index")
                if not isinstance(index, int) or not 0 <= index < len(lab.run_ids):
                    raise _BadRequest(f"no run {index!r}")
                lab.switch_run(index)
            elif path == "/api/problem":
                message = str(body.get("message", ""))[:300]
                if message and message not in self._problems:
                    self._problems.add(message)
                    self.say(f"the page's viewer: {message}; labeling goes on, every change saved")
            elif path != "/api/state":
                raise _NotFound(path)
            return self.state()

    @property
    def pages(self) -> int:
        """How many pages hold the event stream now (open, with the page's script running)."""
        return self._pages

    def page_opened(self) -> None:
        with self.lock:
            self._pages += 1

    def page_closed(self) -> None:
        """A page's event stream broke. Said once no page has come back for :data:`RELOAD_GRACE_S` (a reload
        is no closing)."""
        with self.lock:
            self._pages -= 1
            last = self._pages == 0
        if last and not self.ended.is_set():
            timer = threading.Timer(RELOAD_GRACE_S, self._closed_line)
            timer.daemon = True
            timer.start()

    def _closed_line(self) -> None:
        with self.lock:
            gone = self._pages == 0
        if gone and not self.ended.is_set():
            self.say(f"the page was closed; every change is saved. Open {self.url} to go on, or Ctrl-C to stop")


class _BadRequest(Exception):
    pass


class _NotFound(Exception):
    pass


class _Server(http.server.ThreadingHTTPServer):
    """The page's server; it knows its open connections, so that closing it ends them too (a browser would
    otherwise send a later session's requests on a kept-alive connection to this one's handler)."""

    daemon_threads = True
    page: LabelPage

    def __init__(self, *args, **kwargs) -> None:
        self.connections: set[socket.socket] = set()
        self._connections_lock = threading.Lock()
        self._busy = 0  # requests being answered (the event streams not counted)
        self._idle = threading.Condition()
        super().__init__(*args, **kwargs)

    @contextmanager
    def answering(self) -> Iterator[None]:
        """A request being answered, until its response is written."""
        with self._idle:
            self._busy += 1
        try:
            yield
        finally:
            with self._idle:
                self._busy -= 1
                self._idle.notify_all()

    def wait_answered(self, timeout_s: float) -> None:
        """Until every request being answered has its response written (``timeout_s`` at most)."""
        with self._idle:
            self._idle.wait_for(lambda: self._busy == 0, timeout_s)

    def process_request_thread(self, request, client_address) -> None:
        with self._connections_lock:
            self.connections.add(request)
        try:
            super().process_request_thread(request, client_address)
        finally:
            with self._connections_lock:
                self.connections.discard(request)

    def close_connections(self) -> None:
        with self._connections_lock:
            open_ = list(self.connections)
        for conn in open_:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:  # already closed by the other side
                pass


_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png"}


class _Handler(http.server.BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.1"  # keep-alive: one connection carries a session's keys

    def log_message(self, format, *args) -> None:  # the base class's names
        pass

    @property
    def page(self) -> LabelPage:
        return self.server.page

    def _host_ok(self) -> bool:
        return self.headers.get("Host", "") in (f"127.0.0.1:{self.page.port}", f"localhost:{self.page.port}")

    def _send(self, code: int, body: bytes, content_type: str, *, cache: str = "no-store") -> None:
        self.send_response(code)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", cache)
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, code: int, value) -> None:
        self._send(code, json.dumps(value).encode(), "application/json")

    def _error(self, code: int, message: str) -> None:
        self._json(code, {"error": message})

    def do_GET(self) -> None:
        if urlsplit(self.path).path == "/api/events":
            return self._get()  # open until the page goes: not counted as being answered
        with self.server.answering():
            return self._get()

    def do_POST(self) -> None:
        with self.server.answering():
            return self._post()

    def _get(self) -> None:
        if not self._host_ok():
            return self._error(403, "not this server")
        url = urlsplit(self.path)
        page = self.page
        version = page.assets.version
        if url.path == "/":
            html = (STATIC / "index.html").read_text().replace("{{token}}", page.token) \
                .replace("{{viewer}}", f"/viewer/{version}/widget.js")
            return self._send(200, html.encode(), _TYPES[".html"])
        if url.path == "/favicon.ico":
            return self._send(204, b"", "image/x-icon")
        if url.path.startswith("/static/"):
            name = url.path.removeprefix("/static/")
            path = STATIC / name
            if "/" in name or path.suffix not in _TYPES or not path.is_file():
                return self._error(404, "no such file")
            return self._send(200, path.read_bytes(), _TYPES[path.suffix])
        if url.path == f"/viewer/{version}/widget.js":  # versioned: the browser may keep it
            return self._send(200, page.assets.widget_js, _TYPES[".js"], cache="max-age=31536000, immutable")
        if url.path == f"/viewer/{version}/re_viewer_bg.wasm":
            return self._file(page.assets.wasm, "application/wasm")
        if url.path == "/api/events":
            if parse_qs(url.query).get("token") != [page.token]:
                return self._error(403, "no token")
            return self._events()
        if url.path == "/api/state":
            if self.headers.get("X-Nistbench-Token") != page.token:
                return self._error(403, "no token")
            with page.lock:
                return self._json(200, page.state())
        return self._error(404, "no such page")

    def _post(self) -> None:
        if not self._host_ok():
            return self._error(403, "not this server")
        if self.headers.get("X-Nistbench-Token") != self.page.token:
            return self._error(403, "no token")
        try:
            length = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            length = -1
        if not 0 <= length <= MAX_BODY:
            self.close_connection = True
            return self._error(413, "body too large")
        try:
            body = json.loads(self.rfile.read(length) or b"{}")
        except ValueError:
            body = None
        if not isinstance(body, dict):
            return self._error(400, "not a JSON object")
        try:
            state = self.page.act(urlsplit(self.path).path, body)
        except _BadRequest as exc:
            return self._error(400, str(exc))
        except _NotFound:
            return self._error(404, "no such call")
        except LabelError as exc:  # the labeler refused (a corrupt label file of the run opened, say)
            self.page.say(f"error: {exc}")
            return self._error(409, str(exc))
        self._json(200, state)

    def _file(self, path: Path, content_type: str) -> None:
        import shutil

        self.send_response(200)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(path.stat().st_size))
        self.send_header("Cache-Control", "max-age=31536000, immutable")
        self.end_headers()
        with path.open("rb") as f:
            shutil.copyfileobj(f, self.wfile, 1 << 20)

    def _events(self) -> None:
        """A heartbeat every :data:`HEARTBEAT_S` until the session ends or the page goes (a write fails)."""
        page = self.page
        self.close_connection = True
        self.send_response(200)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        page.page_opened()
        try:
            while not page.ended.is_set():
                self.wfile.write(b"event: alive\ndata: {}\n\n")
                self.wfile.flush()
                page.ended.wait(HEARTBEAT_S)
            self.wfile.write(b"event: ended\ndata: {}\n\n")
            self.wfile.flush()
        except OSError:  # the page went: closed, reloaded, or the browser quit
            pass
        finally:
            page.page_closed()


def open_browser(url: str) -> bool:
    """Open ``url`` in the desktop's browser, where there is a desktop (never a text browser in this terminal);
    returns whether one was asked to."""
    import os
    import sys
    import webbrowser

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False
    try:
        return webbrowser.get().open(url, new=1)
    except webbrowser.Error:
        return False
