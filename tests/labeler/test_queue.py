"""The review queue as the library builds it from ``labels review``'s options (``nistbench.labeler.queue``): one
source of order, the review written to a set not under review, the first ``top`` runs; the scores themselves are
``labeler.review``'s (stubbed here, tested in test_review.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nistbench.labeler import queue as q
from nistbench.labeler.review import ReviewRun


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from nistbench.sim.scripted import record_dataset

    root = tmp_path_factory.mktemp("queue") / "d"
    record_dataset(root, runs=3)
    return root


def _items(n):
    return [ReviewRun(f"r{i}", 1.0 - i / 10, np.array([i]), (f"note {i}",), 10) for i in range(n)]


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


def test_the_queue_by_disagreement_and_by_a_model(dataset, tmp_path, monkeypatch):
    seen = {}

    def by_disagreement(ds, sets, *, progress):
        seen["sets"] = [s.folder for s in sets]
        return _items(4)

    monkeypatch.setattr("nistbench.labeler.review.by_disagreement", by_disagreement)
    monkeypatch.setattr("nistbench.labeler.review.by_model", lambda ds, model, *, progress: _items(2))
    r = q.review_queue(dataset, annotators=["alice", "bob"], root=tmp_path, top=3)
    assert (r.kind, r.source, [i.run_id for i in r.items]) == ("disagreement", "alice,bob", ["r0", "r1", "r2"])
    assert seen["sets"] == [tmp_path / "d" / "alice", tmp_path / "d" / "bob"]
    model = tmp_path / "m.nbm"
    model.write_bytes(b"")
    r = q.review_queue(dataset, model=model)
    assert (r.kind, r.source, len(r.items)) == ("uncertainty", str(model), 2)
    path = q.write_queue(tmp_path / "queue.json", r)
    written = json.loads(path.read_text())
    assert written["kind"] == "uncertainty" and written["source"] == str(model)
