"""What a method is given: the frames of a dataset's runs with their labels and, for a method that reads images,
the image embeddings of its backbone. The one place that builds them, for fitting (``nistbench fit``), the
benchmark (``nistbench eval``), the closed loop's models (``nistbench online``), and for a fitted model's
estimates (the labeler's pre-labels, the review queue, the closed loop's replay).

* :func:`labelled_frames`: the frames table with the ``label`` column of a label set; a run without labels, or a
  frame the labels leave uncovered, is refused with the runs named.
* :func:`with_inputs`: a frames table with the embeddings the given methods read: none when no method reads
  images (``Estimator.modalities`` holds ``"visual"``); the clean view, plus ``views`` augmented views when one of
  them learns from augmented views (``Estimator.learns_from_views``: the learned baselines, State and Filter).
* :func:`training_frames`: the two together, for fitting methods on a labelled dataset.
* :func:`model_frames`: the frames of runs as a fitted model reads them (its own backbone, no augmented view).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from nistbench.dataset import Dataset, frames
from nistbench.estimation.defaults import DEFAULT_BACKBONE
from nistbench.estimation.base import Estimator
from nistbench.estimation.embeddings import with_embeddings
from nistbench.estimation.errors import EstimatorError
from nistbench.estimation.registry import REGISTRY, resolve_method
from nistbench.labels import LabelSet
from nistbench.labels.labelset import label_folder


def labelled_frames(dataset: Dataset, labels: str | Path, *, annotator_root: Path = Path("labels"),
                    progress: bool = False) -> pd.DataFrame:
    """The frames table of ``dataset`` with the ``label`` column of a label set (an annotator name under
    ``annotator_root/<dataset>/``, or a folder); refuses a dataset with unlabelled runs, naming them."""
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


def _classes(methods: Iterable[str | type[Estimator] | Estimator]) -> list[type[Estimator]]:
    """Each method's class, from a registered name (any case), a class or an estimator."""
    out = []
    for m in methods:
        if isinstance(m, str):
            m = REGISTRY[resolve_method(m)]
        out.append(m if isinstance(m, type) else type(m))
    return out


def reads_images(methods: Iterable[str | type[Estimator] | Estimator]) -> bool:
    """Whether any of ``methods`` reads the image embeddings."""
    return any("visual" in cls.modalities for cls in _classes(methods))


def with_inputs(table: pd.DataFrame, dataset: Dataset, *, methods: Iterable[str | type[Estimator] | Estimator],
                backbone: str = DEFAULT_BACKBONE, views: int = 0, progress: bool = False, jobs: int = 1,
                engine=None) -> pd.DataFrame:
    """``table`` with the image embeddings ``methods`` read (the module docstring says which)."""
    classes = _classes(methods)
    if not reads_images(classes):
        return table
    learned_views = views if any(cls.learns_from_views for cls in classes) else 0
    return with_embeddings(table, dataset, backbone=backbone, views=learned_views, progress=progress, jobs=jobs,
                           engine=engine)


def training_frames(dataset: Dataset, labels: str | Path, *, methods: Iterable[str | type[Estimator] | Estimator],
                    backbone: str = DEFAULT_BACKBONE, views: int = 0, annotator_root: Path = Path("labels"),
                    progress: bool = False, jobs: int = 1, engine=None) -> pd.DataFrame:
    """The labelled frames of ``dataset`` with the embeddings ``methods`` read: what fitting them is given."""
    table = labelled_frames(dataset, labels, annotator_root=annotator_root, progress=progress)
    return with_inputs(table, dataset, methods=methods, backbone=backbone, views=views, progress=progress,
                       jobs=jobs, engine=engine)


def model_frames(model: Estimator, table: pd.DataFrame, dataset: Dataset) -> pd.DataFrame:
    """``table`` (frames of ``dataset``'s runs) with the embeddings of ``model``'s own backbone when it reads
    images: what its ``predict_proba`` is given."""
    if "visual" not in model.modalities:
        return table
    return with_embeddings(table, dataset, backbone=model.backbone)
