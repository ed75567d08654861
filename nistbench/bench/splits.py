"""The evaluation splits: runs are the unit, so the frames of one run never straddle train/validation/test.

* ``kfold``: 5 parts of the runs, stratified by task. Fold k tests on part k, validates on part k+1 and trains on
  the other three (0.6/0.2/0.2).
* ``loto`` (leave one task out): for each task, test on all its runs. The other tasks' runs go into 3
  stratified parts, and fold j validates on part j and trains on the other two (2/3, 1/3).
* ``family`` (leave one family group out): the tasks fall into groups by family (``FAMILY_GROUPS``: the round
  and rectangular pegs are ``peg``, the connectors ``connector``). For each group, test on all its runs; the
  other groups' runs go into 3 parts stratified by task, and fold j validates on part j and trains on the other
  two, as under ``loto``: train on the pegs and test on the connectors, and the reverse (2 groups x 3 folds).

A loto fold names its held-out task (``"task"``), a family fold its held-out group (``"group"``); both number
their folds 0-2 within what they hold out (``held_out``). scikit-learn's ``StratifiedKFold`` and
``LeaveOneGroupOut`` make the parts. The published splits are ``labels/splits/<dataset>/<protocol>.json``: run
ids per fold and role, with the seed that made them.

A task's family is the ``family`` its runs record (the recording's ``task`` metadata, ``TaskInfo.family``); a
run recorded without one (an imported bag) takes the family of the simulator's task of the same name
(``nistbench.tasks``), and a task that has neither has no family: ``family`` refuses such a dataset
(``task_families``).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from sklearn.model_selection import LeaveOneGroupOut, StratifiedKFold

from nistbench.atomic import write_atomic
from nistbench.errors import DatasetError

if TYPE_CHECKING:
    from nistbench.dataset import Dataset

PROTOCOLS = ("kfold", "loto", "family")
FORMAT = "nistbench-splits/1"
# The group of each task family under the ``family`` protocol: the one place a family's group is defined.
FAMILY_GROUPS = {"round-peg": "peg", "rect-peg": "peg", "connector": "connector"}
HELD_OUT = {"loto": "task", "family": "group"}  # the fold key that names what a protocol holds out
MIN_RUNS = {"kfold": 5, "loto": 3, "family": 3}  # runs of every task a protocol's stratified parts need


def held_out(fold: Mapping) -> tuple[str, str] | None:
    """What a fold holds out: ``("task", name)`` (loto), ``("group", name)`` (family), or None (kfold)."""
    for key in HELD_OUT.values():
        if key in fold:
            return key, str(fold[key])
    return None


def fold_name(fold: Mapping) -> str:
    """``fold <k>``, with what it holds out (``fold 2 (held-out group peg)``): how messages name a fold."""
    held = held_out(fold)
    return f"fold {fold['fold']}" + (f" (held-out {held[0]} {held[1]})" if held else "")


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


def _leave_group_out(run_ids: Sequence[str], tasks: Sequence[str], groups: Sequence[str], key: str, *,
                     n_folds: int, seed: int) -> list[dict]:
    """For each group: test on all its runs; the other runs in ``n_folds`` parts stratified by task, fold j
    validating on part j and training on the rest. Each fold names its group under ``key``."""
    ids, t, g = (np.asarray(x, dtype=object) for x in (run_ids, tasks, groups))
    folds = []
    for rest, held in LeaveOneGroupOut().split(ids, t, groups=g):
        parts = _parts(ids[rest], t[rest], n_folds, seed)
        for j in range(n_folds):
            train = sorted(r for i, p in enumerate(parts) if i != j for r in p)
            folds.append({key: str(g[held][0]), "fold": j, "train": train, "val": parts[j],
                          "test": sorted(ids[held].tolist())})
    return sorted(folds, key=lambda f: (f[key], f["fold"]))


def loto(run_ids: Sequence[str], tasks: Sequence[str], *, n_folds: int = 3, seed: int = 0) -> list[dict]:
    return _leave_group_out(run_ids, tasks, tasks, "task", n_folds=n_folds, seed=seed)


def family(run_ids: Sequence[str], tasks: Sequence[str], groups: Sequence[str], *, n_folds: int = 3,
           seed: int = 0) -> list[dict]:
    """Leave one family group out: ``groups`` holds each run's group (``task_groups``)."""
    return _leave_group_out(run_ids, tasks, groups, "group", n_folds=n_folds, seed=seed)


def task_families(dataset: Dataset) -> dict[str, str | None]:
    """Each task of a dataset -> its family: the ``family`` its runs record (``TaskInfo``, read from each
    recording's summary), else, for runs recorded without one, that of the simulator's task of the same name
    (``nistbench.tasks.TASKS``), else None. A task whose runs record two families is refused."""
    from nistbench.recording.summary import summarize
    from nistbench.tasks import TASKS

    found: dict[str, set] = {}
    for task, rel in zip(dataset.manifest["task"], dataset.manifest["path"]):
        info = summarize(dataset.root / rel).task
        spec = TASKS.get(task)
        found.setdefault(task, set()).add(info.family if info is not None else spec.family if spec else None)
    mixed = sorted(t for t, fams in found.items() if len(fams - {None}) > 1)
    if mixed:
        raise DatasetError(f"the runs of task {mixed[0]} record different families "
                           f"({', '.join(sorted(found[mixed[0]] - {None}))})", path=dataset.root)
    return {t: next(iter(sorted(fams - {None})), None) for t, fams in sorted(found.items())}


def task_groups(families: Mapping[str, str | None]) -> dict[str, str]:
    """Each task -> its family's group (``FAMILY_GROUPS``). A task without a known family, or whose family has
    no group, is refused."""
    unknown = sorted(t for t, f in families.items() if f not in FAMILY_GROUPS)
    if unknown:
        names = ", ".join(f"{t} ({families[t]})" if families[t] else t for t in unknown[:5]) + \
            (f" and {len(unknown) - 5} more" if len(unknown) > 5 else "")
        known = "; ".join(f"{', '.join(f for f, x in FAMILY_GROUPS.items() if x == g)} -> {g}"
                          for g in dict.fromkeys(FAMILY_GROUPS.values()))
        raise DatasetError(f"family needs a known family for every task; {names} "
                           f"{'has' if len(unknown) == 1 else 'have'} none (known: {known}; a task's family is the "
                           f"one its runs record, else that of the simulator's task of its name)")
    return {t: FAMILY_GROUPS[f] for t, f in families.items()}


def make(protocol: str, run_ids: Sequence[str], tasks: Sequence[str], *, seed: int = 0,
         families: Mapping[str, str | None] | None = None) -> list[dict]:
    """The folds of ``protocol``; the runs are sorted by id first, so the order they come in does not matter.
    ``family`` needs ``families`` (task -> family, ``task_families``) and runs of at least 2 groups."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    if len(set(run_ids)) != len(run_ids) or len(run_ids) != len(tasks):
        raise ValueError("run ids must be unique, with one task each")
    counts = Counter(tasks)
    need = MIN_RUNS[protocol]
    short = sorted(t for t, n in counts.items() if n < need)
    if short:
        raise DatasetError(f"{protocol} needs at least {need} runs of every task; {', '.join(short)} "
                           f"{'has' if len(short) == 1 else 'have'} fewer")
    if protocol == "loto" and len(counts) < 2:
        raise DatasetError("loto needs runs of at least 2 tasks")
    pairs = sorted(zip(run_ids, tasks))
    ids, tasks_sorted = [r for r, _ in pairs], [t for _, t in pairs]
    if protocol == "family":
        group = task_groups({t: (families or {}).get(t) for t in sorted(counts)})
        if len(set(group.values())) < 2:
            every = ", ".join(dict.fromkeys(FAMILY_GROUPS.values()))
            raise DatasetError(f"family needs runs of at least 2 groups ({every}); every task here is in group "
                               f"{next(iter(group.values()))}")
        return family(ids, tasks_sorted, [group[t] for t in tasks_sorted], seed=seed)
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


def check_groups(splits: dict, run_tasks: Mapping[str, str], families: Mapping[str, str | None], *,
                 path: str | Path | None = None) -> None:
    """Refuse a family split whose folds do not test exactly the runs of their group, by the dataset's task
    families (``task_families``; a task without a known family is refused by ``task_groups``)."""
    group = task_groups({t: families.get(t) for t in sorted(set(run_tasks.values()))})
    for fold in splits["folds"]:
        want = {r for r, t in run_tasks.items() if group[t] == fold.get("group")}
        if set(fold["test"]) != want:
            other = sorted(set(fold["test"]) - want)
            raise DatasetError(f"{fold_name(fold)} of the family split does not test the runs of its group by the "
                               f"dataset's task families ({len(want - set(fold['test']))} missing, {len(other)} of "
                               f"another group{': ' + ', '.join(other[:3]) if other else ''})", path=path)
