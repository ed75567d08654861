"""How fast the labeler opens a run and reflects a key press, in a headless Rerun viewer (llvmpipe, no GPU).

    python benchmarks/label_latency.py                          # the longest run of data/nist-sim-v1
    python benchmarks/label_latency.py --dataset data/quick --repeats 3

* **open**: `Labeler.open_run` in terminal mode (read the MCAP file, build its frames table, send every
  stream as columns, the labels lane and the layout, set the cursor), then until the viewer reports the
  recording's frame timeline complete (its last frame) through the control client: ready to label. Each
  repeat is a fresh labeler (a first visit). Goal: <= 1 s median for a 431-frame run.
* **revisit**: `open_run` of a run this labeler showed before (its recording reused, nothing re-sent but the
  labels), until the viewer shows it with the cursor on frame 0.
* **key**: a state key pressed (`Labeler.handle`: read the cursor, edit, save the file and the edit log,
  send the labels lane), then until the viewer holds that version of the labels (its `edit` timeline);
  an arrow key (`handle("right")`: read the cursor, move it), then until the viewer's cursor is on the new
  frame. Goal: <= 100 ms median.
* The baseline, in the same process: the same run sent row by row (`rr.log` per frame and signal), the
  streaming the labeler avoids; printed as a ratio.

    python benchmarks/label_latency.py --web                    # nistbench label --web in headless chromium

* `--web`: `nistbench label --web` (`label(..., web=True)`) in Debian's chromium, headless (SwiftShader WebGL on
  the CPU, a 1280x720 window), driven through chromedriver; every time is read in the page (`performance.now()`,
  from the key's own event time), so the driver's overhead is not in it. Each repeat is a fresh session on the
  same port (the browser keeps the viewer's Wasm in its cache from the second repeat on) opened on the run before
  the longest one:
  * **page open**: from the page's navigation until the viewer shows that run whole (its frame timeline's last
    frame) with its cursor on the labeler's frame (ready to label); the first repeat with an empty cache;
  * **run open**: `]` to the longest run (a first visit: read, framed, streamed to the gRPC server, shown) until
    ready. Goal: <= 3 s median for a 431-frame run;
  * **reload**: the page reloaded on the longest run (the gRPC server replays both runs) until ready;
  * **key**: as in the terminal mode (the cursor moved in the viewer, picked up; a state key; an arrow key): from
    the key's event until the panel shows the labeler's answer (the next frame painted), until the viewer holds
    that version of the labels (its `edit` timeline), and for an arrow key until the viewer's cursor is on the
    new frame (its `time_update` event). Goal: <= 100 ms median.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from nistbench.dataset import Dataset
from nistbench.domain import load_domain
from nistbench.labeler.app import Labeler
from nistbench.labeler.viewer import Viewer
from nistbench.labels.labelset import LabelSet


def _wait(pred, timeout=30.0):
    """Poll ``pred`` until it holds (at most ``timeout`` s): the viewer applies what it is sent asynchronously."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError
        time.sleep(0.002)


def _timeline_end(viewer, recording_id):
    state = viewer.client.get_state()
    for r in state.recordings:
        if str(r.store_id).endswith(f":{recording_id}"):
            return next((t.end for t in r.timelines if t.name == "frame"), None)
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="data/nist-sim-v1")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--web", action="store_true", help="the web mode, in headless chromium")
    ap.add_argument("--screenshot", help="with --web: save a screenshot of the page here (after the keys)")
    args = ap.parse_args()
    if args.web:
        return main_web(args)
    ds = Dataset.open(args.dataset)
    m = ds.manifest
    run_id = m.loc[m["duration_s"].idxmax(), "run_id"] if "duration_s" in m else ds.run_ids[0]
    other = next(r for r in ds.run_ids if r != run_id) if len(ds.run_ids) > 1 else None
    domain = load_domain()
    viewer = Viewer.spawn(headless=True)
    opens, ready, revisits, keys, shown, moves, moved = [], [], [], [], [], [], []
    try:
        for i in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                runs = [run_id] + ([other] if other else [])
                lab = Labeler(ds, LabelSet(tmp), domain, viewer, run_ids=runs, say=lambda s: None)
                t0 = time.perf_counter()
                lab.open_run(0)
                opens.append(time.perf_counter() - t0)
                n = lab.session.n_frames
                _wait(lambda: _timeline_end(viewer, lab.recording_id) == n - 1)
                ready.append(time.perf_counter() - t0)
                for k, frame in enumerate(range(10, min(n, 200), 20)):
                    viewer.set_frame(frame, lab.recording_id)  # moved in the viewer: picked up at the next key
                    _wait(lambda: lab.cursor() == frame)
                    t0 = time.perf_counter()
                    lab.handle("23"[k % 2])
                    keys.append(time.perf_counter() - t0)
                    _wait(lambda: viewer.edit_shown(lab.recording_id) == lab.version)
                    shown.append(time.perf_counter() - t0)
                    t0 = time.perf_counter()
                    lab.handle("right")
                    moves.append(time.perf_counter() - t0)
                    _wait(lambda: lab.cursor() == frame + 1)
                    moved.append(time.perf_counter() - t0)
                if other:
                    lab.open_run(1)
                    t0 = time.perf_counter()
                    lab.open_run(0)
                    _wait(lambda: str(viewer.client.get_state().active_recording).endswith(f":{lab.recording_id}")
                          and lab.cursor() == 0)
                    revisits.append(time.perf_counter() - t0)
                lab.close()
        import rerun as rr

        run = ds.read(run_id)
        from nistbench.dataset.frames import run_frames

        table = run_frames(run)
        rec = rr.RecordingStream("nistbench-baseline", recording_id=f"{run_id}-rows")
        rec.connect_grpc(viewer.url)
        t0 = time.perf_counter()
        for j, row in enumerate(table.itertuples()):
            rec.set_time("frame", sequence=j)
            rec.log("camera", rr.EncodedImage(contents=bytes(run.images["data"].iloc[j]), media_type="image/jpeg"))
            for c in ("fx_n_mean", "fy_n_mean", "fz_n_mean", "vx_mps_mean", "vy_mps_mean", "vz_mps_mean", "x_m",
                      "y_m", "z_m"):
                rec.log(f"rows/{c}", rr.Scalars(getattr(row, c)))
            rec.log("rows/labels", rr.StateChange(state="FREE"))
        rec.flush()
        rows_s = time.perf_counter() - t0
        rec.disconnect()
    finally:
        viewer.close()
    ms = lambda xs: f"{np.median(xs) * 1e3:.0f} ms (max {np.max(xs) * 1e3:.0f})" if xs else "-"  # noqa: E731
    print(f"run {run_id}: {n} frames, {run.duration_s:.1f} s; {args.repeats} opens, {len(keys)} state keys, "
          f"{len(moves)} arrow keys")
    print(f"open (sent):                        {ms(opens)}")
    print(f"open (viewer has it all):           {ms(ready)}   goal <= 1000 ms")
    print(f"revisit (recording reused, shown):  {ms(revisits)}")
    print(f"state key (handled, sent):          {ms(keys)}")
    print(f"state key (viewer has the version): {ms(shown)}   goal <= 100 ms")
    print(f"arrow key (handled, sent):          {ms(moves)}")
    print(f"arrow key (viewer's cursor moved):  {ms(moved)}   goal <= 100 ms")
    print(f"row-by-row send of the same frames: {rows_s * 1e3:.0f} ms = {rows_s / np.median(opens):.1f}x the "
          f"labeler's whole open")


def _chromium(width: int = 1280, height: int = 720):
    import shutil

    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium") or shutil.which("chromium-browser")
    options.page_load_strategy = "eager"  # `get` returns at DOMContentLoaded; readiness is polled
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader", f"--window-size={width},{height}",
                "--disable-background-timer-throttling"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    driver.set_script_timeout(60)
    return driver


def main_web(args) -> None:
    import threading

    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    from nistbench.labeler.app import label
    from nistbench.labeler.viewer import free_port

    ds = Dataset.open(args.dataset)
    m = ds.manifest
    run_id = m.loc[m["duration_s"].idxmax(), "run_id"]
    index = ds.run_ids.index(run_id)
    before = ds.run_ids[index - 1]  # opened first; `]` then opens the longest run (from the last run: the first)
    port = free_port()
    driver = _chromium()
    js = lambda expr: driver.execute_script(f"return {expr};")  # noqa: E731

    def ready(run: str, since: float | None = None) -> float:
        """Seconds (page time) from ``since`` (default: the navigation) until the page is ready on ``run``."""
        try:
            _wait(lambda: js("document.body.dataset.ready") == "true" and js("document.body.dataset.run") == run,
                  timeout=300)
        except TimeoutError:
            raise TimeoutError(f"the page was not ready on {run} within 300 s: "
                               f"{js('[window.nistbench.timings, window.nistbench.problems]')}") from None
        return (js("window.nistbench.readyAt") - (since or 0.0)) / 1e3

    page_opens, run_opens, reloads, n = [], [], [], 0
    metrics = []
    try:
        for i in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                box = {}
                worker = threading.Thread(target=lambda: box.setdefault("labeler", label(
                    ds.root, annotator="bench", root=tmp, run=before, web=True, headless=True, port=port,
                    say=lambda line: None, on_page=lambda page: box.setdefault("page", page))), daemon=True)
                worker.start()
                _wait(lambda: "page" in box, timeout=300)
                page = box["page"]
                driver.get(page.url)
                page_opens.append(ready(before))
                js("window.nistbench.measure = true")
                t0 = js("performance.now()")
                ActionChains(driver).send_keys("]").perform()
                run_opens.append(ready(run_id, t0))
                lab = page.labeler
                n = lab.session.n_frames
                for k, frame in enumerate(range(10, min(n, 200), 20)):
                    # the cursor moved in the viewer (a person's click there): picked up at once
                    js(f"window.nistbench.viewer.set_time({{recording: window.nistbench.viewer_store, "
                       f"timeline: 'frame', sequence: {frame}n, play_state: 'paused'}})")
                    _wait(lambda: lab.frame == frame)
                    done = js("window.nistbench.metrics.length")
                    ActionChains(driver).send_keys("23"[k % 2]).perform()
                    _wait(lambda: js(f"window.nistbench.metrics[{done}]?.labels !== undefined"), timeout=30)
                    ActionChains(driver).send_keys(Keys.ARROW_RIGHT).perform()
                    _wait(lambda: js(f"window.nistbench.metrics[{done + 1}]?.viewer !== undefined"), timeout=30)
                    _wait(lambda: js(f"window.nistbench.metrics[{done + 1}]?.panel !== undefined"), timeout=30)
                metrics += js("window.nistbench.metrics.slice(1)")  # the first is `]`
                if args.screenshot and i == args.repeats - 1:
                    driver.save_screenshot(args.screenshot)
                driver.refresh()
                reloads.append(ready(run_id))
                ActionChains(driver).send_keys("q").perform()
                worker.join(60)
    finally:
        driver.quit()
    ms = lambda xs: f"{np.median(xs) * 1e3:.0f} ms (max {np.max(xs) * 1e3:.0f})" if xs else "-"  # noqa: E731
    state = [m for m in metrics if m["key"] in "23"]
    arrow = [m for m in metrics if m["key"] == "right"]
    span = lambda ms_, a, b: [(x[b] - x[a]) / 1e3 for x in ms_ if b in x]  # noqa: E731
    print(f"run {run_id}: {n} frames; {args.repeats} sessions, {len(state)} state keys, {len(arrow)} arrow keys; "
          f"headless chromium 1280x720, SwiftShader")
    print(f"page open ({before}), first (empty cache): {page_opens[0] * 1e3:.0f} ms")
    print(f"page open ({before}), later:               {ms(page_opens[1:])}")
    print(f"run open ({run_id}, first visit):       {ms(run_opens)}   goal <= 3000 ms")
    print(f"page reload on {run_id}:               {ms(reloads)}")
    print(f"state key, panel shows the answer:         {ms(span(state, 'down', 'panel'))}")
    print(f"state key, viewer holds the version:       {ms(span(state, 'down', 'labels'))}   goal <= 100 ms")
    print(f"arrow key, panel shows the answer:         {ms(span(arrow, 'down', 'panel'))}")
    print(f"arrow key, viewer's cursor moved:          {ms(span(arrow, 'down', 'viewer'))}   goal <= 100 ms")
    print(f"  of which: the page's key handler ran     {ms(span(state + arrow, 'down', 'handled'))}")
    print(f"           the labeler answered (HTTP)     {ms(span(state + arrow, 'handled', 'answered'))}")
    print(f"           the panel painted               {ms(span(state + arrow, 'answered', 'panel'))}")


if __name__ == "__main__":
    main()
