"""One eval cell: a method fitted on a fold's training runs with one seed and scored on its test runs, and its
file (gzipped JSON named ``<method>__fold<k>[-<held-out task or group>]__seed<s>``).

A cell holds its ``key`` (``plan.cell_key``: everything its result depends on, including the digest of this
module's code and the method's), so a rerun keeps a finished cell whose key is unchanged and redoes the rest. The
unit of work is a fold (``run_fold``): one process fits the fold's cells one after the other, so the parts the
methods share (features, predicate classifiers) are computed once (``nistbench.cache.Memo``). The harness
(``plan`` and ``evaluate``) plans and schedules cells; the report reads them.
"""

from __future__ import annotations

import gzip
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from nistbench.atomic import write_atomic
from nistbench.errors import EvalError

if TYPE_CHECKING:
    from nistbench.bench.config import EvalConfig


def fold_label(fold: dict) -> str:
    """A fold's name: ``fold<k>``, with the held-out task under leave-one-task-out or the held-out group under
    ``family`` (whose folds are numbered within what they hold out)."""
    held = fold.get("task", fold.get("group"))
    return f"fold{fold['fold']:02d}" + (f"-{held}" if held is not None else "")


def cell_name(method: str, fold: dict, seed: int) -> str:
    return f"{method}__{fold_label(fold)}__seed{seed}"


def write_cell(path: Path, cell: dict) -> Path:
    """A cell file: gzipped JSON (per-frame estimates are most of a benchmark's bytes)."""
    return write_atomic(path, gzip.compress(json.dumps(cell, separators=(",", ":")).encode(), mtime=0))


def read_cell(path: Path) -> dict:
    with gzip.open(path, "rt") as f:
        return json.load(f)


def stored_key(path: Path) -> str | None:
    """The key a cell file was written under; None if it is missing or unreadable."""
    try:
        return read_cell(path)["key"]
    except (OSError, ValueError, KeyError, EOFError):
        return None


def constructor(method: str, config: EvalConfig, seed: int) -> dict:
    params = {"target": "label", **config.params.get(method, {}), "random_state": seed}
    if method != "Manual":
        params["backbone"] = config.backbone
    return params


def init_worker() -> None:
    """A worker process computes one fold at a time on one core: the workers are the parallelism."""
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(1)  # numpy's BLAS too (scikit-learn's logistic regressions)


def save_table(table: pd.DataFrame, path: Path) -> None:
    """The frames table as it travels to worker processes (``executors.Shared``)."""
    table.to_parquet(path)


def fold_frames(table: pd.DataFrame, fold: dict) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """(train, val, test) frames of a fold: the guard between test runs and training. A fold that gives a test
    run another role too is refused, so the frames handed to ``fit`` hold no test run."""
    test_ids = set(fold["test"])
    overlap = sorted(test_ids & (set(fold["train"]) | set(fold["val"])))
    if overlap:
        raise EvalError(f"fold {fold['fold']}: test run(s) {', '.join(overlap[:5])} are also training or "
                        f"validation runs")
    train, val = table[table.run_id.isin(fold["train"])], table[table.run_id.isin(fold["val"])]
    return train, val, table[table.run_id.isin(fold["test"])]


def run_cell(table: pd.DataFrame, method: str, fold: dict, config: EvalConfig, seed: int | None = None, *,
             frames: tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame] | None = None) -> dict:
    """Fit ``method`` (``random_state`` = ``seed``, default ``config.seed``) on the fold's training/validation
    runs and estimate its test runs: per run, the true and estimated state indices, the log belief of the true
    state and the belief of the estimate (``conf``), the frame times, and for methods with predicate
    classifiers their binary outputs (``predicates``, 1 where the logit is positive). ``frames``: the fold's
    ``fold_frames(table, fold)``, when the caller has them (estimators read their frames, never change them)."""
    from nistbench.domain import load_domain
    from nistbench.estimation.registry import create

    seed = config.seed if seed is None else seed
    est = create(method, **constructor(method, config, seed))
    domain = load_domain(est.domain)  # the states the beliefs are over
    train, val, test = fold_frames(table, fold) if frames is None else frames
    t0 = time.perf_counter()
    est.fit(train, val)
    fit_s = time.perf_counter() - t0
    runs, t0 = {}, time.perf_counter()
    for run_id, run in test.groupby("run_id", observed=True):
        run = run.sort_values("frame")
        beliefs = est.predict_proba(run)
        y = np.array([domain.state_index(s) for s in run["label"]])
        runs[str(run_id)] = {"true": y.tolist(), "pred": np.argmax(beliefs, axis=1).tolist(),
                             "log_p_true": np.round(np.log(np.maximum(beliefs[np.arange(len(y)), y], 1e-300)),
                                                    6).tolist(),
                             "conf": np.round(beliefs.max(axis=1), 5).tolist(),
                             "t_s": np.round(run["t_s"].to_numpy(float), 4).tolist(),
                             "task": str(run["task"].iloc[0])}
        if hasattr(est, "predicate_logits"):
            runs[str(run_id)]["predicates"] = (est.predicate_logits(run) > 0).astype(int).T.tolist()  # (P, T)
    cell = {"method": method, "fold": fold["fold"], "task": fold.get("task"), "seed": seed,
            "fit_s": round(fit_s, 3), "predict_s": round(time.perf_counter() - t0, 3), "runs": runs}
    if "group" in fold:  # the held-out group under ``family``
        cell["group"] = fold["group"]
    if hasattr(est, "predicate_logits"):
        cell["predicate_names"] = est.predicate_names_
    for attr in ("transform_", "outlier_", "temperature_", "best_epoch_"):  # what the method chose on validation runs
        if hasattr(est, attr):
            cell[attr.rstrip("_")] = getattr(est, attr)
    return cell


def run_fold(table: pd.DataFrame, fold: dict, cells: list[tuple[int, str, str]], config: EvalConfig,
             cells_dir: str) -> int:
    """A fold's cells ((seed, method, key) in seed order), one after the other, on one split of its frames;
    each is written as soon as it is done, so a failure later in the fold keeps the cells before it."""
    frames = fold_frames(table, fold)
    for seed, m, key in cells:
        write_cell(Path(cells_dir) / f"{cell_name(m, fold, seed)}.json.gz",
                   {"key": key, **run_cell(table, m, fold, config, seed, frames=frames)})
    return len(cells)
