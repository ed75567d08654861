"""The closed loop's distribution shift, measured: each trained model of an online experiment scored against the
ground truth on trials the Oracle drove and on its own trials.

A method's closed-loop errors have two sources: the errors it makes on runs like those it was trained on (its
offline test scores, ``nistbench eval``), and the shift of what it sees when its own estimates drive the robot
(other states, for other durations, restarts after its false FALLENs). The trials the **Oracle** drove (the
ground truth as the belief: the states and durations a perfect estimator's robot goes through) replayed through
a model (``predict`` over the run's frames table, as the offline benchmark scores a test run) give its errors on
closed-loop runs without the consequences of its own; its **own** trials (the estimate it made online,
``/estimator/belief``) give them with. Offline test scores against ``replay`` against ``own``: a gap between the
first two is the closed loop's runs differing from the dataset's; between the last two, the method's errors
feeding back.

Per task, learned method and model seed (``OUT/models/<task>/<method>.nbm``, ``<method>-seed<s>.nbm``; those of
the experiment's ``config.json``) and source (``replay``: the Oracle's trials of
the task; ``own``: the method's): frames, accuracy, mean F1 over the states present, F1 per state; and the
confusions a state machine acts on: maximal spans of at least ``confirm_frames`` consecutive frames estimated as
one state while the truth is another, counted per (true, estimated) pair with their frames (the state machine
switches on an estimate held ``confirm_frames`` frames). Written as ``OUT/replay.csv`` and
``OUT/replay_confusions.csv``.

Where the closed loop takes the robot, measured against where the training runs went: ``OUT/support.csv``
counts the frames per (true state, active primitive) of the training dataset's runs (``config.json``'s
``dataset``; not the trials ``--train-trials`` adds), of the Oracle's trials and of each learned method's own
trials (every model seed's), with each pair's share of its source's frames. A pair the dataset has no frame of is one no model was trained on (Pred
fits an observation model and counts transitions per (state, action): for it such a pair has neither).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.atomic import write_atomic
from nistbench.errors import NistbenchError
from nistbench.online.plan import parse_model_file
from nistbench.progress import track


class ReplayError(NistbenchError):
    """An online results folder that cannot be replayed."""


SOURCES = ("replay", "own")
SUPPORT_COLUMNS = ("run_id", "truth_state", "action")


def held_confusions(truth: np.ndarray, estimate: np.ndarray, min_frames: int) -> list[tuple[str, str, int]]:
    """(true, estimated, frames) of every maximal span of at least ``min_frames`` consecutive frames where the
    estimate is one state, the truth one other state."""
    truth, estimate = np.asarray(truth, dtype=object), np.asarray(estimate, dtype=object)
    if truth.shape != estimate.shape:
        raise ValueError(f"truth and estimate differ in length: {truth.shape} and {estimate.shape}")
    spans, start = [], 0
    for k in range(1, len(truth) + 1):
        if k == len(truth) or truth[k] != truth[start] or estimate[k] != estimate[start]:
            if truth[start] != estimate[start] and k - start >= min_frames:
                spans.append((str(truth[start]), str(estimate[start]), k - start))
            start = k
    return spans


def _scores(truth: np.ndarray, estimate: np.ndarray, states: list[str]) -> dict:
    from nistbench.metrics import frame_scores

    s = frame_scores(truth, estimate, order=states)
    present = set(truth)
    return {"frames": len(truth), "accuracy": s["accuracy"], "mean_f1": s["mean_f1"],
            **{f"f1:{state}": s["per_state"][state]["f1"] for state in states if state in present}}


def state_action_support(tables: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Frames per (true state, active primitive) of each source's frames (``run_id``, ``truth_state``,
    ``action``): columns ``source``, ``truth``, ``action``, ``frames``, ``runs`` (the source's runs), ``share``
    (of the source's frames), in the order of ``tables`` then by pair."""
    rows = []
    for source, table in tables.items():
        counts = table[["truth_state", "action"]].astype(str).value_counts().sort_index()
        runs = table["run_id"].nunique()
        rows += [{"source": source, "truth": truth, "action": action, "frames": int(n), "runs": runs,
                  "share": n / len(table)} for (truth, action), n in counts.items()]
    return pd.DataFrame(rows, columns=["source", "truth", "action", "frames", "runs", "share"])


def replay(out: str | Path, *, progress: bool = False) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Score every model of the online results folder ``out`` on the Oracle's trials and on its own; write and
    return (scores, confusions), and write the state-action support (see the module docstring)."""
    from nistbench.dataset import Dataset
    from nistbench.dataset.frames import frames as frames_table
    from nistbench.dataset.frames import run_frames
    from nistbench.estimation.base import Estimator
    from nistbench.estimation.inputs import model_frames
    from nistbench.online.trial import ORACLE

    out = Path(out)
    try:
        config = json.loads((out / "config.json").read_text())
        trials = pd.read_csv(out / "trials.csv")
        confirm = int(config["confirm_frames"])
    except (OSError, ValueError, KeyError) as exc:
        raise ReplayError(f"{out} is not a finished online results folder ({exc}); run nistbench online "
                          f"first") from None
    if ORACLE not in set(trials["method"]):
        raise ReplayError(f"{out} has no Oracle trials to replay; run nistbench online with --methods including "
                          f"oracle")
    ds = Dataset.open(out)
    try:
        training = Dataset.open(config["dataset"])
    except (NistbenchError, OSError, KeyError) as exc:
        raise ReplayError(f"cannot open the experiment's training dataset {config.get('dataset')!r} (its runs "
                          f"are the support the trials are compared with): {exc}") from None
    seeds = int(config.get("model_seeds", 1))  # the experiment's models: not files left by an earlier setting
    models = sorted((p.parent.name, *parse_model_file(p.stem), p) for p in (out / "models").glob("*/*.nbm"))
    models = [m for m in models if m[1] in config.get("methods", [m[1]]) and m[2] < seeds]
    if not models:
        raise ReplayError(f"{out} has no trained models (models/<task>/<method>.nbm)")
    if "model_seed" not in trials.columns:  # a folder before model seeds: one each
        trials = trials.assign(model_seed=0)
    rows, confusions = [], []
    frames_of: dict[str, pd.DataFrame] = {}  # an Oracle trial's frames
    model_reads: dict[tuple, pd.DataFrame] = {}  # (trial, backbone read) -> its frames as a model reads them
    own_frames: dict[str, list[pd.DataFrame]] = {}
    for task, method, model_seed, path in track(models, "replaying trials", total=len(models), enabled=progress):
        model = Estimator.load(path)
        states = list(model.states_)
        oracle = trials[(trials["task"] == task) & (trials["method"] == ORACLE)]["run_id"].tolist()
        own = trials[(trials["task"] == task) & (trials["method"] == method)
                     & (trials["model_seed"] == model_seed)]["run_id"].tolist()
        for source, run_ids in (("replay", oracle), ("own", own)):
            truth, estimate = [], []
            for run_id in run_ids:
                run = ds.read(run_id)
                if source == "replay":
                    if run_id not in frames_of:
                        frames_of[run_id] = run_frames(run)
                    reads = (run_id, model.backbone if "visual" in model.modalities else None)
                    if reads not in model_reads:
                        model_reads[reads] = model_frames(model, frames_of[run_id], ds)
                    table = model_reads[reads]
                    t, e = table["truth_state"].to_numpy(), model.predict(table)
                else:
                    frames = run_frames(run)
                    own_frames.setdefault(method, []).append(frames[list(SUPPORT_COLUMNS)])
                    t = frames["truth_state"].to_numpy()
                    e = run.belief["estimate"].to_numpy()
                truth.append(t)
                estimate.append(e)
                for true, est, n in held_confusions(t, e, confirm):
                    confusions.append({"task": task, "method": method, "model_seed": model_seed, "source": source,
                                       "truth": true, "estimate": est, "frames": n})
            if truth:
                rows.append({"task": task, "method": method, "model_seed": model_seed, "source": source,
                             "trials": len(run_ids),
                             **_scores(np.concatenate(truth), np.concatenate(estimate), states)})
    scores = pd.DataFrame(rows)
    spans = pd.DataFrame(confusions, columns=["task", "method", "model_seed", "source", "truth", "estimate",
                                              "frames"])
    table = (spans.groupby(["task", "method", "model_seed", "source", "truth", "estimate"], as_index=False)
             .agg(spans=("frames", "size"), frames=("frames", "sum"))
             .sort_values(["task", "method", "model_seed", "source", "spans"],
                          ascending=[True, True, True, True, False]))
    oracle_runs = [frames_of[r][list(SUPPORT_COLUMNS)] for r in trials[trials["method"] == ORACLE]["run_id"]
                   if r in frames_of]
    sources = {ORACLE: oracle_runs, **own_frames}
    support = state_action_support({
        "dataset": frames_table(training, progress=progress)[list(SUPPORT_COLUMNS)],
        **{source: pd.concat(parts) for source, parts in sources.items() if parts}})
    write_atomic(out / "replay.csv", scores.to_csv(index=False))
    write_atomic(out / "replay_confusions.csv", table.to_csv(index=False))
    write_atomic(out / "support.csv", support.to_csv(index=False))
    return scores, table
