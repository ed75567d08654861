"""The benchmark's plan: which cells a configuration asks for, each with its key, and which of them are still
to be computed. Pure: it reads no frames and fits nothing (``pending`` reads only the stored cells' keys).

A cell's key is the method's configuration key (``evaluate.prepare``: the dataset's content, labels, splits,
backbone, the method's parameters and the digest of the code behind the cell) with the fold's run ids and the
training seed. The unit of work is a fold: its pending cells, in seed order, computed by one worker
(``cells.run_fold``) so the parts the methods share are fitted once.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from nistbench import cache
from nistbench.bench.cells import cell_name, fold_label


@dataclass(frozen=True)
class PlannedCell:
    method: str
    fold: dict
    seed: int
    key: str

    @property
    def name(self) -> str:
        return cell_name(self.method, self.fold, self.seed)

    def path(self, cells_dir: Path) -> Path:
        return Path(cells_dir) / f"{self.name}.json.gz"


def cell_key(method_key: str, fold: dict, seed: int) -> str:
    """The key of one cell: its method's configuration key, the fold's run ids and the training seed."""
    return cache.key(method_key, fold, seed)


def plan_cells(folds: Sequence[dict], methods: Sequence[str], seeds: Sequence[int],
               method_keys: dict[str, str]) -> list[PlannedCell]:
    """Every cell of the configuration, fold by fold, then seed by seed, then method by method."""
    return [PlannedCell(m, fold, seed, cell_key(method_keys[m], fold, seed))
            for fold in folds for seed in seeds for m in methods]


def pending(cells: Sequence[PlannedCell], stored_key: Callable[[Path], str | None], cells_dir: Path, *,
            rerun: bool = False) -> list[PlannedCell]:
    """The cells to compute: all with ``rerun``, else those whose file is missing or holds another key."""
    return [c for c in cells if rerun or stored_key(c.path(cells_dir)) != c.key]


def by_fold(cells: Sequence[PlannedCell]) -> list[tuple[dict, list[PlannedCell]]]:
    """The cells grouped into units of work, one per fold, in plan order."""
    groups: dict[str, tuple[dict, list[PlannedCell]]] = {}
    for c in cells:
        groups.setdefault(fold_label(c.fold), (c.fold, []))[1].append(c)
    return list(groups.values())
