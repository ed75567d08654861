"""Pred-MF: masked predicate targets, normalized GMM likelihoods, the filter, online == offline, save/load."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.mixture import GaussianMixture

from nistbench.bench.metrics import frame_scores
from nistbench.dataset import Dataset, frames
from nistbench.estimation.base import Estimator, EstimatorError, create
from nistbench.estimation.pred import PredMF, _Gaussian1D
from nistbench.sim.dataset import DatasetDefinition, quick, record_dataset


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    out = tmp_path_factory.mktemp("pred") / "d"
    d = quick(DatasetDefinition()).replace(tasks=("usb", "dsub", "rect-8x7mm", "round-16mm"), runs_per_task=3)
    record_dataset(out, d, jobs=2)
    t = frames(Dataset.open(out))
    k = t.run_id.str[-1].astype(int)  # run k of each task: 0 train, 1 validation, 2 test
    return t[k == 0], t[k == 1], t[k == 2]


@pytest.fixture(scope="module")
def fitted(split):
    train, val, _ = split
    return create("Pred-MF", target="truth_state").fit(train, val)


def test_unspecified_predicates_are_masked_out_of_training(split, fitted, domain):
    train, _, _ = split
    table = domain.value_table()
    states = train.truth_state.map(domain.state_index).to_numpy()
    for j, p in enumerate(domain.predicates):
        if p.kind == "motion-force":
            assert fitted.n_train_[p.name] == int((~np.isnan(table[states, j])).sum())
    # motion-force-dropping is unspecified in INSERTED and FALLEN: fewer frames than the table has
    assert fitted.n_train_["motion-force-dropping"] < len(train)


def test_gmm_densities_are_normalized():
    rng = np.random.default_rng(0)
    h = np.concatenate([rng.normal(-3, 0.5, 200), rng.normal(2, 1.0, 100)])
    g = _Gaussian1D(GaussianMixture(2, random_state=0).fit(h.reshape(-1, 1)))
    x = np.linspace(-15, 15, 30001)
    assert np.trapezoid(np.exp(g.logpdf(x)), x) == pytest.approx(1.0, abs=1e-6)


def test_pred_mf_beats_chance_online_equals_offline_and_round_trips(split, fitted, tmp_path):
    _, _, test = split
    y_true, y_pred = [], []
    for _, run in test.groupby("run_id"):
        b = fitted.predict_proba(run)
        assert np.allclose(b.sum(axis=1), 1.0) and not np.isnan(b).any()
        y_true.append(run.sort_values("frame").truth_state.to_numpy())
        y_pred.append(fitted.predict(run))
    scores = frame_scores(np.concatenate(y_true), np.concatenate(y_pred))
    assert scores["accuracy"] > 0.6  # chance over 7 states is 0.14

    run = test[test.run_id == test.run_id.iloc[0]]
    offline = fitted.predict_proba(run)
    tracker = fitted.online()
    online = np.array([tracker.step(r) for r in run.sort_values("frame").to_dict("records")])
    np.testing.assert_allclose(online, offline, atol=1e-9)
    loaded = Estimator.load(fitted.save(tmp_path / "pred.pkl"))
    np.testing.assert_array_equal(loaded.predict_proba(run), offline)


def test_pred_needs_validation_frames_and_labels(split):
    train, val, _ = split
    with pytest.raises(EstimatorError, match="validation frames"):
        PredMF(target="truth_state").fit(train)
    with pytest.raises(EstimatorError, match="no 'label' column"):
        PredMF().fit(train, val)
    bad = train.assign(truth_state=train.truth_state.where(train.frame != 3, "HOVERING"))
    with pytest.raises(EstimatorError, match="'HOVERING'"):
        PredMF(target="truth_state").fit(bad, val)


def test_frames_with_an_unspecified_target_do_not_affect_the_classifier():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 4))
    target = (x[:, 0] > 0).astype(float)
    target[::3] = np.nan  # states that leave the predicate unspecified
    est = PredMF()
    a, n = est._fit_predicate(x, target, np.ones(300), "p")
    moved = x.copy()
    moved[::3] = rng.normal(50, 10, size=(100, 4))  # anything at all in the masked frames
    b, _ = est._fit_predicate(moved, target, np.ones(300), "p")
    assert n == 200
    np.testing.assert_allclose(a.named_steps["logisticregression"].coef_,
                               b.named_steps["logisticregression"].coef_)


def test_unknown_actions_are_refused_and_a_missing_one_counts_as_prepare(split, fitted):
    _, _, test = split
    run = test[test.run_id == test.run_id.iloc[0]].copy()
    with pytest.raises(EstimatorError, match="action 'Wiggle' is not one of the domain's"):
        fitted.predict_proba(run.assign(action="Wiggle"))
    first = run.sort_values("frame").iloc[:1]
    np.testing.assert_allclose(fitted.predict_proba(first.assign(action=None)),
                               fitted.predict_proba(first.assign(action="Prepare")))


def test_flattened_classifiers_equal_scikit_learn_and_fallbacks_are_counted(fitted):
    x = np.random.default_rng(1).normal(size=(50, fitted.w_.shape[1]))
    reference = np.column_stack([fitted.classifiers_[p].decision_function(x) for p in fitted.predicates_])
    np.testing.assert_allclose(fitted._logits(x), reference, atol=1e-9)
    # Few validation frames: many (state, action) pairs fall back to the state's or the predicate's model.
    assert sum(fitted.fallbacks_.values()) > 0
    n_pairs = len(fitted.predicates_) * len(fitted.states_) * len(fitted.actions_)
    assert len(fitted.observation_) == n_pairs
    used = {"state": 0, "predicate": 0}
    for (p, s, a), model in fitted.observation_.items():
        if model is fitted.state_models_[p, s]:
            used["state"] += 1
        elif model is fitted.predicate_models_[p]:
            used["predicate"] += 1
    assert used == fitted.fallbacks_  # each fallback is the model the docs say it is
