"""The discrete Bayes filter: hand-computed examples, an independent HMM forward pass, a reference with every
fallback, online == offline."""

from __future__ import annotations

import numpy as np
import pytest

from nistbench.estimation.bayes_filter import OnlineFilter, forward_filter, prior_from_counts, transition_from_counts


def reference_forward(prior, transition, likelihood, actions):
    """A plain HMM forward pass in probability space, loops over states, normalized per step."""
    t_len, s = likelihood.shape
    out = np.zeros((t_len, s))
    alpha = [prior[j] * likelihood[0, j] for j in range(s)]
    out[0] = np.array(alpha) / sum(alpha)
    for t in range(1, t_len):
        alpha = [likelihood[t, j] * sum(out[t - 1, i] * transition[actions[t], i, j] for i in range(s))
                 for j in range(s)]
        out[t] = np.array(alpha) / sum(alpha)
    return out


def reference_with_fallbacks(prior, transition, likelihood, actions):
    """The same recursion in probability space, loops over states, with the module's fallbacks in order: the
    likelihood alone when the prediction rules the observation out, then the prediction alone, then uniform.
    Returns (beliefs, number of fallbacks)."""
    t_len, s = likelihood.shape
    out = np.zeros((t_len, s))
    fallbacks = 0
    for t in range(t_len):
        if t == 0:
            predicted = [prior[j] for j in range(s)]
        else:
            predicted = [sum(out[t - 1, i] * transition[actions[t], i, j] for i in range(s)) for j in range(s)]
        candidates = ([predicted[j] * likelihood[t, j] for j in range(s)], [likelihood[t, j] for j in range(s)],
                      predicted)
        for k, candidate in enumerate(candidates):
            if sum(candidate) > 0:
                out[t] = np.array(candidate) / sum(candidate)
                fallbacks += k > 0
                break
        else:
            out[t] = 1.0 / s
            fallbacks += 1
    return out, fallbacks


def model_with_zeros(rng, s, a, t_len):
    """Probabilities with zero entries everywhere (prior, transitions, likelihoods), some all-zero likelihood rows
    and an unnormalized prior, so every fallback happens."""
    prior = 3.0 * rng.dirichlet(np.ones(s)) * (rng.random(s) < 0.6)
    prior[rng.integers(s)] += 0.5
    transition = rng.dirichlet(np.ones(s), size=(a, s)) * (rng.random((a, s, s)) < 0.4)
    transition[:, np.arange(s), np.arange(s)] += 0.05
    transition /= transition.sum(axis=2, keepdims=True)
    likelihood = rng.uniform(0.0, 1.0, (t_len, s)) * (rng.random((t_len, s)) < 0.5)
    likelihood[rng.random(t_len) < 0.03] = 0.0
    return prior, transition, likelihood, rng.integers(0, a, t_len)


def log(x):
    with np.errstate(divide="ignore"):
        return np.log(x)


def random_model(rng, s, a, t_len):
    prior = rng.dirichlet(np.ones(s))
    transition = rng.dirichlet(np.ones(s), size=(a, s))
    likelihood = rng.uniform(0.01, 1.0, (t_len, s))
    actions = rng.integers(0, a, t_len)
    return prior, transition, likelihood, actions


def test_two_state_example_by_hand():
    prior = np.array([0.5, 0.5])
    transition = np.array([[[0.9, 0.1], [0.2, 0.8]]])
    likelihood = np.array([[0.8, 0.4], [0.1, 0.5]])
    b = forward_filter(np.log(prior), np.log(transition), np.log(likelihood), np.zeros(2, int))
    # b0 ∝ (0.4, 0.2) = (2/3, 1/3); predicted = (2/3*0.9 + 1/3*0.2, 2/3*0.1 + 1/3*0.8) = (2/3, 1/3)
    # b1 ∝ (2/3*0.1, 1/3*0.5) = (0.0667, 0.1667) -> (2/7, 5/7)
    np.testing.assert_allclose(b, [[2 / 3, 1 / 3], [2 / 7, 5 / 7]], atol=1e-12)


@pytest.mark.parametrize("n_actions", [1, 3])
def test_equals_an_independent_hmm_forward_pass(n_actions):
    rng = np.random.default_rng(n_actions)
    prior, transition, likelihood, actions = random_model(rng, 7, n_actions, 200)
    b = forward_filter(np.log(prior), np.log(transition), np.log(likelihood), actions)
    np.testing.assert_allclose(b, reference_forward(prior, transition, likelihood, actions), atol=1e-9)
    np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-12)


def test_online_gives_the_offline_beliefs():
    rng = np.random.default_rng(5)
    prior, transition, likelihood, actions = random_model(rng, 5, 2, 60)
    offline = forward_filter(np.log(prior), np.log(transition), np.log(likelihood), actions)
    f = OnlineFilter(np.log(prior), np.log(transition))
    online = np.array([f.step(np.log(likelihood[t]), int(actions[t])) for t in range(len(actions))])
    np.testing.assert_allclose(online, offline, atol=1e-12)
    f.reset()
    assert np.allclose(f.step(np.log(likelihood[0]), int(actions[0])), offline[0])


def test_impossible_observations_fall_back_and_never_give_nan():
    with np.errstate(divide="ignore"):
        prior = np.log(np.array([1.0, 0.0, 0.0]))
        stay = np.log(np.eye(3))[None]  # the filter can never leave its state
        likelihood = np.log(np.array([[1.0, 0.5, 0.5], [0.0, 0.2, 0.8], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]))
    b, fallbacks = forward_filter(prior, stay, likelihood, np.zeros(4, int), return_restarts=True)
    assert fallbacks == 2 and not np.isnan(b).any()
    np.testing.assert_allclose(b[0], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(b[1], [0.0, 0.2, 0.8])  # the prediction rules it out: the observation decides
    np.testing.assert_allclose(b[2], [0.0, 0.2, 0.8])  # no state explains it: the prediction is kept
    np.testing.assert_allclose(b[3], [0.0, 0.2, 0.8])
    online = OnlineFilter(prior, stay)
    np.testing.assert_allclose([online.step(row, 0) for row in likelihood], b)
    assert online.restarts == 2


@pytest.mark.parametrize("s", [1, 2, 3, 7, 12])
def test_compiled_recursion_equals_a_reference_with_zeros_and_fallbacks(s):
    rng = np.random.default_rng(100 + s)
    for n_actions, t_len, no_prior in [(1, 300, False), (3, 300, False), (2, 1, False), (2, 0, False),
                                       (2, 5, True)]:
        prior, transition, likelihood, actions = model_with_zeros(rng, s, n_actions, t_len)
        if no_prior:  # nothing explains the first frame: the uniform belief
            prior[:], likelihood[0] = 0.0, 0.0
        b, fallbacks = forward_filter(log(prior), log(transition), log(likelihood), actions, return_restarts=True)
        expected, expected_fallbacks = reference_with_fallbacks(prior, transition, likelihood, actions)
        assert b.shape == (t_len, s) and fallbacks == expected_fallbacks
        np.testing.assert_allclose(b, expected, rtol=0, atol=1e-12)
        assert not np.isnan(b).any()
        np.testing.assert_allclose(b.sum(axis=1), 1.0, rtol=0, atol=1e-12)
        online = OnlineFilter(log(prior), log(transition))
        stepped = np.array([online.step(log(likelihood[t]), int(actions[t])) for t in range(t_len)])
        np.testing.assert_allclose(stepped.reshape(t_len, s), b, rtol=0, atol=1e-12)
        assert online.restarts == fallbacks
        assert fallbacks > 0 or t_len < 300  # the all-zero likelihood rows fall back


def test_any_memory_layout_and_integer_type_give_the_same_beliefs():
    rng = np.random.default_rng(9)
    prior, transition, likelihood, actions = model_with_zeros(rng, 5, 3, 200)
    b = forward_filter(log(prior), log(transition), log(likelihood), actions)
    wide = np.repeat(log(likelihood), 2, axis=1)[:, ::2]  # a strided view
    strided = forward_filter(log(prior), np.asfortranarray(log(transition)), wide, actions.astype(np.int32))
    np.testing.assert_array_equal(strided, b)
    online = OnlineFilter(log(prior), np.asfortranarray(log(transition)))
    stepped = [online.step(wide[t], np.uint8(actions[t])) for t in range(len(actions))]
    np.testing.assert_allclose(stepped, b, rtol=0, atol=1e-12)


def test_bad_shapes_and_nan_are_refused():
    lp, lt, ll = np.log(np.ones(2) / 2), np.log(np.ones((1, 2, 2)) / 2), np.zeros((3, 2))
    with pytest.raises(ValueError, match=r"log_transition must have shape \(A, 2, 2\)"):
        forward_filter(lp, np.zeros((2, 2)), ll, np.zeros(3, int))
    with pytest.raises(ValueError, match="actions must be 3 integers"):
        forward_filter(lp, lt, ll, np.zeros(3))
    with pytest.raises(ValueError, match="index the 1 transition"):
        forward_filter(lp, lt, ll, np.array([0, 1, 0]))
    with pytest.raises(ValueError, match="NaN"):
        forward_filter(lp, lt, np.full((3, 2), np.nan), np.zeros(3, int))


def test_transitions_and_prior_from_visit_counts():
    states = [np.array([0, 0, 1, 1, 2]), np.array([0, 1, 2, 2])]
    actions = [np.array([0, 0, 0, 1, 1]), np.array([0, 0, 1, 1])]
    allowed = np.array([[1, 1, 0], [0, 1, 1], [0, 0, 1]], bool)
    log_t = transition_from_counts(states, actions, 3, 2, smoothing=0.5, allowed=allowed)
    t = np.exp(log_t)
    np.testing.assert_allclose(t.sum(axis=2), 1.0)
    assert np.all(t[:, ~allowed] == 0)  # the domain's forbidden transitions stay impossible
    # action 0 from state 0: 0->0 once, 0->1 twice (+0.5 each) -> (1.5, 2.5) / 4
    np.testing.assert_allclose(t[0, 0], [1.5 / 4, 2.5 / 4, 0.0])
    unvisited = transition_from_counts([], [], 2, 1, smoothing=0.0)
    np.testing.assert_allclose(np.exp(unvisited[0]), np.eye(2))
    np.testing.assert_allclose(np.exp(prior_from_counts(states, 3, smoothing=1.0)), [3 / 5, 1 / 5, 1 / 5])


def test_transition_counts_use_the_action_of_the_later_frame():
    # The state changes 0 -> 1 at t = 1 under action 1: the count goes to T[1, 0, 1], not T[0, 0, 1].
    log_t = transition_from_counts([np.array([0, 1])], [np.array([0, 1])], 2, 2, smoothing=0.0)
    t = np.exp(log_t)
    np.testing.assert_allclose(t[1, 0], [0.0, 1.0])
    np.testing.assert_allclose(t[0, 0], [1.0, 0.0])  # never visited under action 0: stays in place
