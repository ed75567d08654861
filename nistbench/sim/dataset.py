"""A simulated dataset from its definition: which tasks, how many runs, which seeds, at which rates and sizes.

The definition is a small YAML file (``benchmarks/datasets/nist-sim-v1.yaml`` is the published one). Recording
writes the resolved definition (every setting, defaults included) to ``DATASET/definition.yaml`` and refuses a
folder whose runs came from different settings. Run ``k`` of task ``t`` is ``<t>-<k:03d>`` with seed
``seed + 1000 * index(t) + k`` (index in the fixed order of ``nistbench.tasks.TASKS``), so a subset of tasks
or more runs per task gives the same runs, and folders of one definition can be extended or merged.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from nistbench.atomic import write_atomic
from nistbench.errors import SimError
from nistbench.executors import Engine, Task, run_tasks
from nistbench.sim.appearance import AppearanceConfig
from nistbench.sim.config import ArmConfig, GraspConfig, LatchConfig, SceneConfig, SimConfig
from nistbench.sim.sensors import SensorsConfig
from nistbench.tasks import TASKS, resolve_tasks
from nistbench.workers import ignore_sigint

DEFINITION_FILE = "definition.yaml"
# nistbench.sim.run.failure_reason's reasons, with the outcome table's column names
FAILURE_REASONS = {"search time-out": "time-out", "fell off the mount": "fell", "dropped from the gripper": "dropped",
                   "stuck in the hole": "stuck", "false alignment": "false align", "not inserted": "other"}
SEED_STRIDE = 1000  # runs per task before seeds of two tasks would overlap


@dataclass(frozen=True)
class DatasetDefinition:
    name: str = "nist-sim-v1"
    tasks: tuple[str, ...] = tuple(TASKS)
    runs_per_task: int = 15
    seed: int = 0
    sim: SimConfig = field(default_factory=SimConfig)
    description: str = "NIST ATB1 insertions by the open-loop policy, simulated with the nist-sim-v1 settings."

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", tuple(resolve_tasks(list(self.tasks))))
        if not 1 <= self.runs_per_task <= SEED_STRIDE:
            raise SimError(f"runs per task must be 1..{SEED_STRIDE}, got {self.runs_per_task}")

    def runs(self) -> list[tuple[str, str, int]]:
        """(run id, task, seed) of every run, task by task."""
        order = list(TASKS)
        return [(f"{t}-{k:03d}", t, self.seed + SEED_STRIDE * order.index(t) + k)
                for t in self.tasks for k in range(self.runs_per_task)]

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "tasks": list(self.tasks),
                "runs_per_task": self.runs_per_task, "seed": self.seed, "sim": _plain(self.sim.to_dict())}

    @classmethod
    def from_dict(cls, data: dict, *, label: str = "definition") -> DatasetDefinition:
        if not isinstance(data, dict):
            raise SimError(f"{label}: a dataset definition is a mapping")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise SimError(f"{label}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        data = dict(data)
        tasks = data.get("tasks", "all")
        if not isinstance(tasks, (str, list)) or (isinstance(tasks, list) and not all(isinstance(t, str)
                                                                                      for t in tasks)):
            raise SimError(f"{label}: tasks must be 'all' or a list of task names, got {tasks!r}")
        sim = data.get("sim") or {}
        if not isinstance(sim, dict):
            raise SimError(f"{label}: sim must be a mapping of simulation settings, got {sim!r}")
        for key, kind, what in (("name", str, "a string"), ("description", str, "a string"),
                                ("runs_per_task", int, "an integer"), ("seed", int, "an integer")):
            if key in data and (not isinstance(data[key], kind) or isinstance(data[key], bool)):
                raise SimError(f"{label}: {key} must be {what}, got {data[key]!r}")
        try:
            data["tasks"] = tuple(resolve_tasks(tasks))
            data["sim"] = SimConfig.from_dict(sim)
            return cls(**data)
        except SimError as exc:
            raise SimError(f"{label}: {exc.message}") from None
        except (TypeError, ValueError, AttributeError) as exc:
            raise SimError(f"{label}: invalid setting ({exc})") from None

    @classmethod
    def load(cls, path: str | Path) -> DatasetDefinition:
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text())
        except FileNotFoundError:
            raise SimError("dataset definition not found", path=path) from None
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else ""
            raise SimError(f"not valid YAML{where} ({getattr(exc, 'problem', None) or type(exc).__name__})",
                           path=path) from None
        return cls.from_dict(data, label=str(path))

    def recording_key(self) -> dict:
        """What must match for runs to belong to one dataset (tasks and run counts may grow)."""
        return {"seed": self.seed, "sim": _plain(self.sim.to_dict())}

    def replace(self, **changes) -> DatasetDefinition:
        return dataclasses.replace(self, **changes)


def quick(definition: DatasetDefinition) -> DatasetDefinition:
    """The test scale: one short run per task (a 10 s search, 25 s at most), 64-pixel images."""
    policy = dataclasses.replace(definition.sim.policy, search_limit_s=10.0)
    sim = dataclasses.replace(definition.sim, image_px=64, max_duration_s=25.0, policy=policy)
    return definition.replace(name=f"{definition.name}-quick", runs_per_task=1, sim=sim,
                              description=f"Test scale of {definition.name}: short runs, 64 px images.")


def v2_definition() -> DatasetDefinition:
    """nist-sim-v2: nist-sim-v1's tasks with the sensor models (``nistbench.sim.sensors``), the scene and grasp
    poses unknown to the policy (``SceneConfig``), the compliant grasp that slips (``GraspConfig``), the
    appearance (``nistbench.sim.appearance``), the arm's dynamics and impedance (``ArmConfig``), the RJ45's
    latch (``LatchConfig``) and the truth's rules at the mount's edge and for a hop (``TruthConfig``), their
    parameters from docs/simulator-v2-references.md, ROS's default JPEG quality (80) and seeds of its own
    (300000+). Its policy is v1's with the yaw rocking the hole's yaw needs."""
    # the hole is yawed by up to 3 degrees, so Search rocks the tool by 4 at 2 Hz: the Lissajous sweep keeps the
    # tip over the chamfer for about 0.3 s per pass (0.6 mm at 2 mm x 2 pi x 0.3 Hz), and a 0.5 s rocking period
    # brings the part square within each pass (2 Hz chosen over 1 Hz on task success, seeds 800000+:
    # docs/simulator.md)
    policy = dataclasses.replace(SimConfig().policy, search_yaw_amplitude_rad=math.radians(4.0),
                                 search_yaw_freq_hz=2.0)
    # a hop under 1 mm (2.6 pixels at the tip at 128 px) is not FREE to a person (TruthConfig.lift_gap_m)
    truth = dataclasses.replace(SimConfig().truth, edge=True, lift_gap_m=0.001)
    sim = dataclasses.replace(SimConfig(), sensors=SensorsConfig(), scene=SceneConfig(), grasp=GraspConfig(),
                              appearance=AppearanceConfig(), arm=ArmConfig(), latch=LatchConfig(), truth=truth,
                              policy=policy, jpeg_quality=80)
    return DatasetDefinition(name="nist-sim-v2", seed=300_000, sim=sim,
                             description="nist-sim-v1's tasks with sensor models (F/T, arm pose, camera), "
                                         "scene and grasp poses unknown to the policy, a compliant grasp that "
                                         "slips, per-task materials and per-run lighting, the arm's dynamics "
                                         "and impedance, the RJ45's latch, and truth rules a person would "
                                         "draw at the mount's edge.")


def variant(base: DatasetDefinition, changed: DatasetDefinition) -> DatasetDefinition:
    """``changed`` under its own name when its settings differ from ``base``'s: ``<base>-custom``, described by
    what differs (``runs_per_task 1``, ``sim.image_px 500``), so a run of other settings never carries the
    name of a published dataset. ``changed`` itself when they do not."""
    a, b = base.to_dict(), changed.to_dict()
    diffs = []
    for key in b:
        if key in ("name", "description") or a.get(key) == b[key]:
            continue
        if isinstance(b[key], dict):
            diffs += [f"{key}.{k} {_show(v)}" for k, v in _flat(b[key]).items() if _flat(a[key]).get(k) != v]
        else:
            diffs.append(f"{key} {_show(b[key])}")
    if not diffs:
        return changed
    return changed.replace(name=f"{base.name}-custom",
                           description=f"The {base.name} settings with {', '.join(diffs)}.")


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _show(value) -> str:
    return ",".join(map(str, value)) if isinstance(value, list) else str(value)


def _plain(value):
    """Tuples to lists, recursively (YAML and JSON round trips)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _differences(a, b, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _differences(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix[:-1]} ({a!r} here, {b!r} requested)"]


def _check_folder(out_dir: Path, definition: DatasetDefinition, *, overwrite: bool) -> DatasetDefinition:
    """The definition to store in ``out_dir``. A folder of other settings is refused, unless ``overwrite`` and
    every run in it is one this definition rewrites. Otherwise the stored definition covers the runs already
    there and the new ones (tasks merged, the larger run count)."""
    stored_path = out_dir / DEFINITION_FILE
    present = {p.name.split(".mcap")[0] for p in (out_dir / "runs").glob("*.mcap*")}
    if not stored_path.exists():
        if present and not overwrite:
            raise SimError(f"{out_dir} holds runs without a {DEFINITION_FILE} (not a simulated dataset, or "
                           f"recorded by another source); choose another --out")
        return definition
    stored = DatasetDefinition.load(stored_path)
    diff = _differences(stored.recording_key(), definition.recording_key())
    if diff:
        leftover = sorted(present - {run_id for run_id, _, _ in definition.runs()})
        if not overwrite:
            raise SimError(f"{out_dir} holds runs of another dataset definition (differs in: "
                           f"{'; '.join(diff[:4])}{'; ...' if len(diff) > 4 else ''}); choose another --out, or "
                           f"--overwrite to record these runs again with the new settings")
        if leftover:
            raise SimError(f"{out_dir} holds runs of another dataset definition that --overwrite would not "
                           f"replace ({', '.join(leftover[:5])}{', ...' if len(leftover) > 5 else ''}); choose "
                           f"another --out")
        return definition
    tasks = tuple(dict.fromkeys(stored.tasks + definition.tasks))
    return definition.replace(name=stored.name, tasks=tasks,
                              runs_per_task=max(stored.runs_per_task, definition.runs_per_task))


def _write_definition(out_dir: Path, definition: DatasetDefinition) -> None:
    header = ("# Resolved dataset definition (every setting): nistbench record --definition THIS_FILE "
              "regenerates these runs.\n")
    write_atomic(out_dir / DEFINITION_FILE, header + yaml.safe_dump(definition.to_dict(), sort_keys=False))


@dataclass
class RecordSummary:
    written: list[dict]
    kept: list[dict]

    @property
    def runs(self) -> list[dict]:
        return sorted(self.written + self.kept, key=lambda r: r["run_id"])


def _record_one(out_dir: str, run_id: str, task: str, seed: int, sim: dict, overwrite: bool) -> dict:
    """Worker: record one run (its own process when --jobs > 1; plants are reused within the process). A
    leftover ``.partial`` was deleted by the command holding the folder's lock before any worker started, so
    one found here belongs to another writer: the Recorder refuses it rather than write over it."""
    from nistbench.dataset.manifest import run_path
    from nistbench.sim.run import simulate_run

    path = run_path(out_dir, run_id)
    r = simulate_run(path, run_id=run_id, task=task, seed=seed, config=SimConfig.from_dict(sim),
                     overwrite=overwrite)
    return {"run_id": run_id, "task": task, "seed": seed, "outcome": r.outcome, "reason": r.reason,
            "duration_s": r.duration_s, "wall_s": r.wall_s, "bytes": path.stat().st_size,
            "truth_jumps": r.truth_jumps}


def _clear_partials(out_dir: Path, run_ids: list[str]) -> list[str]:
    """Delete the ``.partial`` files of these runs: with the folder locked, every one is a dead writer's (an
    interrupted or killed recording), garbage to redo from its seed. Returns the run ids cleared."""
    from nistbench.dataset.manifest import run_path
    from nistbench.recording import partial_path

    cleared = []
    for run_id in run_ids:
        partial = partial_path(run_path(out_dir, run_id))
        try:
            partial.unlink()
        except FileNotFoundError:
            continue
        cleared.append(run_id)
    return cleared


def _kept(path: Path, run_id: str, task: str, seed: int) -> dict:
    from nistbench.recording.summary import summarize

    s = summarize(path)
    return {"run_id": run_id, "task": task, "seed": seed, "outcome": s.info.outcome,
            "reason": s.info.notes or s.info.outcome, "duration_s": s.duration_s, "wall_s": 0.0,
            "bytes": path.stat().st_size, "truth_jumps": 0}


def record_dataset(out_dir: str | Path, definition: DatasetDefinition, *, jobs: int = 1, overwrite: bool = False,
                   progress: bool = False, engine: Engine | None = None) -> RecordSummary:
    """Record every run of ``definition`` into ``out_dir``; finished runs are kept unless ``overwrite``, a
    half-written one (``.partial``) is redone. ``jobs`` worker processes (or ``engine``: a Ray cluster, see
    ``nistbench.executors``). Ctrl-C keeps every finished run.

    The folder's lock (:mod:`nistbench.lock`) is held throughout: a second recording into it stops with one
    line naming this one, and the ``.partial`` files found at the start are known to be dead writers'."""
    from nistbench.lock import folder_lock

    out_dir = Path(out_dir)
    if jobs < 1:
        raise SimError(f"--jobs must be at least 1, got {jobs}")
    with folder_lock(out_dir):
        return _record_locked(out_dir, definition, jobs=jobs, overwrite=overwrite, progress=progress,
                              engine=engine)


def _record_locked(out_dir: Path, definition: DatasetDefinition, *, jobs: int, overwrite: bool,
                   progress: bool, engine: Engine | None) -> RecordSummary:
    from nistbench.dataset.manifest import check_manifest_owner, run_path
    from nistbench.progress import track
    from nistbench.sim import gl

    check_manifest_owner(out_dir)
    stored = _check_folder(out_dir, definition, overwrite=overwrite)
    gl.check_rendering()  # a missing GL backend fails here, before any run starts
    _write_definition(out_dir, stored)
    _clear_partials(out_dir, [run_id for run_id, _, _ in definition.runs()])
    todo, kept = [], []
    for run_id, task, seed in definition.runs():
        path = run_path(out_dir, run_id)
        if path.exists() and not overwrite:
            kept.append(_kept(path, run_id, task, seed))
        else:
            todo.append((run_id, task, seed))
    sim = _plain(definition.sim.to_dict())
    args = [(str(out_dir), run_id, task, seed, sim, overwrite) for run_id, task, seed in todo]
    # Ctrl-C or a failed run stops the workers: runs in progress are killed and leave a .partial file, which the
    # next recording deletes and redoes; finished runs are complete files and stay. Local workers die with this
    # process (nistbench.workers), so none outlives the lock.
    tasks = [Task(a[1], _record_task, a) for a in args]
    work = run_tasks(tasks, jobs=max(1, min(jobs, len(args))), initializer=ignore_sigint, engine=engine)
    written = [r for _, r in track(work, f"recording {definition.name}", total=len(tasks), enabled=progress)]
    return RecordSummary(written=written, kept=kept)


def _record_task(_shared, *args) -> dict:
    return _record_one(*args)


def outcome_table(runs: list[dict]) -> dict[str, dict[str, int]]:
    """task -> {reason: count} (reason "fully inserted" is a success)."""
    table: dict[str, dict[str, int]] = {}
    for r in runs:
        row = table.setdefault(r["task"], {})
        row[r["reason"]] = row.get(r["reason"], 0) + 1
    return table
