"""An end-to-end labeling session in a headless Rerun viewer: the cursor moved through the control client, keys
fed to the labeler, the saved file checked, a screenshot that is not blank."""

from __future__ import annotations

import os
import sys
import time

import numpy as np
import pytest

from nistbench.labeler.app import Labeler, label
from nistbench.labeler.viewer import Viewer, ViewerUnavailable
from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import LabelSet, read, validate

pytestmark = pytest.mark.viewer


@pytest.fixture(scope="module")
def viewer():
    try:
        v = Viewer.spawn(headless=True)
    except ViewerUnavailable as exc:  # pragma: no cover - scripts/install-system-packages.sh installs lavapipe
        pytest.skip(f"no headless Rerun viewer on this machine: {exc}")
    yield v
    v.close()


def _until(condition, timeout_s: float = 10.0) -> bool:
    """Whether ``condition()`` holds within ``timeout_s`` (polled: the viewer applies commands asynchronously)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def _move(viewer, labeler, frame: int) -> None:
    viewer.set_frame(frame, labeler.recording_id)
    deadline = time.monotonic() + 5
    while labeler.cursor() != frame and time.monotonic() < deadline:
        time.sleep(0.02)
    assert labeler.cursor() == frame


def test_a_scripted_labeling_session(estimation_split, viewer, tmp_path, domain):
    ds = estimation_split[0]
    run_id = ds.run_ids[0]
    said = []
    labeler = Labeler(ds, LabelSet(tmp_path / ds.name / "alice"), domain, viewer, run_ids=ds.run_ids,
                      say=said.append)
    labeler.open_run(0)
    n = labeler.session.n_frames

    def keys():
        for frame, key in ((10, "2"), (20, "3"), (30, "4"), (27, "x"), (0, "u"), (0, "r"), (5, "n")):
            _move(viewer, labeler, frame)
            yield key
        yield "9"  # not a state key here: a message, nothing changes
        yield "q"
        yield "1"  # after quit: never read

    labeler.run(keys())
    saved = read(tmp_path / ds.name / "alice" / f"{run_id}.yaml")
    states = saved.states_at(labeler.session.frame_t)
    assert validate(saved, domain, frame_t=labeler.session.frame_t) == []
    expected = np.array(["FREE"] * 10 + ["ONSURFACE"] * 10 + ["SEARCHING"] * (n - 20), dtype=object)
    assert list(states) == list(expected)  # ALIGNED from 30 went with the boundary nearest 27
    assert labeler.cursor() == 10  # 'n' from frame 5 jumped to the boundary at 10
    assert any("unknown key '9'" in s for s in said)
    assert (tmp_path / ds.name / "alice" / f"{run_id}.yaml.bak").exists()

    shot = viewer.screenshot(tmp_path / "shot.png")
    import cv2

    image = cv2.imread(str(shot))
    assert image is not None and image.shape[0] > 200 and image.std() > 10  # not blank


def test_prelabels_from_truth_and_a_model_and_the_uncertainty_jump(estimation_split, viewer, tmp_path, domain):
    from nistbench.estimation.registry import create

    ds, train, val, _ = estimation_split
    model = create("Pred-MF", target="truth_state").fit(train, val).save(tmp_path / "pred.nbm")
    said = []
    labeler = Labeler(ds, LabelSet(tmp_path / "bob"), domain, viewer, run_ids=ds.run_ids, prelabel=str(model),
                      say=said.append)
    labeler.open_run(1)
    first = labeler.recording_id
    labeler.open_run(2)
    labeler.open_run(1)  # a second visit: the same recording, shown again, the cursor read from it
    assert labeler.recording_id == first
    held = [str(r.store_id) for r in viewer.client.get_state().recordings]
    assert sum(h.endswith(f":{first}") for h in held) == 1
    assert _until(lambda: str(viewer.client.get_state().active_recording).endswith(f":{first}"))
    assert labeler.pre.beliefs is not None and labeler.session.boundaries().size > 0  # starts from the model's
    low = np.flatnonzero(labeler.pre.beliefs.max(axis=1) < 0.6)
    start = int(low[0]) - 1 if len(low) and low[0] > 0 else 0
    _move(viewer, labeler, start)
    labeler.handle("c")
    after = low[low > start]
    if len(after):
        _move(viewer, labeler, int(after[0]))  # already there: the jump moved the cursor
        assert f"frame {after[0]}: pre-label" in said[-1]
    else:
        assert said[-1] == f"no uncertain frame after {start}"
    truth = Labeler(ds, LabelSet(tmp_path / "carol"), domain, viewer, run_ids=ds.run_ids, prelabel="truth",
                    say=said.append)
    truth.open_run(2)
    run_t = truth.session.frame_t
    from nistbench.dataset.frames import run_frames

    assert list(truth.session.states) == list(run_frames(ds.read(ds.run_ids[2]))["truth_state"])
    assert run_t.size == truth.session.n_frames


def test_bad_input(estimation_split, tmp_path):
    ds = estimation_split[0]
    with pytest.raises(LabelError, match="run 'usb-099' is not in"):
        label(ds.root, annotator="a", root=tmp_path, run="usb-099", headless=True, keys=[])
    with pytest.raises(ViewerUnavailable, match="no Rerun viewer answers at rerun\\+http://127.0.0.1:1/proxy"):
        label(ds.root, annotator="a", root=tmp_path, connect="rerun+http://127.0.0.1:1/proxy", keys=[])


# --- keyboard only: the terminal moves the cursor --------------------------------------------------------------

# the bytes a terminal (xterm) sends for the navigation keys
ESCAPES = {"left": "\x1b[D", "right": "\x1b[C", "ctrl-left": "\x1b[1;5D", "ctrl-right": "\x1b[1;5C",
           "shift-left": "\x1b[1;2D", "shift-right": "\x1b[1;2C", "home": "\x1b[H", "end": "\x1b[F"}
STEPS = {"left": -1, "right": 1, "ctrl-left": -5, "ctrl-right": 5, "shift-left": -10, "shift-right": 10}


def _changes(values) -> np.ndarray:
    values = np.asarray(values, dtype=object)
    return np.flatnonzero(values[1:] != values[:-1]) + 1


def plan(labeler, target: int) -> list[str]:
    """The fewest navigation keys from the labeler's cursor to ``target`` (a breadth-first search over frames),
    with the moves docs/labeling.md promises: arrows 1 frame, Ctrl 5, Shift 10, Home/End, n/p to the next /
    previous boundary or pre-label change, N/P to the next / previous primitive change."""
    from collections import deque

    from nistbench.dataset.frames import run_frames

    n = labeler.session.n_frames
    pre = _changes(labeler.pre.states) if labeler.pre.states is not None else np.array([], int)
    stops = {"n": np.union1d(labeler.session.boundaries(), pre),
             "N": _changes(run_frames(labeler.dataset.read(labeler.session.run_id))["action"].fillna("-"))}

    def moves(f):
        for key, d in STEPS.items():
            yield key, min(max(f + d, 0), n - 1)
        yield "home", 0
        yield "end", n - 1
        for ahead, back in (("n", "p"), ("N", "P")):
            st = stops[ahead]
            if (st > f).any():
                yield ahead, int(st[st > f][0])
            if (st < f).any():
                yield back, int(st[st < f][-1])

    came = {labeler.frame: None}
    todo = deque([labeler.frame])
    while target not in came:
        f = todo.popleft()
        for key, to in moves(f):
            if to not in came:
                came[to] = (f, key)
                todo.append(to)
    keys, f = [], target
    while came[f] is not None:
        f, key = came[f]
        keys.append(key)
    return keys[::-1]


def _typed(keys: list[str]):
    """Key names from the bytes a terminal sends for ``keys``, through the labeler's decoder."""
    import io

    from nistbench.labeler.keys import stream_keys

    return list(stream_keys(io.StringIO("".join(ESCAPES.get(k, k) for k in keys))))


class Typist:
    """Keys for a labeler, planned one step at a time against its state then, counted."""

    def __init__(self, labeler) -> None:
        self.labeler, self.pressed = labeler, []

    def go(self, frame: int):
        keys = _typed(plan(self.labeler, frame))
        self.pressed += keys
        yield from keys

    def press(self, *keys: str):
        keys = _typed(list(keys))
        self.pressed += keys
        yield from keys


def _states_saved(labeler) -> list[str]:
    return list(read(labeler.session.path).states_at(labeler.session.frame_t))


def _viewer_at(viewer, labeler, frame: int) -> bool:
    return _until(lambda: labeler.cursor() == frame)


def test_labelling_a_run_from_scratch_with_the_keyboard_only(estimation_split, viewer, tmp_path, domain):
    """From the initial state everywhere to the ground truth, frame by frame, with keys alone (no cursor moved
    in the viewer): each boundary reached by the fewest keys, then its state's number key."""
    from nistbench.dataset.frames import run_frames

    ds = estimation_split[0]
    said, shown, counts = [], [], {}
    labeler = Labeler(ds, LabelSet(tmp_path / "erin"), domain, viewer, run_ids=ds.run_ids, say=said.append,
                      show=shown.append)
    number = {s: k for k, s in labeler.keys.items()}
    for index in range(len(ds.run_ids)):
        labeler.open_run(index)
        truth = run_frames(ds.read(ds.run_ids[index]))["truth_state"].to_numpy(object)
        typist = Typist(labeler)

        def keys(truth=truth, typist=typist):
            for b in _changes(truth):
                yield from typist.go(int(b))
                yield from typist.press(number[truth[b]])

        labeler.run(keys())
        assert _states_saved(labeler) == list(truth), ds.run_ids[index]
        assert labeler.session.forbidden() == [] and not any("not allowed" in s for s in said)
        last = int(_changes(truth)[-1])
        assert labeler.frame == last and _viewer_at(viewer, labeler, last)  # the viewer's cursor followed
        counts[ds.run_ids[index]] = len(typist.pressed)
    print(f"key presses to label from scratch: {counts}; median {np.median(list(counts.values())):.0f}")
    assert np.median(list(counts.values())) <= 20
    s = labeler.session
    assert shown[-1] == (f"{s.run_id} {len(ds.run_ids)}/{len(ds.run_ids)} | frame {last}/{s.n_frames - 1} "
                         f"{labeler.offsets[last] / 1e9:.2f} s | {s.states[last]} | "
                         + " ".join(f"[{s.states[a][:4]} {a}]" if a == last else f"{s.states[a][:4]} {a}"
                                    for a in [0, *s.boundaries()]))
    log = [e["change"] for e in s.history()]
    assert [c["op"] for c in log] == ["set"] * len(_changes(truth))
    assert [(c["from_frame"], c["state"]) for c in log] == [(int(b), truth[b]) for b in _changes(truth)]


def test_correcting_a_truth_prelabel_two_boundaries_off(estimation_split, viewer, tmp_path, domain):
    """A pre-label whose first boundary should be 3 frames later and last 2 frames earlier (the first and last
    that can move so far): reached by the fewest keys, moved with . and ,; the saved file is the corrected
    labels frame by frame."""
    ds = estimation_split[0]
    counts = {}
    labeler = Labeler(ds, LabelSet(tmp_path / "fay"), domain, viewer, run_ids=ds.run_ids, prelabel="truth",
                      say=lambda s: None)
    for index in range(len(ds.run_ids)):
        labeler.open_run(index)
        pre = labeler.pre.states
        bounds = list(_changes(pre))
        ends = bounds[1:] + [len(pre)]
        starts = [0] + bounds[:-1]
        # the first boundary whose segment after it can lose 3 frames, the last whose segment before it 2
        first = int(next(b for b, e in zip(bounds, ends) if e - b > 3))
        last = int(next(b for b, a in zip(bounds[::-1], starts[::-1]) if b - a > 2 and b > first))
        want = pre.copy()
        want[first:first + 3] = pre[first - 1]
        want[last - 2:last] = pre[last]
        typist = Typist(labeler)

        def keys(typist=typist, first=first, last=last):
            yield from typist.go(first)
            yield from typist.press(".", ".", ".")
            yield from typist.go(last)
            yield from typist.press(",", ",")

        labeler.run(keys())
        assert _states_saved(labeler) == list(want), ds.run_ids[index]
        counts[ds.run_ids[index]] = len(typist.pressed)
    print(f"key presses to correct two boundaries of a truth pre-label: {counts}; median "
          f"{np.median(list(counts.values())):.0f}")
    assert np.median(list(counts.values())) <= 8


def test_accept_undo_redo_and_a_forbidden_transition(estimation_split, viewer, tmp_path, domain):
    from nistbench.dataset.frames import run_frames
    from nistbench.labels.labelset import check

    ds = estimation_split[0]
    said, shown = [], []
    folder = tmp_path / ds.name / "gil"
    labeler = Labeler(ds, LabelSet(folder), domain, viewer, run_ids=ds.run_ids, prelabel="truth",
                      say=said.append, show=shown.append)
    labeler.open_run(0)
    assert not labeler.session.path.exists()  # opening saves nothing
    labeler.run(_typed(["a", "]"]))  # accept the pre-label unchanged, then the next run
    path0 = LabelSet(folder).path(ds.run_ids[0])
    table0 = run_frames(ds.read(ds.run_ids[0]))
    assert list(read(path0).states_at(table0["t_ns"].to_numpy())) == list(table0["truth_state"])
    assert any(line.startswith(f"accepted {ds.run_ids[0]} as it stands") for line in said)
    problems = check(ds, folder, domain)
    assert path0 not in problems  # counted as labelled
    assert problems[LabelSet(folder).path(ds.run_ids[1])] == ["not labelled (no such file)"]
    said.clear()
    labeler.run(_typed(["[", "]"]))  # leaving run 1 unsaved says so; leaving run 0 (saved) says nothing
    assert [line for line in said if "nothing saved" in line] == [
        f"{ds.run_ids[1]}: nothing saved (no change, not accepted); `a` accepts its labels as they stand"]
    assert labeler.session.run_id == ds.run_ids[1]

    # from scratch: SEARCHING straight after FREE is flagged at once, in the message and the status line
    said.clear()
    scratch = Labeler(ds, LabelSet(folder), domain, viewer, run_ids=ds.run_ids, say=said.append,
                      show=shown.append)
    scratch.open_run(1)
    s = scratch.session
    end = s.n_frames - 1
    scratch.run(_typed(["end", "home", "ctrl-right", "ctrl-right", "3"]))
    assert said[-1] == ("not allowed by the domain: FREE -> SEARCHING at frame 10 (u undoes it; FREE may become "
                        "ONSURFACE, ALIGNED, FALLEN)")
    assert shown[-1].endswith("| not allowed: FREE -> SEARCHING at 10")
    assert list(s.states[9:11]) == ["FREE", "SEARCHING"]
    labeled = list(s.states)
    scratch.run(_typed(["u"]))
    assert said[-1] == f"undone: SEARCHING at frames 10-{end} (was FREE)"
    assert set(_states_saved(scratch)) == {"FREE"}
    scratch.run(_typed(["r"]))
    assert said[-1] == f"redone: SEARCHING at frames 10-{end} (was FREE)"
    assert _states_saved(scratch) == labeled
    scratch.run(_typed(["r"]))
    assert said[-1] == "nothing to redo"
    assert [e["change"]["op"] for e in s.history()] == ["set", "undo", "redo"]
    assert (folder / f"{ds.run_ids[1]}.yaml.bak").exists()


def test_a_run_left_one_state_is_not_labelled_until_accepted(estimation_split, viewer, tmp_path, domain):
    from nistbench.labels.labelset import check

    ds = estimation_split[0]
    folder = tmp_path / ds.name / "hal"
    said = []
    labeler = Labeler(ds, LabelSet(folder), domain, viewer, run_ids=ds.run_ids, say=said.append)
    labeler.open_run(0)
    labeler.run(_typed(["shift-right", "2", "u"]))  # a change undone: FREE everywhere, saved
    path = labeler.session.path
    assert set(_states_saved(labeler)) == {"FREE"}
    assert check(ds, folder, domain)[path][0].startswith("one state (FREE) over the whole run and not accepted")
    labeler.run(_typed(["a"]))
    assert path not in check(ds, folder, domain)


def test_label_from_the_terminal_alone_quits_cleanly(estimation_split, tmp_path, capfd):
    """`label --headless` with keys as a terminal sends them: the file saved, the viewer closed without a
    broken-connection error from the recording stream."""
    import io

    from nistbench.labeler.keys import stream_keys

    ds = estimation_split[0]
    said = []
    keys = stream_keys(io.StringIO("\x1b[1;2C\x1b[1;2C2\x1b[C\x1b[1;2D\x1b[F\x1b[Hq"))
    labeler = label(ds.root, annotator="ida", root=tmp_path, run=ds.run_ids[3], headless=True, keys=keys,
                    say=said.append)
    saved = read(tmp_path / ds.name / "ida" / f"{ds.run_ids[3]}.yaml").states_at(labeler.session.frame_t)
    assert list(saved[:20]) == ["FREE"] * 20 and set(saved[20:]) == {"ONSURFACE"}
    assert labeler.frame == 0
    err = capfd.readouterr().err
    assert "transport error" not in err and "ERROR" not in err, err


def test_labeling_goes_on_in_the_terminal_when_the_viewer_is_gone(estimation_split, tmp_path, domain):
    """The viewer window closed mid-session: one line says so, once; the keys still move the cursor and set
    states, and every change is saved."""
    ds = estimation_split[0]
    own = Viewer.spawn(headless=True)
    said = []
    try:
        labeler = Labeler(ds, LabelSet(tmp_path / "jo"), domain, own, run_ids=ds.run_ids, say=said.append)
        labeler.open_run(0)
    finally:
        own.close()
    labeler.run(_typed(["shift-right", "2", "right", "ctrl-right", "3"]))
    lost = [line for line in said if line.startswith("the viewer does not answer")]
    assert len(lost) == 1 and lost[0].endswith("labeling goes on here, every change saved")
    states = _states_saved(labeler)
    assert states[:10] == ["FREE"] * 10 and states[10:16] == ["ONSURFACE"] * 6 and states[16] == "SEARCHING"
    assert labeler.frame == 16


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="pseudo-terminals as on the labeler's Linux")
def test_nistbench_label_in_a_real_terminal(estimation_split, tmp_path):
    """`nistbench label --headless` on a pseudo-terminal, as over SSH: keys typed as a terminal sends them,
    the status line redrawn in place at each key, the file saved, exit 0."""
    import fcntl
    import select
    import struct
    import subprocess
    import termios

    ds = estimation_split[0]
    run_id = ds.run_ids[2]
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 160, 0, 0))  # 160 columns, 40 rows
    cmd = [sys.executable, "-c", "from nistbench.cli import app; app()", "label", str(ds.root), "--annotator",
           "kim", "--root", str(tmp_path), "--run", run_id, "--headless"]
    proc = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, start_new_session=True)
    os.close(slave)
    out = bytearray()

    def until(text: bytes, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in out:
            left = deadline - time.monotonic()
            assert left > 0, f"no {text!r} within {timeout_s:.0f} s; the terminal shows: {bytes(out[-1500:])!r}"
            if select.select([master], [], [], left)[0]:
                try:
                    chunk = os.read(master, 4096)
                except OSError:  # EIO: the labeler closed the terminal
                    chunk = b""
                assert chunk, f"the labeler ended before {text!r}: {bytes(out[-1500:])!r}"
                out.extend(chunk)

    try:
        until(f"\r\x1b[2K{run_id} 3/{len(ds.run_ids)} | frame 0/".encode())  # the status line, drawn in place
        assert f"\r\x1b[2K{run_id} (3/{len(ds.run_ids)}): ".encode() in out  # the open line, plain
        os.write(master, b"\x1b[1;2C")  # Shift+Right
        until(b"| frame 10/")
        os.write(master, b"2")
        until(b"| ONSURFACE | FREE 0 [ONSU 10]")
        os.write(master, b"\x1b[D\x1b[1;5C")  # Left, Ctrl+Right: frame 14
        until(b"| frame 14/")
        os.write(master, b"q")
        assert proc.wait(60) == 0, bytes(out[-1500:])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    saved = read(tmp_path / ds.name / "kim" / f"{run_id}.yaml")
    from nistbench.dataset.frames import run_frames

    states = saved.states_at(run_frames(ds.read(run_id))["t_ns"].to_numpy())
    assert list(states[:10]) == ["FREE"] * 10 and set(states[10:]) == {"ONSURFACE"}
    assert b"Traceback" not in out and b"transport error" not in out
