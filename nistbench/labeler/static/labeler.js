// The labeler's page (nistbench label --web): the Rerun web viewer beside the label panel.
//
// Every decision about labels is the server's (nistbench/labeler/web.py hands each key to the terminal mode's
// Labeler). This page sends the keys, shows the state it gets back, moves the viewer's time cursor where the
// labeler's cursor is, and reports the viewer's cursor back when a person moves it in the viewer.

const token = document.querySelector('meta[name="nistbench-token"]').content;
const viewerModule = document.querySelector('meta[name="nistbench-viewer"]').content;
const SHOWN_TIMEOUT_MS = 60000; // how long a run may take to arrive in the viewer
const POLL_MS = 30;

// What tests and benchmarks read (and `measure`, which they set).
const page = (window.nistbench = {
  state: null, // the labeler's state, as last received
  viewer: null, // the WebViewer
  ready: false, // the viewer shows the current run, whole, with its cursor on the labeler's frame
  readyAt: null, // performance.now() when it last became ready
  cursor: null, // the viewer's time cursor on the current run: {timeline, time}
  viewer_store: null, // the viewer's store id of the current run, once it has it whole
  answered: 0, // keys the labeler answered (or refused)
  measure: false, // record each key's latencies in `metrics`
  metrics: [],
  problems: [],
  timings: {}, // performance.now() at each step of the start: module, started, shown (first run), ready
});
const $ = (id) => document.getElementById(id);
const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

// --- the labeler: one call at a time, in the order made ------------------------------------------------------

let calls = Promise.resolve();
let lost = false;

function call(path, body) {
  const result = calls.then(async () => {
    const data = typeof body === "function" ? body() : body;
    let response;
    try {
      response = await fetch(path, {
        method: data === undefined ? "GET" : "POST",
        headers: { "X-Nistbench-Token": token, "Content-Type": "application/json" },
        body: data === undefined ? undefined : JSON.stringify(data),
      });
    } catch (err) {
      gone();
      return null;
    }
    const value = await response.json().catch(() => ({ error: response.statusText }));
    if (!response.ok) {
      note(`refused: ${value.error || response.status}`);
      return null;
    }
    show(value);
    return value;
  });
  calls = result.catch((err) => note(`the page failed: ${err?.message || err}`)); // the next call still runs
  return result;
}

function gone() {
  if (lost) return;
  lost = true;
  note("the labeler does not answer: it stopped (every change was saved) or this page is stale");
}

// --- the panel -----------------------------------------------------------------------------------------------

let messagesSeen = 0;

function note(line) {
  const box = $("messages");
  box.textContent += (box.textContent ? "\n" : "") + line;
  box.scrollTop = box.scrollHeight;
}

function el(tag, props = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(props)) {
    if (k === "class") node.className = v;
    else if (k === "style") Object.assign(node.style, v);
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v);
  }
  node.append(...children);
  return node;
}

function show(state) {
  const before = page.state;
  page.state = state;
  const run = state.run;
  if (before && before.run.recording_id !== run.recording_id) unready();
  document.title = `${run.id} · nistbench label`;
  $("run").textContent = `${run.id} (${run.index + 1}/${run.count})`;
  const pre = state.prelabel && state.prelabel !== state.state ? ` (pre-label ${state.prelabel})` : "";
  $("where").textContent = `frame ${state.frame}/${run.n_frames - 1} · ${state.time_s.toFixed(2)} s · ` +
    `${state.state}${pre} · ${run.saved ? "saved" : "not saved yet"}`;
  const bad = state.segments.filter((s) => s.forbidden);
  $("flag").hidden = !bad.length;
  $("flag").textContent = bad.map((s) => `not allowed by the domain: ${s.forbidden} at frame ${s.start}`).join("; ");
  showStates(state);
  showSegments(state);
  showRuns(state);
  for (const [seq, line] of state.messages) {
    if (seq > messagesSeen) {
      note(line);
      messagesSeen = seq;
    }
  }
  if (state.ended) {
    $("ended").hidden = false;
    events?.close();
  }
  seek(state);
}

function showStates(state) {
  const box = $("states");
  if (!box.childElementCount) {
    for (const s of state.states) {
      box.append(el("button", { type: "button", "data-state": s.name, title: `key ${s.key}`,
        onclick: () => press(s.key, performance.now()) },
      el("kbd", {}, s.key), el("span", { class: "swatch", style: { background: s.color } }), s.name));
    }
  }
  for (const b of box.children) b.classList.toggle("here", b.dataset.state === state.state);
}

function showSegments(state) {
  const body = $("segments").tBodies[0];
  const colors = Object.fromEntries(state.states.map((s) => [s.name, s.color]));
  const editing = document.activeElement?.closest?.("#segments") ? document.activeElement : null;
  const rows = state.segments.map((s, i) => {
    const here = s.start <= state.frame && state.frame <= s.end;
    let from = String(s.start);
    if (i > 0) {
      from = el("input", { type: "number", min: "1", max: String(state.run.n_frames - 1), value: String(s.start),
        "data-boundary": String(s.start), "aria-label": `boundary at frame ${s.start}` });
      from.addEventListener("keydown", (e) => {
        if (e.key === "Enter") {
          e.preventDefault();
          moveBoundary(s.start, from.value);
          from.blur();
        } else if (e.key === "Escape") {
          from.value = String(s.start);
          from.blur();
        }
      });
      from.addEventListener("click", (e) => e.stopPropagation());
    }
    return el("tr", { class: (here ? "here " : "") + (s.forbidden ? "bad" : ""), title: s.forbidden || "",
      "data-start": String(s.start), onclick: () => viewerTo(s.start) },
    el("td", {}, el("span", { class: "swatch", style: { background: colors[s.state] } }), " ", s.state),
    el("td", {}, from), el("td", {}, String(s.end)));
  });
  if (editing) return; // a boundary being typed in is not redrawn under the person's fingers
  body.replaceChildren(...rows);
}

let runShown = null; // the run the list was last scrolled to

function showRuns(state) {
  $("runs-title").textContent = `Runs: ${state.labelled} of ${state.runs.length} labelled`;
  const list = $("runs");
  const items = state.runs.map((r, i) => el("li", {
    class: (r.labelled ? "labelled " : "") + (i === state.run.index ? "here" : ""),
    title: r.labelled ? "labelled (a label file is saved)" : "not labelled yet",
    onclick: () => call("/api/run", { index: i }),
  }, r.id));
  list.replaceChildren(...items);
  if (state.run.index !== runShown) list.children[state.run.index]?.scrollIntoView?.({ block: "nearest" });
  runShown = state.run.index;
}

function moveBoundary(frame, value) {
  const to = Number.parseInt(value, 10);
  if (Number.isFinite(to) && to !== frame) call("/api/boundary", { frame, to });
}

// --- keys ----------------------------------------------------------------------------------------------------

const NAMED = { ArrowLeft: "left", ArrowRight: "right", ArrowUp: "up", ArrowDown: "down", Home: "home", End: "end",
  PageUp: "pageup", PageDown: "pagedown" };

/** The labeler's name of a key (nistbench/labeler/keys.py), or null. */
function keyName(e) {
  if (e.key in NAMED) {
    return (e.shiftKey ? "shift-" : "") + (e.altKey ? "alt-" : "") + (e.ctrlKey ? "ctrl-" : "") + NAMED[e.key];
  }
  if (e.key.length === 1 && !e.ctrlKey && !e.metaKey && !e.altKey) return e.key;
  return null;
}

function typing(target) {
  return target instanceof HTMLElement && (target.isContentEditable || target.tagName === "TEXTAREA" ||
    (target.tagName === "INPUT" && target.closest("#panel") !== null));
}

// Capture on the window: the labeler's keys reach the labeler, never the viewer (whose own arrow keys would
// move its cursor by its own step); every other key goes on to the viewer.
for (const type of ["keydown", "keyup", "keypress"]) {
  window.addEventListener(type, (e) => {
    if (!page.state || typing(e.target)) return;
    const name = keyName(e);
    if (name === null || !page.state.keys.includes(name)) return;
    e.preventDefault();
    e.stopImmediatePropagation();
    if (type === "keydown") press(name, e.timeStamp);
  }, { capture: true });
}

function press(key, downAt) {
  const m = page.measure ? { key, down: downAt, handled: performance.now(), seq: page.state?.view.seq,
    version: page.state?.version } : null;
  call("/api/key", { key }).then((state) => {
    page.answered += 1;
    if (!m || !state) return;
    page.metrics.push(m);
    m.answered = performance.now();
    requestAnimationFrame(() => { m.panel = performance.now(); });
    if (state.view.seq !== m.seq) m.frame = state.view.frame;
    if (state.version !== m.version) watchLabels(m, state.run.recording_id, state.version);
  });
}

// --- the viewer ----------------------------------------------------------------------------------------------

const timelineOf = new Map(); // recording id -> the viewer's active timeline on it
const shownStores = new Map(); // recording id -> its viewer recording, once its frame timeline is whole
let readyFor = null; // the recording id the viewer is ready on
let seekWanted = null;
let seeking = false;
let seekDone = 0; // the last seek (view.seq) made
let activeRecording = null;

function unready() {
  page.ready = false;
  page.viewer_store = null;
  readyFor = null;
  document.body.dataset.ready = "false";
}

function markReady(rid) {
  readyFor = rid;
  page.viewer_store = shownStores.get(rid)?.store_id ?? null;
  page.ready = true;
  page.readyAt = performance.now();
  page.timings.ready ??= page.readyAt;
  document.body.dataset.ready = "true";
  document.body.dataset.run = page.state.run.id;
}

function storeOf(state, rid) {
  return state.recordings.find((r) => r.store_id.endsWith(`:${rid}`));
}

/** The viewer's recording of `rid` once its frame timeline reaches frame `n - 1`. */
async function shown(rid, n) {
  if (shownStores.has(rid)) return shownStores.get(rid);
  const deadline = performance.now() + SHOWN_TIMEOUT_MS;
  for (;;) {
    const state = await page.viewer.get_state();
    const rec = storeOf(state, rid);
    const frames = rec?.timelines.find((t) => t.name === "frame");
    if (frames?.time_range && BigInt(frames.time_range.end) >= BigInt(n - 1)) {
      shownStores.set(rid, rec);
      page.timings.shown ??= performance.now();
      if (rec.current_time && !timelineOf.has(rid)) timelineOf.set(rid, rec.current_time.timeline);
      return rec;
    }
    if (performance.now() > deadline) {
      throw new Error(`the viewer did not show recording ${rid} within ${SHOWN_TIMEOUT_MS / 1000} s`);
    }
    await sleep(POLL_MS);
  }
}

/** Make the viewer show what the labeler says (state.view), once it can; only the newest seek counts. */
function seek(state) {
  const view = state.view;
  if (!page.viewer || !view.recording_id || view.seq <= seekDone) return;
  seekWanted = { ...view, n_frames: state.run.n_frames };
  if (!seeking) seekLoop();
}

async function seekLoop() {
  seeking = true;
  try {
    while (seekWanted) {
      const want = seekWanted;
      seekWanted = null;
      try {
        const rec = await shown(want.recording_id, want.n_frames);
        if (activeRecording !== want.recording_id) {
          const state = await page.viewer.get_state();
          if (state.active_store_id !== rec.store_id) await page.viewer.set_location(rec.location);
          activeRecording = want.recording_id;
        }
        await page.viewer.set_time({ recording: rec.store_id, timeline: "frame", sequence: BigInt(want.frame),
          play_state: "paused" });
        seekDone = Math.max(seekDone, want.seq);
        if (readyFor !== want.recording_id) await confirm(want.recording_id, want.frame);
      } catch (err) {
        problem(String(err?.message || err));
      }
    }
  } finally {
    seeking = false;
  }
}

/** Wait until the viewer's cursor on `rid` is on `frame`, then the page is ready on that run. */
async function confirm(rid, frame) {
  const deadline = performance.now() + SHOWN_TIMEOUT_MS;
  for (;;) {
    const rec = storeOf(await page.viewer.get_state(), rid);
    const at = rec?.current_time;
    if (at && at.timeline === "frame" && BigInt(at.time) === BigInt(frame)) {
      timelineOf.set(rid, "frame");
      page.cursor = { timeline: "frame", time: frame };
      if (page.state?.run.recording_id === rid) markReady(rid);
      return;
    }
    if (performance.now() > deadline) throw new Error(`the viewer's cursor did not reach frame ${frame}`);
    await sleep(POLL_MS);
  }
}

/** The viewer's cursor moved (a seek of ours, or a person's click or drag there). */
function moved(rid, timeline, time) {
  if (timeline) timelineOf.set(rid, timeline);
  const tl = timelineOf.get(rid);
  if (!page.state || rid !== page.state.run.recording_id || !tl) return;
  page.cursor = { timeline: tl, time: Number(time) };
  for (const m of page.metrics) {
    if (m.frame !== undefined && m.viewer === undefined && tl === "frame" && Number(time) === m.frame) {
      m.viewer = performance.now();
    }
  }
  // before the run is shown and sought, the cursor is the viewer's own (it follows the data as it arrives)
  if (readyFor === rid) reportCursor(rid, tl, Number(time));
}

let cursorOut = null;

function reportCursor(rid, timeline, time) {
  const queued = cursorOut !== null;
  cursorOut = { recording_id: rid, timeline, time };
  if (!queued) {
    call("/api/cursor", () => {
      const c = cursorOut;
      cursorOut = null;
      return c;
    });
  }
}

/** Move the viewer's cursor as a person would (a segment clicked): the labeler takes it from the viewer. */
function viewerTo(frame) {
  const rid = page.state?.run.recording_id;
  const rec = shownStores.get(rid);
  if (!rec) return;
  page.viewer.set_time({ recording: rec.store_id, timeline: "frame", sequence: BigInt(frame), play_state: "paused" })
    .catch((err) => problem(String(err?.message || err)));
}

/** For `measure`: when the viewer holds labels `version` (its `edit` timeline). */
async function watchLabels(m, rid, version) {
  const deadline = performance.now() + 10000;
  while (performance.now() < deadline) {
    const rec = storeOf(await page.viewer.get_state(), rid);
    const edit = rec?.timelines.find((t) => t.name === "edit");
    if (edit?.time_range && BigInt(edit.time_range.end) >= BigInt(version)) {
      m.labels = performance.now();
      return;
    }
    await sleep(5);
  }
}

function problem(message) {
  page.problems.push(message);
  call("/api/problem", { message });
}

// --- start ---------------------------------------------------------------------------------------------------

let events = null;

async function start() {
  const state = await call("/api/state");
  if (!state) return;
  events = new EventSource(`/api/events?token=${encodeURIComponent(token)}`);
  events.addEventListener("ended", () => {
    $("ended").hidden = false;
    events.close();
  });
  let WebViewer;
  try {
    ({ WebViewer } = await import(viewerModule));
    page.timings.module = performance.now();
  } catch (err) {
    problem(`the web viewer did not load (${err?.message || err})`);
    return;
  }
  // The viewer keeps its state in this origin's storage, the data sources it had open among it: a later session
  // on the same port would reconnect to the last one's gRPC server (gone) instead of showing this one's.
  try {
    localStorage.clear();
  } catch (err) {
    // storage off (a private window): nothing was kept either
  }
  const viewer = new WebViewer();
  viewer.on("time_update", (e) => moved(e.recording_id, null, e.time));
  viewer.on("timeline_change", (e) => moved(e.recording_id, e.timeline, e.time));
  try {
    await viewer.start(state.grpc_url, $("viewer"), { hide_welcome_screen: true, width: "100%", height: "100%" });
  } catch (err) {
    problem(`the web viewer did not start (${err?.message || err})`);
    return;
  }
  page.timings.started = performance.now();
  for (const panel of ["blueprint", "selection"]) viewer.override_panel_state(panel, "hidden");
  viewer.override_panel_state("time", "collapsed");
  page.viewer = viewer;
  seek(page.state);
}

start();
