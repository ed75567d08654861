"""The estimator API through Manual (the policy's thresholds): fit, predict, online == offline, save/load."""

from __future__ import annotations

import numpy as np
import pytest

from nistbench.dataset import Dataset, frames
from nistbench.estimation.base import Estimator, EstimatorError
from nistbench.estimation.manual import Manual
from nistbench.estimation.registry import REGISTRY, create
from nistbench.metrics import frame_scores
from nistbench.sim.dataset import DatasetDefinition, quick, record_dataset


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    out = tmp_path_factory.mktemp("manual") / "quick"
    record_dataset(out, quick(DatasetDefinition()), jobs=2)
    return frames(Dataset.open(out))


def test_manual_is_registered_and_beats_chance_by_far(table):
    assert "Manual" in REGISTRY and isinstance(create("Manual"), Manual)
    m = create("Manual").fit()
    y_true, y_pred = [], []
    for _, run in table.groupby("run_id"):
        beliefs = m.predict_proba(run)
        assert beliefs.shape == (len(run), 7) and np.allclose(beliefs.sum(axis=1), 1.0)
        y_true.append(run.truth_state.to_numpy())
        y_pred.append(m.predict(run))
    scores = frame_scores(np.concatenate(y_true), np.concatenate(y_pred))
    assert scores["accuracy"] > 0.6  # chance over 7 states is 0.14


def test_online_equals_offline_and_save_load_round_trips(table, tmp_path):
    m = Manual().fit()
    run = table[table.run_id == table.run_id.iloc[0]]
    offline = m.predict_proba(run)
    tracker = m.online()
    online = np.array([tracker.step(row) for row in run.to_dict("records")])
    np.testing.assert_array_equal(online, offline)
    loaded = Estimator.load(m.save(tmp_path / "manual.nbm"))
    np.testing.assert_array_equal(loaded.predict_proba(run), offline)


def test_bad_input_is_refused_or_handled(table, tmp_path):
    m = Manual().fit()
    with pytest.raises(EstimatorError, match="unknown method 'Pred-X'"):
        create("Pred-X")
    with pytest.raises(EstimatorError, match="frames of one run"):
        m.predict_proba(table)
    with pytest.raises(EstimatorError, match="'fz_n_mean' column"):
        m.predict_proba(table[table.run_id == table.run_id.iloc[0]].drop(columns="fz_n_mean"))
    one = table.iloc[:1].copy()
    one.loc[:, "fz_n_mean"] = np.nan  # a NaN feature never gives a NaN belief
    b = m.predict_proba(one)
    assert b.shape == (1, 7) and not np.isnan(b).any()
    (tmp_path / "junk.nbm").write_bytes(b"not a pickle")
    with pytest.raises(EstimatorError, match="not a saved nistbench estimator"):
        Estimator.load(tmp_path / "junk.nbm")
    with pytest.raises(EstimatorError, match="no 'label' column"):
        m._targets(table.drop(columns=[c for c in ("label",) if c in table]), m._domain())


def test_nan_at_the_start_of_a_run_holds_values_and_tares_on_the_first_sample(table):
    from nistbench.estimation.features import run_features

    m = Manual().fit()
    run = table[table.run_id == table.run_id.iloc[0]].sort_values("frame")
    clean_manual, clean_features = m.predict(run), run_features(run)
    gappy = run.copy()
    gappy.iloc[:3, gappy.columns.get_indexer(["fx_n_mean", "fy_n_mean", "fz_n_mean", "z_m"])] = np.nan
    np.testing.assert_array_equal(m.predict(gappy)[3:], clean_manual[3:])
    features = run_features(gappy)
    assert not np.isnan(features).any()
    # the tare comes from frame 3, the first force sample: force features match the clean run's up to the
    # difference of the two tares (both in free space)
    assert np.abs(features[5:, 2] - clean_features[5:, 2]).max() < 0.5


def test_offline_beliefs_equal_the_tracker_stepped_over_whole_rows(table):
    """Manual steps its tracker over the columns it reads: the same beliefs as over every column of each row."""
    m = create("Manual").fit()
    for _, run in list(table.groupby("run_id"))[:4]:
        assert np.array_equal(m.predict_proba(run), Estimator.predict_proba(m, run))
