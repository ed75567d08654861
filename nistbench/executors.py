"""The one scheduler of the heavy commands: units of work, their dependencies, and the engine that runs them.

A command plans its work as :class:`Task` s (a picklable top-level function and its arguments, with the names of
the tasks it must wait for) and hands them to :func:`run_tasks`, which yields ``(name, result)`` as each finishes:

* ``jobs == 1``: one after the other in this process, dependencies first, in the order given otherwise;
* ``jobs > 1``: in ``jobs`` spawned worker processes (``workers.process_pool``), each task submitted as soon as
  the tasks it waits for have finished. On a failure or Ctrl-C the pending tasks are cancelled and the running
  workers stopped; what finished tasks wrote stays.

Every task function takes the run's *shared* input first (``fn(shared, *args)``): a read-only value that all
tasks read (e.g. eval's frames table). In this process it is passed as is; to worker processes it travels once
per worker, as a file written by ``Shared.save`` and read by ``Shared.load`` in the worker's initializer, never
once per task. Another engine (a cluster) plugs in here with the same contract.
"""

from __future__ import annotations

import concurrent.futures as cf
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nistbench.workers import process_pool


@dataclass(frozen=True)
class Task:
    """One unit of work: ``fn(shared, *args)``; ``after``: the names of the tasks it needs finished first."""

    name: str
    fn: Callable
    args: tuple = ()
    after: tuple[str, ...] = ()


@dataclass(frozen=True)
class Shared:
    """A read-only input of every task, and how it travels to a worker process: ``save(value, path)`` here,
    ``load(path)`` there (both top-level functions, so they pickle)."""

    value: Any
    save: Callable[[Any, Path], None] | None = None
    load: Callable[[Path], Any] | None = None
    suffix: str = ".bin"


_SHARED: dict[str, Any] = {}  # in a worker process: the run's shared input


def _worker_init(initializer: Callable | None, load: Callable | None, path: str | None, value: Any) -> None:
    if initializer is not None:
        initializer()
    _SHARED["value"] = load(Path(path)) if load is not None else value


def _call(fn: Callable, args: tuple) -> Any:
    return fn(_SHARED.get("value"), *args)


def check_tasks(tasks: Iterable[Task]) -> list[Task]:
    """The tasks, checked: unique names, dependencies that exist, no cycle."""
    tasks = list(tasks)
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"task names must be unique: {', '.join(dup[:3])} repeat")
    known = set(names)
    for t in tasks:
        missing = [a for a in t.after if a not in known]
        if missing:
            raise ValueError(f"task {t.name!r} waits for unknown task(s) {', '.join(missing)}")
    _order(tasks)
    return tasks


def _order(tasks: list[Task]) -> list[Task]:
    """Dependencies first, otherwise in the given order (a stable topological sort)."""
    done: set[str] = set()
    out: list[Task] = []
    pending = list(tasks)
    while pending:
        ready = [t for t in pending if set(t.after) <= done]
        if not ready:
            raise ValueError(f"tasks wait for each other in a cycle: {', '.join(t.name for t in pending[:3])}")
        for t in ready:
            out.append(t)
            done.add(t.name)
        pending = [t for t in pending if t.name not in done]
    return out


def run_tasks(tasks: Iterable[Task], *, jobs: int = 1, shared: Shared | None = None,
              initializer: Callable | None = None) -> Iterator[tuple[str, Any]]:
    """Run ``tasks``; yields ``(name, result)`` as each finishes (see the module docstring). ``initializer``
    runs once in each worker process before its first task (thread limits, signal handling)."""
    tasks = check_tasks(tasks)
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    value = None if shared is None else shared.value
    if jobs == 1 or len(tasks) <= 1:
        for t in _order(tasks):
            yield t.name, t.fn(value, *t.args)
        return
    with tempfile.TemporaryDirectory(prefix="nistbench-shared-") as tmp:
        path, load = None, None
        if shared is not None and shared.save is not None:
            path = str(Path(tmp) / f"shared{shared.suffix}")
            shared.save(value, Path(path))
            load, value = shared.load, None
        with process_pool(jobs, initializer=_worker_init, initargs=(initializer, load, path, value)) as pool:
            yield from _schedule(pool, tasks)


def _schedule(pool: cf.Executor, tasks: list[Task]) -> Iterator[tuple[str, Any]]:
    done: set[str] = set()
    waiting = list(tasks)
    running: dict[cf.Future, str] = {}

    def submit_ready() -> None:
        nonlocal waiting
        for t in [t for t in waiting if set(t.after) <= done]:
            running[pool.submit(_call, t.fn, t.args)] = t.name
        waiting = [t for t in waiting if not set(t.after) <= done]

    submit_ready()
    while running:
        finished, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
        for f in finished:
            name = running.pop(f)
            result = f.result()  # a failed task raises here: process_pool stops the rest
            done.add(name)
            yield name, result
        submit_ready()
