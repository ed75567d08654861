"""Closed-loop trials in the simulator: one per method, paired seeds, and an oracle estimator beats Manual."""

from __future__ import annotations

import pytest

from nistbench.online.trial import run_trial
from nistbench.sim.dataset import DatasetDefinition, quick

QUICK = quick(DatasetDefinition()).sim  # 64 px, a 10 s search for the open loop
TERMINAL = ("success", "time-out", "gave up")  # the targets of the decision that ends a closed-loop trial


@pytest.mark.slow
def test_a_short_trial_per_method_with_paired_seeds(estimation_split):
    from nistbench.estimation.registry import create

    _, train, val, _ = estimation_split
    pred = create("Pred-MF", target="truth_state").fit(train, val)
    results = {m: run_trial("usb", 9001, method=m, estimator=pred if m == "Pred-MF" else None, config=QUICK,
                            time_limit_s=20)
               for m in ("Manual", "Oracle", "Pred-MF")}
    assert len({r.hole_m for r in results.values()}) == 1  # the same displaced hole for every method
    for m in ("Oracle", "Pred-MF"):
        r = results[m]
        assert len(r.estimates) == len(r.truth) > 50  # one estimate per camera frame
        assert [d.target for d in r.decisions][:2] == ["Prepare", "MakeContact"]
        # the switches chain (each starts where the last ended) in time order, and exactly one ends the trial:
        # the last, success / gave up before the limit or time-out at the first control tick past it
        assert all(a.target == b.source and a.t_s <= b.t_s + 1e-9 for a, b in zip(r.decisions, r.decisions[1:]))
        end = r.decisions[-1]
        assert end.target in TERMINAL and not any(d.target in TERMINAL for d in r.decisions[:-1])
        assert r.time_s == end.t_s
        if end.target == "time-out":
            assert 20 <= r.time_s < 20 + 1.5 / QUICK.control_rate_hz and r.outcome != "success"
        else:
            assert r.time_s < 20
        assert r.success == (end.target == "success" and r.truth[-1] == "FULLYINSERTED")
    oracle = results["Oracle"]
    assert oracle.success and oracle.decisions[-1].target == "success"
    assert oracle.decisions[-2].target == "Insert" and oracle.decisions[-2].reason == "estimate ALIGNED"


@pytest.mark.slow
def test_an_oracle_estimator_succeeds_more_often_than_manual():
    """Ground truth as the estimate, on trials where the open loop's fixed search limit runs out."""
    trials = [("dsub", 9000), ("dsub", 9004), ("dsub", 9009), ("usb", 9004), ("usb", 9008), ("usb", 9000)]
    manual = sum(run_trial(t, s, method="Manual", config=QUICK, time_limit_s=30).success for t, s in trials)
    oracle = sum(run_trial(t, s, method="Oracle", config=QUICK, time_limit_s=30).success for t, s in trials)
    print(f"successes out of {len(trials)}: Manual {manual}, Oracle {oracle}")
    assert oracle > manual


def test_manual_retry_drives_the_state_machine_with_manuals_thresholds():
    """Manual-Retry: the Manual estimator's thresholds as the estimate of the estimators' state machine (the same
    resets and limits), on the same paired seed as Manual; it needs no trained model."""
    from nistbench.online.config import OnlineConfig

    r = run_trial("usb", 9001, method="Manual-Retry", config=QUICK, time_limit_s=20)
    assert len(r.estimates) == len(r.truth) > 50  # an estimate per camera frame, as for a learned method
    assert [d.target for d in r.decisions][:2] == ["Prepare", "MakeContact"]
    assert r.decisions[-1].target in TERMINAL
    assert any(d.reason.startswith("estimate ") for d in r.decisions)  # switches made on Manual's estimate
    assert r.hole_m == run_trial("usb", 9001, method="Manual", config=QUICK, time_limit_s=20).hole_m
    config = OnlineConfig(dataset="unused", methods=("manual", "manual-retry", "oracle", "pred"))
    assert config.methods == ("Manual", "Manual-Retry", "Oracle", "Pred") and config.learned == ("Pred",)
