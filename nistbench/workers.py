"""What the parallel commands share: a process pool that stops cleanly.

``process_pool`` is the one place that starts worker processes (``record --jobs``, ``eval --jobs``,
``online --jobs``): spawned, never forked (no GL contexts, recorder or torch threads copied into a child), and
on a failure or Ctrl-C the pending work is cancelled and the running workers are terminated, so finished
results (files each worker wrote) stay and the rest is redone by the next run.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager



@contextmanager
def process_pool(jobs: int, *, initializer: Callable | None = None, initargs: tuple = ()) -> Iterator[
        cf.ProcessPoolExecutor]:
    pool = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                  initializer=initializer, initargs=initargs)
    try:
        yield pool
    except BaseException:
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        raise
    pool.shutdown()


def ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is the parent's to handle (it stops the workers); a worker's own
    KeyboardInterrupt would only be noise."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
