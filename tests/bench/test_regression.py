"""The CI regression benchmark: nist-sim-ci's kfold numbers stay within tolerance of the expected ones."""

from __future__ import annotations

import json

import pytest
import yaml

from nistbench.bench import splits as sp
from nistbench.bench.regression import EXPECTED, SPLITS, TOLERANCE, ci_definition, run_regression


def test_ci_definition_file_and_splits_match_the_code():
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "datasets" / "nist-sim-ci.yaml"
    assert yaml.safe_load(path.read_text()) == ci_definition().to_dict()
    from nistbench.tasks import TASKS

    runs = ci_definition().runs()
    families = {name: spec.family for name, spec in TASKS.items()}
    for protocol in sp.PROTOCOLS:
        published = sp.read(SPLITS / f"{protocol}.json")
        assert published["folds"] == sp.make(protocol, [r for r, _, _ in runs], [t for _, t, _ in runs],
                                             families=families)


@pytest.mark.slow
@pytest.mark.timeout(2400)  # 7 min here (40 runs recorded and embedded with the ImageNet backbone, 50 cells)
def test_quick_benchmark_matches_the_expected_numbers(tmp_path):
    expected = json.loads(EXPECTED.read_text())
    assert set(expected["methods"]) >= {"Pred", "State", "Filter", "Manual"}
    r = run_regression(tmp_path, jobs=2)
    print("\n" + r.table.to_string(index=False))  # old vs new, for the CI log
    assert not r.failed, "moved beyond the tolerance: " + "; ".join(r.failed)
    assert set(r.table.metric) == set(TOLERANCE)


def test_a_moved_number_fails_and_says_old_and_new(tmp_path, monkeypatch):
    """The comparison itself, on a finished benchmark's summary (no simulation): a method off by more than the
    tolerance is reported with both numbers."""
    import pandas as pd

    from nistbench.bench import regression

    summary = pd.DataFrame([{"method": "Pred", "accuracy_mean": 0.80, "mean_f1_mean": 0.70},
                            {"method": "Manual", "accuracy_mean": 0.90, "mean_f1_mean": 0.85}])
    out = tmp_path / "res" / "nist-sim-ci-results" / "kfold"
    out.mkdir(parents=True)
    summary.to_csv(out / "summary.csv", index=False)
    expected = tmp_path / "expected.json"
    expected.write_text(json.dumps({"tolerance": TOLERANCE, "methods": {
        "Pred": {"accuracy": 0.85, "mean_f1": 0.71}, "Manual": {"accuracy": 0.90, "mean_f1": 0.85}}}))
    monkeypatch.setattr(regression, "_benchmark", lambda work, jobs, progress, log: out)
    r = regression.run_regression(tmp_path / "res", expected_path=expected)
    assert r.failed == [f"Pred accuracy: expected 0.85, measured 0.8 (tolerance {TOLERANCE['accuracy']})"]


def test_no_expected_file_is_an_error_not_a_pass(tmp_path, monkeypatch):
    from nistbench.bench import regression
    from nistbench.errors import NistbenchError

    monkeypatch.setattr(regression, "_benchmark", lambda work, jobs, progress, log: tmp_path)
    import pandas as pd

    pd.DataFrame([{"method": "Pred", "accuracy_mean": 0.8, "mean_f1_mean": 0.7}]).to_csv(tmp_path / "summary.csv",
                                                                                        index=False)
    with pytest.raises(NistbenchError, match="no expected numbers"):
        regression.run_regression(tmp_path, expected_path=tmp_path / "missing.json")
