"""Folder safety: one command at a time per folder (a lock naming its holder), no user's manifest.parquet
overwritten, and paths or data holding ``[...]`` printed as they are."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pandas as pd
import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.lock import LOCK_FILE, FolderLocked, folder_lock, holder

HOLDER = textwrap.dedent("""
    import sys
    from nistbench.lock import folder_lock
    with folder_lock(sys.argv[1]):
        print("locked", flush=True)
        sys.stdin.read()  # held until the test closes our stdin
""")


@pytest.fixture
def held(tmp_path):
    """A folder whose lock another process holds; yields (folder, that process)."""
    folder = tmp_path / "data set"
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"  # blocks until the lock is held (or the child died)
        yield folder, proc
    finally:
        proc.stdin.close()
        proc.wait(30)
        proc.stdout.close()


def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "nistbench.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("source", [["--source", "scripted", "--runs", "1"], ["--quick", "--tasks", "usb"]],
                         ids=["scripted", "sim"])
def test_a_second_record_on_a_locked_folder_is_one_line_naming_the_holder(held, source):
    folder, proc = held
    r = _cli("record", "--out", folder, *source)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert f"pid {proc.pid}" in lines[0] and "in use" in lines[0], lines[0]
    assert "Traceback" not in r.stderr
    assert not (folder / "runs").exists()  # refused before anything was written


def test_record_dataset_takes_the_lock_itself(held):
    from nistbench.sim.dataset import DatasetDefinition, quick, record_dataset

    folder, proc = held
    with pytest.raises(FolderLocked, match=f"pid {proc.pid}"):
        record_dataset(folder, quick(DatasetDefinition()).replace(tasks=("usb",)))


def test_eval_and_online_refuse_a_locked_results_folder(held, tmp_path):
    folder, proc = held
    for args in (["eval", "--dataset", tmp_path / "none", "--protocol", "kfold", "--out", folder],
                 ["online", "--dataset", tmp_path / "none", "--quick", "--out", folder]):
        result = CliRunner().invoke(app, list(map(str, args)))
        assert result.exit_code == 2, result.output
        assert f"pid {proc.pid}" in result.output


def test_a_dead_holders_lock_is_taken_over(tmp_path):
    folder = tmp_path / "ds"
    dead = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert dead.stdout.readline().strip() == "locked"
    dead.kill()  # kill -9: no cleanup, its pid stays written in the lock file
    dead.wait(30)
    dead.stdout.close()
    dead.stdin.close()
    assert holder(folder)[0] == dead.pid
    with folder_lock(folder):
        assert holder(folder) == (os.getpid(), holder(folder)[1])
        with folder_lock(folder):  # re-entrant within a process
            pass
        assert holder(folder)[0] == os.getpid()
    assert holder(folder) == (None, "")  # names no one once released
    assert not (folder / LOCK_FILE).exists()


def test_a_lock_leaves_no_folder_it_created_for_nothing(tmp_path):
    target = tmp_path / "results" / "ds" / "kfold"
    with folder_lock(target):
        assert (target / LOCK_FILE).exists()
    assert not (tmp_path / "results").exists()
    with folder_lock(target):
        (target / "cells").mkdir()
    assert sorted(p.name for p in target.iterdir()) == ["cells"]


def test_the_lock_is_released_when_the_holder_is_killed(tmp_path):
    """The kernel drops a flock with its holder: the next command runs at once, no stale lock to clean up."""
    folder = tmp_path / "ds"
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    with pytest.raises(FolderLocked):
        with folder_lock(folder):
            pass
    proc.kill()
    proc.wait(30)
    proc.stdout.close()
    proc.stdin.close()
    deadline = time.monotonic() + 10
    while True:
        try:
            with folder_lock(folder):
                break
        except FolderLocked:
            assert time.monotonic() < deadline, "the lock outlived its holder"
            time.sleep(0.05)


def test_record_refuses_a_folder_with_a_users_own_manifest(tmp_path):
    folder = tmp_path / "mine"
    folder.mkdir()
    theirs = folder / "manifest.parquet"
    pd.DataFrame({"sample": [1, 2], "weight_kg": [0.5, 0.7]}).to_parquet(theirs)
    before = theirs.read_bytes()
    result = CliRunner().invoke(app, ["record", "--out", str(folder), "--source", "scripted", "--runs", "1"])
    assert result.exit_code == 2, result.output
    assert len(result.output.strip().splitlines()) == 1, result.output
    assert "not a nistbench dataset manifest" in result.output
    assert theirs.read_bytes() == before
    assert not (folder / "runs").exists()


def test_record_keeps_its_own_manifest(tmp_path):
    folder = tmp_path / "ds"
    for _ in range(2):  # the second time the folder holds the manifest the first wrote
        result = CliRunner().invoke(app, ["record", "--out", str(folder), "--source", "scripted", "--runs", "1"])
        assert result.exit_code == 0, result.output
    assert "kept 1 existing" in result.output


def test_info_on_a_path_with_markup_is_one_line(tmp_path):
    missing = tmp_path / "x[/bold].mcap"
    r = _cli("info", missing)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "MarkupError" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "x[/bold].mcap" in lines[0], r.stderr


def test_info_prints_paths_and_data_as_they_are(make_run, tmp_path):
    folder = tmp_path / "[bold]runs[i]"
    folder.mkdir()
    path, _ = make_run("run-0000", folder=folder)
    result = CliRunner().invoke(app, ["info", str(path)])
    assert result.exit_code == 0, result.output
    assert f"{path}  run run-0000" in result.output


def test_error_lines_keep_their_brackets(make_run, tmp_path):
    """`labels check` prints a label file's problem, `[start_ns, end_ns, state]` in it, as it is."""
    (tmp_path / "ds" / "runs").mkdir(parents=True)
    make_run("run-0000", folder=tmp_path / "ds" / "runs")
    labels = tmp_path / "labels" / "ds" / "a[/b]"
    labels.mkdir(parents=True)
    (labels / "run-0000.yaml").write_text("format: nistbench-labels/1\nrun_id: run-0000\n"
                                          "domain: {name: insertion, version: 1}\nsegments: 5\n")
    result = CliRunner().invoke(app, ["labels", "check", str(tmp_path / "ds"), "--annotator", str(labels)])
    assert result.exit_code == 2, result.output
    assert "[start_ns, end_ns, state]" in result.output, result.output
    assert "Traceback" not in result.output
