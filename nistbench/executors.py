"""The one scheduler of the heavy commands: units of work, their dependencies, and the engine that runs them.

A command plans its work as :class:`Task` s (a picklable top-level function and its arguments, with the names of
the tasks it must wait for) and hands them to :func:`run_tasks`, which yields ``(name, result)`` as each finishes:

* ``jobs == 1``: one after the other in this process, dependencies first, in the order given otherwise;
* ``jobs > 1``: in ``jobs`` spawned worker processes (``workers.process_pool``), each task submitted as soon as
  the tasks it waits for have finished. On a failure or Ctrl-C the pending tasks are cancelled and the running
  workers stopped; what finished tasks wrote stays.
* ``engine=Engine("ray", address)``: as Ray tasks (one CPU each, ``max_retries`` for a worker or node lost
  mid-task, cancelled on a failure or Ctrl-C) on the cluster at ``address`` (``"auto"``, ``"HOST:PORT"``), or
  on a local Ray instance of ``jobs`` CPUs when no address is given. Tasks read their inputs from and write
  their outputs to the dataset and results folders, so on a cluster those must be on a shared file system.

Every task function takes the run's *shared* input first (``fn(shared, *args)``): a read-only value that all
tasks read (e.g. eval's frames table). In this process it is passed as is; to worker processes it travels once
per worker, as a file written by ``Shared.save`` and read by ``Shared.load`` in the worker's initializer, never
once per task; to Ray workers through Ray's object store (``ray.put`` once, read from shared memory on each
node).
"""

from __future__ import annotations

import concurrent.futures as cf
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nistbench.errors import NistbenchError
from nistbench.workers import process_pool

ENGINES = ("local", "ray")
RAY_PIN = "ray==2.61.0"


class ExecutorError(NistbenchError):
    """The engine cannot run the work: Ray missing or unreachable, or a cluster that cannot run nistbench."""


@dataclass
class Engine:
    """Where tasks run: ``"local"`` (this process or spawned workers) or ``"ray"`` (``address``: ``None`` starts
    a local Ray instance, ``"auto"`` or ``"HOST:PORT"`` joins a running cluster). ``nodes`` records, after a
    Ray run, the node id each task finished on."""

    kind: str = "local"
    address: str | None = None
    max_retries: int = 3
    nodes: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in ENGINES:
            raise ExecutorError(f"unknown executor {self.kind!r}; executors are {', '.join(ENGINES)}")
        if self.address is not None and self.kind != "ray":
            raise ExecutorError("--ray-address needs --executor ray")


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
              initializer: Callable | None = None, engine: Engine | None = None) -> Iterator[tuple[str, Any]]:
    """Run ``tasks``; yields ``(name, result)`` as each finishes (see the module docstring). ``initializer``
    runs once in each worker process before its first task (thread limits, signal handling)."""
    tasks = check_tasks(tasks)
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    if engine is not None and engine.kind == "ray":
        yield from _run_ray(tasks, jobs=jobs, shared=shared, initializer=initializer, engine=engine)
        return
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


# --- Ray ---------------------------------------------------------------------------------------------------------

_RAY_READY: set[str] = set()  # in a Ray worker process: the initializers already run there


def _ray_call(fn: Callable, args: tuple, shared: Any, initializer: Callable | None) -> tuple[str, Any]:
    """A task in a Ray worker: the initializer once per worker process, then ``fn``; returns the node id too."""
    import ray

    name = None if initializer is None else f"{initializer.__module__}.{initializer.__qualname__}"
    if name is not None and name not in _RAY_READY:
        initializer()
        _RAY_READY.add(name)
    return ray.get_runtime_context().get_node_id(), fn(shared, *args)


def _ray():
    try:
        import ray
    except ImportError:
        raise ExecutorError(f"--executor ray needs Ray: pip install {RAY_PIN}") from None
    return ray


def _connect(ray, engine: Engine, jobs: int) -> bool:
    """Connect to the engine's cluster (or start a local one); True if this call started it."""
    import os

    if ray.is_initialized():
        return False
    env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "RAY_USAGE_STATS_ENABLED": "0"}
    env.update({k: os.environ[k] for k in ("MUJOCO_GL", "PYOPENGL_PLATFORM") if k in os.environ})  # rendering
    kwargs = dict(include_dashboard=False, log_to_driver=True, configure_logging=False,
                  runtime_env={"env_vars": env})
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if engine.address not in (None, "auto"):
        _probe(engine.address)
    try:
        if engine.address is None:
            ray.init(num_cpus=jobs, _node_ip_address="127.0.0.1", **kwargs)
        else:
            ray.init(address=engine.address, **kwargs)
    except ConnectionError as exc:
        raise ExecutorError(f"no Ray cluster answers at {engine.address} ({str(exc).splitlines()[0][:160]}); "
                            f"start one with `ray start --head` or leave out --ray-address") from None
    except RuntimeError as exc:
        text = str(exc)
        if "version" in text.lower():
            raise ExecutorError(f"the Ray cluster at {engine.address} runs another Ray or Python version than "
                                f"this one ({RAY_PIN}): {text.splitlines()[0][:200]}") from None
        raise
    return True


def _probe(address: str, timeout_s: float = 5.0) -> None:
    """Refuse at once an address where nothing listens (Ray itself retries for minutes)."""
    import socket

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ExecutorError(f"--ray-address must be auto or HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ExecutorError(f"no Ray cluster answers at {address} ({exc.strerror or type(exc).__name__}); start "
                            f"one with `ray start --head` or leave out --ray-address") from None


def _raise_task_error(ray, exc: Exception, name: str, retries: int) -> None:
    """A failed Ray task as the error it raised: a NistbenchError as itself (one line), a worker that cannot
    import nistbench or a task lost more often than its retries as an ExecutorError."""
    import re

    cause = getattr(exc, "cause", None)
    missing = re.search(r"No module named '([\w.]+)'", str(exc))
    if missing or isinstance(cause, ModuleNotFoundError):
        module = missing.group(1) if missing else getattr(cause, "name", "nistbench")
        raise ExecutorError(f"a Ray worker cannot import {module} (task {name}): install nistbench and its pins "
                            f"on every node of the cluster") from None
    if not isinstance(exc, ray.exceptions.RayTaskError):
        raise ExecutorError(f"Ray lost task {name} ({type(exc).__name__}) and its {retries} retries: a worker "
                            f"or node kept dying") from None
    if isinstance(cause, NistbenchError):
        raise cause from None
    if cause is not None:
        raise cause
    raise exc


def _run_ray(tasks: list[Task], *, jobs: int, shared: Shared | None, initializer: Callable | None,
             engine: Engine) -> Iterator[tuple[str, Any]]:
    ray = _ray()
    started = _connect(ray, engine, jobs)
    remote = ray.remote(num_cpus=1, max_retries=engine.max_retries)(_ray_call)
    pending: dict = {}
    try:
        ref = ray.put(None if shared is None else shared.value)
        done: set[str] = set()
        waiting = list(tasks)

        def submit_ready() -> None:
            nonlocal waiting
            for t in [t for t in waiting if set(t.after) <= done]:
                pending[remote.remote(t.fn, t.args, ref, initializer)] = t.name
            waiting = [t for t in waiting if not set(t.after) <= done]

        submit_ready()
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for r in ready:
                name = pending.pop(r)
                try:
                    node, result = ray.get(r)
                except ray.exceptions.RayError as exc:
                    _raise_task_error(ray, exc, name, engine.max_retries)
                engine.nodes[name] = node
                done.add(name)
                yield name, result
            submit_ready()
    finally:
        for r in list(pending):  # a failure or Ctrl-C: stop what is still running
            ray.cancel(r, force=True)
        if started:
            ray.shutdown()
