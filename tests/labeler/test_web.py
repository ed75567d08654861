"""`nistbench label --web` in a real headless browser (Debian's chromium, driven through chromedriver): the page
opened, keys pressed in it, the saved file checked frame by frame, the viewer's cursor following both ways, a
screenshot that is not blank; a closed page; the refusals."""

from __future__ import annotations

import json
import shutil
import socket
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from nistbench.labeler.app import label
from nistbench.labeler.viewer import ViewerUnavailable
from nistbench.labeler.web import LabelPage, PortInUse, viewer_assets
from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import read
from tests.conftest import ci_guard_active

pytestmark = pytest.mark.viewer
READY_S = 300  # a loaded 2-core machine: the viewer compiles 66 MB of Wasm and renders on the CPU
STEP_S = 60


def _skip_or_fail(reason: str):
    if ci_guard_active():  # CI installs chromium and its driver (scripts/install-system-packages.sh): never skip
        pytest.fail(f"{reason}; CI must run the web labeler's tests")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def browser():
    try:
        from selenium import webdriver
        from selenium.common.exceptions import WebDriverException
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        _skip_or_fail("selenium is not installed (the test extra: pip install -c constraints.txt -e '.[test]')")
    binary = shutil.which("chromium") or shutil.which("chromium-browser")
    driver_path = shutil.which("chromedriver")
    if binary is None or driver_path is None:
        _skip_or_fail("no chromium or chromedriver (scripts/install-system-packages.sh installs Debian's)")
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    options.page_load_strategy = "eager"  # `get` returns at DOMContentLoaded; readiness is waited for below
    # WebGL on the CPU (SwiftShader): the viewer renders without a GPU; root needs --no-sandbox
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader", "--window-size=1280,720", "--disable-background-timer-throttling"):
        options.add_argument(arg)
    try:
        driver = webdriver.Chrome(service=Service(driver_path), options=options)
    except WebDriverException as exc:
        _skip_or_fail(f"chromium did not start: {exc.msg}")
    driver.set_script_timeout(STEP_S)
    yield driver
    driver.quit()


def _until(condition, what: str, timeout_s: float = STEP_S):
    """``condition()``'s first true value, polled; a failure naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        assert time.monotonic() < deadline, f"not within {timeout_s:.0f} s: {what}"
        time.sleep(0.05)


class Session:
    """`label(..., web=True)` in a thread, as the CLI runs it; ``page`` once it serves, ``labeler`` once it
    returned."""

    def __init__(self, dataset, tmp_path, *, annotator: str, run: str) -> None:
        self.said: list[str] = []
        self.page: LabelPage | None = None
        self.labeler = None
        self.error: BaseException | None = None
        self.folder = tmp_path / "labels" / dataset.name / annotator

        def work():
            try:
                self.labeler = label(dataset.root, annotator=annotator, root=tmp_path / "labels", run=run,
                                     web=True, headless=True, say=self.said.append, on_page=self._served)
            except BaseException as exc:  # noqa: BLE001 - handed to the test
                self.error = exc

        self.thread = threading.Thread(target=work, daemon=True)
        self.thread.start()
        _until(lambda: self.page is not None or self.error is not None, "the page served", READY_S)
        if self.error is not None:
            raise self.error

    def _served(self, page) -> None:
        self.page = page

    def ended(self) -> bool:
        self.thread.join(STEP_S)
        return not self.thread.is_alive()


def _dataset(make_run, tmp_path, n_runs: int = 2):
    from nistbench.dataset import Dataset

    runs = tmp_path / "ds" / "runs"
    runs.mkdir(parents=True)
    for i in range(n_runs):
        make_run(f"run-{i:04d}", folder=runs, n=1200, seed=i)  # 120 camera frames each
    return Dataset.open(tmp_path / "ds")


def _stable(action, tries: int = 20):
    """``action()``, again if the panel was redrawn under it (each answer of the labeler redraws it)."""
    from selenium.common.exceptions import StaleElementReferenceException

    for _ in range(tries - 1):
        try:
            return action()
        except StaleElementReferenceException:
            continue
    return action()


def _js(driver, expression: str):
    return driver.execute_script(f"return {expression};")


def _keys(driver, *keys) -> None:
    """Press ``keys`` in the page, each a character or a selenium key, or a (modifier, key) pair; returns once
    the labeler answered every one."""
    from selenium.webdriver.common.action_chains import ActionChains

    before = _js(driver, "window.nistbench.answered")
    chain = ActionChains(driver)
    for k in keys:
        if isinstance(k, tuple):
            chain.key_down(k[0]).send_keys(k[1]).key_up(k[0])
        else:
            chain.send_keys(k)
    chain.perform()
    _until(lambda: _js(driver, "window.nistbench.answered") >= before + len(keys), f"the labeler answered {keys}")


def _viewer_on(driver, frame: int) -> bool:
    """Whether the page's viewer has its time cursor on ``frame`` and the panel says the labeler does."""
    return _js(driver, "[window.nistbench.cursor?.timeline, window.nistbench.cursor?.time, "
                       "window.nistbench.state.frame]") == ["frame", frame, frame]


def _saved(session, run_id: str, n: int) -> list[str]:
    from nistbench.dataset.frames import run_frames

    t = run_frames(session.page.labeler.dataset.read(run_id))["t_ns"].to_numpy(np.int64)
    assert len(t) == n
    return list(read(session.folder / f"{run_id}.yaml").states_at(t))


def test_labeling_in_one_browser_window(make_run, tmp_path, browser, capfd):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    ds = _dataset(make_run, tmp_path)
    run_id = ds.run_ids[0]
    s = Session(ds, tmp_path, annotator="wen", run=run_id)
    page = s.page
    assert page.url.startswith("http://127.0.0.1:") and page.server.server_address[0] == "127.0.0.1"
    browser.get(page.url)
    _until(lambda: _js(browser, "document.body.dataset.ready") == "true", "the viewer shows the run", READY_S)
    assert _js(browser, "window.nistbench.problems") == []
    assert _viewer_on(browser, 0)
    n = _js(browser, "window.nistbench.state.run.n_frames")
    assert n == 120

    # keys only: Shift+Right, 2; End, Shift+Left twice, 3; Ctrl+Left; ',' (the nearest boundary one earlier);
    # undo and redo, each saying what
    _keys(browser, (Keys.SHIFT, Keys.ARROW_RIGHT))
    _until(lambda: _viewer_on(browser, 10), "the viewer's cursor on frame 10")
    _keys(browser, "2", Keys.END, (Keys.SHIFT, Keys.ARROW_LEFT), (Keys.SHIFT, Keys.ARROW_LEFT), "3")
    _until(lambda: _viewer_on(browser, 99), "the viewer's cursor on frame 99")
    _keys(browser, (Keys.CONTROL, Keys.ARROW_LEFT), ",")
    _until(lambda: _viewer_on(browser, 98), "the cursor following the boundary to 98")
    _keys(browser, "u")
    assert s.said[-1] == "undone: boundary ONSURFACE -> SEARCHING moved 99 -> 98"
    _keys(browser, "r")
    assert s.said[-1] == "redone: boundary ONSURFACE -> SEARCHING moved 99 -> 98"
    shown = _js(browser, "document.getElementById('messages').textContent")
    assert "redone: boundary ONSURFACE -> SEARCHING moved 99 -> 98" in shown  # the page says it too
    assert _saved(s, run_id, n) == ["FREE"] * 10 + ["ONSURFACE"] * 88 + ["SEARCHING"] * 22

    # the viewer's cursor moved there (as a click in its time panel does) moves the labeler's, with no key
    _js(browser, "window.nistbench.viewer.set_time({recording: window.nistbench.viewer_store, timeline: 'frame', "
                 "sequence: 50n, play_state: 'paused'})")
    _until(lambda: page.labeler.frame == 50 and _viewer_on(browser, 50), "the labeler's cursor taking frame 50")
    _stable(lambda: browser.find_element(By.CSS_SELECTOR, '#states button[data-state="ALIGNED"]').click())
    _until(lambda: _js(browser, "window.nistbench.state.state") == "ALIGNED", "ALIGNED from frame 50 (key 4)")
    field = '#segments input[data-boundary="98"]'  # a boundary edited in its field: focused, it is not redrawn
    _stable(lambda: browser.find_element(By.CSS_SELECTOR, field).click())
    _until(lambda: _js(browser, "document.activeElement.dataset.boundary") == "98", "the field focused")
    active = browser.switch_to.active_element
    active.send_keys(Keys.CONTROL, "a")
    active.send_keys("90", Keys.ENTER)
    _until(lambda: _viewer_on(browser, 90), "the cursor following the boundary edited to 90")
    want = ["FREE"] * 10 + ["ONSURFACE"] * 40 + ["ALIGNED"] * 40 + ["SEARCHING"] * 30
    assert _saved(s, run_id, n) == want  # frame by frame, as the terminal mode saves it
    assert [(line.split(":")[0]) for line in s.said if line.startswith("boundary")] == \
        ["boundary ONSURFACE -> SEARCHING", "boundary ALIGNED -> SEARCHING"]
    log = page.labeler.session.history()
    assert {e["annotator"] for e in log} == {"wen"}
    assert [e["change"]["op"] for e in log] == ["set", "set", "move", "undo", "redo", "set", "move"]
    assert (s.folder / f"{run_id}.yaml.bak").exists()
    segments = _js(browser, "Array.from(document.querySelectorAll('#segments tbody tr'), "
                            "(r) => [r.dataset.start, r.cells[0].textContent.trim()])")
    assert segments == [["0", "FREE"], ["10", "ONSURFACE"], ["50", "ALIGNED"], ["90", "SEARCHING"]]

    # the viewer holds the newest labels (the edit timeline) and shows something: not a blank canvas
    version = _js(browser, "window.nistbench.state.version")
    _until(lambda: browser.execute_async_script(
        "const done = arguments[arguments.length - 1];"
        "window.nistbench.viewer.get_state().then((st) => {"
        "  const r = st.recordings.find((r) => r.store_id === window.nistbench.viewer_store);"
        "  const e = r && r.timelines.find((t) => t.name === 'edit');"
        "  done(e ? Number(e.time_range.end) : -1); });") == version, f"the viewer holding labels {version}")
    import cv2

    shot = cv2.imdecode(np.frombuffer(browser.get_screenshot_as_png(), np.uint8), cv2.IMREAD_COLOR)
    cv2.imwrite(str(tmp_path / "page.png"), shot)
    box = browser.find_element(By.ID, "viewer").rect
    scale = shot.shape[1] / _js(browser, "window.innerWidth")
    x0, y0 = int(box["x"] * scale), int(box["y"] * scale)
    region = shot[y0:y0 + int(box["height"] * scale), x0:x0 + int(box["width"] * scale)]
    assert region.shape[0] > 300 and region.shape[1] > 500
    assert region.std() > 10, f"the viewer's region is blank (pixel SD {region.std():.1f})"
    assert browser.find_element(By.ID, "runs-title").get_attribute("textContent") == "Runs: 1 of 2 labelled"

    _keys(browser, "q")
    assert s.ended() and s.error is None
    _until(lambda: browser.find_element(By.ID, "ended").is_displayed(), "the page saying the session ended")
    assert s.labeler.session.run_id == run_id
    err = capfd.readouterr().err
    assert "transport error" not in err and "Traceback" not in err, err[-2000:]  # a clean quit


def _api(page, path: str, body=None, *, token: str | None = None, host: str | None = None):
    """(status, JSON) of a call to the page's API."""
    req = urllib.request.Request(page.origin + path, data=None if body is None else json.dumps(body).encode(),
                                 method="GET" if body is None else "POST")
    if token is not None:
        req.add_header("X-Nistbench-Token", token)
    if host is not None:
        req.add_header("Host", host)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_a_closed_page_is_one_line_and_a_reopened_one_goes_on(make_run, tmp_path, browser):
    from selenium.webdriver.common.keys import Keys

    ds = _dataset(make_run, tmp_path, n_runs=1)
    run_id = ds.run_ids[0]
    s = Session(ds, tmp_path, annotator="xan", run=run_id)
    page = s.page
    # only this page drives the labeler: no token, another Host (a DNS-rebinding site) or no such key: refused
    assert _api(page, "/api/state")[0] == 403
    assert _api(page, "/api/key", {"key": "2"}, token="guess")[0] == 403
    assert _api(page, "/api/state", token=page.token, host="evil.example:80")[0] == 403
    assert _api(page, "/api/key", {"key": "rm -rf"}, token=page.token) == (400, {"error": "not a key of the "
                                                                                "labeler: 'rm -rf'"})
    assert not (s.folder / f"{run_id}.yaml").exists()

    browser.get(page.url)
    _until(lambda: page.pages == 1, "the page's event stream open")
    _until(lambda: _js(browser, "window.nistbench.state !== null"), "the panel's first state")
    _keys(browser, (Keys.SHIFT, Keys.ARROW_RIGHT), "2")  # keys work before the viewer has the run
    browser.get("about:blank")  # the page closed
    _until(lambda: any(line.startswith("the page was closed") for line in s.said), "the closed page's line")
    assert [line for line in s.said if "page was closed" in line] == [
        f"the page was closed; every change is saved. Open {page.url} to go on, or Ctrl-C to stop"]
    browser.get(page.url)
    _until(lambda: _js(browser, "window.nistbench.state !== null"), "the reopened page's state")
    assert _js(browser, "window.nistbench.state.frame") == 10
    _keys(browser, (Keys.SHIFT, Keys.ARROW_RIGHT), "3")
    states = read(s.folder / f"{run_id}.yaml").states_at(page.labeler.session.frame_t)
    assert list(states) == ["FREE"] * 10 + ["ONSURFACE"] * 10 + ["SEARCHING"] * 100
    status, state = _api(page, "/api/key", {"key": "q"}, token=page.token)
    assert status == 200 and state["ended"]
    assert s.ended() and s.error is None
    assert sum("page was closed" in line for line in s.said) == 1  # the session's own end is no closed page


def test_refusals_are_one_line(make_run, tmp_path):
    """A port in use, no web viewer, --port without --web, --web with --connect: one line each, no traceback."""
    from typer.testing import CliRunner

    from nistbench.cli import app

    ds = _dataset(make_run, tmp_path, n_runs=1)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(PortInUse, match=f"^port {port} on 127.0.0.1 is in use; pass another --port"):
            LabelPage(viewer_assets(), port=port)
        r = CliRunner().invoke(app, ["label", str(ds.root), "--web", "--port", str(port), "--root",
                                     str(tmp_path / "labels")])
        assert r.exit_code == 2, r.output
        assert r.output.strip().splitlines() == [
            f"error: port {port} on 127.0.0.1 is in use; pass another --port, or leave it out to take a free one"]
    assert not (tmp_path / "labels").exists()  # nothing started, nothing written
    with pytest.raises(ViewerUnavailable, match="has no widget.js or re_viewer_bg.wasm in .*: `pip install -c "
                                                "constraints.txt rerun-notebook==0.41.0"):
        viewer_assets(tmp_path / "empty")
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "widget.js").write_text("export default {};\n")
    (tmp_path / "old" / "re_viewer_bg.wasm").write_bytes(b"\0asm")
    with pytest.raises(ViewerUnavailable, match="does not define the web viewer's WebViewer class"):
        viewer_assets(tmp_path / "old")
    with pytest.raises(LabelError, match="^--port is the web page's port: give it with --web$"):
        label(ds.root, annotator="a", root=tmp_path / "labels", port=8080, keys=[])
    with pytest.raises(LabelError, match="^--connect is for the native viewer; --web serves"):
        label(ds.root, annotator="a", root=tmp_path / "labels", web=True, connect="rerun+http://127.0.0.1:1/proxy")
