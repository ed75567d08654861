"""The closed loop as ``nistbench online`` starts it (:func:`run`): the configuration from the options
(``config.online_config``), the results folder (``--out`` or ``--publish``), the engine, the experiment and, with
``replay``, the models' replay, all under the folder's lock. Also the re-rendering of a results folder of either
kind, a benchmark's or a closed loop's (``nistbench report``: :func:`rerender`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from nistbench.online.config import OnlineConfig


@dataclass(frozen=True)
class OnlineRun:
    config: OnlineConfig
    path: Path  # the results folder
    result: object  # experiment.OnlineResult: the trials, how many ran, seconds
    scores: object = None  # with replay: each model's scores on the Oracle's trials and on its own (a DataFrame)


def run(dataset: str | Path, *, out: str | Path | None = None, publish: bool = False, jobs: int = 1,
        rerun: bool = False, replay: bool = False, executor: str = "local", ray_address: str | None = None,
        progress: bool = False, **options) -> OnlineRun:
    """Run (or resume) the closed-loop experiment of ``config.online_config(dataset, **options)`` into ``out``
    (default ``config.results_folder``) on the ``executor``; with ``replay``, then score each model on the
    Oracle's trials and on its own (``replay.replay``; the Oracle must be among the methods)."""
    from nistbench.bench.config import check_publish
    from nistbench.executors import Engine
    from nistbench.lock import folder_lock
    from nistbench.online.config import check_replay, online_config, results_folder
    from nistbench.online.experiment import run_online

    check_publish(out, publish)
    config = online_config(dataset, **options)
    path = Path(out) if out is not None else results_folder(config, publish=publish)
    if replay:
        check_replay(config)
    scores = None
    with folder_lock(path):  # the experiment and its replay
        result = run_online(config, path, jobs=jobs, rerun=rerun, progress=progress,
                            engine=Engine(executor, ray_address))
        if replay:
            from nistbench.online.replay import replay as replay_trials

            scores, _ = replay_trials(path, progress=progress)
    return OnlineRun(config, path, result, scores)


def rerender(folder: str | Path) -> str:
    """Re-write a results folder's tables and plots from what it stores: a closed loop's from its trials, a
    benchmark's from its cells (by its ``config.json``'s format; a folder that is neither is the benchmark's to
    name what is wrong). Returns which it was: ``"online"`` or ``"eval"``."""
    import json

    from nistbench.bench import report as bench_report
    from nistbench.online import report as online_report
    from nistbench.online.plan import FORMAT as ONLINE_FORMAT

    folder = Path(folder)
    try:
        kind = json.loads((folder / "config.json").read_text(encoding="utf-8")).get("format")
    except (OSError, ValueError, AttributeError):
        kind = None  # the eval re-render names what is wrong with the folder
    if kind == ONLINE_FORMAT:
        online_report.rerender(folder)
        return "online"
    bench_report.rerender(folder)
    return "eval"
