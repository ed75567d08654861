"""The closed-loop experiment's plan: the models to train and the trials to run, each with its key and file.
``plan_units`` is pure (the dataset's run keys, the label set's digest and the simulation settings in, the
units out); ``plan`` reads those inputs from the dataset and checks them.

A model's key holds the dataset's run contents, the labels, the settings that shape it and the digest of its
estimator's code; a trial's holds the simulation settings, the closed loop's code, its seed and its model's key.
Trial k of task t has seed ``seed + 1000 * index(t) + k`` whatever the method, so trials are paired.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from nistbench import cache
from nistbench.errors import NistbenchError

if TYPE_CHECKING:
    from nistbench.online.config import OnlineConfig

FORMAT = "nistbench-online/1"


def trial_seed(config: OnlineConfig, task: str, k: int) -> int:
    from nistbench.tasks import TASKS

    return config.seed + 1000 * list(TASKS).index(task) + k


def trial_id(task: str, method: str, k: int, model_seed: int = 0) -> str:
    return f"{task}-{method.lower()}-{k:02d}" if not model_seed else f"{task}-{method.lower()}-s{model_seed}-{k:02d}"


def model_file(method: str, model_seed: int = 0) -> str:
    """The model's file name in ``models/<task>/``: ``<method>.nbm``, ``<method>-seed<s>.nbm`` after the first seed."""
    from nistbench.estimation.persist import MODEL_SUFFIX

    return f"{method}{MODEL_SUFFIX}" if not model_seed else f"{method}-seed{model_seed}{MODEL_SUFFIX}"


def parse_model_file(stem: str) -> tuple[str, int]:
    """(method, model seed) of a model file's stem (``model_file`` without its suffix)."""
    import re

    m = re.fullmatch(r"(.+)-seed([1-9][0-9]*)", stem)
    return (m.group(1), int(m.group(2))) if m else (stem, 0)


def model_code(methods) -> str:
    """The digest of the code a fitted model depends on: its estimator and the training frames' making."""
    from nistbench.estimation.registry import REGISTRY, resolve_method

    return cache.code_digest("nistbench.estimation.fitting",
                             *sorted({REGISTRY[resolve_method(m)].__module__ for m in methods}))


def machine_settings(config: OnlineConfig) -> dict:
    """The state machine's settings of ``config`` (``EstimatedPolicy``): part of every trial's key."""
    return {"confirm_frames": config.confirm_frames, "max_resets": config.max_resets,
            "drop_trigger": config.drop_trigger}


def trial_code() -> str:
    """The digest of the code a trial depends on besides its model's: the simulator and the closed loop."""
    return cache.code_digest("nistbench.online.trial", "nistbench.sim.run")


@dataclass
class Plan:
    config: OnlineConfig
    out: Path
    sim: dict  # the trials' SimConfig as a dict
    base_key: str
    models: list[dict]  # {task, method, model_seed, key, path}
    trials: list[dict]  # {task, method, model_seed, k, seed, run_id, key, model, model_key}


def plan_units(config: OnlineConfig, out: str | Path, *, sim: dict, runs: dict[str, str],
               labels: str | None) -> Plan:
    """The models (one per task, learned method and model seed) and trials (``config.trials`` per task, method
    and model seed; one set for a method without a model) of ``config``; ``runs``: the training dataset's run id
    -> content key, ``labels``: the label set's digest. The first model seed's keys, files and run ids are those
    of an experiment with one."""
    out = Path(out)
    base_key = cache.key(FORMAT, sim, config.time_limit_s, machine_settings(config), trial_code())
    models, trials = [], []
    for task in config.tasks:
        for method in config.learned:
            for s in range(config.model_seeds):
                key = cache.key(FORMAT, model_code([method]), runs, labels, config.backbone, config.views,
                                config.val_fraction, config.params.get(method, {}), task, method, config.seed,
                                *([("model seed", s)] if s else []))
                models.append({"task": task, "method": method, "model_seed": s, "key": key,
                               "path": str(out / "models" / task / model_file(method, s))})
    model_key = {(m["task"], m["method"], m["model_seed"]): m for m in models}
    for task in config.tasks:
        for method in config.methods:
            for s in range(config.model_seeds if method in config.learned else 1):
                model = model_key.get((task, method, s))
                for k in range(config.trials):
                    seed = trial_seed(config, task, k)
                    trials.append({"task": task, "method": method, "model_seed": s, "k": k, "seed": seed,
                                   "run_id": trial_id(task, method, k, s),
                                   "key": cache.key(base_key, seed, method, model["key"] if model else None),
                                   "model": model["path"] if model else None,
                                   "model_key": model["key"] if model else None})
    return Plan(config, out, sim, base_key, models, trials)


def plan(config: OnlineConfig, out: str | Path) -> Plan:
    """The plan of ``config`` on its training dataset, whose settings the trials simulate with."""
    from nistbench.dataset import Dataset
    from nistbench.online.config import OnlineError
    from nistbench.sim.dataset import DEFINITION_FILE, DatasetDefinition, quick

    try:
        ds = Dataset.open(config.dataset)
    except NistbenchError as exc:
        raise OnlineError(f"cannot open the training dataset {config.dataset}: {exc.message}; record it with "
                          f"`nistbench record --definition benchmarks/datasets/nist-sim-v1.yaml --out "
                          f"{config.dataset}`") from None
    definition_path = Path(config.dataset) / DEFINITION_FILE
    if not definition_path.exists():
        raise OnlineError(f"{config.dataset} has no {DEFINITION_FILE}: the trials simulate with the settings "
                          f"the training runs were recorded with, so it must be a simulated dataset")
    definition = DatasetDefinition.load(definition_path)
    if config.quick:
        definition = quick(definition)
    tasks = ds.manifest["task"].astype(str)
    for t in config.tasks:
        n = int((tasks == t).sum())
        if config.learned and (n < 2 or len(set(tasks) - {t}) == 0):
            raise OnlineError(f"{ds.name} has {n} run(s) of {t} and {len(set(tasks) - {t})} other task(s); "
                              f"training needs other tasks' runs and fine-tuning at least 2 of {t}'s")
    runs = dict(zip(ds.manifest["run_id"], ds.manifest["content_key"]))
    if config.train_trials is not None and not config.learned:
        raise OnlineError("--train-trials adds training runs: give a learned method in --methods")
    sim = definition.sim.to_dict()
    trials = training_trials(config, out, sim) if config.train_trials is not None else None
    if trials is not None:
        runs.update({f"trial {run_id}": key for run_id, key in zip(trials["run_id"], trials["content_key"])})
    labels = labels_digest(config, ds.name) if config.learned else None
    p = plan_units(config, out, sim=sim, runs=runs, labels=labels)
    mine = {t["seed"] for t in p.trials}
    _refuse_shared_seeds(mine, ds.manifest, f"the training dataset {config.dataset}'s runs", "this experiment's",
                         "give this experiment another --seed")
    if trials is not None:
        again = "collect the training trials with another --seed"
        _refuse_shared_seeds(mine, trials, f"the training trials in {config.train_trials}", "this experiment's", again)
        _refuse_shared_seeds({int(v) for v in trials["seed"].dropna()}, ds.manifest,
                             f"the training dataset {config.dataset}'s runs", "the training trials'", again)
    return p


def training_trials(config: OnlineConfig, out: str | Path, sim: dict):
    """The manifest of the recorded trials in ``config.train_trials`` (run id, task, seed, content key), after
    checking it is another experiment's results folder, with recorded trials, simulated with ``sim``."""
    import json

    from nistbench.dataset import Dataset
    from nistbench.online.config import OnlineError

    folder = Path(config.train_trials)
    if folder.resolve() == Path(out).resolve():
        raise OnlineError(f"--train-trials {folder} is this experiment's own folder: give an earlier experiment's")
    try:
        earlier = json.loads((folder / "config.json").read_text())
    except (OSError, ValueError):
        earlier = None
    if not isinstance(earlier, dict) or earlier.get("format") != FORMAT:
        raise OnlineError(f"--train-trials {folder} is not the folder of a `nistbench online` experiment (no "
                          f"config.json of format {FORMAT})")
    if earlier.get("sim") != json.loads(json.dumps(sim, default=str)):  # as config.json has it
        raise OnlineError(f"--train-trials {folder}: its trials were simulated with other settings than this "
                          f"experiment's (its dataset {earlier.get('dataset')}, quick {earlier.get('quick')}); "
                          f"collect them with the same --dataset and --quick")
    try:
        ds = Dataset.open(folder)
    except NistbenchError as exc:
        raise OnlineError(f"--train-trials {folder}: no recorded trials to train on ({exc.message})") from None
    return ds.manifest


def _refuse_shared_seeds(seeds: set[int], runs, what: str, whose: str, advice: str) -> None:
    """No run of ``runs`` (a manifest) may have a seed of ``seeds``: it would be the same hole, friction and
    noise as a trial (``whose`` trials), one in training and one scored."""
    from nistbench.online.config import OnlineError

    shared = sorted(seeds & {int(v) for v in runs["seed"].dropna()})
    if shared:
        raise OnlineError(f"{what} share {len(shared)} seed(s) with {whose} trials ({', '.join(map(str, shared[:3]))}"
                          f"{' ...' if len(shared) > 3 else ''}): one would be trained on the other's hole and "
                          f"noise; {advice}")


def labels_digest(config: OnlineConfig, dataset_name: str) -> str:
    """A hash of the label set's files (a relabelled run retrains the models)."""
    from nistbench.labels.labelset import label_folder

    files = sorted(label_folder(config.labels, dataset_name, config.labels_root).glob("*.yaml"))
    return cache.key(str(config.labels), [(p.name, p.read_bytes()) for p in files])
