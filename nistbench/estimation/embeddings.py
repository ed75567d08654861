"""Image embeddings of a dataset's camera frames, cached per run, joined to the frames table.

A benchmark embeds each image once: the embeddings of a run are cached in the dataset's cache folder under the
backbone's fingerprint and the run's content key (a changed run, or another backbone, is embedded again; the
rest is read back). ``with_embeddings(frames, dataset)`` adds the columns

* ``emb:0 .. emb:D-1``: the embedding of the frame's image (frame ``k`` of a run is its ``k``-th image);
* ``aug1:0 ..``, ``aug2:0 ..`` (``views`` > 0): embeddings of augmented copies. View ``v`` applies *one* random
  crop, flip and colour distortion (drawn from seed ``v``) to every image of the dataset, so a training sequence
  that reads one view sees the same augmentation on all its frames (the Filter baseline's training).

The frames' ``attrs["backbone"]`` records the backbone's fingerprint, which estimators check.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from nistbench import store
from nistbench.dataset.manifest import Dataset
from nistbench.estimation.backbone import Backbone, _torch, load_backbone
from nistbench.estimation.base import EstimatorError
from nistbench.progress import track

AUGMENT_STRENGTH = 0.5  # milder than SimCLR's: views for supervised training, not for contrast
AUGMENT_CROP = (0.7, 1.0)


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


def _augmentations(views: int):
    from nistbench.estimation.simclr import draw_augmentation

    torch = _torch()
    return [draw_augmentation(1, torch.Generator().manual_seed(v), strength=AUGMENT_STRENGTH,
                              crop_scale=AUGMENT_CROP) for v in range(1, views + 1)]


def embed_images(backbone: Backbone, images: np.ndarray, views: int = 0) -> np.ndarray:
    """(1 + views, N, D) embeddings of (N, H, W, 3) uint8 images: the clean view, then each augmented one."""
    from nistbench.estimation.simclr import apply_augmentation

    torch = _torch()
    out = [backbone.embed(images)]
    if views:
        x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div_(255.0)
        for params in _augmentations(views):
            parts = [backbone.embed_tensor(apply_augmentation(x[i:i + 256], params, backbone.input_px))
                     for i in range(0, len(x), 256)]
            out.append(np.concatenate(parts) if parts else np.zeros((0, backbone.dim), np.float32))
    return np.stack(out)


def cache_path(dataset: Dataset, run_id: str, backbone: Backbone, views: int = 0, *, code: str | None = None) -> Path:
    """Where one run's embeddings are cached: keyed by the run's content, the views and augmentation settings,
    this module's code (``code``: its ``store.code_digest``, computed here when not given) and (the folder) the
    backbone's fingerprint."""
    code = code or store.code_digest(__name__)
    content = dataset.manifest.set_index("run_id").loc[run_id, "content_key"]
    key = store.key(content, views, AUGMENT_STRENGTH, list(AUGMENT_CROP), code)
    return dataset.cache_dir() / "embeddings" / backbone.fingerprint / f"{run_id}-{key}-views{views}.npy"


def run_embeddings(dataset: Dataset, run_id: str, backbone: Backbone, views: int = 0, *,
                   code: str | None = None) -> np.ndarray:
    """(1 + views, T, D) embeddings of one run's frames, through the cache."""
    from nistbench.atomic import write_atomic
    from nistbench.recording import read_run

    path = cache_path(dataset, run_id, backbone, views, code=code)
    if path.exists():
        return np.load(path)
    run = read_run(dataset.path(run_id), streams=("image",))
    images = np.stack([run.image(i) for i in range(len(run.images))]) if len(run.images) else \
        np.zeros((0, backbone.input_px, backbone.input_px, 3), np.uint8)
    emb = embed_images(backbone, images, views)
    import io

    buf = io.BytesIO()
    np.save(buf, emb)
    write_atomic(path, buf.getvalue())
    return emb


def with_embeddings(frames: pd.DataFrame, dataset: Dataset | str | Path, *, backbone: Backbone | str = "nist-simclr",
                    views: int = 0, progress: bool = False, jobs: int = 1, engine=None) -> pd.DataFrame:
    """The frames table with the image embedding columns of every frame (see the module docstring).

    ``jobs`` > 1 or a Ray ``engine`` (``nistbench.executors``) embeds the runs not cached yet in parallel, one
    run per task, when ``backbone`` is given by name or path (each worker loads it); one torch thread per worker
    gives the same embeddings, bit for bit, as this process does (checked on both backbones)."""
    if not isinstance(dataset, Dataset):
        dataset = Dataset.open(dataset)
    spec = None if isinstance(backbone, Backbone) else str(backbone)
    if not isinstance(backbone, Backbone):
        backbone = load_backbone(backbone)
    known = set(dataset.run_ids)
    runs = list(dict.fromkeys(frames["run_id"].astype(str)))
    missing = [r for r in runs if r not in known]
    if missing:
        raise EstimatorError(f"{len(missing)} run(s) of the frames are not in the dataset {dataset.name!r}: "
                             f"{', '.join(missing[:5])}")
    blocks = np.zeros((1 + views, len(frames), backbone.dim), np.float32)
    run_of = frames["run_id"].astype(str).to_numpy()
    frame_of = frames["frame"].to_numpy(np.int64)
    code = store.code_digest(__name__)  # once for every run's cache path
    parallel = spec is not None and (jobs > 1 or getattr(engine, "kind", "local") == "ray")
    if parallel:
        from nistbench.executors import Task, run_tasks

        todo = [r for r in runs if not cache_path(dataset, r, backbone, views, code=code).exists()]
        tasks = [Task(r, _embed_run, (str(dataset.root), r, spec, views)) for r in todo]
        work = run_tasks(tasks, jobs=jobs, initializer=_one_thread, engine=engine)
        for _ in track(work, "image embeddings", total=len(tasks), enabled=progress):
            pass
    for run_id in track(runs, "image embeddings", total=len(runs), enabled=progress and not parallel):
        rows = np.flatnonzero(run_of == run_id)
        emb = run_embeddings(dataset, run_id, backbone, views, code=code)
        if frame_of[rows].max(initial=-1) >= emb.shape[1]:
            raise EstimatorError(f"run {run_id} has {emb.shape[1]} images but the frames table asks for frame "
                                 f"{int(frame_of[rows].max())}; rebuild the frames table")
        blocks[:, rows] = emb[:, frame_of[rows]]
    cols = {}
    for v in range(1 + views):
        cols.update(dict(zip(embedding_columns(backbone.dim, v), blocks[v].T)))
    out = pd.concat([frames.reset_index(drop=True), pd.DataFrame(cols)], axis=1)
    out.attrs["backbone"] = backbone.fingerprint
    return out


def _one_thread() -> None:
    _torch().set_num_threads(1)


def _embed_run(_shared, root: str, run_id: str, spec: str, views: int) -> str:
    """Task: embed one run of the dataset at ``root`` into its cache file."""
    dataset = Dataset.open(root)
    backbone = load_backbone(spec)
    run_embeddings(dataset, run_id, backbone, views)
    return run_id
