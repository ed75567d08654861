"""A real kill -9 of a recording process loses at most the last second, under CPU load too; doctor --recover
rebuilds the file from what was flushed."""

import importlib.util
import os
import random
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.recording import partial_path, read_run

CHILD = textwrap.dedent("""
    import sys, time
    import numpy as np
    from nistbench.recording import Recorder, RunInfo
    path = sys.argv[1]
    rec = Recorder(path, run=RunInfo(run_id="crash", task="t", source="robot"), clock="receive")
    t0 = time.time_ns()
    i = 0
    while True:  # a 200 Hz control loop, paced in real time, until it is killed
        t = t0 + i * 5_000_000
        rec.pose(t, (0, 0, i * 1e-5), (0, 0, 0, 1))
        rec.twist(t, (0, 0, 0), (0, 0, 0))
        rec.wrench(t, (0, 0, float(i)), (0, 0, 0))
        if i == 0:
            rec.primitive(t, "Prepare")
        if i % 20 == 0:
            rec.image(t, np.full((64, 64, 3), i % 255, np.uint8))
            print(t, flush=True)
        i += 1
        time.sleep(max(0.0, (t + 5_000_000 - time.time_ns()) / 1e9))
""")


def test_kill_9_then_recover(tmp_path):
    path = tmp_path / "crash.mcap"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True)
    first = last = None
    try:
        for line in child.stdout:
            last = int(line)
            first = first or last
            if last - first >= 3_000_000_000:
                break
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
    assert last is not None and last - first >= 3_000_000_000
    partial = partial_path(path)
    assert partial.exists() and not path.exists()

    result = CliRunner().invoke(app, ["doctor", str(partial), "--recover"])
    assert result.exit_code == 0, result.output
    assert path.exists()  # RUN.mcap.partial -> RUN.mcap
    run = read_run(path)
    assert run.info.outcome == "incomplete"
    kept_until = run.wrench["stamp_ns"].iloc[-1]
    assert last - kept_until <= 1_000_000_000, f"lost {(last - kept_until) / 1e9:.2f} s"
    # what was kept is exactly what was written, without gaps
    assert (run.wrench["fz_n"].diff().dropna() == 1).all()
    assert len(run.images) >= 10


def _crash_benchmark():
    """benchmarks/recorder_crash.py, whose kill_once measures the published loss distribution."""
    name = "recorder_crash"
    if name not in sys.modules:
        path = Path(__file__).resolve().parents[2] / "benchmarks" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
    return sys.modules[name]


@pytest.mark.slow
def test_kill_9_at_500_hz_under_load_loses_at_most_1_s(tmp_path):
    """Seven kill -9s of a 500 Hz recording (pose, twist, wrench, 10 Hz camera frames) at random times while one
    busy loop per core loads the machine, four of them just after the control loop stalled for 0.6 s and caught
    up (seconds of samples handed over in a moment): each recovered file holds exactly the samples up to within
    1 s of the last one handed to the Recorder (benchmarks/recorder_crash.py runs 60)."""
    bench = _crash_benchmark()
    seed = int(os.environ.get("NISTBENCH_CRASH_SEED", "0"))
    rng = random.Random(seed)
    stalls = [0.0, 0.6, 0.0, 0.6, 0.0, 0.6, 0.6]
    with bench.cpu_load():
        kills = [bench.kill_once(tmp_path / f"kill-{k}", warmup_s=1.5, spread_s=0.8 if stall else 1.5, stall_s=stall,
                                 rng=rng) for k, stall in enumerate(stalls)]
    report = ", ".join(f"{k.lost_s:.3f} s" + (f" after a {k.stall_s:g} s stall" if k.stall_s else "") +
                       (f" ({k.problem})" if k.problem else "") for k in kills)
    assert all(k.lost_s <= bench.BOUND_S and not k.problem for k in kills), f"seed {seed}: lost {report}"
    assert all(k.kept > 0 and k.images > 0 for k in kills), f"seed {seed}: {kills}"
