"""The evaluation splits: runs are the unit, so the frames of one run never straddle train/validation/test.

* ``kfold``: 5 parts of the runs, stratified by task. Fold k tests on part k, validates on part k+1 and trains on
  the other three (0.6/0.2/0.2).
* ``loto`` (leave one task out): for each task, test on all its runs. The other tasks' runs go into 3
  stratified parts, and fold j validates on part j and trains on the other two (2/3, 1/3).

scikit-learn's ``StratifiedKFold`` and ``LeaveOneGroupOut`` make the parts. The published splits are
``labels/splits/<dataset>/{kfold,loto}.json``: run ids per fold and role, with the seed that made them.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from sklearn.model_selection import LeaveOneGroupOut, StratifiedKFold

from nistbench.atomic import write_atomic
from nistbench.errors import DatasetError

PROTOCOLS = ("kfold", "loto")
FORMAT = "nistbench-splits/1"


def _parts(run_ids: np.ndarray, tasks: np.ndarray, n: int, seed: int) -> list[list[str]]:
    """n disjoint parts of the runs, each with about the same share of every task."""
    splitter = StratifiedKFold(n_splits=n, shuffle=True, random_state=seed)
    return [sorted(run_ids[test].tolist()) for _, test in splitter.split(run_ids, tasks)]


def kfold(run_ids: Sequence[str], tasks: Sequence[str], *, n_folds: int = 5, seed: int = 0) -> list[dict]:
    ids, t = np.asarray(run_ids, dtype=object), np.asarray(tasks, dtype=object)
    parts = _parts(ids, t, n_folds, seed)
    folds = []
    for k in range(n_folds):
        val = (k + 1) % n_folds
        train = sorted(r for j, p in enumerate(parts) if j not in (k, val) for r in p)
        folds.append({"fold": k, "train": train, "val": parts[val], "test": parts[k]})
    return folds


def loto(run_ids: Sequence[str], tasks: Sequence[str], *, n_folds: int = 3, seed: int = 0) -> list[dict]:
    ids, t = np.asarray(run_ids, dtype=object), np.asarray(tasks, dtype=object)
    folds = []
    for rest, held in LeaveOneGroupOut().split(ids, t, groups=t):
        parts = _parts(ids[rest], t[rest], n_folds, seed)
        for j in range(n_folds):
            train = sorted(r for i, p in enumerate(parts) if i != j for r in p)
            folds.append({"task": str(t[held][0]), "fold": j, "train": train, "val": parts[j],
                          "test": sorted(ids[held].tolist())})
    return sorted(folds, key=lambda f: (f["task"], f["fold"]))


def make(protocol: str, run_ids: Sequence[str], tasks: Sequence[str], *, seed: int = 0) -> list[dict]:
    """The folds of ``protocol``; the runs are sorted by id first, so the order they come in does not matter."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    if len(set(run_ids)) != len(run_ids) or len(run_ids) != len(tasks):
        raise ValueError("run ids must be unique, with one task each")
    counts = Counter(tasks)
    need = 5 if protocol == "kfold" else 3
    short = sorted(t for t, n in counts.items() if n < need)
    if short:
        raise DatasetError(f"{protocol} needs at least {need} runs of every task; {', '.join(short)} "
                           f"{'has' if len(short) == 1 else 'have'} fewer")
    if protocol == "loto" and len(counts) < 2:
        raise DatasetError("loto needs runs of at least 2 tasks")
    pairs = sorted(zip(run_ids, tasks))
    ids, tasks_sorted = [r for r, _ in pairs], [t for _, t in pairs]
    return (kfold if protocol == "kfold" else loto)(ids, tasks_sorted, seed=seed)


def write(path: str | Path, dataset: str, protocol: str, folds: list[dict], *, seed: int) -> Path:
    return write_atomic(path, json.dumps({"format": FORMAT, "dataset": dataset, "protocol": protocol,
                                          "seed": seed, "folds": folds}, indent=1) + "\n")


def read(path: str | Path) -> dict:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError("split file not found", path=path) from None
    except json.JSONDecodeError as exc:
        raise DatasetError(f"not valid JSON (line {exc.lineno})", path=path) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("protocol") not in PROTOCOLS:
        raise DatasetError(f"not a split file (format {FORMAT!r}, protocol one of {PROTOCOLS})", path=path)
    folds = data.get("folds")
    if not isinstance(folds, list) or not folds:
        raise DatasetError("a split file needs a non-empty list of folds", path=path)
    everything = None
    for i, fold in enumerate(folds):
        roles = [set(fold.get(r, ())) for r in ("train", "val", "test")]
        if any(a & b for j, a in enumerate(roles) for b in roles[j + 1:]):
            raise DatasetError(f"fold {i} puts a run in two roles (train/val/test must be disjoint)", path=path)
        union = set().union(*roles)
        everything = union if everything is None else everything
        if union != everything:
            raise DatasetError(f"fold {i} does not cover the same runs as fold 0", path=path)
    return data


def check_matches(splits: dict, run_ids: Sequence[str], *, path: str | Path | None = None) -> None:
    """Refuse a dataset whose runs are not the split's runs, naming the missing and the extra ids."""
    in_split = {r for f in splits["folds"] for role in ("train", "val", "test") for r in f[role]}
    have = set(run_ids)
    missing, extra = sorted(in_split - have), sorted(have - in_split)
    if missing or extra:
        def show(ids):
            return ", ".join(ids[:5]) + (f" and {len(ids) - 5} more" if len(ids) > 5 else "")

        parts = ([f"{len(missing)} run(s) of the split are missing ({show(missing)})"] if missing else []) + \
                ([f"{len(extra)} run(s) are not in the split ({show(extra)})"] if extra else [])
        raise DatasetError(f"the dataset does not match the published {splits['protocol']} split: "
                           f"{'; '.join(parts)}", path=path)
