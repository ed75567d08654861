"""A label set as the commands name it: an annotator's name, the set ``ROOT/<dataset>/<annotator>/``, or a path to
a label set folder (a name holding a path separator), whether the folder exists yet or not (``labels
from-truth`` and ``labels simulate`` create it)."""

from __future__ import annotations

import os
from pathlib import Path

from nistbench.labels.labelset import LabelSet


def is_path(annotator: str) -> bool:
    """Whether ``annotator`` names a folder rather than an annotator (it holds a path separator)."""
    return os.sep in annotator or "/" in annotator


def named_labelset(annotator: str, dataset: str | Path, root: str | Path = "labels") -> LabelSet:
    """The label set ``annotator`` of the dataset folder ``dataset``: the folder itself if ``annotator`` is a
    path (:func:`is_path`), else ``root/<dataset's folder name>/<annotator>/``."""
    if is_path(annotator):
        return LabelSet(Path(annotator))
    return LabelSet(Path(root) / Path(dataset).resolve().name / annotator)
