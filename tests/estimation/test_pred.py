"""Pred and its parts: masked predicate targets, normalized GMM likelihoods, fallbacks, the filter."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from sklearn.mixture import GaussianMixture

from nistbench.estimation.base import EstimatorError
from nistbench.estimation.observation import TRANSFORMS, Gaussian1D, GMMObservationModel
from nistbench.estimation.pred import OUTLIERS, TEMPERATURES, PredMF
from nistbench.estimation.predicates import PredicateClassifiers
from nistbench.estimation.registry import create


@pytest.fixture(scope="module")
def split(estimation_split):
    return estimation_split[1:]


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


def _sigmoid(h):
    return 1.0 / (1.0 + np.exp(-h))


# g(h) written independently of observation.transform (for moderate logits)
REFERENCE_TRANSFORMS = {"logit": lambda h: h, "log": lambda h: np.log(_sigmoid(h)), "prob": _sigmoid}


@pytest.mark.parametrize("name", TRANSFORMS)
def test_flattened_observation_model_equals_its_mixtures_on_the_transformed_output(name):
    rng = np.random.default_rng(0)
    n, n_states, n_actions = 600, 3, 2
    states, actions = rng.integers(0, n_states, n), rng.integers(0, n_actions, n)
    logits = rng.normal(states[:, None] * 2.0 - 2.0, 1.5, size=(n, 2))
    eps = 0.01
    obs = GMMObservationModel(transform=name, outlier=eps).fit(logits, states, actions, n_states, n_actions)
    width = obs.outlier_range
    h = rng.normal(0, 4, size=(40, 2))
    act = rng.integers(0, n_actions, 40)
    g = REFERENCE_TRANSFORMS[name](h)
    expected = np.array([[sum(np.logaddexp(np.log1p(-eps) + obs.models_[p, s, a].logpdf(g[t, p]), np.log(eps / width))
                              for p in range(h.shape[1]))
                          for s in range(n_states)] for t, a in enumerate(act)])
    np.testing.assert_allclose(obs.log_likelihood(h, act), expected, atol=1e-9)
    obs.temperature = 0.5  # a tempered product scales the summed log densities
    np.testing.assert_allclose(obs.log_likelihood(h, act), 0.5 * expected, atol=1e-9)
    # the mixtures were fitted on g of the logits: their means sit where g puts each state's frames
    s0 = (states == 0) & (actions == 0)
    assert obs.models_[0, 0, 0].mu @ np.exp(obs.models_[0, 0, 0].log_w) == pytest.approx(
        REFERENCE_TRANSFORMS[name](logits[s0, 0]).mean(), abs=0.05 if name == "prob" else 0.2)


def test_the_outlier_component_bounds_a_predicates_veto(fitted):
    obs = copy.deepcopy(fitted.observation_)
    obs.transform, obs.outlier = "logit", 0.01
    eps, width, n_p = obs.outlier, obs.outlier_range, len(fitted.predicates_["motion-force"])
    actions = np.zeros(1, dtype=int)
    absurd = obs.log_likelihood(np.full((1, n_p), 1e200), actions)
    assert not np.isnan(absurd).any()
    # an absurd logit is an outlier: every state gets the floor, so no predicate vetoes a state by itself
    np.testing.assert_allclose(absurd, n_p * np.log(eps / width))
    obs.outlier = 0.0  # without the outlier component an absurd logit rules every state out (-inf), never NaN
    absurd = obs.log_likelihood(np.full((1, n_p), 1e200), actions)
    assert not np.isnan(absurd).any() and np.isneginf(absurd).all()


def test_the_observation_model_is_chosen_on_validation_runs(split, fitted):
    train, val, _ = split
    # every candidate scored, the best one kept (the first of equal scores)
    assert {(r["transform"], r["outlier"], r["temperature"]) for r in fitted.selection_} == {
        (t, e, k) for t in TRANSFORMS for e in OUTLIERS for k in TEMPERATURES}
    best = max(r["val_mean_f1"] for r in fitted.selection_)
    first = next(r for r in fitted.selection_ if r["val_mean_f1"] == best)
    assert (fitted.transform_, fitted.outlier_, fitted.temperature_) == (first["transform"], first["outlier"],
                                                                         first["temperature"])
    # fixing the chosen values gives the same model, with nothing to choose
    fixed = create("Pred-MF", target="truth_state", transform=fitted.transform_, outlier=fitted.outlier_,
                   temperature=fitted.temperature_)
    fixed.fit(train, val)
    assert fixed.selection_ == []
    run = val[val.run_id == val.run_id.iloc[0]]
    np.testing.assert_allclose(fixed.predict_proba(run), fitted.predict_proba(run), atol=1e-12)
    # deterministic: a second fit makes the same choice from the same scores
    again = create("Pred-MF", target="truth_state").fit(train, val)
    assert again.selection_ == fitted.selection_
    with pytest.raises(EstimatorError, match="at least 2 validation runs"):
        create("Pred-MF", target="truth_state").fit(train, run)
    with pytest.raises(EstimatorError, match="Pred-MF: transform='sqrt' is not allowed; it must be one of 'auto', "):
        create("Pred-MF", target="truth_state", transform="sqrt").fit(train, val)
    with pytest.raises(EstimatorError, match=r"outlier=1.5 is not allowed; it must be a number in \[0, 1\) or None"):
        create("Pred-MF", target="truth_state", outlier=1.5).fit(train, val)
    with pytest.raises(EstimatorError, match=r"temperature=2.0 is not allowed; it must be a number in \(0, 1\]"):
        create("Pred-MF", target="truth_state", temperature=2.0).fit(train, val)


def test_gmm_densities_are_normalized():
    rng = np.random.default_rng(0)
    h = np.concatenate([rng.normal(-3, 0.5, 200), rng.normal(2, 1.0, 100)])
    g = Gaussian1D(GaussianMixture(2, random_state=0).fit(h.reshape(-1, 1)))
    x = np.linspace(-15, 15, 30001)
    assert np.trapezoid(np.exp(g.logpdf(x)), x) == pytest.approx(1.0, abs=1e-6)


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
    # the classifier sees the frame's target through its state: give each frame its own "state"
    table = np.where(np.isnan(target), np.nan, target)[:, None]
    idx = np.arange(300)
    a = PredicateClassifiers().fit(x, idx, table, ["p"])
    moved = x.copy()
    moved[::3] = rng.normal(50, 10, size=(100, 4))  # anything at all in the masked frames
    b = PredicateClassifiers().fit(moved, idx, table, ["p"])
    assert a.n_train_["p"] == 200
    np.testing.assert_allclose(a.w_, b.w_)
    np.testing.assert_allclose(a.b_, b.b_)


def test_unknown_actions_are_refused_and_a_missing_one_counts_as_prepare(split, fitted):
    _, _, test = split
    run = test[test.run_id == test.run_id.iloc[0]].copy()
    with pytest.raises(EstimatorError, match="action 'Wiggle' is not one of the domain's"):
        fitted.predict_proba(run.assign(action="Wiggle"))
    first = run.sort_values("frame").iloc[:1]
    np.testing.assert_allclose(fitted.predict_proba(first.assign(action=None)),
                               fitted.predict_proba(first.assign(action="Prepare")))


def test_flattened_classifiers_equal_scikit_learn_and_fallbacks_are_counted(fitted):
    clf = fitted.classifiers_["motion-force"]
    x = np.random.default_rng(1).normal(size=(50, clf.w_.shape[1]))
    reference = np.column_stack([p.decision_function(x) for p in clf.pipelines_])
    np.testing.assert_allclose(clf.logits(x), reference, atol=1e-9)
    # Few validation frames: many (state, action) pairs fall back to the state's or the predicate's model.
    obs = fitted.observation_
    assert sum(obs.fallbacks_.values()) > 0
    n_pairs = len(fitted.predicates_["motion-force"]) * len(fitted.states_) * len(fitted.actions_)
    assert len(obs.models_) == n_pairs
    used = {"state": 0, "predicate": 0}
    for (p, s, a), model in obs.models_.items():
        if model is obs.state_models_[p, s]:
            used["state"] += 1
        elif model is obs.predicate_models_[p]:
            used["predicate"] += 1
    assert used == obs.fallbacks_  # each fallback is the model the docs say it is


def test_fine_tuning_from_zero_weights_is_the_plain_logistic_regression(split, fitted, domain):
    """L2-SP centred on zero weights is scikit-learn's L2 logistic regression: on the same frames, the fine-tuned
    weights reach scikit-learn's objective (or lower) and give the same decisions."""
    import copy

    from nistbench.estimation.features import table_inputs
    from nistbench.estimation.predicates import state_balanced_weights

    train, _, _ = split
    clf = copy.deepcopy(fitted.classifiers_["motion-force"])
    idx = fitted.predicates_["motion-force"]
    x, ordered = table_inputs(train, ("motion-force",), fingerprint=None, contact_force_n=fitted.contact_force_n,
                              window=fitted.window)
    x = x["motion-force"]
    y = np.array([domain.state_index(s) for s in ordered["truth_state"]])
    table = domain.value_table()[:, idx]
    learned = [j for j, p in enumerate(clf.pipelines_) if p is not None]
    reference = clf.logits(x)
    for j in learned:
        clf.pipelines_[j].named_steps["logisticregression"].coef_[:] = 0.0
    tuned = clf.fine_tune(x, y, table, [domain.predicates[i].name for i in idx])
    assert set(tuned.n_tuned_) == {domain.predicates[idx[j]].name for j in learned}
    weight = state_balanced_weights(y, table.shape[0])
    ours = tuned.logits(x)
    for j in learned:
        target = table[y, j]
        mask = ~np.isnan(target)
        sign = np.where(target[mask] > 0.5, 1.0, -1.0)
        scale = clf.pipelines_[j].named_steps["standardscaler"].scale_

        def objective(logit, w_raw):  # C * weighted log-loss + 1/2 |c|^2 in the standardized space
            return clf.C * weight[mask] @ np.logaddexp(0, -sign * logit[mask]) + 0.5 * np.sum((w_raw * scale) ** 2)

        assert objective(ours[:, j], tuned.w_[j]) <= objective(reference[:, j], fitted.classifiers_[
            "motion-force"].w_[j]) * (1 + 1e-6) + 1e-9
        assert np.mean(np.sign(ours[mask, j]) == np.sign(reference[mask, j])) > 0.99


def test_visual_heads_train_on_the_clean_and_every_augmented_view(split, domain):
    train, val, _ = split
    from nistbench.estimation.image_embedding import image_views

    views = image_views(train)
    assert views >= 1
    table = domain.value_table()
    states = train.truth_state.map(domain.state_index).to_numpy()
    augmented = create("Pred-Image", target="truth_state").fit(train, val)
    clean = create("Pred-Image", target="truth_state", augment=False).fit(train, val)
    for j, p in enumerate(domain.predicates):
        if p.kind == "visual":
            specified = int((~np.isnan(table[states, j])).sum())
            assert clean.n_train_[p.name] == specified
            assert augmented.n_train_[p.name] == (1 + views) * specified
    assert not np.allclose(augmented.classifiers_["visual"].w_, clean.classifiers_["visual"].w_)


def test_predicates_specified_on_the_same_frames_share_one_standardization_with_the_same_bits():
    """Consecutive predicates with one mask standardize the frames once: every predicate's weights equal, bit for
    bit, those of its own scikit-learn pipeline fitted alone, and no two pipelines share a scaler."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from nistbench.estimation.predicates import state_balanced_weights

    rng = np.random.default_rng(4)
    states = rng.integers(0, 4, size=400)
    x = rng.normal(size=(400, 6)) + states[:, None] * np.array([0.5, -0.2, 0.1, 0.0, 0.3, 1.0])
    table = np.array([[0, 1, np.nan], [1, 0, 0], [np.nan, 1, 1], [1, 1, 0]], dtype=float)  # masks: a, b == c
    names = ["a", "b", "c"]
    clf = PredicateClassifiers()._fit(x, states, table, names)
    weight = state_balanced_weights(states, 4)
    for j in range(3):
        mask = ~np.isnan(table[states, j])
        alone = make_pipeline(StandardScaler(), LogisticRegression(C=1.0, max_iter=2000))
        alone.fit(x[mask], table[states[mask], j].astype(int), logisticregression__sample_weight=weight[mask])
        scaler, lr = alone.named_steps.values()
        coef = lr.coef_[0] / np.where(scaler.scale_ > 0, scaler.scale_, 1.0)
        assert np.array_equal(clf["w_"][j], coef) and clf["b_"][j] == lr.intercept_[0] - coef @ scaler.mean_
        assert np.array_equal(clf["pipelines_"][j].decision_function(x), alone.decision_function(x))
    scalers = [p.named_steps["standardscaler"] for p in clf["pipelines_"]]
    assert len({id(s) for s in scalers}) == 3
