"""Image embeddings of a dataset's camera frames, cached per run, joined to the frames table.

A benchmark embeds each image once: the embeddings of a run are cached in the dataset's cache folder under the
backbone's fingerprint (its weights file and preprocessing) and a key of what else an embedding depends on
(``cache_path``): the run's content, the views and their augmentation settings, and ``embedding_code`` (the
source of ``nistbench.estimation.image_embedding`` and of what it imports, the JPEG decoder, the torch and
OpenCV versions). A changed run, backbone or embedding code is embedded again; the rest is read back, whatever
else in the package changed. ``with_embeddings(frames, dataset)`` adds the columns that
``nistbench.estimation.image_embedding`` describes (``emb:*``, ``aug<v>:*``).

The frames' ``attrs["backbone"]`` records the backbone's fingerprint, which estimators check.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from nistbench import cache
from nistbench.dataset.manifest import Dataset
from nistbench.estimation.defaults import DEFAULT_BACKBONE
from nistbench.estimation.backbone import Backbone, _torch, load_backbone
from nistbench.estimation.errors import EstimatorError
from nistbench.estimation.image_embedding import AUGMENT_CROP, AUGMENT_STRENGTH, embed_images, join_embeddings
from nistbench.progress import track

EMBEDDING_MODULE = "nistbench.estimation.image_embedding"
DECODER_MODULE = "nistbench.recording.jpeg"  # the camera frames' decoder (``Run.image``)


def embedding_code() -> str:
    """The digest of the code an embedding depends on: the source of ``EMBEDDING_MODULE`` and of every
    ``nistbench`` module it imports (the backbone's networks and preprocessing, the augmentations), the source of
    the JPEG decoder, and the torch and OpenCV versions that run them. Not the package's data files: the weights
    are the backbone's fingerprint, the cache's folder."""
    import cv2

    files = cache.module_closure(EMBEDDING_MODULE) + [_source(DECODER_MODULE)]
    return cache.key([(str(p.relative_to(cache.PACKAGE)), p.read_bytes()) for p in files],
                     _torch().__version__, cv2.__version__)


def _source(module: str) -> Path:
    return cache.PACKAGE.joinpath(*module.split(".")[1:]).with_suffix(".py")


def cache_path(dataset: Dataset, run_id: str, backbone: Backbone, views: int = 0, *, code: str | None = None) -> Path:
    """Where one run's embeddings are cached: keyed by the run's content, the views and augmentation settings,
    the embedding code (``code``: ``embedding_code()``, computed here when not given) and (the folder) the
    backbone's fingerprint."""
    code = code or embedding_code()
    content = dataset.manifest.set_index("run_id").loc[run_id, "content_key"]
    key = cache.key(content, views, AUGMENT_STRENGTH, list(AUGMENT_CROP), code)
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


def with_embeddings(frames: pd.DataFrame, dataset: Dataset | str | Path, *, backbone: Backbone | str = DEFAULT_BACKBONE,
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
    code = embedding_code()  # once for every run's cache path
    parallel = spec is not None and (jobs > 1 or getattr(engine, "kind", "local") == "ray")
    if parallel:
        from nistbench.executors import Task, run_tasks

        todo = [r for r in runs if not cache_path(dataset, r, backbone, views, code=code).exists()]
        tasks = [Task(r, _embed_run, (str(dataset.root), r, spec, views)) for r in todo]
        work = run_tasks(tasks, jobs=jobs, initializer=_one_thread, engine=engine)
        for _ in track(work, "image embeddings", total=len(tasks), enabled=progress):
            pass
    each = ((r, run_embeddings(dataset, r, backbone, views, code=code))
            for r in track(runs, "image embeddings", total=len(runs), enabled=progress and not parallel))
    return join_embeddings(frames, each, backbone.dim, views, backbone.fingerprint)


def _one_thread() -> None:
    _torch().set_num_threads(1)


def _embed_run(_shared, root: str, run_id: str, spec: str, views: int) -> str:
    """Task: embed one run of the dataset at ``root`` into its cache file."""
    dataset = Dataset.open(root)
    backbone = load_backbone(spec)
    run_embeddings(dataset, run_id, backbone, views)
    return run_id
