"""Benchmark metrics against scikit-learn and hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import accuracy_score, f1_score

from nistbench.metrics import (
    bootstrap_resamples,
    confusion_counts,
    frame_scores,
    nll_of_log_probs,
    paired_p_value,
    percentile_interval,
    pooled_scores,
    transition_latencies,
    true_state_nll,
)


def test_frame_scores_equal_scikit_learn_over_present_states():
    rng = np.random.default_rng(0)
    states = np.array(["FREE", "ONSURFACE", "SEARCHING", "ALIGNED", "INSERTED"])
    y_true = states[rng.integers(0, 4, 500)]  # INSERTED never true ...
    y_pred = np.where(rng.random(500) < 0.7, y_true, states[rng.integers(0, 5, 500)])  # ... but predicted
    s = frame_scores(y_true, y_pred, order=["FREE", "ONSURFACE", "SEARCHING", "ALIGNED", "INSERTED", "FALLEN"])
    assert s["accuracy"] == pytest.approx(accuracy_score(y_true, y_pred))
    assert s["mean_f1"] == pytest.approx(f1_score(y_true, y_pred, average="macro"))
    assert s["states"] == ["FREE", "ONSURFACE", "SEARCHING", "ALIGNED", "INSERTED"]  # FALLEN absent: not scored
    assert s["per_state"]["INSERTED"]["f1"] == 0.0 and s["per_state"]["INSERTED"]["support"] == 0
    assert s["confusion"].sum() == 500 and np.trace(s["confusion"]) == int(s["accuracy"] * 500)


def test_frame_scores_by_hand():
    s = frame_scores(["A", "A", "B", "B"], ["A", "B", "B", "B"])
    assert s["accuracy"] == 0.75
    # A: precision 1, recall 0.5, F1 2/3; B: precision 2/3, recall 1, F1 0.8
    assert s["mean_f1"] == pytest.approx((2 / 3 + 0.8) / 2)
    np.testing.assert_array_equal(s["confusion"], [[1, 1], [0, 2]])
    with pytest.raises(ValueError, match="same length"):
        frame_scores(["A"], ["A", "B"])


def test_transition_latency_delays_and_misses():
    true = ["FREE", "FREE", "ONSURFACE", "ONSURFACE", "ONSURFACE", "ALIGNED", "INSERTED", "INSERTED"]
    est = ["FREE", "FREE", "FREE", "ONSURFACE", "ONSURFACE", "ONSURFACE", "ONSURFACE", "INSERTED"]
    lat = transition_latencies(true, est, t_s=np.arange(8) * 0.1)
    assert [(x.state, x.frame) for x in lat] == [("ONSURFACE", 2), ("ALIGNED", 5), ("INSERTED", 6)]
    assert lat[0].delay_s == pytest.approx(0.1) and lat[1].missed and lat[2].delay_s == pytest.approx(0.1)


def test_nll_of_the_true_state():
    beliefs = np.array([[0.5, 0.5], [0.9, 0.1], [0.0, 1.0]])
    expected = -(np.log(0.5) + np.log(0.1) + np.log(1e-12)) / 3
    assert true_state_nll(beliefs, [0, 1, 0]) == pytest.approx(expected)
    with np.errstate(divide="ignore"):
        assert nll_of_log_probs(np.log([0.5, 0.1, 0.0])) == pytest.approx(expected)  # what the report scores
    with pytest.raises(ValueError, match="distribution"):
        true_state_nll(np.array([[0.5, 0.4]]), [0])


def test_pooled_scores_of_confusions_equal_frame_scores_of_the_frames_behind_them():
    rng = np.random.default_rng(3)
    names = np.array(["A", "B", "C", "D"])
    stack, expected = [], []
    for _ in range(20):
        y_true = rng.integers(0, 3, 200)  # D never true; sometimes never estimated either
        y_pred = np.where(rng.random(200) < 0.6, y_true, rng.integers(0, 4 if rng.random() < 0.5 else 3, 200))
        stack.append(confusion_counts(y_true, y_pred, 4))
        s = frame_scores(names[y_true], names[y_pred], order=list(names))
        expected.append((s["accuracy"], s["mean_f1"]))
    acc, f1 = pooled_scores(np.stack(stack))
    np.testing.assert_allclose(np.c_[acc, f1], expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(confusion_counts([0, 0, 1], [0, 1, 1], 2), [[1, 1], [0, 1]])
    with pytest.raises(ValueError, match="differ in shape"):
        confusion_counts([0], [0, 1], 2)


def test_bootstrap_resamples_by_hand():
    """Runs drawn with numpy's generator as documented: sorted ids, ``integers(0, n, n)`` per resample; by task,
    the tasks first, then each drawn task's runs."""
    units = {"r2": "t1", "r0": "t0", "r1": "t0"}
    rng = np.random.default_rng(7)
    flat = [[["r0", "r1", "r2"][i] for i in rng.integers(0, 3, 3)] for _ in range(4)]
    assert bootstrap_resamples(units, by_group=False, n_boot=4, seed=7) == flat
    rng = np.random.default_rng(7)
    members = {"t0": ["r0", "r1"], "t1": ["r2"]}
    by_task = []
    for _ in range(4):
        drawn = []
        for t in [["t0", "t1"][i] for i in rng.integers(0, 2, 2)]:
            drawn += [members[t][i] for i in rng.integers(0, len(members[t]), len(members[t]))]
        by_task.append(drawn)
    assert bootstrap_resamples(units, by_group=True, n_boot=4, seed=7) == by_task
    with pytest.raises(ValueError, match="no units"):
        bootstrap_resamples({}, by_group=False)


def test_percentile_interval_and_paired_p_value_by_hand():
    values = np.arange(1, 201, dtype=float)  # 1..200: the 2.5th percentile is 1 + 0.025 * 199
    lo, hi = percentile_interval(values)
    assert lo == pytest.approx(1 + 0.025 * 199, abs=1e-12) and hi == pytest.approx(1 + 0.975 * 199, abs=1e-12)
    assert percentile_interval(values, level=0.5) == pytest.approx((1 + 0.25 * 199, 1 + 0.75 * 199))
    assert paired_p_value([1, 2, 3, -1]) == pytest.approx(0.5)  # 1 of 4 at or below 0, twice that
    assert paired_p_value([1, 2, 3, 4]) == 0.0
    assert paired_p_value([0, 0, 0, 0]) == 1.0  # capped at 1


def test_expected_calibration_error_by_hand_and_against_an_independent_binning():
    from nistbench.metrics import calibration

    # bins of width 0.5: (0, 0.5] holds 0.2 and 0.4 (1 of 2 right), (0.5, 1] holds 0.9 x 2 (2 of 2 right)
    c = calibration([0.2, 0.4, 0.9, 0.9], [True, False, True, True], n_bins=2)
    assert c["ece"] == pytest.approx(0.5 * abs(0.5 - 0.3) + 0.5 * abs(1.0 - 0.9))
    assert [b["count"] for b in c["bins"]] == [2, 2]
    rng = np.random.default_rng(0)
    conf = rng.uniform(0.1, 1.0, 2000)
    conf[:5] = [0.0, 0.1, 0.5, 1.0, 0.3]  # edges: a value on an edge belongs to the bin it closes
    hit = rng.random(2000) < conf ** 2
    import pandas as pd

    bins = pd.cut(conf, np.linspace(0, 1, 11), include_lowest=True)  # right-closed, the first one [0, 0.1]
    frame = pd.DataFrame({"bin": bins, "conf": conf, "hit": hit}).groupby("bin", observed=True)
    reference = sum(len(g) / len(conf) * abs(g.hit.mean() - g.conf.mean()) for _, g in frame)
    out = calibration(conf, hit)
    assert out["ece"] == pytest.approx(reference, abs=1e-12)
    assert sum(b["count"] for b in out["bins"]) == 2000
    perfect = calibration(np.full(1000, 0.75), rng.random(1000) < 0.75)
    assert perfect["ece"] < 0.05
    with pytest.raises(ValueError, match="probabilities in \\[0, 1\\]"):
        calibration([1.5], [True])
