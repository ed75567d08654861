"""Fit time and online `step` latency of every method, on fold 0 of the kfold split of a dataset.

    python benchmarks/online_latency.py                       # data/nist-sim-v1 (record it first)
    python benchmarks/online_latency.py --dataset data/quick  # any dataset with ground truth
    python benchmarks/online_latency.py --methods Pred-MF,Pred

First the image embeddings of the dataset (shipped backbone, 2 augmented views) are computed, cold (cache
removed) and warm. Each method is fitted on the fold's training and validation runs (72 + 24 runs of
nist-sim-v1) and scored on its test runs. Latency is per frame through `estimator.online().step(frame)` over
every frame of the test runs: with the frame's cached embedding (`emb:*` columns) and, for methods with an image
input, from the raw image (the backbone's forward pass included, as in a closed loop). Ratios are against
Pred-MF's fit time and Manual's step time, measured in the same process. The goal for Pred without the image
head is p99 <= 1 ms on this machine.
"""

from __future__ import annotations

import argparse
import shutil
import time

import numpy as np

from nistbench.bench import splits
from nistbench.dataset import Dataset, frames
from nistbench.estimation.backbone import load_backbone
from nistbench.estimation.embeddings import with_embeddings
from nistbench.estimation.registry import PAPER_METHODS, create
from nistbench.metrics import frame_scores
from nistbench.recording import read_run


def _latency(est, runs, images=None) -> np.ndarray:
    lat = []
    for run_id, run in runs:
        tracker = est.online()
        rows = run.sort_values("frame").to_dict("records")
        if images is not None:
            rec = images[run_id]
            rows = [{k: v for k, v in r.items() if not str(k).startswith(("emb:", "aug"))} |
                    {"image": rec.image(int(r["frame"]))} for r in rows]
        for row in rows:
            t0 = time.perf_counter_ns()
            tracker.step(row)
            lat.append((time.perf_counter_ns() - t0) / 1e3)
    return np.array(lat)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="data/nist-sim-v1")
    ap.add_argument("--methods", default=",".join(PAPER_METHODS))
    args = ap.parse_args()
    ds = Dataset.open(args.dataset)
    table = frames(ds)
    backbone = load_backbone("nist-simclr")
    shutil.rmtree(ds.cache_dir() / "embeddings" / backbone.fingerprint, ignore_errors=True)
    t0 = time.perf_counter()
    with_embeddings(table, ds, backbone=backbone, views=2)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    table = with_embeddings(table, ds, backbone=backbone, views=2)
    warm = time.perf_counter() - t0
    print(f"{args.dataset}: {len(table)} frames embedded (clean + 2 views) in {cold:.1f} s cold, {warm:.1f} s from "
          f"the cache")
    m = ds.manifest
    fold = splits.make("kfold", m.run_id.tolist(), m.task.tolist())[0]
    train, val, test = (table[table.run_id.isin(fold[r])] for r in ("train", "val", "test"))
    test_runs = [(str(k), g) for k, g in test.groupby("run_id", observed=True)]
    images = {run_id: read_run(ds.path(run_id), streams=("image",)) for run_id, _ in test_runs}
    print(f"fold 0 of kfold: {train.run_id.nunique()} train / {val.run_id.nunique()} val / {len(test_runs)} test "
          f"runs ({len(train)} / {len(val)} / {len(test)} frames)\n")
    print("| method | fit s | fit / Pred-MF | test acc | test mean F1 | step p50 µs | step p99 µs | "
          "step / Manual (p50) | from image p50 µs | from image p99 µs |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    base_fit, base_step = None, None
    for name in ["Manual", "Pred-MF"] + [n for n in args.methods.split(",") if n not in ("Manual", "Pred-MF")]:
        est = create(name, target="truth_state")
        t0 = time.perf_counter()
        est.fit(train, val)
        fit_s = time.perf_counter() - t0
        y_true = np.concatenate([r.sort_values("frame").truth_state.to_numpy() for _, r in test_runs])
        y_pred = np.concatenate([est.predict(r) for _, r in test_runs])
        s = frame_scores(y_true, y_pred)
        lat = _latency(est, test_runs)
        base_fit = fit_s if name == "Pred-MF" else base_fit
        base_step = np.percentile(lat, 50) if name == "Manual" else base_step
        img = _latency(est, test_runs, images) if "visual" in getattr(est, "modalities", ()) else None
        img_cols = f"{np.percentile(img, 50):,.0f} | {np.percentile(img, 99):,.0f}" if img is not None else "- | -"
        fit_ratio = f"{fit_s / base_fit:.2f}x" if base_fit else "-"
        print(f"| {name} | {fit_s:.2f} | {fit_ratio} | {s['accuracy']:.3f} | {s['mean_f1']:.3f} | "
              f"{np.percentile(lat, 50):,.0f} | {np.percentile(lat, 99):,.0f} | "
              f"{np.percentile(lat, 50) / base_step:.1f}x | {img_cols} |", flush=True)


if __name__ == "__main__":
    main()
