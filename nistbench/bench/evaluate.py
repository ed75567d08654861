"""The benchmark harness: every method on every fold of a protocol (``nistbench eval``).

A *cell* is one (method, fold, training seed): fit on the fold's training and validation runs, predict each test
run, keep the per-frame estimates, the belief of the true state and of the estimate, and (for Pred and its
ablations) each predicate classifier's output (``nistbench.bench.cells``). **No test run reaches training or
tuning**: ``cells.fold_frames`` hands
``fit`` the training and validation runs only and refuses a fold whose roles overlap; every setting a method
chooses (Pred's observation model, State's and Filter's epoch) is chosen inside ``fit`` on those runs. Cells are
independent, so they run in parallel processes (``jobs``) and each is written to
``OUT/cells/<method>__fold<k>__seed<s>.json.gz`` as soon as it finishes; a rerun
skips the cells whose file holds the same configuration key, so an interrupted benchmark resumes and a
finished one is only re-scored. Scores (``nistbench.bench.report``) are computed from the cell files.

The configuration (dataset content, labels, splits, backbone, methods' parameters) is resolved once and
written to ``OUT/config.json`` with the split ids in ``OUT/splits.json``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench import __version__, cache
from nistbench.atomic import write_atomic
from nistbench.bench import plan
from nistbench.bench import splits as sp
from nistbench.bench.cells import constructor, init_worker, run_fold, save_table, stored_key
from nistbench.bench.config import EvalConfig
from nistbench.errors import EvalError
from nistbench.executors import Engine, Shared, Task, run_tasks

FORMAT = "nistbench-eval/1"


RESULTS = Path("results")  # a user's results, relative to the working directory (ignored by git)
PUBLISHED = Path("benchmarks") / "results"  # the published reference, written only on purpose (``publish``)


def results_root(dataset_name: str, *, publish: bool = False) -> Path:
    """The folder holding a dataset's results: ``results/<dataset>``, or the published
    ``benchmarks/results/<dataset>`` with ``publish``."""
    return (PUBLISHED if publish else RESULTS) / dataset_name


def default_out(config: EvalConfig, *, publish: bool = False) -> Path:
    """``<results root>/<protocol>[-train<n>]`` (see :func:`results_root`)."""
    suffix = f"-train{config.train_runs}" if config.train_runs is not None else ""
    return results_root(config.dataset_name, publish=publish) / f"{config.protocol}{suffix}"


def subsample_training(folds: list[dict], tasks: dict[str, str], per_task: int | None) -> list[dict]:
    """Each fold with its training runs cut to ``per_task`` runs of every task it trains on (validation and test
    runs as they are). The kept runs are the first of a fixed permutation per (fold, task), so a smaller size's
    runs are a subset of a larger one's. A task with fewer training runs than asked is refused."""
    if per_task is None:
        return folds
    out = []
    for fold in folds:
        by_task: dict[str, list[str]] = {}
        for r in sorted(fold["train"]):
            by_task.setdefault(tasks[r], []).append(r)
        kept = []
        for task, runs in sorted(by_task.items()):
            if len(runs) < per_task:
                raise EvalError(f"{sp.fold_name(fold)}: task {task} has {len(runs)} training run(s), fewer than "
                                f"the {per_task} per task asked for")
            seed = int.from_bytes(hashlib.sha256(f"{fold['fold']}|{task}".encode()).digest()[:8], "little")
            kept += [runs[i] for i in np.random.default_rng(seed).permutation(len(runs))[:per_task]]
        out.append({**fold, "train": sorted(kept)})
    return out


# --- preparing: the dataset, labels, splits and one frames table ------------------------------------------------

@dataclass
class Prepared:
    config: EvalConfig
    table: pd.DataFrame  # frames with ``label`` and image embeddings
    folds: list[dict]
    keys: dict[str, str]  # per method: hashes everything its cells' results depend on
    resolved: dict


def prepare(config: EvalConfig, *, progress: bool = False, jobs: int = 1, engine: Engine | None = None) -> Prepared:
    """Check the dataset, labels and splits, and build the frames table every cell reads."""
    from nistbench.dataset import Dataset
    from nistbench.estimation.backbone import load_backbone
    from nistbench.estimation.inputs import labelled_frames, with_inputs

    ds = Dataset.open(config.dataset)
    path = config.splits_path()
    if not path.exists():
        raise EvalError(f"no published {config.protocol} split for {ds.name} at {path}; write one with "
                        f"`nistbench splits {config.dataset}` or pass --splits")
    split = sp.read(path)
    if split["protocol"] != config.protocol:
        raise EvalError(f"{path} is a {split['protocol']} split, not {config.protocol}")
    sp.check_matches(split, ds.run_ids, path=path)
    run_tasks = dict(zip(ds.manifest["run_id"], ds.manifest["task"]))
    if config.protocol == "family":
        sp.check_groups(split, run_tasks, sp.task_families(ds), path=path)
    split["folds"] = subsample_training(split["folds"], run_tasks, config.train_runs)
    table = labelled_frames(ds, config.labels, annotator_root=Path(config.labels_root), progress=progress)
    # family: a state the training group hardly reaches (1 of nist-sim-v2's 60 peg runs falls) can have no
    # training frame in a fold, and that unseen state is part of what the protocol tests
    missing = _check_folds(table, split["folds"], allow_missing=config.train_runs is not None
                           or config.protocol == "family")
    backbone = load_backbone(config.backbone)
    _check_pretraining(backbone, config, split["folds"], run_tasks)
    table = with_inputs(table, ds, methods=config.methods, backbone=config.backbone, views=config.views,
                        progress=progress, jobs=jobs, engine=engine)
    resolved = {"format": FORMAT, "nistbench": __version__, **asdict(config), "methods": list(config.methods),
                "dataset_name": ds.name, "splits_file": str(path), "backbone_fingerprint": backbone.fingerprint,
                "runs": {r: c for r, c in zip(ds.manifest["run_id"], ds.manifest["content_key"])},
                "labels_digest": cache.key(table[["run_id", "frame", "label"]].astype(str)),
                "parameters": {m: _parameters(m, config) for m in config.methods},
                "missing_training_states": missing}
    base = {k: v for k, v in resolved.items() if k not in ("methods", "nistbench", "parameters", "params", "dataset",
                                                          "labels_root", "splits", "splits_file", "seed", "seeds")}
    # a changed harness or estimator recomputes that estimator's cells, whatever else the run holds
    keys = {m: cache.key({**base, "code": _code_digest([m]), "method": m, "parameters": resolved["parameters"][m]})
            for m in config.methods}
    return Prepared(config, table, split["folds"], keys, {**resolved, "keys": keys, "folds": split["folds"]})


def _check_pretraining(backbone, config: EvalConfig, folds: list[dict], run_tasks: dict[str, str]) -> None:
    """Under a protocol that holds tasks out (loto: a task; family: a group's tasks), no stage may see a held-out
    task's data, labelled or not: a backbone pretrained on images of a task some fold tests on is refused."""
    from nistbench.estimation.backbone import pretraining_tasks

    tested = {run_tasks[r] for f in folds if sp.held_out(f) for r in f["test"]}
    held = sorted(tested & set(pretraining_tasks(backbone)))
    if held:
        raise EvalError(f"backbone {config.backbone!r} was pretrained on images of {', '.join(held)}, which "
                        f"{config.protocol} holds out (no stage may see a held-out task's data); use --backbone "
                        f"imagenet-mobilenetv2 (the default) or a checkpoint pretrained without those tasks")


def _code_digest(methods) -> str:
    """The digest of the code a cell's result depends on: the harness and the methods' estimators (with
    everything they import: features, the frames table, the domain)."""
    from nistbench.estimation.registry import REGISTRY, resolve_method

    estimators = sorted({REGISTRY[resolve_method(m)].__module__ for m in methods})
    return cache.code_digest("nistbench.bench.cells", *estimators)


def _parameters(method: str, config: EvalConfig) -> dict:
    from nistbench.estimation.registry import create

    est = create(method, **constructor(method, config, config.seed))
    return {k: v for k, v in est.get_params().items() if k != "random_state"}  # the seed is the cell's


def _check_folds(table: pd.DataFrame, folds: list[dict], *, allow_missing: bool = False) -> dict[str, list[str]]:
    """Every state labelled anywhere in the dataset has training frames in every fold. ``allow_missing`` (a
    data-efficiency size, where few runs may miss a rare state, or the family protocol, where a state only the
    held-out group reaches is unseen: part of what each measures) returns the missing states per fold number
    instead of refusing, keyed by the fold's name (loto and family number their folds within each held-out
    task or group)."""
    by_run = table.groupby("run_id", observed=True)["label"].agg(lambda s: set(s))
    every = set().union(*by_run.values)
    found = {}
    for fold in folds:
        have = set().union(*(by_run[r] for r in fold["train"]))
        missing = sorted(every - have)
        if missing and allow_missing:
            found[sp.fold_name(fold)] = missing
        elif missing:
            raise EvalError(f"{sp.fold_name(fold)}: state(s) {', '.join(missing)} have no training frame; the "
                            f"learned methods cannot estimate them (record or label more runs, or change the split)")
    return found


def evaluate(config: EvalConfig, *, out: str | Path | None = None, jobs: int = 1, rerun: bool = False,
             progress: bool = False, log=None, engine: Engine | None = None) -> Path:
    """Run every missing cell of ``config`` into ``out`` (default ``results/<dataset>/<protocol>``),
    then write the tables and plots; returns ``out``. Finished cells are kept if a cell fails or on Ctrl-C.

    The unit of work is a fold: one process fits a fold's methods for every seed one after the other, so the
    parts that do not depend on the seed or the method (features, the predicate classifiers Pred and its
    ablations share) are computed once per fold (memoized by content in ``nistbench.estimation``); the unit
    of results and of resuming is the cell."""
    from nistbench.lock import folder_lock

    out = Path(out) if out is not None else default_out(config)
    with folder_lock(out):  # one command per results folder (efficiency and regression included)
        return _evaluate(config, out=out, jobs=jobs, rerun=rerun, progress=progress, log=log, engine=engine)


def _evaluate(config: EvalConfig, *, out: Path, jobs: int, rerun: bool, progress: bool, log,
              engine: Engine | None) -> Path:
    from nistbench.bench.report import write_report
    from nistbench.progress import track

    prep = prepare(config, progress=progress, jobs=jobs, engine=engine)
    cells_dir = out / "cells"
    write_atomic(out / "config.json", json.dumps({k: v for k, v in prep.resolved.items() if k != "folds"},
                                                 indent=1, default=str))
    write_atomic(out / "splits.json", json.dumps({"protocol": config.protocol, "folds": prep.folds}, indent=1))
    planned = plan.plan_cells(prep.folds, config.methods, config.seed_values, prep.keys)
    todo = plan.pending(planned, stored_key, cells_dir, rerun=rerun)
    if log and len(planned) > len(todo):
        log(f"{len(planned) - len(todo)} finished cell(s) kept (--rerun to redo them)")
    tasks = [Task(plan.fold_label(fold), run_fold,
                  (fold, [(c.seed, c.method, c.key) for c in cells], config, str(cells_dir)))
             for fold, cells in plan.by_fold(todo)]
    shared = Shared(prep.table, save=save_table, load=pd.read_parquet, suffix=".parquet")
    # a failed cell or Ctrl-C stops the workers: the cells already written stay
    work = run_tasks(tasks, jobs=jobs, shared=shared, initializer=init_worker, engine=engine)
    for _ in track(work, f"benchmark folds ({len(todo)} cells)", total=len(tasks), enabled=progress):
        pass
    write_report(out, prep.resolved, [c.path(cells_dir) for c in planned])
    return out
