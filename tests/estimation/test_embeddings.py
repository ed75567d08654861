"""The image embeddings' cache key follows what an embedding depends on: the embedding code with what it imports
(the backbone's networks and preprocessing, the augmentations), the JPEG decoder, the torch and OpenCV versions, the
run's content and the views; an edit anywhere else in the package keeps every cached embedding.

The digests are computed on a copy of the package (``cache.PACKAGE`` pointed at it) whose files the tests edit."""

from __future__ import annotations

from types import SimpleNamespace

import pandas as pd
import pytest

from nistbench import cache
from nistbench.estimation import embeddings
from nistbench.estimation.embeddings import embedding_code

# modules an embedding cannot depend on: the simulator, the harness, the estimators, the recording reader, the
# embeddings' own cache and parallel plumbing, the domain
UNRELATED = ("sim/run.py", "sim/scene.py", "sim/dataset.py", "executors.py", "workers.py", "progress.py",
             "lock.py", "bench/cells.py", "bench/evaluate.py", "dataset/frames.py", "recording/reader.py",
             "recording/writer.py", "estimation/base.py", "estimation/predicates.py", "estimation/state_classifier.py",
             "estimation/histogram_filter.py", "estimation/simclr.py", "estimation/embeddings.py",
             "domains/insertion.yaml")
# what an embedding is computed by: the columns' module, the backbone, the augmentations, the decoder
PRODUCERS = ("estimation/image_embedding.py", "estimation/backbone.py", "estimation/augment.py",
             "recording/jpeg.py")


def _edit(path, text: str = "\n# an edit\n") -> None:
    path.write_text(path.read_text() + text)


def test_the_key_covers_the_backbone_the_augmentations_and_the_decoder_and_nothing_else(package):
    before = embedding_code()
    for rel in UNRELATED:
        _edit(package / rel)
    assert embedding_code() == before, "an edit outside the embedding code renamed every cached embedding"
    for rel in PRODUCERS:
        _edit(package / rel)
        changed = embedding_code()
        assert changed != before, f"an edit of {rel} kept the cached embeddings"
        before = changed


def test_a_module_the_backbone_comes_to_import_is_covered_without_a_list(package):
    before = embedding_code()
    (package / "estimation" / "newhelper.py").write_text("X = 1\n")
    assert embedding_code() == before  # not imported yet
    _edit(package / "estimation" / "backbone.py", "\nfrom nistbench.estimation import newhelper  # noqa\n")
    cache._imports.cache_clear()  # a file's imports are read once per process
    imported = embedding_code()
    assert imported != before
    (package / "estimation" / "newhelper.py").write_text("X = 2\n")
    assert embedding_code() != imported


def test_the_cache_path_carries_the_embedding_code_the_content_and_the_views(tmp_path):
    from nistbench.estimation.backbone import load_backbone

    ds = SimpleNamespace(manifest=pd.DataFrame({"run_id": ["a", "b"], "content_key": ["1-2-3", "4-5-6"]}),
                         cache_dir=lambda: tmp_path)  # what cache_path reads of a dataset
    backbone = load_backbone("nist-simclr")
    path = embeddings.cache_path(ds, "a", backbone, 1)
    assert path == embeddings.cache_path(ds, "a", backbone, 1, code=embedding_code())
    assert path.parent.name == backbone.fingerprint  # the weights and preprocessing: the folder
    assert path != embeddings.cache_path(ds, "a", backbone, 1, code="another-code")
    assert path != embeddings.cache_path(ds, "a", backbone, 2)
    ds.manifest.loc[0, "content_key"] = "1-2-4"  # the run recorded again
    assert path != embeddings.cache_path(ds, "a", backbone, 1)
