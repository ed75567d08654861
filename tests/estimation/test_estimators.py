"""Every registered method on a quick simulated dataset: fit, beliefs, online == offline, save/load, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from nistbench.estimation.base import Estimator, EstimatorError
from nistbench.estimation.encoders import balanced_draw
from nistbench.estimation.histogram_filter import draw_sequences
from nistbench.estimation.registry import BENCHMARK_METHODS, PAPER_METHODS, create, methods, resolve_method
from nistbench.metrics import frame_scores
from nistbench.recording import read_run

LEARNED = [m for m in BENCHMARK_METHODS if m != "Manual"]


@pytest.fixture(scope="module")
def fitted(estimation_split):
    _, train, val, _ = estimation_split
    return {m: create(m, target="truth_state").fit(train, val) for m in BENCHMARK_METHODS}


def test_the_eight_paper_methods_are_registered_by_name():
    assert methods()[:8] == list(PAPER_METHODS)
    assert resolve_method("pred") == "Pred" and resolve_method("state-mf") == "State-MF"
    with pytest.raises(EstimatorError, match="unknown method 'Pred-X'; methods are Pred, State, Filter"):
        create("Pred-X")


@pytest.mark.parametrize("method", BENCHMARK_METHODS)
def test_method_fits_predicts_normalized_beliefs_and_online_equals_offline(estimation_split, fitted, method,
                                                                        tmp_path, domain):
    _, _, _, test = estimation_split
    est = fitted[method]
    y_true, y_pred = [], []
    for _, run in test.groupby("run_id", observed=True):
        b = est.predict_proba(run)
        assert b.shape == (len(run), len(domain.states))
        assert np.isfinite(b).all() and np.allclose(b.sum(axis=1), 1.0)
        y_true.append(run.sort_values("frame").truth_state.to_numpy())
        y_pred.append(est.predict(run))
    acc = frame_scores(np.concatenate(y_true), np.concatenate(y_pred))["accuracy"]
    print(f"{method}: test accuracy {acc:.3f}")
    assert acc > 0.4  # chance over 7 states is 0.14; the most frequent state is ~0.3
    if method == "Pred":
        assert acc > 0.7  # by a wide margin

    run = test[test.run_id == test.run_id.iloc[0]]
    offline = est.predict_proba(run)
    tracker = est.online()
    online = np.array([tracker.step(r) for r in run.sort_values("frame").to_dict("records")])
    np.testing.assert_allclose(online, offline, atol=1e-9)
    tracker.reset()
    np.testing.assert_allclose(tracker.step(run.sort_values("frame").iloc[0].to_dict()), offline[0], atol=1e-9)
    loaded = Estimator.load(est.save(tmp_path / f"{method}.nbm"))
    np.testing.assert_array_equal(loaded.predict_proba(run), offline)


@pytest.mark.parametrize("method", ["Pred", "State-Image", "Filter"])
def test_online_from_raw_images_matches_the_cached_embeddings(estimation_split, fitted, method):
    ds, _, _, test = estimation_split
    run_id = str(test.run_id.iloc[0])
    rows = test[test.run_id == run_id].sort_values("frame")
    images = read_run(ds.path(run_id), streams=("image",))
    emb_cols = [c for c in rows.columns if c.startswith(("emb:", "aug"))]
    tracker = fitted[method].online()
    online = np.array([tracker.step({**r, "image": images.image(int(r["frame"]))})
                       for r in rows.drop(columns=emb_cols).to_dict("records")])
    np.testing.assert_allclose(online, fitted[method].predict_proba(rows), atol=1e-4)


@pytest.mark.parametrize("method", PAPER_METHODS)
def test_one_frame_runs_and_missing_samples_give_normalized_beliefs(estimation_split, fitted, method):
    _, _, _, test = estimation_split
    run = test[test.run_id == test.run_id.iloc[0]].sort_values("frame")
    one = fitted[method].predict_proba(run.iloc[:1])
    assert one.shape[0] == 1 and np.isclose(one.sum(), 1.0)
    holes = run.copy()
    holes.loc[holes.index[3:6], ["fz_n_mean", "z_m", "vz_mps_mean"]] = np.nan  # samples missing: held
    b = fitted[method].predict_proba(holes)
    assert np.isfinite(b).all() and np.allclose(b.sum(axis=1), 1.0)


@pytest.mark.parametrize("method", LEARNED)
def test_learned_methods_refuse_bad_frames(estimation_split, method):
    _, train, val, _ = estimation_split
    with pytest.raises(EstimatorError, match="no 'label' column"):
        create(method).fit(train, val)
    unknown = train.assign(truth_state=train.truth_state.where(train.frame != 3, "HOVERING"))
    with pytest.raises(EstimatorError, match="'HOVERING'.*not states of domain"):
        create(method, target="truth_state").fit(unknown, val)
    unlabelled = train.assign(truth_state=train.truth_state.where(train.frame != 3, None))
    with pytest.raises(EstimatorError, match=r"frame\(s\) have no 'truth_state'"):
        create(method, target="truth_state").fit(unlabelled, val)
    if "MF" not in method:
        no_images = train[[c for c in train.columns if not c.startswith(("emb:", "aug"))]]
        with pytest.raises(EstimatorError, match="no image embeddings"):
            create(method, target="truth_state").fit(no_images, val)
        nan = train.copy()
        nan.loc[nan.index[0], "emb:0"] = np.nan
        with pytest.raises(EstimatorError, match="non-finite image embeddings"):
            create(method, target="truth_state").fit(nan, val)
    if "Image" not in method:
        with pytest.raises(EstimatorError, match="'fz_n_mean' column"):
            create(method, target="truth_state").fit(train.drop(columns=["fz_n_mean"]), val)


def test_balanced_draws_weigh_every_state_the_same():
    states = np.repeat([0, 1, 2], [1000, 100, 10])
    counts = np.bincount(states[balanced_draw(states, 30_000, np.random.default_rng(0))])
    assert counts.min() > 9_000 and counts.max() < 11_000


def test_filter_sequences_hold_every_state_in_at_least_one_share():
    """Overlapping windows of a run where two states are rare: every state is in >= 1/|S| of the sequences."""
    from nistbench.estimation.histogram_filter import HistogramFilter

    y = np.repeat([0, 1, 2, 1, 3, 4], [400, 200, 5, 30, 3, 300])  # states 2 and 3 last a few frames
    starts, by_state = HistogramFilter(sequence_length=10)._windows(np.zeros(len(y), dtype=int), y)
    assert len(starts) == len(y) - 9
    seq = draw_sequences(by_state, 500, np.random.default_rng(0))
    windows = y[starts[seq][:, None] + np.arange(10)]
    for s in range(5):
        assert (windows == s).any(axis=1).mean() >= 1 / 5
    uniform = y[starts[np.random.default_rng(0).integers(0, len(starts), 500)][:, None] + np.arange(10)]
    assert (uniform == 3).any(axis=1).mean() < 1 / 5  # uniform windows would not: the sampling matters


def test_filter_likelihood_is_the_categorical_normalization(fitted, estimation_split):
    """L(s) = Σ_o O(o | s) softmax(q)(o), O normalized over observations, log-likelihoods summed over modalities."""
    est = fitted["Filter"]
    _, _, _, test = estimation_split
    from nistbench.estimation.state_classifier import modality_inputs

    x, _ = modality_inputs(est, test[test.run_id == test.run_id.iloc[0]])
    z = est._standardized(x)
    expected = 0.0
    for m in est.modalities:
        net, log_o = est.encoders_[m]
        o = np.exp(log_o)
        assert np.allclose(o.sum(axis=0), 1.0)  # each state's observation distribution
        q = net(z[m])
        p = np.exp(q - q.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        expected = expected + np.log(p @ o)
    np.testing.assert_allclose(est._loglik(z), expected, atol=1e-9)
    # transitions the domain forbids and training never saw have zero probability
    assert np.isneginf(est.log_transition_).any()
    np.testing.assert_allclose(np.exp(est.log_transition_).sum(axis=-1), 1.0)


def test_fit_command_saves_an_estimator_that_loads_and_refuses_unlabelled_runs(estimation_split, tmp_path):
    from typer.testing import CliRunner

    from nistbench.cli import app

    ds, _, _, test = estimation_split
    runner = CliRunner()
    root = tmp_path / "labels"
    made = runner.invoke(app, ["labels", "from-truth", str(ds.root), "--root", str(root)])
    assert made.exit_code == 0, made.output
    out = tmp_path / "pred.nbm"
    r = runner.invoke(app, ["fit", str(ds.root), "--method", "pred", "--root", str(root), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "Pred fitted on 9 runs" in r.output and "3 validation runs" in r.output
    est = Estimator.load(out)
    run = test[test.run_id == test.run_id.iloc[0]]
    assert np.allclose(est.predict_proba(run).sum(axis=1), 1.0)
    next((root / ds.name / "truth").glob("usb-001*")).unlink()
    r = runner.invoke(app, ["fit", str(ds.root), "--method", "state-mf", "--root", str(root), "--out", str(out)])
    assert r.exit_code == 2 and "1 run(s) of" in r.output and "usb-001" in r.output
    r = runner.invoke(app, ["fit", str(ds.root), "--method", "kalman", "--root", str(root)])
    assert r.exit_code == 2 and "unknown method 'kalman'; methods are Pred, State" in r.output


def test_bad_columns_and_unfitted_estimators_get_one_line(estimation_split, fitted):
    _, train, val, test = estimation_split
    run = test[test.run_id == test.run_id.iloc[0]].sort_values("frame")
    for method in ("Pred", "State", "Filter"):
        with pytest.raises(EstimatorError, match="not fitted"):
            create(method).predict_proba(run)
        with pytest.raises(EstimatorError, match="not fitted"):
            create(method).online()
    with pytest.raises(EstimatorError, match="no 'action' column"):
        fitted["Pred-MF"].predict_proba(run.drop(columns=["action"]))
    with pytest.raises(EstimatorError, match="has no 'action'"):
        fitted["Filter"].online().step({k: v for k, v in run.iloc[0].to_dict().items() if k != "action"})
    with pytest.raises(EstimatorError, match="no 'frame' column"):
        fitted["Pred"].predict_proba(run.drop(columns=["frame"]))
    nan = run.iloc[0].to_dict() | {"emb:5": float("nan")}
    for method in ("Pred", "State", "Filter"):
        with pytest.raises(EstimatorError, match="non-finite image embeddings"):
            fitted[method].online().step(nan)
    for method in ("Pred", "State", "Filter"):
        with pytest.raises(EstimatorError, match="the training frames are 0"):
            create(method, target="truth_state").fit(train.iloc[:0], val)
    with pytest.raises(EstimatorError, match="the validation frames are 1"):
        create("Pred", target="truth_state").fit(train, val.iloc[:1])


def test_filter_training_improves_on_its_start(fitted):
    h = fitted["Filter"].history_
    assert h[-1]["loss"] < h[0]["loss"]
    assert max(x["val_mean_f1"] for x in h) > h[0]["val_mean_f1"]


def test_prior_puts_no_mass_on_states_that_never_start_a_run(fitted, domain):
    for method in ("Pred", "Filter"):
        b0 = np.exp(fitted[method].log_prior_)
        assert b0[domain.state_index("FREE")] == pytest.approx(1.0)


@pytest.mark.parametrize("method", ["Pred", "State", "Filter"])
def test_fine_tuning_gives_an_adapted_copy_and_leaves_the_start_alone(estimation_split, fitted, method):
    """The closed loop's protocol: train on some tasks, fine-tune on another task's runs."""
    _, train, val, test = estimation_split
    start = fitted[method]
    task = "usb"
    own_train, own_val = test[test.task == task], val[val.task == task]
    run = test[test.run_id == test.run_id.iloc[0]]
    before = start.predict_proba(run)
    tuned = start.fine_tune(own_train, own_val)
    assert tuned is not start
    np.testing.assert_array_equal(start.predict_proba(run), before)  # the start is untouched
    after = tuned.predict_proba(run)
    np.testing.assert_allclose(after.sum(axis=1), 1.0)
    tracker = tuned.online()
    online = np.array([tracker.step(r) for r in run.sort_values("frame").to_dict("records")])
    np.testing.assert_allclose(online, after, atol=1e-9)
    if method == "Pred" or tuned.best_epoch_ >= 0:
        assert np.abs(after - before).max() > 1e-6  # it learned something from the new frames
    else:  # the learned baselines trained every epoch, and no epoch beat the starting weights on validation
        assert len(tuned.history_) == tuned.epochs and all(np.isfinite(h["loss"]) for h in tuned.history_)
        np.testing.assert_array_equal(after, before)
    if method != "Pred":
        assert -1 <= tuned.best_epoch_ < tuned.epochs
    with pytest.raises(EstimatorError, match="nothing to fine-tune"):
        fitted["Manual"].fine_tune(own_train, own_val)


def test_raw_windows_are_causal_oldest_first_and_hold_missing_samples():
    """The learned baselines' raw input, written out by hand for a 4-frame run and history 3."""
    import pandas as pd

    from nistbench.estimation.features import RAW_INPUTS, RawWindow, run_raw_windows

    values = np.arange(4 * len(RAW_INPUTS), dtype=float).reshape(4, len(RAW_INPUTS))
    values[2, 0] = np.nan  # a missing sample holds the last value
    run = pd.DataFrame(values, columns=list(RAW_INPUTS)).assign(frame=[3, 1, 0, 2])  # rows out of frame order
    x = run_raw_windows(run, history=3)
    by_frame = run.sort_values("frame")[list(RAW_INPUTS)].to_numpy()
    held = by_frame.copy()
    held[0, 0] = 0.0  # frame 0's missing value: nothing before it, so 0
    expected = np.stack([np.concatenate([held[max(t + k, 0)] for k in (-2, -1, 0)]) for t in range(4)])
    np.testing.assert_array_equal(x, expected)
    # online, a frame at a time, the same values
    w = RawWindow(history=3)
    np.testing.assert_array_equal(np.stack([w.step(r) for r in run.sort_values("frame").to_dict("records")]), x)
    with pytest.raises(EstimatorError, match="at least 1 frame"):
        run_raw_windows(run, history=0)
    with pytest.raises(EstimatorError, match="'fx_n_mean' column"):
        run_raw_windows(run.drop(columns=["fx_n_mean"]))


def test_paper_baselines_read_raw_windows_and_the_hf_variants_the_handcrafted_features(estimation_split, fitted):
    from nistbench.estimation.features import NAMES, RAW_INPUTS

    for method in ("State", "State-MF", "Filter"):
        assert fitted[method].standardizers_["motion-force"].mean.shape == (16 * len(RAW_INPUTS),)
    for method in ("State-HF", "Filter-HF"):
        assert fitted[method].standardizers_["motion-force"].mean.shape == (len(NAMES),)


@pytest.mark.parametrize("method", ["State", "Filter-HF"])
def test_float32_training_inputs_give_the_bits_of_batches_cast_at_every_step(estimation_split, method, monkeypatch):
    """The learned baselines' training inputs are standardized once into float32: a fit whose batches are cast
    from the float64 inputs at every step (the reference, patched in) has the same weights, bit for bit."""
    import torch

    from nistbench.estimation import training

    _, train, val, _ = estimation_split
    fast = create(method, target="truth_state", epochs=2).fit(train, val)

    def float64_inputs(self, modality, x):
        s = self.standardizers_[modality]
        return np.stack([s(a) for a in x]) if modality == "visual" else s(x)

    monkeypatch.setattr(training.LearnedBaseline, "_training_inputs", float64_inputs)
    slow = create(method, target="truth_state", epochs=2).fit(train, val)
    assert fast.best_epoch_ == slow.best_epoch_
    for a, b in zip(fast.model_state_.values(), slow.model_state_.values()):
        assert torch.equal(a, b)
