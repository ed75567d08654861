"""The review queue (nistbench.labeler.review, `nistbench labels review`): its scores against loops written out
frame by frame, the queue on a real recorded dataset by annotators' disagreement and by a fitted model's
uncertainty, and a review in a headless Rerun viewer that opens the runs in the queue's order at their flagged
frames."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.labeler import review as rv
from nistbench.labels import from_truth
from nistbench.labels.errors import LabelError
from nistbench.labels.labelset import LabelSet, read, write

runner = CliRunner()


def test_the_scores_against_frame_by_frame_loops():
    rng = np.random.default_rng(0)
    beliefs = rng.dirichlet(np.ones(7), size=50)
    assert rv.uncertainty(beliefs) == pytest.approx([1 - max(row) for row in beliefs])
    states = np.array(["FREE", "ONSURFACE", "SEARCHING"], dtype=object)
    labels = states[rng.integers(0, 3, size=(3, 40))]
    expected = []
    for t in range(40):
        votes = [list(labels[:, t]).count(s) for s in states]
        expected.append(1 - max(votes) / 3)
    assert rv.disagreement(labels) == pytest.approx(expected)
    assert rv.disagreement(labels[:2]).tolist() == [0.5 if a != b else 0.0 for a, b in zip(*labels[:2])]
    with pytest.raises(ValueError, match=r"annotators >= 2"):
        rv.disagreement(labels[:1])
    with pytest.raises(ValueError, match=r"\(frames, states\)"):
        rv.uncertainty(beliefs[0])
    assert rv.spans(np.array([3, 4, 5, 9, 11, 12])) == [[3, 5], [9, 9], [11, 12]] and rv.spans(np.zeros(0)) == []


@pytest.fixture
def two_sets(estimation_split, tmp_path):
    """The truth label set and a copy in which one run's second segment takes another state."""
    ds = estimation_split[0]
    truth = LabelSet(tmp_path / "truth")
    from_truth(ds, truth.folder)
    other = LabelSet(tmp_path / "other")
    shutil.copytree(truth.folder, other.folder)
    changed = ds.run_ids[4]
    labels = read(other.path(changed))
    seg = labels.segments.copy()
    seg.loc[1, "state"] = "FALLEN" if seg.loc[1, "state"] != "FALLEN" else "FREE"
    write(other.path(changed), type(labels)(labels.run_id, "other", labels.domain, seg))
    return ds, truth, other, changed


def test_the_queue_by_disagreement_puts_the_changed_run_first_at_its_changed_frames(two_sets):
    from nistbench.labels.labelset import frame_times

    ds, truth, other, changed = two_sets
    queue = rv.by_disagreement(ds, [truth, other])
    assert [r.run_id for r in queue][0] == changed and len(queue) == len(ds.run_ids)
    t = frame_times(ds, changed)
    a, b = read(truth.path(changed)).states_at(t), read(other.path(changed)).states_at(t)
    differ = np.flatnonzero(a != b)
    first = queue[0]
    assert differ.size > 0 and first.frames.tolist() == differ.tolist()
    assert first.score == pytest.approx(differ.size / 2 / len(t)) and first.n_frames == len(t)
    assert first.note(int(differ[0])) == f"truth {a[differ[0]]}, other {b[differ[0]]}"
    assert all(r.score == 0 and not len(r.frames) for r in queue[1:])
    assert [r.run_id for r in queue[1:]] == sorted(r for r in ds.run_ids if r != changed)  # ties by run id
    with pytest.raises(LabelError, match="two or more label sets"):
        rv.by_disagreement(ds, [truth])
    with pytest.raises(LabelError, match="must differ"):
        rv.by_disagreement(ds, [truth, truth])


def test_the_queue_by_a_models_uncertainty(estimation_split, tmp_path):
    from nistbench.dataset.frames import run_frames
    from nistbench.estimation.registry import create

    ds, train, val, _ = estimation_split
    path = create("Pred-MF", target="truth_state").fit(train, val).save(tmp_path / "pred.nbm")
    queue = rv.by_model(ds, path)
    from nistbench.estimation.base import Estimator

    model = Estimator.load(path)
    scores = {}
    for run_id in ds.run_ids:
        b = model.predict_proba(run_frames(ds.read(run_id)))
        scores[run_id] = float(np.mean([1 - max(row) for row in b]))
        item = next(r for r in queue if r.run_id == run_id)
        assert item.score == pytest.approx(scores[run_id])
        assert item.frames.tolist() == [t for t, row in enumerate(b) if max(row) < 0.6]
    assert [r.run_id for r in queue] == sorted(scores, key=lambda r: (-scores[r], r))
    assert any(len(r.frames) for r in queue)  # a model this small is unsure somewhere


def test_labels_review_list_and_json(two_sets, tmp_path):
    ds, truth, other, changed = two_sets
    out = tmp_path / "queue.json"
    result = runner.invoke(app, ["labels", "review", str(ds.root), "--annotators", f"{truth.folder},{other.folder}",
                                 "--list", "--top", "2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "review queue: 2 run(s) by disagreement" in result.output and changed in result.output
    data = json.loads(out.read_text())
    assert data["kind"] == "disagreement" and [r["run_id"] for r in data["runs"]][0] == changed
    assert data["runs"][0]["flagged"] == rv.spans(rv.by_disagreement(ds, [truth, other])[0].frames)
    for args, message in ((["--list"], "give one of --model"),
                          (["--annotators", str(truth.folder), "--list"], "two or more label sets"),
                          (["--model", str(tmp_path / "none.nbm"), "--list"], "no saved estimator"),
                          (["--annotators", f"{truth.folder},{tmp_path / 'nobody'}", "--list"], "no label set here"),
                          (["--annotators", f"{truth.folder},{other.folder}", "--annotator", str(other.folder)],
                           "one of the sets under review")):
        result = runner.invoke(app, ["labels", "review", str(ds.root), *args])
        assert result.exit_code == 2 and message in result.output, result.output
        assert "Traceback" not in result.output


@pytest.mark.viewer
def test_a_review_opens_the_queue_in_order_at_its_flagged_frames(two_sets, tmp_path):
    from nistbench.labeler.app import label

    ds, truth, other, changed = two_sets
    queue = rv.by_disagreement(ds, [truth, other])[:2]
    said = []
    labeler = label(ds.root, annotator="reviewer", root=tmp_path / "labels", headless=True,
                    keys=["c"] * len(queue[0].frames) + ["q"], say=said.append, run_ids=[r.run_id for r in queue], review={r.run_id: r for r in queue})
    first = queue[0]
    assert labeler.run_ids == [r.run_id for r in queue]
    opened = next(line for line in said if line.startswith(f"{changed} (1/2)"))
    assert f"{len(first.frames)} flagged frame(s) from {first.frames[0]}" in opened
    jumps = [line for line in said if line.startswith("frame ")]
    assert [int(line.split(":")[0].split()[1]) for line in jumps] == first.frames[1:].tolist()
    assert jumps[0].endswith(first.note(int(first.frames[1])))
    assert any(line.startswith(f"no flagged frame after {first.frames[-1]}") for line in said)
