"""The review queue as ``nistbench labels review`` builds it from its options: by a saved estimator's uncertainty
(``model``) or by disagreement between annotators (``annotators``), never both, and never writing the review into
one of the sets under review. :func:`review_queue` is the one call; :func:`write_queue` saves it as JSON.

The option checks raise :class:`ReviewOptionError`, which names the option it is about (``option``), so the
command line can show it as its usage error.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from nistbench.errors import NistbenchError


class ReviewOptionError(NistbenchError):
    """The review's options do not go together; ``option`` is the flag at fault (None: the combination)."""

    def __init__(self, message: str, *, option: str | None = None):
        super().__init__(message)
        self.option = option


@dataclass(frozen=True)
class ReviewQueue:
    items: list  # labeler.review.ReviewRun, most in need of review first
    kind: str  # "uncertainty" or "disagreement"
    source: str  # the model's path, or the annotators' names comma-separated


def review_queue(dataset: str | Path, *, model: str | Path | None = None, annotators: Sequence[str] | None = None,
                 annotator: str = "review", root: str | Path = "labels", top: int | None = None,
                 progress: bool = False) -> ReviewQueue:
    """The runs of the dataset folder ``dataset`` in review order: by the uncertainty of the saved estimator
    ``model``, or by the disagreement of the label sets ``annotators`` (annotators' names or folders); the
    first ``top`` only. ``annotator`` is the set the review writes, which may not be one of them."""
    from nistbench.dataset import Dataset
    from nistbench.labeler import review as rv
    from nistbench.labels.labelset import named_labelset

    if (model is None) == (annotators is None):
        raise ReviewOptionError("give one of --model (a saved estimator) or --annotators (label sets a,b)")
    ds = Dataset.open(dataset)
    if model is not None:
        if not Path(model).is_file():
            raise ReviewOptionError(f"no saved estimator at {model}", option="--model")
        items, kind, source = rv.by_model(ds, model, progress=progress), "uncertainty", str(model)
    else:
        names = list(annotators)
        sets = [named_labelset(n, dataset, root) for n in names]
        mine = named_labelset(annotator, dataset, root).folder.resolve()
        if any(s.folder.resolve() == mine for s in sets):
            raise ReviewOptionError(f"{annotator} is one of the sets under review: write the review to another "
                                    f"label set", option="--annotator")
        items = rv.by_disagreement(ds, sets, progress=progress)
        kind, source = "disagreement", ",".join(names)
    return ReviewQueue(items[:top] if top else items, kind, source)


def write_queue(path: str | Path, queue: ReviewQueue) -> Path:
    """The queue as JSON (``labeler.review.to_json``), written atomically."""
    from nistbench.atomic import write_atomic
    from nistbench.labeler import review as rv

    write_atomic(path, rv.to_json(queue.items, kind=queue.kind, source=queue.source))
    return Path(path)
