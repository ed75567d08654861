"""An independent reader: rerun-sdk's `rerun mcap check` accepts the files nistbench writes."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

from nistbench.sources.scripted import record_scripted_run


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
