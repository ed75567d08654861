"""Eval cells: their code digest covers what a cell's result depends on (the harness's cell code, the estimators
and what they import, the frames table's and the embeddings' making) and nothing that cannot change it; a fold's
cells computed together on one split of its frames equal the cells computed one by one.

The digests are computed on a copy of the package (``cache.PACKAGE`` pointed at it) whose files the tests edit."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from nistbench import cache
from nistbench.bench import cells
from nistbench.bench.config import EvalConfig
from nistbench.bench.evaluate import _code_digest
from nistbench.estimation.registry import BENCHMARK_METHODS

# modules that cannot change a cell's result: the simulator (its policy too: Manual's thresholds are their own
# module), the worker pools, locks, the report, the SimCLR pretraining, the embeddings' cache plumbing
UNRELATED = ("sim/policy.py", "sim/run.py", "sim/config.py", "sim/plant.py", "sim/dataset.py", "sim/sensors.py",
             "sim/gl.py", "executors.py", "lock.py", "bench/report.py", "bench/plan.py", "estimation/simclr.py",
             "estimation/embeddings.py", "estimation/fitting.py", "online/trial.py", "labeler/app.py")
# what a cell's result is computed by: the cell runner, the estimators and their parts, the image embedding, the
# frames table and the recordings it is read from, the domain, Manual's thresholds and task catalogue
PRODUCERS = ("bench/cells.py", "estimation/state_classifier.py", "estimation/histogram_filter.py",
             "estimation/pred.py", "estimation/training.py", "estimation/encoders.py", "estimation/features.py",
             "estimation/bayes_filter.py", "estimation/observation.py", "estimation/predicates.py",
             "estimation/backbone.py",
             "estimation/image_embedding.py", "estimation/augment.py", "estimation/manual.py",
             "dataset/frames.py", "recording/reader.py", "domain.py", "thresholds.py", "tasks.py",
             "domains/insertion.yaml")


def _edit(path, text: str = "\n# an edit\n") -> None:
    path.write_text(path.read_text() + text)


def test_the_cell_digest_covers_the_estimators_and_their_inputs_making_and_nothing_else(package):
    before = _code_digest(BENCHMARK_METHODS)
    for rel in UNRELATED:
        _edit(package / rel)
    assert _code_digest(BENCHMARK_METHODS) == before, "an edit outside a cell's code recomputed every cell"
    for rel in PRODUCERS:
        _edit(package / rel)
        changed = _code_digest(BENCHMARK_METHODS)
        assert changed != before, f"an edit of {rel} kept the finished cells"
        before = changed


def test_a_module_an_estimator_comes_to_import_is_covered_without_a_list(package):
    before = _code_digest(["State"])
    (package / "estimation" / "newhelper.py").write_text("X = 1\n")
    assert _code_digest(["State"]) == before  # not imported yet
    _edit(package / "estimation" / "state_classifier.py", "\nfrom nistbench.estimation import newhelper  # noqa\n")
    cache._imports.cache_clear()  # a file's imports are read once per process
    imported = _code_digest(["State"])
    assert imported != before
    (package / "estimation" / "newhelper.py").write_text("X = 2\n")
    assert _code_digest(["State"]) != imported


def test_a_fold_computed_together_equals_its_cells_computed_one_by_one(estimation_split, tmp_path):
    """``run_fold`` splits a fold's frames once for all its cells: each cell equals ``run_cell`` on its own split
    (no estimator changes the frames it is given)."""
    ds, train, val, test = estimation_split
    table = pd.concat([train, val, test], ignore_index=True).assign(label=lambda t: t["truth_state"])
    table.attrs = dict(train.attrs)
    ids = {name: sorted(part["run_id"].astype(str).unique()) for name, part in
           (("train", train), ("val", val), ("test", test))}
    fold = {"fold": 0, **ids}
    methods = ("Manual", "Pred", "State", "Filter")
    config = EvalConfig(dataset=str(ds.root), protocol="kfold", methods=methods, backbone="nist-simclr", views=1,
                        params={"State": {"epochs": 2}, "Filter": {"epochs": 2}})
    planned = [(seed, m, f"key-{m}-{seed}") for seed in (0, 1) for m in config.methods]
    assert cells.run_fold(table, fold, planned, config, str(tmp_path)) == len(planned)
    for seed, m, key in planned:
        together = cells.read_cell(tmp_path / f"{cells.cell_name(m, fold, seed)}.json.gz")
        alone = cells.run_cell(table, m, fold, config, seed)
        assert together.pop("key") == key
        for cell in (together, alone):
            del cell["fit_s"], cell["predict_s"]
        assert together == json.loads(json.dumps(alone)), f"{m} seed {seed}"
