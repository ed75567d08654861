"""`nistbench record --source sim`: the quick dataset, its files, resuming, and refusals of bad input."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.dataset import Dataset, frames
from nistbench.errors import SimError
from nistbench.recording import read_run
from nistbench.recording.doctor import check
from nistbench.sim.dataset import DEFINITION_FILE, DatasetDefinition, quick, record_dataset
from nistbench.tasks import TASKS
from tests.recording.test_rerun_check import check as rerun_check

REPO = Path(__file__).resolve().parents[2]
runner = CliRunner()


@pytest.fixture(scope="module")
def quick_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "nist-sim-quick"
    summary = record_dataset(out, quick(DatasetDefinition()), jobs=2)
    return out, summary


def test_quick_dataset_has_one_run_per_task_and_every_file_reads(quick_dataset, domain):
    out, summary = quick_dataset
    ds = Dataset.open(out)
    assert sorted(ds.run_ids) == sorted(f"{t}-000" for t in TASKS)
    assert len(summary.written) == 8 and not summary.kept
    for run_id in ds.run_ids:
        path = ds.path(run_id)
        assert check(path).ok, run_id
        result = rerun_check(path)
        assert result.returncode == 0, result.stdout + result.stderr
        run = read_run(path)
        assert run.info.source == "sim" and run.info.outcome in ("success", "failure") and run.info.notes
        truth, images, wrench = run.streams["truth"], run.streams["image"], run.streams["wrench"]
        assert len(truth) == len(images) > 50  # ground truth at every camera frame
        assert run.image(0).shape == (64, 64, 3)
        rate = (len(wrench) - 1) / ((wrench.t_ns.iloc[-1] - wrench.t_ns.iloc[0]) / 1e9)
        assert rate == pytest.approx(100, rel=0.01)
        states = truth.state.tolist()
        assert states[0] == "FREE"
        assert all(domain.allows(a, b) for a, b in zip(states, states[1:])), run_id
        assert set(run.streams["primitive"].name) <= set(domain.actions)


def test_quick_dataset_frames_table_joins_truth(quick_dataset, domain):
    out, _ = quick_dataset
    table = frames(Dataset.open(out))
    assert set(table.truth_state.dropna()) >= {"FREE", "ONSURFACE", "SEARCHING"}
    assert table.groupby("run_id").size().min() > 50
    for state, action in zip(table.truth_state, table.action):  # the domain knows what the policy does
        assert action in domain.state(state).actions, (state, action)


def test_same_seed_same_bytes_whatever_the_number_of_workers(quick_dataset, tmp_path):
    out, _ = quick_dataset
    d = quick(DatasetDefinition()).replace(tasks=("usb",))
    record_dataset(tmp_path / "again", d, jobs=1)
    assert (tmp_path / "again/runs/usb-000.mcap").read_bytes() == (out / "runs/usb-000.mcap").read_bytes()


def test_resume_keeps_finished_runs_and_redoes_interrupted_ones(quick_dataset, tmp_path):
    src, _ = quick_dataset
    out = tmp_path / "copy"
    shutil.copytree(src, out, ignore=shutil.ignore_patterns(".cache", "manifest.parquet"))
    runs = out / "runs"
    (runs / "usb-000.mcap").rename(runs / "usb-000.mcap.partial")  # interrupted mid-run
    (runs / "rj45-000.mcap").unlink()  # never recorded
    kept = {p.name: p.stat().st_mtime_ns for p in runs.glob("*.mcap")}
    summary = record_dataset(out, quick(DatasetDefinition()), jobs=1)
    assert sorted(r["run_id"] for r in summary.written) == ["rj45-000", "usb-000"]
    assert len(summary.kept) == 6
    assert not (runs / "usb-000.mcap.partial").exists()
    assert {p.name: p.stat().st_mtime_ns for p in runs.glob("*.mcap") if p.name in kept} == kept
    assert (runs / "usb-000.mcap").read_bytes() == (src / "runs/usb-000.mcap").read_bytes()


def test_a_folder_of_another_definition_is_refused_and_left_alone(quick_dataset, tmp_path):
    src, _ = quick_dataset
    out = tmp_path / "copy"
    shutil.copytree(src, out)
    before = {p: p.read_bytes() for p in (out / "runs").glob("*.mcap")}
    other = quick(DatasetDefinition()).replace(sim=dataclasses.replace(quick(DatasetDefinition()).sim, image_px=32))
    with pytest.raises(SimError, match=r"another dataset definition \(differs in: sim.image_px"):
        record_dataset(out, other)
    result = runner.invoke(app, ["record", "--out", str(out), "--quick", "--image-px", "32"])
    assert result.exit_code == 2 and result.output.count("\n") == 1, result.output
    assert "another dataset definition" in result.output
    assert {p: p.read_bytes() for p in (out / "runs").glob("*.mcap")} == before


def test_published_definition_file_is_the_default():
    assert DatasetDefinition.load(REPO / "benchmarks/datasets/nist-sim-v1.yaml") == DatasetDefinition()
    d = DatasetDefinition()
    assert len(d.runs()) == 120 and len({seed for _, _, seed in d.runs()}) == 120


def test_stored_definition_regenerates_the_dataset(quick_dataset):
    out, _ = quick_dataset
    assert DatasetDefinition.load(out / DEFINITION_FILE) == quick(DatasetDefinition())


@pytest.mark.parametrize("args, message", [
    (["--tasks", "round-12mm,peg-9mm"], "unknown task 'peg-9mm'"),
    (["--image-rate", "2000"], "image rate 2000 Hz is above the physics rate 1000 Hz"),
    (["--signal-rate", "300"], "must divide the physics rate"),
])
def test_cli_bad_input_is_one_line(tmp_path, args, message):
    result = runner.invoke(app, ["record", "--out", str(tmp_path / "x"), "--quick", *args])
    assert result.exit_code == 2
    assert result.output.count("\n") == 1 and message in result.output, result.output
    assert not (tmp_path / "x" / "runs").exists()


def test_missing_gl_backend_is_one_line(tmp_path):
    env = {**os.environ, "MUJOCO_GL": "no-such-backend"}
    result = subprocess.run([sys.executable, "-m", "nistbench.cli", "record", "--out", str(tmp_path / "x"),
                             "--quick", "--tasks", "usb"], capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "OpenGL" in lines[0] and "libegl1" in lines[0], result.stderr
    assert not (tmp_path / "x" / "runs").exists()


def test_record_cli_prints_outcomes_per_task(tmp_path):
    result = runner.invoke(app, ["record", "--out", str(tmp_path / "d"), "--quick", "--tasks", "dsub,round-16mm"])
    assert result.exit_code == 0, result.output
    assert "outcomes per task" in result.output and "dsub" in result.output and "round-16mm" in result.output
    assert "wrote 2 run(s)" in result.output


def test_overwrite_rerecords_with_new_settings_only_if_no_old_run_is_left(tmp_path):
    base = quick(DatasetDefinition()).replace(tasks=("usb", "dsub"))
    out = tmp_path / "d"
    record_dataset(out, base)
    small = base.replace(sim=dataclasses.replace(base.sim, image_px=32))
    with pytest.raises(SimError, match="would not replace \\(dsub-000\\)"):
        record_dataset(out, small.replace(tasks=("usb",)), overwrite=True)
    record_dataset(out, small, overwrite=True)
    assert read_run(out / "runs/usb-000.mcap").image(0).shape == (32, 32, 3)
    assert DatasetDefinition.load(out / DEFINITION_FILE).sim.image_px == 32


@pytest.mark.parametrize("text, message", [
    ("tasks:\n", "tasks must be 'all' or a list"),
    ("sim: abc\n", "sim must be a mapping"),
    ("sim: {randomization: [1]}\n", "invalid simulation setting"),
    ("sim: {image_rate_hz: 2000}\n", "above the physics rate"),
    ("runs_per_task: many\n", "runs_per_task must be an integer"),
    ("colour: red\n", "unknown key(s) colour"),
    ("tasks: [round-12mm\n", "not valid YAML"),
])
def test_a_bad_definition_file_is_one_line(tmp_path, text, message):
    path = tmp_path / "d.yaml"
    path.write_text(text)
    with pytest.raises(SimError, match=re.escape(message)):
        DatasetDefinition.load(path)
    result = runner.invoke(app, ["record", "--definition", str(path), "--out", str(tmp_path / "x")])
    assert result.exit_code == 2 and result.output.count("\n") == 1, result.output


def test_ctrl_c_stops_the_workers_and_keeps_finished_runs(tmp_path):
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "nistbench.cli", "record", "--out", str(out), "--quick", "--jobs", "2"]
    # A shell's background job ignores SIGINT and Python keeps that: restore the default so Ctrl-C arrives.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "RERUN_ANALYTICS": "false"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not list((out / "runs").glob("*.mcap")) and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=30)  # stops now: no queued run is started after Ctrl-C
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr
    finished = {p.name: p.read_bytes() for p in (out / "runs").glob("*.mcap")}
    assert 1 <= len(finished) < 8
    summary = record_dataset(out, quick(DatasetDefinition()), jobs=2)
    assert len(summary.kept) == len(finished) and len(summary.written) == 8 - len(finished)
    assert not list((out / "runs").glob("*.partial"))
    assert all((out / "runs" / name).read_bytes() == data for name, data in finished.items())


def test_sim_options_with_the_scripted_source_are_refused(tmp_path):
    result = runner.invoke(app, ["record", "--source", "scripted", "--tasks", "usb", "--out", str(tmp_path / "s")])
    assert result.exit_code == 2 and "--tasks apply to --source sim only" in result.output
    assert not (tmp_path / "s").exists()


def test_v2_same_seed_same_bytes_whatever_the_number_of_workers(tmp_path, domain):
    """nist-sim-v2 (every v2 part on, the RJ45's latch included) is as deterministic as v1: two tasks recorded by
    two workers and one task alone give the same bytes; the truth keeps to the domain's transitions and pairs."""
    from nistbench.sim.dataset import v2_definition

    d = quick(v2_definition()).replace(tasks=("rj45", "usb"))
    record_dataset(tmp_path / "two", d, jobs=2)
    record_dataset(tmp_path / "one", d.replace(tasks=("rj45",)), jobs=1)
    assert (tmp_path / "one/runs/rj45-000.mcap").read_bytes() == (tmp_path / "two/runs/rj45-000.mcap").read_bytes()
    config = json.loads(read_run(tmp_path / "two/runs/rj45-000.mcap").attachments["source_config.json"])
    assert "latch" in config["setup"] and "latch" in config["config"]
    table = frames(Dataset.open(tmp_path / "two"))
    for state, action in zip(table.truth_state, table.action):
        assert action in domain.state(state).actions, (state, action)
    for _, g in table.groupby("run_id"):
        s = g.truth_state.tolist()
        assert all(domain.allows(a, b) for a, b in zip(s, s[1:]))
