"""forward_filter against a straightforward reference, and OnlineFilter.step latency.

    python benchmarks/filter_speed.py            # T = 20,000 frames, 7 states, 4 actions
    python benchmarks/filter_speed.py --quick    # T = 2,000

The reference is the textbook forward pass in probability space with Python loops over states (the HMM
recursion as written), on the same inputs, in the same process; the two must agree to 1e-9.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from nistbench.estimation.filter import OnlineFilter, forward_filter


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20_000)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    t_len = 2_000 if args.quick else args.frames
    rng = np.random.default_rng(0)
    s, a = 7, 4
    prior = rng.dirichlet(np.ones(s))
    transition = rng.dirichlet(np.ones(s), size=(a, s))
    likelihood = rng.uniform(0.01, 1.0, (t_len, s))
    actions = rng.integers(0, a, t_len)
    logs = (np.log(prior), np.log(transition), np.log(likelihood), actions)

    t0 = time.perf_counter()
    ref = reference(prior, transition, likelihood, actions)
    t_ref = time.perf_counter() - t0
    t0 = time.perf_counter()
    ours = forward_filter(*logs)
    t_ours = time.perf_counter() - t0
    assert np.allclose(ours, ref, atol=1e-9)

    f = OnlineFilter(logs[0], logs[1])
    lat = np.empty(t_len)
    for t in range(t_len):
        t0 = time.perf_counter_ns()
        f.step(logs[2][t], int(actions[t]))
        lat[t] = (time.perf_counter_ns() - t0) / 1e3
    print(f"{t_len} frames, {s} states, {a} actions")
    print(f"reference (loops over states, probability space): {t_ref * 1e3:.1f} ms")
    print(f"forward_filter (vectorized, log space):           {t_ours * 1e3:.1f} ms  "
          f"({t_ref / t_ours:.1f}x faster; agrees to 1e-9)")
    print(f"OnlineFilter.step: p50 {np.percentile(lat, 50):.1f} us, p99 {np.percentile(lat, 99):.1f} us")


if __name__ == "__main__":
    main()
