"""A real kill -9 of a recording process loses at most about the last second; doctor --recover rebuilds it."""

import os
import signal
import subprocess
import sys
import textwrap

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
    assert last - kept_until <= 1_300_000_000, f"lost {(last - kept_until) / 1e9:.2f} s"
    # what was kept is exactly what was written, without gaps
    assert (run.wrench["fz_n"].diff().dropna() == 1).all()
    assert len(run.images) >= 10
