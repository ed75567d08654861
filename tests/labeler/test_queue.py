"""The review queue as the library builds it from ``labels review``'s options (``nistbench.labeler.queue``): one
source of order, the review written to a set not under review, the first ``top`` runs; the scores themselves are
``labeler.review``'s (run here on a scripted dataset, their values tested in test_review.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nistbench.labeler import queue as q
from nistbench.labeler import review as rv


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from nistbench.sim.scripted import record_dataset

    root = tmp_path_factory.mktemp("queue") / "d"
    record_dataset(root, runs=3)
    return root


def test_one_source_of_order_and_the_model_must_exist(dataset, tmp_path):
    for model, annotators in ((None, None), (tmp_path / "m.nbm", ["a", "b"])):
        with pytest.raises(q.ReviewOptionError, match=r"^give one of --model \(a saved estimator\) or "
                                                      r"--annotators \(label sets a,b\)$") as e:
            q.review_queue(dataset, model=model, annotators=annotators)
        assert e.value.option is None
    with pytest.raises(q.ReviewOptionError, match="^no saved estimator at ") as e:
        q.review_queue(dataset, model=tmp_path / "m.nbm")
    assert e.value.option == "--model"


def test_the_review_is_never_written_into_a_set_under_review(dataset, tmp_path):
    with pytest.raises(q.ReviewOptionError, match="^alice is one of the sets under review") as e:
        q.review_queue(dataset, annotators=["alice", "bob"], annotator="alice", root=tmp_path)
    assert e.value.option == "--annotator"
    folder = tmp_path / "d" / "bob"  # the same set, named by its folder
    with pytest.raises(q.ReviewOptionError, match="sets under review"):
        q.review_queue(dataset, annotators=["alice", str(folder)], annotator="bob", root=tmp_path)


def test_the_queue_by_disagreement_and_by_a_model(dataset, tmp_path):
    """The real scores: alice's truth labels against bob's, a simulated annotator who places boundaries a frame
    or two off, looked up by name under ``root``; and a saved Manual model's uncertainty."""
    from nistbench.dataset import Dataset
    from nistbench.dataset.frames import run_frames
    from nistbench.estimation.registry import create
    from nistbench.labels import LabelSet, from_truth
    from nistbench.labels.annotator import simulate
    from nistbench.labels.labelset import frame_times

    ds = Dataset.open(dataset)
    alice, bob = LabelSet(tmp_path / "d" / "alice"), LabelSet(tmp_path / "d" / "bob")
    from_truth(ds, alice.folder)
    assert simulate(ds, bob.folder, seed=1).moved > 0
    r = q.review_queue(dataset, annotators=["alice", "bob"], root=tmp_path, top=2)
    assert (r.kind, r.source, len(r.items)) == ("disagreement", "alice,bob", 2)
    whole = rv.by_disagreement(ds, [alice, bob])
    assert [(i.run_id, i.score) for i in r.items] == [(i.run_id, i.score) for i in whole[:2]] and len(whole) == 3
    first = r.items[0]
    t = frame_times(ds, first.run_id)
    differ = np.flatnonzero(alice.read(first.run_id).states_at(t) != bob.read(first.run_id).states_at(t))
    assert differ.size > 0 and first.frames.tolist() == differ.tolist()
    assert first.score == pytest.approx(differ.size / 2 / len(t))
    model = create("Manual").fit().save(tmp_path / "m.nbm")
    r = q.review_queue(dataset, model=model)
    assert (r.kind, r.source) == ("uncertainty", str(model)) and sorted(i.run_id for i in r.items) == ds.run_ids
    assert [(i.run_id, i.score) for i in r.items] == [(i.run_id, i.score) for i in rv.by_model(ds, model)]
    assert all(i.n_frames == len(run_frames(ds.read(i.run_id))) for i in r.items)
    path = q.write_queue(tmp_path / "queue.json", r)
    written = json.loads(path.read_text())
    assert written["kind"] == "uncertainty" and written["source"] == str(model)
    assert [run["run_id"] for run in written["runs"]] == [i.run_id for i in r.items]
