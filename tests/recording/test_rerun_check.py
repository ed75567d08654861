"""An independent reader: rerun-sdk's `rerun mcap check` accepts the files nistbench writes."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

from nistbench.sim.scripted import record_scripted_run


def rerun():
    """The rerun CLI installed with rerun-sdk beside this interpreter (the venv need not be activated)."""
    beside = Path(sys.executable).parent / "rerun"
    exe = str(beside) if beside.exists() else shutil.which("rerun")
    assert exe, "the rerun binary (rerun-sdk) is neither beside python nor on PATH"
    return exe


def check(path):
    env = {**os.environ, "RERUN_ANALYTICS": "false"}
    return subprocess.run([rerun(), "mcap", "check", str(path)], capture_output=True, text=True, env=env,
                          timeout=120)


def test_recorder_file_passes_rerun_check(make_run):
    path, _ = make_run(n=500)
    result = check(path)
    assert result.returncode == 0, result.stdout + result.stderr
    for topic in ("/robot/ee_pose", "/robot/wrench", "/camera/wrist/image/compressed", "/truth/state"):
        assert topic in result.stdout


def test_scripted_run_passes_rerun_check(tmp_path):
    path = record_scripted_run(tmp_path / "s.mcap", run_id="s", seed=3)
    result = check(path)
    assert result.returncode == 0, result.stdout + result.stderr


def test_rerun_check_catches_damage(make_run, tmp_path):
    """The independent check is not a rubber stamp: a truncated file fails it."""
    path, _ = make_run(n=500)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-200])
    assert check(cut).returncode != 0


def test_recovered_file_passes_rerun_check(make_run, tmp_path):
    from nistbench.recording.doctor import recover

    path, _ = make_run(n=500)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    target = recover(cut).target
    result = check(target)
    assert result.returncode == 0, result.stdout + result.stderr


def test_rerun_converts_to_rrd(make_run, tmp_path):
    path, _ = make_run(n=200)
    out = tmp_path / "run.rrd"
    env = {**os.environ, "RERUN_ANALYTICS": "false"}
    result = subprocess.run([rerun(), "mcap", "convert", str(path), "-o", str(out)], capture_output=True,
                            text=True, env=env, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert out.stat().st_size > 1000


def test_rerun_reads_the_tf_tree_as_transforms(tmp_path):
    """Rerun's own ROS 2 decoder turns /tf_static and /tf into Transform3D frames (parent, child, rotation), so its
    3D view can place the sensor and the camera on the end-effector."""
    import numpy as np

    from nistbench.recording import Recorder, RunInfo, Transform

    t0 = 1_767_225_600_000_000_000
    path = tmp_path / "tf.mcap"
    with Recorder(path, run=RunInfo(run_id="tf", task="usb", source="robot", start_time_ns=t0), clock="stamp",
                  static_transforms=[Transform("end_effector", "ft_sensor", (0, 0, 0.05), (0, 0, 0, 1)),
                                     Transform("end_effector", "wrist_camera_optical", (0, -0.045, 0.04),
                                               (0.9122469, 0.0, 0.0, -0.4096409))]) as rec:
        for k in range(20):
            rec.pose(t0 + k * 10**7, (0.001 * k, 0, 0.02), (0, 0, np.sin(0.01 * k), np.cos(0.01 * k)))
            rec.wrench(t0 + k * 10**7, (0, 0, 1), (0, 0, 0))
        rec.set_outcome("success")
    env = {**os.environ, "RERUN_ANALYTICS": "false"}
    out = tmp_path / "tf.rrd"
    done = subprocess.run([rerun(), "mcap", "convert", str(path), "-o", str(out)], capture_output=True, text=True,
                          env=env, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    printed = subprocess.run([rerun(), "rrd", "print", "-vvv", str(out)], capture_output=True, env=env,
                             timeout=120).stdout.decode(errors="replace")
    chunks = printed.split("Chunk(")
    static = [c for c in chunks if " - /tf_static - " in c and "Transform3D:child_frame" in c]
    moving = [c for c in chunks if " - /tf - " in c and "Transform3D:child_frame" in c]
    assert len(static) == 1 and moving, printed[:2000]
    assert "[ft_sensor]" in static[0] and "[wrist_camera_optical]" in static[0] and "[end_effector]" in static[0]
    assert "[0.9122469, 0.0, 0.0, -0.4096409]" in static[0]
    assert sum(c.count("[end_effector]") for c in moving) == 20 and "[board]" in moving[0]
