"""The benchmark as its commands start it from their options: a dataset's split files (``nistbench splits``:
:func:`write_splits`), a benchmark (``nistbench eval``: :func:`run_eval`) and the data-efficiency curves
(``nistbench efficiency``: :func:`run_efficiency`). Each settles the defaults (the methods, the results folder,
``--out`` or ``--publish``), builds the engine the work runs on, and runs."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from nistbench.bench.config import EvalConfig, check_publish
from nistbench.estimation.defaults import BENCHMARK_BACKBONE

SPLITS_ROOT = Path("labels") / "splits"  # the published split files: labels/splits/<dataset>/<protocol>.json


def default_splits_folder(dataset_name: str) -> Path:
    return SPLITS_ROOT / dataset_name


def write_splits(dataset: str | Path, *, out: str | Path | None = None, seed: int = 0, overwrite: bool = False,
                 say: Callable[[str], None] = print) -> dict[str, list[dict]]:
    """Write the kfold, leave-one-task-out and family splits of the dataset folder ``dataset`` into ``out``
    (default ``labels/splits/<dataset>``); returns protocol -> folds written. Every dataset needs kfold (too
    few runs stop here); a protocol the dataset does not allow (loto: one task; family: one group of tasks,
    by the families its runs record) is said in one line and not written, and with ``overwrite`` an earlier
    split of it is removed. Existing split files are refused unless ``overwrite``; all are built before any is
    written."""
    from nistbench.bench import splits as sp
    from nistbench.dataset import Dataset
    from nistbench.errors import DatasetError, NistbenchError

    ds = Dataset.open(dataset)
    target = Path(out) if out is not None else default_splits_folder(ds.name)
    existing = [target / f"{p}.json" for p in sp.PROTOCOLS if (target / f"{p}.json").exists()]
    if existing and not overwrite:
        raise NistbenchError(f"{existing[0]} exists (published splits are not replaced silently); pass "
                             f"--overwrite to replace it")
    m = ds.manifest
    ids, tasks = m["run_id"].tolist(), m["task"].tolist()
    made = {"kfold": sp.make("kfold", ids, tasks, seed=seed)}  # every dataset needs it: too few runs stop here
    for protocol in ("loto", "family"):  # one task has no loto, one group no family split: said, not needed
        try:
            families = sp.task_families(ds) if protocol == "family" else None
            made[protocol] = sp.make(protocol, ids, tasks, seed=seed, families=families)
        except DatasetError as exc:
            say(f"no {protocol} split: {exc.message}")
    for protocol, folds in made.items():  # all are built before any is written
        path = sp.write(target / f"{protocol}.json", ds.name, protocol, folds, seed=seed)
        say(f"wrote {path} ({len(folds)} folds)")
    for path in existing:  # --overwrite: a protocol this dataset no longer allows keeps no split of other runs
        if path.stem not in made:
            path.unlink()
            say(f"removed {path} (no {path.stem} split of this dataset)")
    return made


@dataclass(frozen=True)
class Evaluated:
    config: EvalConfig
    path: Path  # the results folder written


def run_eval(dataset: str | Path, protocol: str, *, methods: Sequence[str] = (), labels: str = "truth",
             labels_root: str | Path = "labels", splits: str | Path | None = None,
             backbone: str = BENCHMARK_BACKBONE, seeds: int = 3, out: str | Path | None = None,
             publish: bool = False, jobs: int = 1, rerun: bool = False, executor: str = "local",
             ray_address: str | None = None, progress: bool = False, log=None) -> Evaluated:
    """Train and score ``methods`` (default: ``BENCHMARK_METHODS``) on every fold of ``protocol`` and seed into
    ``out`` (default ``results/<dataset>/<protocol>``, or the published folder with ``publish``), on the
    ``executor`` (``local`` or ``ray``, at ``ray_address``); the folder is locked throughout."""
    from nistbench.bench.evaluate import default_out, evaluate
    from nistbench.executors import Engine
    from nistbench.lock import folder_lock

    check_publish(out, publish)
    config = EvalConfig(dataset=str(dataset), protocol=protocol, methods=tuple(methods), labels=labels,
                        labels_root=str(labels_root), splits=str(splits) if splits else None, backbone=backbone,
                        seeds=seeds)
    target = Path(out) if out is not None else default_out(config, publish=publish)
    engine = Engine(executor, ray_address)
    with folder_lock(target):
        path = evaluate(config, out=target, jobs=jobs, rerun=rerun, progress=progress, log=log, engine=engine)
    return Evaluated(config, path)


def run_efficiency(dataset: str | Path, protocol: str, sizes: str, *, methods: Sequence[str] = (),
                   labels: str = "truth", labels_root: str | Path = "labels", backbone: str = BENCHMARK_BACKBONE,
                   seeds: int = 3, results: str | Path | None = None, publish: bool = False, jobs: int = 1,
                   executor: str = "local", ray_address: str | None = None, progress: bool = False,
                   log=None) -> Path:
    """The data-efficiency curves of ``methods`` (default: ``efficiency.CURVE_METHODS``) at ``sizes`` training
    runs per task (``1,2,4,all``), in the results folder ``results`` of the dataset (default
    ``results/<dataset>``, or the published one with ``publish``); returns the curves' folder."""
    from nistbench.bench.efficiency import CURVE_METHODS, efficiency, parse_sizes
    from nistbench.bench.evaluate import results_root
    from nistbench.executors import Engine

    check_publish(results, publish, flag="--results")
    config = EvalConfig(dataset=str(dataset), protocol=protocol, methods=tuple(methods) or CURVE_METHODS,
                        labels=labels, labels_root=str(labels_root), backbone=backbone, seeds=seeds)
    results = Path(results) if results is not None else results_root(config.dataset_name, publish=publish)
    return efficiency(config, parse_sizes(sizes), results=results, jobs=jobs, progress=progress, log=log,
                      engine=Engine(executor, ray_address))
