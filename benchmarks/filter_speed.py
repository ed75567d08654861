"""forward_filter's steps per second against hmmlearn's forward pass, its agreement with the previous numpy
recursion and a textbook reference, and OnlineFilter.step latency.

    python benchmarks/filter_speed.py            # T = 200,000 frames, 7 states, 4 actions
    python benchmarks/filter_speed.py --quick    # T = 20,000

hmmlearn is optional (``pip install -c constraints.txt -e '.[bench]'``, or ``pip install hmmlearn``); without it
its rows are skipped. Everything runs on the same random model in this process:

* ``forward_filter`` (numba-compiled, log space): best of ``--repeats`` calls, after a first call that loads the
  compiled functions. Separately, two fresh processes with an empty and then a filled ``NUMBA_CACHE_DIR`` time
  the first ``forward_filter`` call and the first ``OnlineFilter.step`` (compile, then load from the cache).
* hmmlearn's C++ forward passes on the same likelihoods with the first action's transition matrix (hmmlearn has
  no actions): ``_hmmc.forward_log`` (its default, ``implementation="log"``) and ``_hmmc.forward_scaling``.
* The previous implementation (numpy, one matrix product per step, a Python loop over frames), kept below as
  ``previous_*``: the beliefs must equal it to 1e-12 (max abs difference), on this model and on one with zero
  probabilities that makes every fallback happen; the fallback counts must be equal too.
* The textbook forward pass (probability space, Python loops over states): must agree to 1e-9.
* hmmlearn, one-action model: forward_scaling's normalized α must equal ours to 1e-12, forward_log's to 1e-9
  (its log α grows like T, so it keeps fewer digits of the normalized belief).

Goals: forward_filter >= 100,000 steps/s at S = 7, OnlineFilter.step p99 <= 1 ms. A failed check or goal exits
non-zero with its message.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np

from nistbench.estimation.bayes_filter import OnlineFilter, forward_filter

try:
    import hmmlearn
    from hmmlearn import _hmmc
except ImportError:
    _hmmc = None

GOAL_STEPS_PER_S = 100_000
GOAL_STEP_P99_US = 1_000.0

FIRST_CALLS = """
import time
t0 = time.perf_counter()
import numpy as np
from nistbench.estimation.bayes_filter import OnlineFilter, forward_filter
t1 = time.perf_counter()
forward_filter(np.log(np.full(3, 1 / 3)), np.log(np.full((1, 3, 3), 1 / 3)), np.zeros((4, 3)), np.zeros(4, int))
t2 = time.perf_counter()
f = OnlineFilter(np.log(np.full(3, 1 / 3)), np.log(np.full((1, 3, 3), 1 / 3)))
f.step(np.zeros(3), 0)
f.step(np.zeros(3), 0)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def previous_lse(x):
    m = x.max()
    if not np.isfinite(m):
        return -np.inf
    return float(m + np.log(np.exp(x - m).sum()))


def previous_predict(log_b, transition):
    m = log_b.max()
    with np.errstate(divide="ignore"):
        return np.log(np.exp(log_b - m) @ transition) + m


def previous_update(predicted, log_likelihood):
    for i, candidate in enumerate((predicted + log_likelihood, log_likelihood, predicted)):
        z = previous_lse(candidate)
        if np.isfinite(z):
            return candidate - z, i > 0
    return np.full(predicted.shape, -np.log(predicted.shape[0])), True


def previous_forward_filter(log_prior, log_transition, log_likelihood, actions):
    """The previous forward_filter (without the input checks): (beliefs (T, S), fallbacks)."""
    t_len, s = log_likelihood.shape
    transition = np.exp(log_transition)
    out = np.empty((t_len, s))
    restarts = 0
    log_b = None
    for t in range(t_len):
        predicted = log_prior if t == 0 else previous_predict(log_b, transition[actions[t]])
        log_b, fell_back = previous_update(predicted, log_likelihood[t])
        restarts += fell_back
        out[t] = log_b
    out = np.exp(out)
    out /= out.sum(axis=1, keepdims=True)
    return out, restarts


def previous_step_latency(log_prior, log_transition, log_likelihood, actions) -> np.ndarray:
    """µs per frame of the previous OnlineFilter.step (its frame checks, predict, update, exp, normalize)."""
    transition = np.exp(log_transition)
    lat = np.empty(len(actions))
    log_b = None
    for t in range(len(actions)):
        t0 = time.perf_counter_ns()
        ll = np.asarray(log_likelihood[t], dtype=float)
        if ll.shape != log_prior.shape or np.isnan(ll).any() or not 0 <= int(actions[t]) < transition.shape[0]:
            raise ValueError("bad frame")
        predicted = log_prior if log_b is None else previous_predict(log_b, transition[int(actions[t])])
        log_b, _ = previous_update(predicted, ll)
        belief = np.exp(log_b)
        belief / belief.sum()
        lat[t] = (time.perf_counter_ns() - t0) / 1e3
    return lat


def reference(prior, transition, likelihood, actions):
    t_len, s = likelihood.shape
    out = np.zeros((t_len, s))
    alpha = [prior[j] * likelihood[0, j] for j in range(s)]
    out[0] = np.array(alpha) / sum(alpha)
    for t in range(1, t_len):
        alpha = [likelihood[t, j] * sum(out[t - 1, i] * transition[actions[t], i, j] for i in range(s))
                 for j in range(s)]
        out[t] = np.array(alpha) / sum(alpha)
    return out


def model_with_zeros(rng, s, a, t_len):
    """Log model with zero prior, transition and likelihood entries, rows the prediction rules out and rows no
    state explains, so every fallback of the filter happens."""
    prior = rng.dirichlet(np.ones(s)) * (rng.random(s) < 0.6)
    prior[0] += 0.1
    transition = rng.dirichlet(np.ones(s), size=(a, s)) * (rng.random((a, s, s)) < 0.4)
    transition[:, np.arange(s), np.arange(s)] += 0.05
    transition /= transition.sum(axis=2, keepdims=True)
    likelihood = rng.uniform(0.0, 1.0, (t_len, s)) * (rng.random((t_len, s)) < 0.5)
    likelihood[rng.random(t_len) < 0.01] = 0.0
    with np.errstate(divide="ignore"):
        return np.log(prior), np.log(transition), np.log(likelihood), rng.integers(0, a, t_len)


def fail(message: str) -> None:
    raise SystemExit(f"FAIL: {message}")


def first_calls(cache_dir: str) -> tuple[float, float, float]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    out = subprocess.run([sys.executable, "-c", FIRST_CALLS], env=env, check=True, capture_output=True, text=True)
    return tuple(float(x) for x in out.stdout.split())


def best_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    t_len = 20_000 if args.quick else args.frames
    rng = np.random.default_rng(0)
    s, a = 7, 4
    prior = rng.dirichlet(np.ones(s))
    transition = rng.dirichlet(np.ones(s), size=(a, s))
    likelihood = rng.uniform(0.01, 1.0, (t_len, s))
    actions = rng.integers(0, a, t_len)
    logs = (np.log(prior), np.log(transition), np.log(likelihood), actions)
    hmm = f"hmmlearn {hmmlearn.__version__}" if _hmmc is not None else "hmmlearn not installed"
    print(f"{platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, {hmm}")
    print(f"{t_len:,} frames, {s} states, {a} actions; best of {args.repeats}\n")

    with tempfile.TemporaryDirectory() as cache:
        cold, warm = first_calls(cache), first_calls(cache)
    print("fresh process, first calls (s):        import   forward_filter   OnlineFilter.step")
    print(f"  empty numba cache (compiles):       {cold[0]:6.2f}   {cold[1]:14.2f}   {cold[2]:17.2f}")
    print(f"  filled numba cache (loads):         {warm[0]:6.2f}   {warm[1]:14.2f}   {warm[2]:17.2f}\n")

    t0 = time.perf_counter()
    ours = forward_filter(*logs)
    t_first = time.perf_counter() - t0
    t_ours = best_time(lambda: forward_filter(*logs), args.repeats)
    rate = t_len / t_ours
    rows = [("forward_filter (numba, log space, 4 actions)", t_ours)]
    print(f"forward_filter first call in this process: {t_first * 1e3:.1f} ms")

    hmm_rates = {}
    if _hmmc is not None:
        start, trans = prior, np.ascontiguousarray(transition[0])
        log_frame = np.log(likelihood)
        for name, fn in (("forward_log", lambda: _hmmc.forward_log(start, trans, log_frame)),
                         ("forward_scaling", lambda: _hmmc.forward_scaling(start, trans, likelihood))):
            fn()
            hmm_rates[name] = t_len / best_time(fn, args.repeats)
            rows.append((f"hmmlearn _hmmc.{name} (C++, 1 transition matrix)", t_len / hmm_rates[name]))
    else:
        print("hmmlearn is not installed: pip install -c constraints.txt -e '.[bench]' (or pip install hmmlearn)")

    t0 = time.perf_counter()
    previous, _ = previous_forward_filter(*logs)
    t_prev = time.perf_counter() - t0
    rows.append(("previous forward_filter (numpy per step)", t_prev))
    t0 = time.perf_counter()
    ref = reference(prior, transition, likelihood, actions)
    rows.append(("textbook reference (loops over states)", time.perf_counter() - t0))

    print(f"\n{'':58} {'ms':>10} {'steps/s':>12} {'time / forward_filter':>22}")
    for name, sec in rows:
        print(f"{name:58} {sec * 1e3:10.1f} {t_len / sec:12,.0f} {sec / t_ours:21.2f}x")

    diff_prev = np.abs(ours - previous).max()
    hard = model_with_zeros(np.random.default_rng(1), s, a, 20_000)
    ours_hard, restarts = forward_filter(*hard, return_restarts=True)
    previous_hard, previous_restarts = previous_forward_filter(*hard)
    diff_hard = np.abs(ours_hard - previous_hard).max()
    diff_ref = np.abs(ours - ref).max()
    print(f"\nmax |forward_filter - previous|: {diff_prev:.1e} (this model), {diff_hard:.1e} (model with zeros, "
          f"{restarts} fallbacks, previous {previous_restarts})")
    print(f"max |forward_filter - textbook reference|: {diff_ref:.1e}")
    if not diff_prev <= 1e-12 or not diff_hard <= 1e-12:
        fail("forward_filter differs from the previous implementation by more than 1e-12")
    if restarts != previous_restarts:
        fail(f"forward_filter counts {restarts} fallbacks, the previous implementation {previous_restarts}")
    if not diff_ref <= 1e-9:
        fail("forward_filter differs from the textbook reference by more than 1e-9")
    if _hmmc is not None:
        one = forward_filter(np.log(prior), np.log(transition[:1]), np.log(likelihood), np.zeros(t_len, int))
        _, log_alpha = _hmmc.forward_log(prior, np.ascontiguousarray(transition[0]), np.log(likelihood))
        alpha = np.exp(log_alpha - log_alpha.max(axis=1, keepdims=True))
        diff_log = np.abs(one - alpha / alpha.sum(axis=1, keepdims=True)).max()
        _, alpha, _ = _hmmc.forward_scaling(prior, np.ascontiguousarray(transition[0]), likelihood)
        diff_scaling = np.abs(one - alpha / alpha.sum(axis=1, keepdims=True)).max()
        print(f"max |forward_filter - hmmlearn| (one action): forward_scaling {diff_scaling:.1e}, forward_log "
              f"{diff_log:.1e}")
        if not diff_scaling <= 1e-12 or not diff_log <= 1e-9:
            fail("forward_filter differs from hmmlearn's forward pass")

    f = OnlineFilter(logs[0], logs[1])
    n_online = min(t_len, 20_000)
    lat = np.empty(n_online)
    for t in range(n_online):
        t0 = time.perf_counter_ns()
        f.step(logs[2][t], int(actions[t]))
        lat[t] = (time.perf_counter_ns() - t0) / 1e3
    lat_prev = previous_step_latency(logs[0], logs[1], logs[2][:n_online], actions[:n_online])
    print(f"\nOnlineFilter.step ({n_online:,} frames): p50 {np.percentile(lat, 50):.1f} µs, p99 "
          f"{np.percentile(lat, 99):.1f} µs; previous step: p50 {np.percentile(lat_prev, 50):.1f} µs, p99 "
          f"{np.percentile(lat_prev, 99):.1f} µs")

    print(f"\nforward_filter: {rate:,.0f} steps/s (goal >= {GOAL_STEPS_PER_S:,})")
    for name, r in hmm_rates.items():
        print(f"hmmlearn {name}: {r:,.0f} steps/s; forward_filter / hmmlearn = {rate / r:.2f}")
    if rate < GOAL_STEPS_PER_S:
        fail(f"forward_filter runs {rate:,.0f} steps/s, under the goal of {GOAL_STEPS_PER_S:,}")
    if np.percentile(lat, 99) > GOAL_STEP_P99_US:
        fail(f"OnlineFilter.step p99 is {np.percentile(lat, 99):.0f} µs, over {GOAL_STEP_P99_US:.0f} µs")


if __name__ == "__main__":
    main()
