"""Benchmark metrics against scikit-learn and hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import accuracy_score, f1_score

from nistbench.bench.metrics import bootstrap_interval, frame_scores, transition_latencies, true_state_nll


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
    assert true_state_nll(beliefs, [0, 1, 0]) == pytest.approx(-(np.log(0.5) + np.log(0.1) + np.log(1e-12)) / 3)
    with pytest.raises(ValueError, match="distribution"):
        true_state_nll(np.array([[0.5, 0.4]]), [0])


def test_bootstrap_interval_over_runs():
    runs = [np.full(10, v) for v in (0.6, 0.7, 0.8, 0.9)]
    lo, hi = bootstrap_interval(runs, lambda rs: float(np.mean(np.concatenate(rs))), n_boot=500)
    assert 0.6 <= lo < 0.75 < hi <= 0.9
    assert bootstrap_interval(runs, lambda rs: float(np.mean(np.concatenate(rs))), n_boot=500) == (lo, hi)


def test_expected_calibration_error_by_hand_and_against_an_independent_binning():
    from nistbench.bench.metrics import calibration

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
