"""The closed-loop experiment (``nistbench online``): the paper's third experiment, in simulation.

For each task and learned method, the model is **trained on the dataset's runs of every other task** (a 0.75 /
0.25 split of those runs, stratified by task) and then **fine-tuned on the task's own runs** (0.75 / 0.25;
``Estimator.fine_tune``). Each method then drives ``trials`` closed-loop trials per task (``run_trial``):
trial k of task t has seed ``seed + 1000 * index(t) + k`` whatever the method, so the trials are paired (the
same displaced hole, friction and noise). Manual is the open-loop policy with its thresholds (no retry);
``Manual-Retry`` drives the estimators' state machine with those thresholds as the estimate (the same resets and
limits); ``Oracle`` (not one of the paper's) drives it with the ground truth, the bound of what an estimator can
give it.

Everything is written under ``OUT``:

* ``models/<task>/<method>.nbm`` (the saved estimator: data, never a pickle; + ``.json``: the training and
  fine-tuning runs, validation scores, seconds); with ``model_seeds`` above 1, ``<method>-seed<s>.nbm`` for the
  models trained with the seeds after the first, each driving the same trials (``<task>-<method>-s<s>-<k>``);
* ``runs/<run_id>.mcap``: every trial as a format-v1 run with ``/estimator/belief`` and
  ``/controller/decision`` (``OUT`` is a dataset: ``nistbench label OUT --prelabel recorded`` opens a trial);
* ``trials/<run_id>.json``: each trial's result and decisions (with the ground truth at each), keyed, so a
  rerun skips finished trials;
* the tables and plots of ``nistbench.online.report``.

**Closed-loop trials as training data** (``train_trials``, a separate experiment): the trials an earlier
experiment recorded (its ``OUT/runs``, labelled by their ground truth) join the training runs, those of the task
being fine-tuned its fine-tuning runs and the others the pre-training runs; validation runs stay the dataset's.
Their seeds must differ from this experiment's trial seeds (``seed``), so no trial is trained on its own
displaced hole, friction and noise.

Models and trials are keyed by what they depend on (dataset content, labels, settings, the source of the
estimators, the simulator and this package); a changed input redoes what it touches.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench import __version__, cache
from nistbench.atomic import write_atomic
from nistbench.executors import Engine, Task, run_tasks
from nistbench.online.config import OnlineConfig, OnlineError
from nistbench.online.plan import FORMAT, machine_settings, plan
from nistbench.workers import ignore_sigint

RESULT_FORMAT = 2  # a trial's result file: 2 added the decisions with the ground truth at each


# --- training ----------------------------------------------------------------------------------------------------


def train_model(_shared, config: OnlineConfig, task: str, method: str, path: str, key: str,
                model_seed: int = 0) -> dict:
    """Task: train ``method`` on every other task's runs, fine-tune it on ``task``'s, save it to ``path``. The
    runs are split with ``config.seed`` whatever the model seed; training uses ``config.seed + model_seed``."""
    from nistbench.dataset import Dataset
    from nistbench.estimation.encoders import torch_threads
    from nistbench.estimation.fitting import split_runs
    from nistbench.estimation.registry import create
    from nistbench.metrics import frame_scores

    ds = Dataset.open(config.dataset)
    table = _training_table(config, ds)
    m = ds.manifest
    other = m[m["task"] != task]
    own = m[m["task"] == task]
    pre_train, pre_val = split_runs(other["run_id"].tolist(), other["task"].tolist(),
                                    val_fraction=config.val_fraction, seed=config.seed)
    ft_train, ft_val = split_runs(own["run_id"].tolist(), own["task"].tolist(),
                                  val_fraction=config.val_fraction, seed=config.seed)
    runs = table["run_id"].astype(str)
    pick = {name: table[runs.isin(ids)] for name, ids in
            (("pre_train", pre_train), ("pre_val", pre_val), ("ft_train", ft_train), ("ft_val", ft_val))}
    added = {"pre_train": [], "ft_train": []}
    if config.train_trials is not None:
        trials = _trials_table(config)
        own_trial = trials["task"].astype(str) == task
        for name, part in (("pre_train", trials[~own_trial]), ("ft_train", trials[own_trial])):
            added[name] = sorted(part["run_id"].astype(str).unique())
            pick[name] = pd.concat([pick[name], part], ignore_index=True)
    est = create(method, random_state=config.seed + model_seed, backbone=config.backbone,
                 **config.params.get(method, {}))
    t0 = time.perf_counter()
    with torch_threads(1):
        est.fit(pick["pre_train"], pick["pre_val"])
        t1 = time.perf_counter()
        tuned = est.fine_tune(pick["ft_train"], pick["ft_val"])
    t2 = time.perf_counter()

    def score(model) -> float:  # mean F1 on the task's validation runs (optimistic: they took part in fitting)
        y_true, y_pred = [], []
        for _, run in pick["ft_val"].groupby("run_id", observed=True):
            y_true.append(run.sort_values("frame")["label"].to_numpy())
            y_pred.append(model.predict(run))
        return frame_scores(np.concatenate(y_true), np.concatenate(y_pred))["mean_f1"]

    tuned.save(path)
    info = {"task": task, "method": method, "model_seed": model_seed, "key": key,
            "pretrain_runs": pre_train, "pretrain_val_runs": pre_val,
            "finetune_runs": ft_train, "finetune_val_runs": ft_val, "fit_s": t1 - t0, "finetune_s": t2 - t1,
            "val_mean_f1_pretrained": score(est), "val_mean_f1_finetuned": score(tuned),
            **({"pretrain_trials": added["pre_train"], "finetune_trials": added["ft_train"]}
               if config.train_trials is not None else {})}
    write_atomic(Path(path).with_suffix(".json"), json.dumps(info, indent=2))
    return info


TABLES = cache.Memo(1)  # the training table of the models a worker trains one after the other


def _training_table(config: OnlineConfig, ds) -> pd.DataFrame:
    """The labelled frames table with the image embeddings the experiment's learned methods read (cached on disk
    by the dataset; per process here)."""
    from nistbench.estimation.inputs import training_frames

    def build() -> pd.DataFrame:
        return training_frames(ds, config.labels, methods=config.learned, backbone=config.backbone,
                               views=config.views, annotator_root=Path(config.labels_root))

    key = cache.key(config.dataset, config.labels, config.labels_root, config.backbone, config.views,
                    list(config.learned), list(zip(ds.manifest["run_id"], ds.manifest["content_key"])))
    return TABLES(key, build)


def _trials_table(config: OnlineConfig) -> pd.DataFrame:
    """The recorded trials of ``config.train_trials`` as training frames: the frames table, ``label`` the ground
    truth at each frame, the task of each run, image embeddings as the dataset's."""
    from nistbench.dataset import Dataset, frames
    from nistbench.estimation.inputs import with_inputs

    ds = Dataset.open(Path(config.train_trials))

    def build() -> pd.DataFrame:
        table = frames(ds)
        table["label"] = table["truth_state"]
        return with_inputs(table, ds, methods=config.learned, backbone=config.backbone, views=config.views)

    key = cache.key(config.backbone, config.views, list(config.learned),
                    list(zip(ds.manifest["run_id"], ds.manifest["content_key"])))
    return TRIAL_TABLES(key, build)


TRIAL_TABLES = cache.Memo(1)  # the training trials' table (train_trials), beside the dataset's


# --- trials -----------------------------------------------------------------------------------------------------

MODELS = cache.Memo(1)  # the model of the trials a worker runs: they come model by model


def run_one(_shared, out: str, trial: dict, sim: dict, time_limit_s: float, machine: dict) -> dict:
    """Task: one closed-loop trial, recorded to ``OUT/runs/<run_id>.mcap``; its result as a dict."""
    from nistbench.dataset.manifest import run_path
    from nistbench.estimation.base import Estimator
    from nistbench.estimation.encoders import torch_threads
    from nistbench.online.trial import run_trial
    from nistbench.sim.config import SimConfig

    estimator = None
    if trial["model"] is not None:  # keyed by the model's key: a retrained model is loaded afresh
        estimator = MODELS(trial["model_key"], lambda: Estimator.load(trial["model"]))
    with torch_threads(1):
        r = run_trial(trial["task"], trial["seed"], method=trial["method"], estimator=estimator,
                      config=SimConfig.from_dict(sim), path=run_path(out, trial["run_id"]),
                      time_limit_s=time_limit_s, run_id=trial["run_id"], **machine)
    rate = sim["image_rate_hz"]

    def truth_at(t_s: float):  # the ground truth at the camera frame whose estimate made the switch
        return r.truth[min(int(t_s * rate + 1e-6), len(r.truth) - 1)] if r.truth else None

    result = {"run_id": trial["run_id"], "task": r.task, "method": r.method, "model_seed": trial["model_seed"],
              "trial": trial["k"], "seed": r.seed,
              "success": bool(r.success), "outcome": r.outcome, "time_s": float(r.time_s), "resets": r.resets,
              "switches": len(r.decisions), "hole_x_m": r.hole_m[0], "hole_y_m": r.hole_m[1],
              "hole_z_m": r.hole_m[2], "wall_s": float(r.wall_s), "key": trial["key"], "format": RESULT_FORMAT,
              "decisions": [{"t_s": d.t_s, "source": d.source, "target": d.target, "reason": d.reason,
                             "truth": truth_at(d.t_s)} for d in r.decisions]}
    write_atomic(Path(out) / "trials" / f"{trial['run_id']}.json", json.dumps(result, indent=2))
    return result


def _finished(out: Path, trial: dict) -> dict | None:
    from nistbench.dataset.manifest import run_path

    path = out / "trials" / f"{trial['run_id']}.json"
    if not path.exists() or not run_path(out, trial["run_id"]).exists():
        return None
    try:
        result = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return result if result.get("key") == trial["key"] and result.get("format") == RESULT_FORMAT else None


def _worker_init() -> None:
    ignore_sigint()
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # workers are the parallelism: one BLAS thread each


@dataclass
class OnlineResult:
    trials: pd.DataFrame
    models: list[dict]
    ran: int  # trials simulated now (the rest were finished already)
    seconds: float


def run_online(config: OnlineConfig, out: str | Path, *, jobs: int = 1, rerun: bool = False,
               progress: bool = False, engine: Engine | None = None) -> OnlineResult:
    """Train the models, run every trial (``jobs`` processes), write the tables and plots; resumable."""
    from nistbench.lock import folder_lock

    with folder_lock(out):  # one command per results folder
        return _run_online(config, out, jobs=jobs, rerun=rerun, progress=progress, engine=engine)


def _run_online(config: OnlineConfig, out: str | Path, *, jobs: int = 1, rerun: bool = False,
               progress: bool = False, engine: Engine | None = None) -> OnlineResult:
    from nistbench.online import report
    from nistbench.sim import gl

    if jobs < 1:
        raise OnlineError(f"--jobs must be at least 1, got {jobs}")
    t0 = time.perf_counter()
    p = plan(config, out)
    gl.check_rendering()
    p.out.mkdir(parents=True, exist_ok=True)
    write_atomic(p.out / "config.json", json.dumps({"format": FORMAT, "nistbench": __version__, **asdict(config),
                                                    "sim": p.sim, "key": p.base_key}, indent=2, default=str))
    models = [m for m in p.models if rerun or not _model_ready(m)]
    done = {} if rerun else {t["run_id"]: r for t in p.trials if (r := _finished(p.out, t)) is not None}
    todo = [t for t in p.trials if t["run_id"] not in done]
    for m in models:
        Path(m["path"]).parent.mkdir(parents=True, exist_ok=True)
    (p.out / "trials").mkdir(exist_ok=True)
    results = list(done.values()) + _execute(
        [(config, m["task"], m["method"], m["path"], m["key"], m["model_seed"]) for m in models],
        [(str(p.out), t, p.sim, config.time_limit_s, machine_settings(config)) for t in todo],
        jobs=jobs, progress=progress, label=_label(len(models), len(todo)), engine=engine)
    wanted = {t["run_id"] for t in p.trials}
    results = sorted((r for r in results if r["run_id"] in wanted),
                     key=lambda r: (r["task"], r["method"], r.get("model_seed", 0), r["trial"]))
    decisions = pd.DataFrame([{"run_id": r["run_id"], "task": r["task"], "method": r["method"], **d}
                              for r in results for d in r["decisions"]])
    trials = pd.DataFrame([{k: v for k, v in r.items() if k not in ("decisions", "format")} for r in results])
    if "model_seed" not in trials.columns:  # results of trials run before model seeds: the first seed's
        trials.insert(3, "model_seed", 0)
    trials["model_seed"] = trials["model_seed"].fillna(0).astype(int)
    trials = trials.sort_values(["task", "method", "model_seed", "trial"]).reset_index(drop=True)
    model_info = [json.loads(Path(m["path"]).with_suffix(".json").read_text()) for m in p.models]
    report.write(p.out, trials, config, model_info, decisions)
    return OnlineResult(trials, model_info, len(todo), time.perf_counter() - t0)


def _label(models: int, trials: int) -> str:
    """The progress line's name: what its count counts (model fits and trials are both units of work)."""
    return f"online: {models} model fit(s) + {trials} trial(s)" if models else f"online: {trials} trial(s)"


def _model_ready(m: dict) -> bool:
    info = Path(m["path"]).with_suffix(".json")
    if not (Path(m["path"]).exists() and info.exists()):
        return False
    try:
        return json.loads(info.read_text()).get("key") == m["key"]
    except (OSError, json.JSONDecodeError):
        return False


def _execute(trainings: list[tuple], trials: list[tuple], *, jobs: int, progress: bool, label: str,
             engine: Engine | None = None) -> list[dict]:
    """Train the models and run the trials (``jobs`` processes); returns the trials' results. A trial without a
    model (Manual, Oracle) can start at once, one with a model once that model is trained."""
    from nistbench.progress import track

    tasks = [Task(f"model:{a[3]}", train_model, a) for a in trainings]
    trained = {t.args[3] for t in tasks}
    tasks += [Task(f"trial:{a[1]['run_id']}", run_one, a,
                   after=(f"model:{a[1]['model']}",) if a[1]["model"] in trained else ())
              for a in trials]
    work = run_tasks(tasks, jobs=jobs, initializer=_worker_init, engine=engine)
    try:  # closing the generator on Ctrl-C or a failure stops the workers
        return [r for name, r in track(work, label, total=len(tasks), enabled=progress)
                if name.startswith("trial:")]
    finally:
        work.close()
