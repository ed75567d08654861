"""The scheduler: tasks in dependency order in this process and in spawned workers, the shared input travelling
once per worker, a failed task stopping the run, and bad task lists refused."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from nistbench.executors import Shared, Task, check_tasks, run_tasks


def record(shared, name, log_dir):
    """A task: writes which process ran it with which shared input, returns its name."""
    Path(log_dir, name).write_text(f"{os.getpid()} {shared!r}")
    return name


def fail(shared, message):
    raise RuntimeError(message)


def save_text(value, path: Path) -> None:
    path.write_text(value)


def load_text(path: Path) -> str:
    return path.read_text() + " (loaded)"


def _tasks(tmp_path):
    return [Task("b", record, ("b", str(tmp_path)), after=("a",)),
            Task("a", record, ("a", str(tmp_path))),
            Task("c", record, ("c", str(tmp_path)), after=("a", "b")),
            Task("d", record, ("d", str(tmp_path)))]


def test_in_this_process_dependencies_come_first_then_the_given_order(tmp_path):
    order = [name for name, _ in run_tasks(_tasks(tmp_path), jobs=1, shared=Shared("table"))]
    assert order == ["a", "d", "b", "c"]
    assert {p.read_text() for p in tmp_path.iterdir()} == {f"{os.getpid()} 'table'"}


def test_in_workers_every_task_runs_after_its_dependencies_with_the_shared_input_loaded_once(tmp_path):
    shared = Shared("table", save=save_text, load=load_text, suffix=".txt")
    done = []
    for name, result in run_tasks(_tasks(tmp_path), jobs=2, shared=shared):
        assert name == result
        done.append(name)
    assert sorted(done) == ["a", "b", "c", "d"]
    assert done.index("a") < done.index("b") < done.index("c")
    pids = {p.read_text().split()[0] for p in tmp_path.iterdir()}
    assert str(os.getpid()) not in pids  # all in workers
    assert {p.read_text().split(" ", 1)[1] for p in tmp_path.iterdir()} == {"'table (loaded)'"}


def test_a_failed_task_raises_and_its_dependents_never_run(tmp_path):
    tasks = [Task("x", fail, ("boom",)), Task("y", record, ("y", str(tmp_path)), after=("x",))]
    for jobs in (1, 2):
        with pytest.raises(RuntimeError, match="boom"):
            list(run_tasks(tasks, jobs=jobs))
        assert not (tmp_path / "y").exists()


def test_bad_task_lists_are_refused():
    with pytest.raises(ValueError, match="unique: a repeat"):
        check_tasks([Task("a", record), Task("a", record)])
    with pytest.raises(ValueError, match="task 'a' waits for unknown task"):
        check_tasks([Task("a", record, after=("z",))])
    with pytest.raises(ValueError, match="cycle"):
        check_tasks([Task("a", record, after=("b",)), Task("b", record, after=("a",))])
    with pytest.raises(ValueError, match="jobs must be at least 1"):
        list(run_tasks([Task("a", record)], jobs=0))
