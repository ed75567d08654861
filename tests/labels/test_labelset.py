"""Label sets: the file format, from-truth, checks, agreement, and the frames table joining them."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.dataset import Dataset, frames
from nistbench.labels import LabelError, LabelSet, RunLabels, editlog, from_truth, segments_from_frames
from nistbench.labels.agreement import agreement
from nistbench.labels.labelset import check, log_path, parse, read, to_text, validate, write
from nistbench.sim.dataset import DatasetDefinition, quick, record_dataset

runner = CliRunner()
T0 = 1_767_225_600_000_000_000


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab") / "quick"
    record_dataset(out, quick(DatasetDefinition()).replace(tasks=("usb", "dsub", "round-16mm")), jobs=2)
    return Dataset.open(out)


def labels_of(segments, run_id="r"):
    df = pd.DataFrame(segments, columns=["start_ns", "end_ns", "state"]).astype({"start_ns": np.int64,
                                                                               "end_ns": np.int64})
    return RunLabels(run_id=run_id, annotator="me", domain=("insertion", 1), segments=df)


def test_segments_from_frames_and_back():
    t = T0 + np.arange(6) * 100_000_000
    states = np.array(["FREE", "FREE", "ONSURFACE", "SEARCHING", "SEARCHING", "ALIGNED"], object)
    seg = segments_from_frames(t, states)
    assert seg.state.tolist() == ["FREE", "ONSURFACE", "SEARCHING", "ALIGNED"]
    assert seg.start_ns.iloc[1] == t[2] and seg.end_ns.iloc[-1] == t[-1]
    assert labels_of(seg.values.tolist()).states_at(t).tolist() == states.tolist()


def test_file_round_trip_is_one_line_per_segment(tmp_path):
    labels = labels_of([[T0, T0 + 5, "FREE"], [T0 + 5, T0 + 9, "ONSURFACE"]], run_id="run-1")
    text = to_text(labels)
    assert text.count("\n- [") == 2
    path = write(tmp_path / "run-1.yaml", labels)
    back = read(path)
    assert back.run_id == "run-1" and back.domain == ("insertion", 1)
    pd.testing.assert_frame_equal(back.segments, labels.segments)


def test_rewriting_keeps_a_backup(tmp_path):
    path = tmp_path / "r.yaml"
    write(path, labels_of([[T0, T0 + 5, "FREE"]]))
    first = path.read_text()
    write(path, labels_of([[T0, T0 + 5, "ONSURFACE"]]))
    assert (tmp_path / "r.yaml.bak").read_text() == first and "ONSURFACE" in path.read_text()
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize("text, message", [
    ("format: other\n", "not a label file"),
    ("format: nistbench-labels/1\ndomain: {name: insertion, version: 1}\nsegments: []\n", "non-empty list"),
    ("format: nistbench-labels/1\ndomain: {name: insertion, version: 1}\nsegments:\n- [1, FREE]\n",
     "segment 0 must be"),
    ("format: nistbench-labels/1\ndomain: insertion\nsegments:\n- [1, 2, FREE]\n", "domain must be"),
    ("format: nistbench-labels/1\ncolour: red\n", "unknown key(s) colour"),
    ("segments: [\n", "not valid YAML"),
])
def test_bad_files_are_refused(text, message):
    with pytest.raises(LabelError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse(text, path="x.yaml")


def test_validate_finds_gaps_overlaps_unknown_states_and_forbidden_transitions(domain):
    s = 1_000_000_000
    labels = labels_of([[T0, T0 + s, "FREE"], [T0 + 2 * s, T0 + 3 * s, "SEARCHING"],
                        [T0 + 2 * s + s // 2, T0 + 4 * s, "FLYING"]])
    problems = validate(labels, domain, frame_t=np.array([T0, T0 + 5 * s]))
    text = "\n".join(problems)
    assert "gap from 1.00 s to 2.00 s" in text and "overlap from 2.50 s to 3.00 s" in text
    assert "unknown state 'FLYING'" in text and "FREE -> SEARCHING at 2.00 s is not allowed" in text
    assert "not every frame" in text
    assert validate(labels_of([[T0, T0 + s, "FREE"], [T0 + s, T0 + 2 * s, "ONSURFACE"]]), domain) == []


def test_from_truth_check_agree_and_frames(sim, tmp_path, domain):
    folder = tmp_path / "labels" / sim.name / "truth"
    written = from_truth(sim, folder)
    assert len(written) == 3 and check(sim, folder, domain) == {}
    with pytest.raises(LabelError, match="already labels 3 run"):
        from_truth(sim, folder)
    table = frames(sim, labels=LabelSet(folder).segments())
    assert (table.label == table.truth_state).all()  # truth labels reproduce the per-frame truth exactly

    # A second annotator: one boundary 0.3 s late, one run unlabelled.
    other = LabelSet(tmp_path / "labels" / sim.name / "bob")
    runs = LabelSet(folder).run_ids()
    first = LabelSet(folder).read(runs[0])
    seg = first.segments.copy()
    seg.loc[1, "start_ns"] += 300_000_000
    seg.loc[0, "end_ns"] += 300_000_000
    write(other.path(runs[0]), RunLabels(runs[0], "bob", first.domain, seg))
    write(other.path(runs[1]), LabelSet(folder).read(runs[1]))
    r = agreement(sim, LabelSet(folder), other, domain)
    assert r["runs"] == 2 and 0.95 < r["agreement"] < 1.0 and 0.9 < r["kappa"] < 1.0
    assert r["offset_max_s"] == pytest.approx(0.3) and r["unmatched"] == 0
    problems = check(sim, other.folder, domain)  # bob's files were written here, not edited by a person
    log = "never touched by a person (no edits in {}.edits.jsonl)"
    assert {p: [line.split(":")[0] for line in lines] for p, lines in problems.items()} == {
        other.path(runs[0]): [log.format(runs[0])], other.path(runs[1]): [log.format(runs[1])],
        other.path(runs[2]): ["not labelled (no such file)"]}
    for run_id in runs[:2]:
        editlog.append(log_path(other.path(run_id)), annotator="bob", run_id=run_id,
                       change={"op": "set", "from_frame": 3, "to_frame": 9, "state": "ONSURFACE", "was": "FREE"})
    assert check(sim, other.folder, domain) == {other.path(runs[2]): ["not labelled (no such file)"]}


def test_labels_cli(sim, tmp_path):
    root = tmp_path / "labels"
    result = runner.invoke(app, ["labels", "from-truth", str(sim.root), "--root", str(root)])
    assert result.exit_code == 0 and "wrote 3 label file(s)" in result.output, result.output
    result = runner.invoke(app, ["labels", "check", str(sim.root), "--root", str(root)])
    assert result.exit_code == 0 and "no problems" in result.output
    bad = root / sim.name / "truth" / f"{sim.run_ids[0]}.yaml"
    good = bad.read_text()
    bad.write_text(good.replace("ONSURFACE", "ONSURFAC"))
    result = runner.invoke(app, ["labels", "check", str(sim.root), "--root", str(root)])
    assert result.exit_code == 2 and f"error: {bad}: unknown state 'ONSURFAC'" in result.output
    agree = ["labels", "agree", "truth", str(root / sim.name / "truth"), "--dataset", str(sim.root), "--root",
             str(root)]
    result = runner.invoke(app, agree)  # a set with problems is not scored
    assert result.exit_code == 2 and f"error: {bad}: unknown state 'ONSURFAC'" in result.output, result.output
    bad.write_text(good)
    result = runner.invoke(app, agree)
    assert result.exit_code == 0 and "agreement 1.000" in result.output, result.output


def test_published_truth_labels_are_valid(domain):
    from pathlib import Path

    folder = Path(__file__).resolve().parents[2] / "labels" / "nist-sim-v1" / "truth"
    labelset = LabelSet(folder)
    assert len(labelset.run_ids()) == 120
    for run_id in labelset.run_ids():
        assert validate(labelset.read(run_id), domain, label=run_id) == []
