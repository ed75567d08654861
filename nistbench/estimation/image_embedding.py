"""What an image embedding is: the frozen backbone's vector of one decoded camera frame, clean or through one of
a dataset's fixed augmentations, and the frames table's columns that hold them.

* ``emb:0 .. emb:D-1``: the embedding of the frame's image (frame ``k`` of a run is its ``k``-th image);
* ``aug1:0 ..``, ``aug2:0 ..`` (``views`` > 0): embeddings of augmented copies. View ``v`` applies *one* random
  crop, flip and colour distortion (drawn from seed ``v``) to every image of the dataset, so a training sequence
  that reads one view sees the same augmentation on all its frames (the Filter baseline's training).

The estimators read these columns; ``nistbench.estimation.embeddings`` computes them per run through a cache
whose key is this module's code with what it imports (the backbone's networks and preprocessing, the
augmentations).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pandas as pd

from nistbench.estimation.augment import apply_augmentation, draw_augmentation
from nistbench.estimation.backbone import Backbone, _torch
from nistbench.estimation.errors import EstimatorError

AUGMENT_STRENGTH = 0.5  # milder than SimCLR's: views for supervised training, not for contrast
AUGMENT_CROP = (0.7, 1.0)
AUGMENT_BATCH = 256  # images per forward pass of an augmented view


def embedding_columns(dim: int, view: int = 0) -> list[str]:
    prefix = "emb" if view == 0 else f"aug{view}"
    return [f"{prefix}:{i}" for i in range(dim)]


def image_dim(frames: pd.DataFrame) -> int:
    """The embedding size in a frames table (0: none)."""
    return sum(1 for c in frames.columns if isinstance(c, str) and c.startswith("emb:"))


def image_views(frames: pd.DataFrame) -> int:
    """How many augmented views a frames table holds."""
    v = 0
    while f"aug{v + 1}:0" in frames.columns:
        v += 1
    return v


def augmentations(views: int) -> list[dict]:
    """The draws of views 1 .. ``views`` (view ``v`` from seed ``v``)."""
    torch = _torch()
    return [draw_augmentation(1, torch.Generator().manual_seed(v), strength=AUGMENT_STRENGTH,
                              crop_scale=AUGMENT_CROP) for v in range(1, views + 1)]


def embed_images(backbone: Backbone, images: np.ndarray, views: int = 0) -> np.ndarray:
    """(1 + views, N, D) embeddings of (N, H, W, 3) uint8 images: the clean view, then each augmented one."""
    torch = _torch()
    out = [backbone.embed(images)]
    if views:
        x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div_(255.0)
        for params in augmentations(views):
            parts = [backbone.embed_tensor(apply_augmentation(x[i:i + AUGMENT_BATCH], params, backbone.input_px))
                     for i in range(0, len(x), AUGMENT_BATCH)]
            out.append(np.concatenate(parts) if parts else np.zeros((0, backbone.dim), np.float32))
    return np.stack(out)


def join_embeddings(frames: pd.DataFrame, runs: Iterable[tuple[str, np.ndarray]], dim: int, views: int,
                    fingerprint: str) -> pd.DataFrame:
    """The frames table with the embedding columns, from each run's (1 + views, T, D) embeddings (``runs``:
    (run id, embeddings) pairs, read one at a time); ``attrs["backbone"]`` records the backbone's fingerprint,
    which estimators check."""
    blocks = np.zeros((1 + views, len(frames), dim), np.float32)
    run_of = frames["run_id"].astype(str).to_numpy()
    frame_of = frames["frame"].to_numpy(np.int64)
    for run_id, emb in runs:
        rows = np.flatnonzero(run_of == run_id)
        if frame_of[rows].max(initial=-1) >= emb.shape[1]:
            raise EstimatorError(f"run {run_id} has {emb.shape[1]} images but the frames table asks for frame "
                                 f"{int(frame_of[rows].max())}; rebuild the frames table")
        blocks[:, rows] = emb[:, frame_of[rows]]
    cols = {}
    for v in range(1 + views):
        cols.update(dict(zip(embedding_columns(dim, v), blocks[v].T)))
    out = pd.concat([frames.reset_index(drop=True), pd.DataFrame(cols)], axis=1)
    out.attrs["backbone"] = fingerprint
    return out
