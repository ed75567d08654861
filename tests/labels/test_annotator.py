"""The simulated annotator (nistbench.labels.annotator) and the boundary F1 of `labels agree`.

The statistics are measured from label files written and read back, against the truth they were made from:
boundary offsets are file minus truth, confusions the segments whose state the file changed. At 10 Hz frames an
offset drawn from N(μ, σ) and rounded to the nearest frame has the variance σ² + Δ²/12 (Sheppard's correction,
Δ = 0.1 s), exact to a relative exp(-2π²σ²/Δ²) < 1e-8 for σ ≥ Δ, and the mean μ. Each tolerance is 4 standard
errors (a sample SD's is σ/√(2(n-1)), a mean's σ/√n, a share's √(p(1-p)/n)): a correct annotator fails one with
probability 6e-5 at a random seed; the seeds here are fixed, so the tests are deterministic.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.dataset import Dataset
from nistbench.errors import NistbenchError
from nistbench.labeler.session import LabelSession
from nistbench.labels import LabelError, LabelSet, RunLabels, annotator, editlog, segments_from_frames
from nistbench.labels.agreement import agreement, match_boundaries
from nistbench.labels.annotator import AnnotatorModel, AnnotatorParameterError, simulate_run
from nistbench.labels.labelset import frame_times, log_path, read, validate, write
from nistbench.sim.dataset import DatasetDefinition, quick, record_dataset

runner = CliRunner()
T0 = 1_767_225_600_000_000_000
FRAME_S = 0.1
NEIGHBOURS = {frozenset(p) for p in AnnotatorModel().neighbours}
# A truth-like cycle every transition of which the domain allows: 6 crisp and 4 ambiguous boundaries.
CYCLE = ["FREE", "ONSURFACE", "SEARCHING", "ALIGNED", "INSERTED", "FULLYINSERTED", "INSERTED", "ALIGNED",
         "SEARCHING", "FALLEN"]


def truth_run(cycles: int, frames_per_segment: int) -> tuple[np.ndarray, np.ndarray]:
    """(T,) frame times at 10 Hz and (T,) truth states: CYCLE repeated, then FREE."""
    states = np.repeat(np.array(CYCLE * cycles + ["FREE"], dtype=object), frames_per_segment)
    return T0 + np.arange(len(states), dtype=np.int64) * 100_000_000, states


def written(tmp_path, run_id, t, states, domain, model, seed=0) -> tuple[RunLabels, RunLabels]:
    """(truth, simulated) labels of one run, each written to a label file and read back."""
    truth = RunLabels(run_id, "truth", (domain.name, domain.version), segments_from_frames(t, states))
    sim = simulate_run(run_id, t, states, domain, model, seed=seed)
    return (read(write(tmp_path / "truth" / f"{run_id}.yaml", truth)),
            read(write(tmp_path / "sim" / f"{run_id}.yaml", sim.labels)))


def offsets(pairs) -> tuple[np.ndarray, np.ndarray]:
    """Boundary offsets in s (file minus truth) of label pairs with the same segments, split crisp/ambiguous."""
    crisp, ambiguous = [], []
    for truth, sim in pairs:
        a, b = truth.segments, sim.segments
        assert b.state.tolist() == a.state.tolist()  # no segment vanished, none was confused
        d = (b.start_ns.to_numpy()[1:] - a.start_ns.to_numpy()[1:]) / 1e9
        for x, before, after in zip(d, a.state.iloc[:-1], a.state.iloc[1:]):
            (ambiguous if frozenset((before, after)) in NEIGHBOURS else crisp).append(x)
    return np.array(crisp), np.array(ambiguous)


@pytest.mark.parametrize("noise_scale", [1.0, 2.4])
def test_boundary_offsets_have_the_spread_and_bias_of_the_references(tmp_path, domain, noise_scale):
    model = AnnotatorModel(confusion_rate=0.0, noise_scale=noise_scale)
    pairs = [written(tmp_path, f"run-{i:03d}", *truth_run(20, 80), domain, model) for i in range(20)]
    crisp, ambiguous = offsets(pairs)
    bias = annotator.annotator_bias_s(model, 0)
    assert abs(bias) <= 0.05 * noise_scale
    for d, sigma in ((crisp, 0.1), (ambiguous, 0.25)):
        expected = np.sqrt((noise_scale * sigma) ** 2 + FRAME_S ** 2 / 12)
        se_sd, se_mean = expected / np.sqrt(2 * (len(d) - 1)), expected / np.sqrt(len(d))
        print(f"scale {noise_scale}: n {len(d)}, SD {d.std(ddof=1):.4f} (expected {expected:.4f} ± "
              f"{4 * se_sd:.4f}), mean {d.mean():+.4f} (bias {bias:+.4f} ± {4 * se_mean:.4f})")
        assert abs(d.std(ddof=1) - expected) < 4 * se_sd
        assert abs(d.mean() - bias) < 4 * se_mean
        assert np.allclose(d / FRAME_S, np.round(d / FRAME_S))  # on frames
    assert len(crisp) == 2400 and len(ambiguous) == 1600


def test_the_bias_is_one_per_annotator_within_its_range():
    model = AnnotatorModel()
    biases = np.array([annotator.annotator_bias_s(model, seed) for seed in range(400)])
    assert (np.abs(biases) <= 0.05).all() and biases.min() < -0.045 and biases.max() > 0.045
    assert abs(biases.mean()) < 4 * 0.1 / np.sqrt(12 * 400)  # U(-0.05, 0.05): SD 0.1/√12
    scaled = annotator.annotator_bias_s(AnnotatorModel(noise_scale=3.0), 7)
    assert scaled == pytest.approx(3 * annotator.annotator_bias_s(model, 7))


def test_confusions_are_3_percent_of_the_segments_that_can_be_and_only_neighbours(tmp_path, domain):
    model = AnnotatorModel(noise_scale=0.0)  # no jitter: each truth segment's frames hold one state
    confused = eligible = segments = 0
    options = {}  # (state before as labelled, truth state, truth state after) -> the neighbours allowed there
    for i in range(40):
        t, states = truth_run(200, 2)
        sim = simulate_run(f"run-{i:03d}", t, states, domain, model, seed=3).labels
        if i == 0:  # the file holds these labels exactly
            pd.testing.assert_frame_equal(read(write(tmp_path / "run-000.yaml", sim)).segments, sim.segments)
        assert validate(sim, domain, frame_t=t) == []
        labelled = sim.states_at(t)
        seg = segments_from_frames(t, states)
        first = np.searchsorted(t, seg.start_ns.to_numpy())
        assert (labelled[first] == labelled[first + 1]).all()
        now = labelled[first]
        truth = seg.state.to_numpy(object)
        for j, state in enumerate(truth):
            key = (now[j - 1] if j else None, state, truth[j + 1] if j + 1 < len(truth) else None)
            if key not in options:
                before, _, after = key
                options[key] = [o for p in NEIGHBOURS if state in p for o in p - {state}
                                if (before is None or domain.allows(before, o))
                                and (after is None or domain.allows(o, after))]
            eligible += bool(options[key])
            if now[j] != state:
                assert now[j] in options[key], key  # a neighbour the domain allows there
                confused += 1
        segments += len(truth)
    share, se = confused / eligible, np.sqrt(0.03 * 0.97 / eligible)
    print(f"{confused} of {eligible} segments that can be confused ({share:.4f}, expected 0.03 ± {4 * se:.4f}); "
          f"{segments} segments in all")
    assert abs(share - 0.03) < 4 * se and eligible > 20_000


def test_boundaries_stay_on_frames_in_order_and_no_segment_vanishes(domain):
    rng = np.random.default_rng(5)
    lengths = rng.integers(1, 5, size=400)  # segments of 1 to 4 frames under a 1.5 s spread (15 frames)
    states = np.repeat(np.array((CYCLE * 40)[:400], dtype=object), lengths)
    t = T0 + np.cumsum(rng.integers(90, 110, size=len(states))) * 1_000_000  # frames 90-110 ms apart
    truth = segments_from_frames(t, states)
    for rate in (0.0, 1.0):
        sim = simulate_run("r", t, states, domain, AnnotatorModel(noise_scale=6.0, confusion_rate=rate), seed=1)
        seg = sim.labels.segments
        assert validate(sim.labels, domain, frame_t=t) == []
        assert np.isin(seg.start_ns, t).all() and seg.end_ns.iloc[-1] == t[-1] and seg.start_ns.iloc[0] == t[0]
        if rate == 0.0:
            assert seg.state.tolist() == truth.state.tolist()  # every segment kept (each at least one frame)
            k, k_truth = np.searchsorted(t, seg.start_ns), np.searchsorted(t, truth.start_ns)
            assert (k[1:-1] > k_truth[:-2]).all() and (k[1:-1] < k_truth[2:]).all()  # never past a neighbour
            assert sim.moved > 200
        else:
            assert sim.confused > 50


def test_the_edit_log_replays_to_the_file(tmp_path, domain):
    t, states = truth_run(5, 30)
    for rate in (0.03, 1.0):
        sim = simulate_run("r", t, states, domain, AnnotatorModel(confusion_rate=rate), seed=2)
        session = LabelSession(run_id="r", frame_t_ns=t, states=states, domain=domain, annotator="x")
        for change in sim.changes:
            assert change["simulated"] is True
            if change["op"] == "set":
                assert session.set_state(change["from_frame"], change["state"])
            elif change["op"] == "move":
                assert session.move_boundary(change["from_frame"], change["to_frame"] - change["from_frame"])
        assert sim.changes[-1]["op"] == "accept" and sim.changes[-1]["model"]["confusion_rate"] == rate
        assert (session.states == sim.states).all() and (sim.labels.states_at(t) == sim.states).all()


def test_labels_depend_on_seed_and_run_id_alone(domain):
    t, states = truth_run(3, 20)

    def text(run_id, seed):
        return simulate_run(run_id, t, states, domain, seed=seed).labels.segments.to_csv()

    assert text("usb-000", 0) == text("usb-000", 0)
    assert text("usb-000", 1) != text("usb-000", 0) and text("usb-001", 0) != text("usb-000", 0)
    words = np.frombuffer(hashlib.sha256(b"usb-000").digest()[:16], dtype="<u4").tolist()
    assert annotator.run_seed(4, "usb-000").entropy == [4, *words]
    code = ("import hashlib, numpy as np; from nistbench.domain import load_domain; "
            "from nistbench.labels.annotator import simulate_run; "
            f"s = np.repeat(np.array({CYCLE!r} * 3 + ['FREE'], dtype=object), 20); "
            "t = 1767225600000000000 + np.arange(len(s), dtype=np.int64) * 100000000; "
            "print(hashlib.sha256(simulate_run('usb-000', t, s, load_domain()).labels.segments.to_csv().encode())"
            ".hexdigest())")
    digests = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                              env={**os.environ, "PYTHONHASHSEED": h}).stdout for h in ("1", "2")}
    assert digests == {hashlib.sha256(text("usb-000", 0).encode()).hexdigest() + "\n"}  # not Python's hash()


@pytest.mark.parametrize("kwargs, message", [
    ({"crisp_sigma_s": -0.1}, "crisp_sigma_s must be in [0, inf) s, got -0.1"),
    ({"ambiguous_sigma_s": float("nan")}, "ambiguous_sigma_s must be in [0, inf) s, got nan"),
    ({"bias_s": -1}, "bias_s must be in [0, inf) s, got -1"),
    ({"confusion_rate": 1.5}, "confusion_rate must be in [0, 1], got 1.5"),
    ({"confusion_rate": -0.01}, "confusion_rate must be in [0, 1], got -0.01"),
    ({"noise_scale": -2.0}, "noise_scale must be in [0, inf), got -2.0"),
    ({"neighbours": (("SEARCHING", "SEARCHING"),)}, "neighbours must be pairs of two different state names"),
])
def test_parameters_out_of_range_are_refused_in_one_line(kwargs, message):
    with pytest.raises(AnnotatorParameterError) as exc:
        AnnotatorModel(**kwargs)
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value)
    assert isinstance(exc.value, NistbenchError) and isinstance(exc.value, ValueError)
    with pytest.raises(AnnotatorParameterError, match=r"seed must be a whole number in \[0, inf\), got -1"):
        annotator.annotator_bias_s(AnnotatorModel(), -1)


def test_match_boundaries_by_hand():
    s = 1_000_000_000
    a = np.array([0.0, 1.0, 2.0, 5.0]) * s
    b = np.array([0.3, 0.9, 1.1, 4.0, 5.6]) * s
    # 0 - 0.3 and 1.0 - 0.9 pair; 1.1 is 0.9 from 2.0, 4.0 is 1.0 from 5.0, 5.6 is 0.6 from 5.0: 2 pairs
    assert match_boundaries(a, b, s // 2) == 2  # precision 2/5, recall 2/4, F1 4/9
    assert match_boundaries(a, b, s) == 4  # 2.0 - 1.1, 5.0 - 4.0 (5.6 left over)
    # The largest matching, not each boundary's nearest: 1.0 takes 0.7 so that 1.3 can take 1.2.
    assert match_boundaries(np.array([1.0, 1.3]) * s, np.array([0.7, 1.2]) * s, int(0.35 * s)) == 2
    assert match_boundaries(np.array([1.0]) * s, np.array([1.5]) * s, s // 2) == 1  # the tolerance included
    assert match_boundaries(np.array([], np.int64), b, s) == 0


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("annotator") / "quick"
    record_dataset(out, quick(DatasetDefinition()).replace(tasks=("usb", "dsub")), jobs=2)
    return Dataset.open(out)


def test_agreement_reports_the_boundary_f1_by_hand(sim, tmp_path, domain):
    root = tmp_path / "labels"
    assert runner.invoke(app, ["labels", "from-truth", str(sim.root), "--root", str(root)]).exit_code == 0
    truth = LabelSet(root / sim.name / "truth")
    other = LabelSet(root / sim.name / "bob")
    for run_id, shift_ns in zip(sim.run_ids, (300_000_000, 800_000_000)):  # FREE -> ONSURFACE earlier
        seg = truth.read(run_id).segments.copy()
        seg.loc[0, "end_ns"] -= shift_ns
        seg.loc[1, "start_ns"] -= shift_ns
        write(other.path(run_id), RunLabels(run_id, "bob", ("insertion", 1), seg))
    n = sum(len(truth.read(r).segments) - 1 for r in sim.run_ids)
    r = agreement(sim, truth, other, domain)  # 0.5 s: the 0.8 s shift is unmatched in A and in B
    assert (r["boundaries"], r["boundaries_b"], r["boundaries_matched"]) == (n, n, n - 1)
    assert r["boundary_f1"] == pytest.approx((n - 1) / n) and r["boundary_precision"] == r["boundary_recall"]
    assert agreement(sim, truth, other, domain, tolerance_s=0.8)["boundary_f1"] == 1.0
    assert agreement(sim, truth, other, domain, tolerance_s=0.2)["boundaries_matched"] == n - 2
    result = runner.invoke(app, ["labels", "agree", "truth", "bob", "--dataset", str(sim.root), "--root",
                                 str(root), "--tolerance", "0.2"])
    assert result.exit_code == 0, result.output
    assert f"boundary F1 at 0.2 s: {(n - 2) / n:.3f} (precision {(n - 2) / n:.3f}, recall {(n - 2) / n:.3f}; " \
           f"{n - 2} matched of {n} in A and {n} in B)" in result.output
    with pytest.raises(LabelError, match=r"tolerance must be in \[0, inf\) s"):
        agreement(sim, truth, other, domain, tolerance_s=-1.0)


def test_labels_simulate_cli(sim, tmp_path, domain):
    root = tmp_path / "labels"
    folder = root / sim.name / "sim-annotator"
    simulate = ["labels", "simulate", str(sim.root), "--root", str(root)]
    result = runner.invoke(app, simulate)
    assert result.exit_code == 0, result.output
    assert f"wrote 2 label file(s) to {folder}: bias " in result.output and "segments confused" in result.output
    result = runner.invoke(app, ["labels", "check", str(sim.root), "--root", str(root), "--annotator",
                                 "sim-annotator"])
    assert result.exit_code == 0 and "2 runs labelled, no problems" in result.output, result.output
    files = {r: LabelSet(folder).path(r).read_text() for r in sim.run_ids}
    for run_id in sim.run_ids:
        labels = LabelSet(folder).read(run_id)
        assert labels.annotator == "sim-annotator"
        assert np.isin(labels.segments.start_ns, frame_times(sim, run_id)).all()
        log = editlog.read(log_path(LabelSet(folder).path(run_id)))
        assert log[-1]["change"]["op"] == "accept" and {e["annotator"] for e in log} == {"sim-annotator"}

    result = runner.invoke(app, simulate)  # existing files: refused, in one line
    assert result.exit_code == 2 and result.output.strip().splitlines() == [
        (f"error: {folder} already labels 2 run(s) (e.g. {sim.run_ids[0]}); pass --overwrite to replace them "
         f"(the old files are kept as .bak)")], result.output
    assert runner.invoke(app, [*simulate, "--overwrite"]).exit_code == 0  # the same seed: the same files
    assert {r: LabelSet(folder).path(r).read_text() for r in sim.run_ids} == files
    assert runner.invoke(app, [*simulate, "--overwrite", "--seed", "1"]).exit_code == 0
    assert {r: LabelSet(folder).path(r).read_text() for r in sim.run_ids} != files
    assert (folder / f"{sim.run_ids[0]}.edits.jsonl.bak").exists()

    assert runner.invoke(app, ["labels", "from-truth", str(sim.root), "--root", str(root)]).exit_code == 0
    result = runner.invoke(app, ["labels", "agree", "truth", "sim-annotator", "--dataset", str(sim.root),
                                 "--root", str(root)])
    assert result.exit_code == 0 and "boundary F1 at 0.5 s: " in result.output, result.output

    person = LabelSet(folder).path(sim.run_ids[1])  # a person edits one run: never replaced
    editlog.append(log_path(person), annotator="alice", run_id=sim.run_ids[1],
                   change={"op": "set", "from_frame": 3, "to_frame": 9, "state": "ONSURFACE", "was": "FREE"})
    before = person.read_text()
    result = runner.invoke(app, [*simulate, "--overwrite"])
    assert result.exit_code == 2 and result.output.strip().splitlines() == [
        (f"error: {person} holds a person's labels ({sim.run_ids[1]}.edits.jsonl has their changes); it is "
         f"never replaced: simulate under another name")], result.output
    assert person.read_text() == before

    for args, line in ((["--name", "truth"], "'truth' is the ground truth's label set"),
                       (["--noise-scale", "-1", "--name", "x"], "error: noise_scale must be in [0, inf), got -1.0"),
                       (["--seed", "-3", "--name", "x"], "error: seed must be a whole number in [0, inf), got -3")):
        result = runner.invoke(app, [*simulate, *args])
        assert result.exit_code == 2 and len(result.output.strip().splitlines()) == 1, result.output
        assert line in result.output and "Traceback" not in result.output
    assert not (root / sim.name / "x").exists()
    assert json.loads((folder / f"{sim.run_ids[0]}.edits.jsonl").read_text().splitlines()[-1])["change"]["seed"] == 1


def test_bad_runs_and_unknown_neighbours_are_refused(domain):
    t, states = truth_run(1, 5)
    with pytest.raises(LabelError, match=r"frame times \(T,\) and truth states \(T,\)"):
        simulate_run("r", t, states[:-1], domain)
    with pytest.raises(LabelError, match="strictly increasing"):
        simulate_run("r", t[::-1], states, domain)
    with pytest.raises(NistbenchError, match="has no state 'LOOSE'"):
        simulate_run("r", t, states, domain, AnnotatorModel(neighbours=(("INSERTED", "LOOSE"),)))
