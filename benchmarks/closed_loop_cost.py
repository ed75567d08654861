"""What the estimator costs inside the closed loop: wall time per simulated second of one trial per method,
against the same trial driven by the oracle (the ground truth: no estimator) in the same process.

    python benchmarks/closed_loop_cost.py --models benchmarks/results/nist-sim-v1/online/models --task usb
    python benchmarks/closed_loop_cost.py --models OUT/models --task usb --quick     # 64 px, shorter

The models are those `nistbench online` saved (OUT/models/<task>/<method>.nbm). Each variant runs the same seeds
(paired), rendering and recording included; the variants are interleaved per seed and each is timed from the
start of the trial to its file being closed. Besides the ratio the script prints each method's estimator
step time (the tracker alone, per camera frame), measured inside the loop.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", type=Path, required=True, help="OUT/models of a `nistbench online` run")
    parser.add_argument("--task", default="usb")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="64 px images and a 20 s limit")
    parser.add_argument("--dataset", default="data/nist-sim-v1", help="its definition.yaml: the sim settings")
    args = parser.parse_args()

    from nistbench.estimation.base import Estimator
    from nistbench.estimation.encoders import torch_threads
    from nistbench.online.config import TRIAL_SEED
    from nistbench.online.trial import run_trial
    from nistbench.sim.dataset import DEFINITION_FILE, DatasetDefinition, quick

    definition = DatasetDefinition.load(Path(args.dataset) / DEFINITION_FILE)
    if args.quick:
        definition = quick(definition)
    limit = 20.0 if args.quick else 60.0
    models = {p.stem: Estimator.load(p) for p in sorted((args.models / args.task).glob("*.nbm"))}
    if not models:
        raise SystemExit(f"no models under {args.models / args.task}")

    class Timed:  # the estimator's online tracker, with its step timed
        def __init__(self, est, times):
            self.est, self.times, self.name = est, times, est.name

        def online(self):
            tracker, times = self.est.online(), self.times

            class T:
                def step(self, frame):
                    t0 = time.perf_counter()
                    b = tracker.step(frame)
                    times.append(time.perf_counter() - t0)
                    return b

                def reset(self):
                    tracker.reset()

            return T()

        def get_params(self):
            return self.est.get_params()

    variants = ["Oracle", *models]
    per_sim_s = {v: [] for v in variants}
    steps = {v: [] for v in variants}
    run_trial(args.task, TRIAL_SEED, method="Oracle", config=definition.sim, time_limit_s=2.0)  # warm the plant
    with tempfile.TemporaryDirectory() as tmp, torch_threads(1):
        for k in range(args.seeds):
            seed = TRIAL_SEED + 10_000 + k
            for v in variants:
                est = None if v == "Oracle" else Timed(models[v], steps[v])
                t0 = time.perf_counter()
                r = run_trial(args.task, seed, method=v, estimator=est, config=definition.sim,
                              path=Path(tmp) / f"{v}-{k}.mcap", time_limit_s=limit)
                wall = time.perf_counter() - t0
                per_sim_s[v].append(wall / max(r.time_s, 1e-3))
    base = statistics.median(per_sim_s["Oracle"])
    print(f"task {args.task}, {args.seeds} paired seeds, {definition.sim.image_px} px, limit {limit:.0f} s")
    print(f"{'variant':10s} {'wall s / sim s':>15s} {'x oracle':>9s} {'step p50 ms':>12s} {'step p99 ms':>12s}")
    for v in variants:
        med = statistics.median(per_sim_s[v])
        s = sorted(steps[v])
        p50 = f"{1e3 * s[len(s) // 2]:.2f}" if s else "-"
        p99 = f"{1e3 * s[min(len(s) - 1, int(0.99 * len(s)))]:.2f}" if s else "-"
        print(f"{v:10s} {med:15.3f} {med / base:8.2f}x {p50:>12s} {p99:>12s}")


if __name__ == "__main__":
    main()
