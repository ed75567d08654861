"""Fitted models as ``nistbench fit`` writes them: one method fitted on a dataset folder and saved, by default to
``models/<dataset>/<Method>.nbm`` (:func:`default_path`). :func:`fit_to_file` is the one call."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from nistbench.estimation.registry import DEFAULT_METHOD

MODELS = Path("models")  # saved estimators, relative to the working directory


@dataclass(frozen=True)
class Saved:
    method: str  # the method's registered name
    result: object  # estimation.fitting.FitResult: the estimator, its runs, validation scores, seconds
    path: Path  # where it was saved


def default_path(dataset_name: str, method: str) -> Path:
    """``models/<dataset>/<method>.nbm``."""
    from nistbench.estimation.persist import MODEL_SUFFIX

    return MODELS / dataset_name / f"{method}{MODEL_SUFFIX}"


def fit_to_file(dataset: str | Path, method: str = DEFAULT_METHOD, *, out: str | Path | None = None,
                labels: str = "truth", backbone: str | None = None, val_fraction: float = 0.25, seed: int = 0,
                labels_root: str | Path = "labels", progress: bool = False) -> Saved:
    """Fit ``method`` (any spelling of its case) on the dataset folder ``dataset`` labelled by ``labels`` (runs
    split into training and validation), and save it to ``out`` (default :func:`default_path`). ``backbone``:
    the image backbone (default ``DEFAULT_BACKBONE``)."""
    from nistbench.dataset import Dataset
    from nistbench.estimation.defaults import DEFAULT_BACKBONE
    from nistbench.estimation.fitting import fit_method
    from nistbench.estimation.registry import resolve_method

    ds = Dataset.open(dataset)
    name = resolve_method(method)
    r = fit_method(ds, name, labels=labels, backbone=backbone or DEFAULT_BACKBONE, val_fraction=val_fraction,
                   seed=seed, progress=progress, annotator_root=Path(labels_root))
    path = r.estimator.save(Path(out) if out is not None else default_path(ds.name, name))
    return Saved(name, r, path)
