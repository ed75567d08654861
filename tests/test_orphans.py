"""Worker processes die with their parent, however it ends: a kill -9 of a command leaves no writer behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

PARENT = textwrap.dedent("""
    import os, sys, time
    from nistbench.workers import process_pool

    def no_deathsig():  # the watchdog alone (the portable fallback): undo PR_SET_PDEATHSIG
        import ctypes
        ctypes.CDLL(None).prctl(1, 0, 0, 0, 0)

    def say(line):  # one write(2) of a short line to a pipe is atomic: the processes' lines never interleave
        os.write(1, (line + chr(10)).encode())

    def long_task():
        say(f"busy {os.getpid()}")
        time.sleep(600)

    if __name__ == "__main__":
        init = no_deathsig if sys.argv[1] == "watchdog" else None
        with process_pool(2, initializer=init) as pool:
            futures = [pool.submit(long_task) for _ in range(2)]
            say(f"parent {os.getpid()}")
            for f in futures:
                f.result()
""")


def _gone(pid: int) -> bool:
    """Not running: no such process, or a zombie (dead, waiting for a reaper that may never come here)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False if not sys.platform.startswith("linux") else True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def _wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    alive = list(pids)
    while alive and time.monotonic() < deadline:
        alive = [p for p in alive if not _gone(p)]
        if alive:
            time.sleep(0.05)
    return alive


def _read_lines(stream, want: int, timeout_s: float) -> list[str]:
    """``want`` lines from a child's stdout, failing after ``timeout_s`` (the child is killed by the caller)."""
    import selectors

    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    with selectors.DefaultSelector() as sel:
        sel.register(stream, selectors.EVENT_READ)
        buffer = b""
        while len(lines) < want:
            left = deadline - time.monotonic()
            if left <= 0 or not sel.select(left):
                raise AssertionError(f"timed out waiting for the pool's workers; got {lines}")
            chunk = os.read(stream.fileno(), 4096)
            if not chunk:
                raise AssertionError(f"the parent exited early; got {lines}")
            buffer += chunk
            *done, buffer = buffer.split(b"\n")
            lines += [d.decode() for d in done]
    return lines


@pytest.mark.parametrize("mode", [
    pytest.param("deathsig", marks=pytest.mark.skipif(not sys.platform.startswith("linux"),
                                                      reason="PR_SET_PDEATHSIG is Linux's")),
    pytest.param("watchdog", marks=pytest.mark.skipif(not sys.platform.startswith("linux"),
                                                      reason="the test undoes PR_SET_PDEATHSIG with prctl")),
])
def test_kill_9_of_the_parent_leaves_no_worker(tmp_path, mode):
    script = tmp_path / "parent.py"  # a file, not -c: spawned workers import the parent's main module
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script), mode], stdout=subprocess.PIPE, cwd=tmp_path)
    workers: list[int] = []
    try:
        lines = _read_lines(parent.stdout, 3, timeout_s=120)
        workers = [int(line.split()[1]) for line in lines if line.startswith("busy ")]
        assert len(workers) == 2, lines
        assert all(not _gone(p) for p in workers)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(30)
        alive = _wait_gone(workers, timeout_s=10)
        assert not alive, f"worker(s) {alive} outlived their parent ({mode})"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        for pid in workers:  # never leave one behind, even when the test fails
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        parent.stdout.close()


def test_pool_still_runs_work_and_initializers():
    from nistbench.workers import ignore_sigint, process_pool

    with process_pool(2, initializer=ignore_sigint) as pool:  # the caller's initializer runs after the watchdog's
        handlers = list(pool.map(signal.getsignal, [signal.SIGINT] * 4))
        pids = set(pool.map(_pid, range(4)))
    assert handlers == [signal.SIG_IGN] * 4
    assert os.getpid() not in pids


def _pid(_):
    return os.getpid()


def _descendants(pid: int) -> list[int]:
    """Every living process below ``pid`` (from /proc: children, their children, ...)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return [p for p in found if not _gone(p)]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the viewer's processes in /proc")
@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129), (signal.SIGKILL, -9)],
                         ids=["SIGTERM", "SIGHUP", "SIGKILL"])
def test_a_signal_to_label_closes_its_viewer(make_run, tmp_path, sig, code):
    """SIGTERM and SIGHUP: the labeler ends its viewer and exits 128 + the signal; kill -9: the kernel ends the
    viewer (its parent-death signal), which the labeler starts as its own child, not a launcher's."""
    from nistbench.labeler.viewer import Viewer, ViewerUnavailable

    try:  # the same check as the labeler tests: a machine without a headless viewer skips
        Viewer.spawn(headless=True).close()
    except ViewerUnavailable as exc:
        pytest.skip(f"no headless Rerun viewer on this machine: {exc}")
    (tmp_path / "ds" / "runs").mkdir(parents=True)
    make_run("run-0000", folder=tmp_path / "ds" / "runs")
    proc = subprocess.Popen([sys.executable, "-m", "nistbench.cli", "label", str(tmp_path / "ds"), "--headless",
                             "--root", str(tmp_path / "labels")], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    viewer: list[int] = []
    try:
        lines = _read_lines(proc.stdout, 1, timeout_s=120)  # "run-0000 (1/1): ... ? for help": the run is shown
        assert "run-0000" in lines[0], lines
        viewer = _descendants(proc.pid)
        assert viewer, "no viewer process under the labeler"
        os.kill(proc.pid, sig)
        assert proc.wait(30) == code, proc.stderr.read().decode()
        alive = _wait_gone(viewer, timeout_s=15)
        assert not alive, f"viewer process(es) {alive} still running after {sig.name}"
        assert b"Traceback" not in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in viewer:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.stdin.close()
        proc.stdout.close()
        proc.stderr.close()


def _benchmark(name: str):
    """A script of benchmarks/ as a module: the test runs the function that measures the published numbers."""
    import importlib.util

    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / "benchmarks" /
                                                      f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
    return sys.modules[name]


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the workers in /proc")
def test_kill_9_of_record_then_a_rerun_is_byte_identical(tmp_path):
    """kill -9 of `record --jobs 2` while a run is being written, then the same command at once: the same files,
    byte for byte, as an uninterrupted recording, and no worker left (benchmarks/record_kill_rerun.py: 10 tries)."""
    import random
    import shutil

    import pandas as pd

    bench = _benchmark("record_kill_rerun")
    tasks = "usb,dsub,rj45"
    reference = tmp_path / "reference"
    bench.record(reference, tasks=tasks, jobs=2)
    seed = int(os.environ.get("NISTBENCH_KILL_SEED", "0"))
    result = bench.kill_and_rerun(reference, tmp_path / "killed", tasks=tasks, jobs=2, rng=random.Random(seed))
    assert result.partial_at_kill >= 1, result  # the kill interrupted a run being written
    assert result.identical, f"seed {seed}: {result}"

    # the comparison sees a changed byte, a leftover .partial and a changed manifest row
    changed = tmp_path / "changed"
    shutil.copytree(tmp_path / "killed", changed)
    run = min((changed / "runs").glob("*.mcap"))
    data = bytearray(run.read_bytes())
    data[len(data) // 2] ^= 1
    run.write_bytes(bytes(data))
    (changed / "runs" / "usb-000.mcap.partial").write_bytes(b"")
    manifest = pd.read_parquet(changed / "manifest.parquet")
    manifest.loc[0, "outcome"] = "failure" if manifest.loc[0, "outcome"] != "failure" else "success"
    manifest.to_parquet(changed / "manifest.parquet")
    found = bench.differences(reference, changed)
    assert any("bytes differ" in d and run.name in d for d in found), found
    assert any("usb-000.mcap.partial" in d for d in found), found
    assert any("manifest.parquet" in d for d in found), found
