"""Recording a dataset from ``nistbench record``'s options: which source records it (the MuJoCo simulation, or the
kinematic scripted stand-in), which options apply to which, the simulated dataset's definition with the options'
changes (under its own name when they differ: ``simds.variant``), the engine, the folder's owner check and its
lock. :func:`record` is the one call; it returns what the command prints.

Light at import: the simulator, the dataset and the engine are imported when :func:`record` runs, so the command
line can read :data:`SOURCES` at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

SOURCES = ("sim", "scripted")  # the MuJoCo simulation of the 8 tasks, the kinematic scripted stand-in
DEFAULT_SOURCE = "sim"
SCRIPTED_RUNS = 4  # runs of a scripted dataset unless asked


@dataclass(frozen=True)
class Recorded:
    """What a recording wrote: runs written and kept, the dataset's runs afterwards; for the simulation also the
    definition's tasks, outcomes per task (``simds.outcome_table``), ground-truth jumps and the time taken."""

    source: str
    written: int
    kept: int
    runs: int  # runs in the dataset folder afterwards
    tasks: tuple[str, ...] = ()
    outcomes: dict[str, dict[str, int]] = field(default_factory=dict)  # task -> {reason: count}
    truth_jumps: int = 0  # ground-truth transitions the domain does not allow
    wall_s: float = 0.0  # worker seconds spent simulating the runs written
    sim_s: float = 0.0  # simulated seconds of the runs written


def sim_only_options(*, definition=None, tasks=None, runs_per_task=None, image_px=None, image_rate=None,
                     signal_rate=None, quick: bool = False, jobs: int = 1, executor: str = "local") -> list[str]:
    """The options given (not at their defaults) that apply to the simulation only, by their flags."""
    sim_only = {"--definition": definition, "--tasks": tasks, "--runs-per-task": runs_per_task,
                "--image-px": image_px, "--image-rate": image_rate, "--signal-rate": signal_rate,
                "--quick": quick or None, "--jobs": jobs if jobs != 1 else None,
                "--executor": executor if executor != "local" else None}
    return [name for name, value in sim_only.items() if value is not None]


def sim_definition(definition: str | Path | None = None, *, tasks: str | None = None,
                   runs_per_task: int | None = None, image_px: int | None = None, image_rate: int | None = None,
                   signal_rate: int | None = None, quick: bool = False, seed: int | None = None):
    """The definition a simulated recording follows: the file's (default: the nist-sim-v1 settings), at the test
    scale with ``quick``, with the options' changes; named ``<definition>-custom`` when they change it."""
    import dataclasses

    from nistbench.sim import dataset as simds
    from nistbench.tasks import resolve_tasks

    d = simds.DatasetDefinition.load(definition) if definition else simds.DatasetDefinition()
    if quick:
        d = simds.quick(d)
    base = d
    sim_changes = {k: v for k, v in (("image_px", image_px), ("image_rate_hz", image_rate),
                                     ("signal_rate_hz", signal_rate)) if v is not None}
    if sim_changes:
        d = d.replace(sim=dataclasses.replace(d.sim, **sim_changes))
    changes = {k: v for k, v in (("runs_per_task", runs_per_task), ("seed", seed)) if v is not None}
    if tasks is not None:
        changes["tasks"] = tuple(resolve_tasks(tasks))
    return simds.variant(base, d.replace(**changes))


def record(out_dir: str | Path, *, source: str = DEFAULT_SOURCE, definition: str | Path | None = None,
           tasks: str | None = None, runs_per_task: int | None = None, image_px: int | None = None,
           image_rate: int | None = None, signal_rate: int | None = None, quick: bool = False, jobs: int = 1,
           runs: int = SCRIPTED_RUNS, seed: int | None = None, overwrite: bool = False, executor: str = "local",
           ray_address: str | None = None, progress: bool = False) -> Recorded:
    """Record runs into the dataset folder ``out_dir`` from ``source``: the simulation (``definition`` and the
    options changing it, ``jobs`` workers or the ``executor``) or ``runs`` scripted runs (run k with seed + k).
    Finished runs are kept unless ``overwrite``; the folder is locked for the whole recording and its manifest
    read first (a table nistbench did not write is refused before anything is recorded)."""
    from nistbench.dataset.manifest import check_manifest_owner
    from nistbench.errors import NistbenchError
    from nistbench.executors import Engine
    from nistbench.lock import folder_lock

    out_dir = Path(out_dir)
    if source not in SOURCES:
        raise NistbenchError(f"unknown source {source!r}; sources are {', '.join(SOURCES)}")
    check_manifest_owner(out_dir)  # before the lock creates the folder or anything is recorded
    with folder_lock(out_dir):  # the whole recording and the manifest (sim: record_dataset takes it too)
        engine = Engine(executor, ray_address)
        if source == "scripted":
            given = sim_only_options(definition=definition, tasks=tasks, runs_per_task=runs_per_task,
                                     image_px=image_px, image_rate=image_rate, signal_rate=signal_rate,
                                     quick=quick, jobs=jobs, executor=engine.kind)
            if given:
                raise NistbenchError(f"{', '.join(given)} apply to --source sim only")
            return _record_scripted(out_dir, runs=runs, seed=seed or 0, overwrite=overwrite, progress=progress)
        d = sim_definition(definition, tasks=tasks, runs_per_task=runs_per_task, image_px=image_px,
                           image_rate=image_rate, signal_rate=signal_rate, quick=quick, seed=seed)
        return _record_sim(out_dir, d, jobs=jobs, overwrite=overwrite, progress=progress, engine=engine)


def _record_scripted(out_dir: Path, *, runs: int, seed: int, overwrite: bool, progress: bool) -> Recorded:
    from nistbench.dataset import Dataset
    from nistbench.sim.scripted import record_dataset

    written, kept = record_dataset(out_dir, runs=runs, seed=seed, overwrite=overwrite, progress=progress)
    return Recorded("scripted", written, kept, len(Dataset.open(out_dir).run_ids))


def _record_sim(out_dir: Path, d, *, jobs: int, overwrite: bool, progress: bool, engine) -> Recorded:
    from nistbench.dataset import Dataset
    from nistbench.sim import dataset as simds

    summary = simds.record_dataset(out_dir, d, jobs=jobs, overwrite=overwrite, progress=progress, engine=engine)
    return Recorded("sim", len(summary.written), len(summary.kept), len(Dataset.open(out_dir).run_ids),
                    tasks=tuple(d.tasks), outcomes=simds.outcome_table(summary.runs),
                    truth_jumps=sum(r["truth_jumps"] for r in summary.written),
                    wall_s=sum(r["wall_s"] for r in summary.written),
                    sim_s=sum(r["duration_s"] for r in summary.written))
