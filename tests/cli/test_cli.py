"""The README's main job, through the real command line."""

import subprocess
import sys

from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.recording import read_run

runner = CliRunner()


def test_record_info_doctor_export(tmp_path):
    out = tmp_path / "demo"
    result = runner.invoke(app, ["record", "--source", "scripted", "--runs", "3", "--out", str(out)])
    assert result.exit_code == 0, result.output
    runs = sorted((out / "runs").glob("*.mcap"))
    assert len(runs) == 3
    again = runner.invoke(app, ["record", "--source", "scripted", "--runs", "3", "--out", str(out)])
    assert "kept 3 existing" in again.output  # resumable
    runs[1].rename(runs[1].with_name(runs[1].name + ".partial"))  # as if that run had been interrupted
    again = runner.invoke(app, ["record", "--source", "scripted", "--runs", "3", "--out", str(out)])
    assert again.exit_code == 0 and "wrote 1 run(s), kept 2 existing" in again.output, again.output
    assert runs[1].exists() and not runs[1].with_name(runs[1].name + ".partial").exists()

    info = runner.invoke(app, ["info", str(out)])
    assert info.exit_code == 0 and "3 runs" in info.output and "round-12mm" in info.output
    info = runner.invoke(app, ["info", str(runs[0])])
    assert info.exit_code == 0
    for text in ("/robot/wrench", "100.0", "frames", read_run(runs[0]).info.outcome):
        assert text in info.output

    doctor = runner.invoke(app, ["doctor", str(runs[0])])
    assert doctor.exit_code == 0 and doctor.output.startswith("ok")

    export = runner.invoke(app, ["export", str(out), "--to", "parquet"])
    assert export.exit_code == 0, export.output
    import pandas as pd

    frames = pd.read_parquet(out / "export" / "parquet" / "frames.parquet")
    wrench = pd.read_parquet(out / "export" / "parquet" / "wrench.parquet")
    assert len(frames) == sum(len(read_run(p).images) for p in runs)
    assert {"x_m", "qx", "qy", "qz", "qw"} <= set(frames.columns)  # position and orientation at each frame
    assert set(wrench["run_id"]) == {p.stem for p in runs}
    tf = pd.read_parquet(out / "export" / "parquet" / "tf.parquet")  # one row per transform: the poses again
    pose = pd.read_parquet(out / "export" / "parquet" / "pose.parquet")
    assert set(tf.child) == {"end_effector"} and len(tf) == len(pose)
    assert pd.read_parquet(out / "export" / "parquet" / "tf_static.parquet").empty  # scripted runs mount nothing


def test_console_script_help():
    result = subprocess.run([sys.executable, "-m", "nistbench.cli", "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    for command in ("record", "info", "doctor", "export"):
        assert command in result.stdout


def test_eval_and_efficiency_refuse_bad_numbers_with_one_line(tmp_path):
    for args, message in ((["eval", "--dataset", str(tmp_path), "--protocol", "kfold", "--seeds", "0"],
                           "seeds must be a whole number of at least 1, got 0"),
                          (["efficiency", "--dataset", str(tmp_path), "--protocol", "kfold", "--sizes", "1,lots"],
                           "training runs per task must be whole numbers of at least 1 or 'all', got 'lots'")):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, result.output
        assert message in result.output and "Traceback" not in result.output
