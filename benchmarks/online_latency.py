"""Fit time and online `step` latency of the estimators, on one fold of the published kfold split.

    python benchmarks/online_latency.py                       # data/nist-sim-v1 (record it first)
    python benchmarks/online_latency.py --dataset data/quick  # any dataset with ground truth

Latency is per frame, through `estimator.online().step(frame)`, over every frame of the fold's test runs. The
goal for Pred without the image head is p99 <= 1 ms on this machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from nistbench.bench import splits
from nistbench.dataset import Dataset, frames
from nistbench.estimation.base import create
import nistbench.estimation.manual  # noqa: F401  (registers Manual)
import nistbench.estimation.pred  # noqa: F401  (registers Pred-MF)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="data/nist-sim-v1")
    args = ap.parse_args()
    ds = Dataset.open(args.dataset)
    table = frames(ds)
    m = ds.manifest
    fold = splits.make("kfold", m.run_id.tolist(), m.task.tolist())[0]
    train, val, test = (table[table.run_id.isin(fold[r])] for r in ("train", "val", "test"))
    print(f"{args.dataset}: fold 0 of kfold, {len(train)} train / {len(val)} val / {len(test)} test frames")
    print("| method | fit s | step p50 µs | step p99 µs |")
    print("|---|---:|---:|---:|")
    for name in ("Manual", "Pred-MF"):
        est = create(name, target="truth_state")
        t0 = time.perf_counter()
        est.fit(train, val)
        fit_s = time.perf_counter() - t0
        lat = []
        for _, run in test.groupby("run_id"):
            tracker = est.online()
            for row in run.sort_values("frame").to_dict("records"):
                t0 = time.perf_counter_ns()
                tracker.step(row)
                lat.append((time.perf_counter_ns() - t0) / 1e3)
        print(f"| {name} | {fit_s:.2f} | {np.percentile(lat, 50):.0f} | {np.percentile(lat, 99):.0f} |")


if __name__ == "__main__":
    main()
