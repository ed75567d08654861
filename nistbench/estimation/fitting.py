"""Fit one method on a labelled dataset and save it: what ``nistbench fit`` runs (pre-labels, closed loop).

The dataset's runs are split into training and validation runs (``val_fraction``, stratified by task when
every task has two runs or more; runs are the unit, frames of one run never straddle the two). The frames
table joins the label set; image methods get the cached embeddings (and ``views`` augmented views for the
learned baselines, State and Filter). The validation runs are scored after fitting. These scores are
optimistic, since the same runs fitted Pred's observation models and chose the baselines' epoch; the
benchmark (``nistbench eval``) scores on held-out test runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from nistbench.estimation.base import Estimator, EstimatorError
from nistbench.estimation.registry import create


@dataclass
class FitResult:
    estimator: Estimator
    train_runs: list[str]
    val_runs: list[str]
    scores: dict  # frame_scores on the validation runs (optimistic: they took part in fitting)
    seconds: float


def labelled_frames(dataset, labels: str | Path, *, annotator_root: Path = Path("labels"), progress=False):
    """The frames table of ``dataset`` with the ``label`` column of a label set (an annotator name under
    ``annotator_root/<dataset>/``, or a folder); refuses a dataset with unlabelled runs, naming them."""
    from nistbench.dataset import frames
    from nistbench.labels import LabelSet
    from nistbench.labels.labelset import label_folder

    folder = label_folder(labels, dataset.name, annotator_root)
    labelset = LabelSet(folder)
    have = set(labelset.run_ids())
    missing = [r for r in dataset.run_ids if r not in have]
    if missing:
        raise EstimatorError(f"{len(missing)} run(s) of {dataset.name} have no labels in {folder}: "
                             f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
    table = frames(dataset, labels=labelset.segments(), progress=progress)
    uncovered = table.loc[table["label"].isna(), "run_id"].astype(str).unique().tolist()
    if uncovered:  # e.g. labels made for another dataset whose run ids happen to match
        raise EstimatorError(f"the labels in {folder} leave frames of {len(uncovered)} run(s) unlabelled: "
                             f"{', '.join(uncovered[:5])}{' ...' if len(uncovered) > 5 else ''} (labels for "
                             f"another dataset, or runs recorded again?); `nistbench labels check` shows where")
    return table


def split_runs(run_ids: list[str], tasks: list[str], *, val_fraction: float, seed: int) -> tuple[list, list]:
    from sklearn.model_selection import train_test_split

    if len(run_ids) < 2:
        raise EstimatorError("fitting needs at least two runs (training and validation)")
    counts = pd.Series(tasks).value_counts()
    stratify = tasks if counts.min() >= 2 and len(counts) <= len(run_ids) * val_fraction else None
    train, val = train_test_split(run_ids, test_size=val_fraction, random_state=seed, stratify=stratify)
    return sorted(train), sorted(val)


def fit_method(dataset, method: str, *, labels: str | Path = "truth", backbone: str = "nist-simclr",
               val_fraction: float = 0.25, views: int = 2, seed: int = 0, progress: bool = False,
               annotator_root: Path = Path("labels")) -> FitResult:
    import time

    from nistbench.estimation.embeddings import with_embeddings
    from nistbench.metrics import frame_scores

    est = create(method, random_state=seed, **({"backbone": backbone} if method.lower() != "manual" else {}))
    table = labelled_frames(dataset, labels, annotator_root=annotator_root, progress=progress)
    if "visual" in getattr(est, "modalities", ()):
        learned_views = views if not est.name.startswith("Pred") else 0  # Pred's heads train on clean images
        table = with_embeddings(table, dataset, backbone=backbone, views=learned_views, progress=progress)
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
