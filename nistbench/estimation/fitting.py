"""Fit one method on a labelled dataset and save it: what ``nistbench fit`` runs (:func:`fit_to_file`, by default
to ``models/<dataset>/<Method>.nbm``), and the fitting the pre-labels and the closed loop use (:func:`fit_method`).

The dataset's runs are split into training and validation runs (``val_fraction``, stratified by task when
every task has two runs or more; runs are the unit, frames of one run never straddle the two). The frames
table joins the label set; image methods get the cached embeddings (and ``views`` augmented views for the
learned baselines, State and Filter): ``nistbench.estimation.inputs.training_frames``. The validation runs are
scored after fitting. These scores are optimistic, since the same runs fitted Pred's observation models and
chose the baselines' epoch; the benchmark (``nistbench eval``) scores on held-out test runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.estimation.base import Estimator, EstimatorError
from nistbench.estimation.defaults import DEFAULT_BACKBONE
from nistbench.estimation.inputs import training_frames
from nistbench.estimation.persist import MODEL_SUFFIX
from nistbench.estimation.registry import DEFAULT_METHOD, create


@dataclass
class FitResult:
    estimator: Estimator
    train_runs: list[str]
    val_runs: list[str]
    scores: dict  # frame_scores on the validation runs (optimistic: they took part in fitting)
    seconds: float


def split_runs(run_ids: list[str], tasks: list[str], *, val_fraction: float, seed: int) -> tuple[list, list]:
    from sklearn.model_selection import train_test_split

    if len(run_ids) < 2:
        raise EstimatorError("fitting needs at least two runs (training and validation)")
    counts = pd.Series(tasks).value_counts()
    stratify = tasks if counts.min() >= 2 and len(counts) <= len(run_ids) * val_fraction else None
    train, val = train_test_split(run_ids, test_size=val_fraction, random_state=seed, stratify=stratify)
    return sorted(train), sorted(val)


def fit_method(dataset, method: str, *, labels: str | Path = "truth", backbone: str = DEFAULT_BACKBONE,
               val_fraction: float = 0.25, views: int = 2, seed: int = 0, progress: bool = False,
               annotator_root: Path = Path("labels")) -> FitResult:
    import time

    from nistbench.metrics import frame_scores

    est = create(method, random_state=seed, **({"backbone": backbone} if method.lower() != "manual" else {}))
    table = training_frames(dataset, labels, methods=[est], backbone=backbone, views=views,
                            annotator_root=annotator_root, progress=progress)
    m = dataset.manifest
    train, val = split_runs(m["run_id"].tolist(), m["task"].tolist(), val_fraction=val_fraction, seed=seed)
    t0 = time.perf_counter()
    est.fit(table[table.run_id.isin(train)], table[table.run_id.isin(val)])
    seconds = time.perf_counter() - t0
    y_true, y_pred = [], []
    for _, run in table[table.run_id.isin(val)].groupby("run_id", observed=True):
        y_true.append(run.sort_values("frame")["label"].to_numpy())
        y_pred.append(est.predict(run))
    scores = frame_scores(np.concatenate(y_true), np.concatenate(y_pred))
    return FitResult(est, train, val, scores, seconds)


MODELS = Path("models")  # saved estimators, relative to the working directory


@dataclass(frozen=True)
class Saved:
    method: str  # the method's registered name
    result: FitResult  # the estimator, its runs, validation scores, seconds
    path: Path  # where it was saved


def default_path(dataset_name: str, method: str) -> Path:
    """``models/<dataset>/<method>.nbm``."""
    return MODELS / dataset_name / f"{method}{MODEL_SUFFIX}"


def fit_to_file(dataset: str | Path, method: str = DEFAULT_METHOD, *, out: str | Path | None = None,
                labels: str = "truth", backbone: str = DEFAULT_BACKBONE, val_fraction: float = 0.25, seed: int = 0,
                labels_root: str | Path = "labels", progress: bool = False) -> Saved:
    """Fit ``method`` (any spelling of its case) on the dataset folder ``dataset`` labelled by ``labels`` (runs
    split into training and validation) and save it to ``out`` (default :func:`default_path`)."""
    from nistbench.dataset import Dataset
    from nistbench.estimation.registry import resolve_method

    ds = Dataset.open(dataset)
    name = resolve_method(method)
    r = fit_method(ds, name, labels=labels, backbone=backbone, val_fraction=val_fraction, seed=seed,
                   progress=progress, annotator_root=Path(labels_root))
    path = r.estimator.save(Path(out) if out is not None else default_path(ds.name, name))
    return Saved(name, r, path)
