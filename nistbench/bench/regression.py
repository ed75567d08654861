"""The CI regression benchmark: a small deterministic dataset, its published splits, expected numbers.

``nistbench regression`` records ``nist-sim-ci`` (the test scale of nist-sim-v1 with 5 runs per task and its
own seeds; kept and resumed in ``WORK/nist-sim-ci``), labels it from its ground truth, runs the kfold benchmark
of every method on the published split ``labels/splits/nist-sim-ci/kfold.json``, and compares each method's
mean accuracy and mean F1 with ``benchmarks/expected/nist-sim-ci.json``. A move beyond the stated tolerance
in either direction fails (an unexplained improvement is a change too); ``--refresh`` rewrites the
expectations on purpose.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from nistbench.atomic import write_atomic
from nistbench.errors import NistbenchError

REPO = Path(__file__).resolve().parents[2]
EXPECTED = REPO / "benchmarks" / "expected" / "nist-sim-ci.json"
SPLITS = REPO / "labels" / "splits" / "nist-sim-ci"
TOLERANCE = {"accuracy": 0.03, "mean_f1": 0.05}  # absolute, on the mean over the 5 folds


def ci_definition():
    from nistbench.sim.dataset import DatasetDefinition, quick

    return quick(DatasetDefinition()).replace(
        name="nist-sim-ci", runs_per_task=5, seed=100_000,
        description="CI regression dataset: the test scale of nist-sim-v1, 5 runs per task, seeds 100000+.")


@dataclass
class Comparison:
    table: pd.DataFrame  # method, metric, expected, measured, delta, ok
    failed: list[str]
    out: Path


def _benchmark(work: Path, jobs: int, progress: bool, log) -> Path:
    """Record (or resume) nist-sim-ci, label it from its ground truth, run kfold on every method."""
    from nistbench.bench.config import EvalConfig
    from nistbench.bench.evaluate import evaluate
    from nistbench.dataset import Dataset
    from nistbench.labels import from_truth
    from nistbench.sim.dataset import record_dataset

    data = work / "nist-sim-ci"
    record_dataset(data, ci_definition(), jobs=jobs, progress=progress)
    ds = Dataset.open(data)
    labels = work / "nist-sim-ci-labels"
    from_truth(ds, labels / "nist-sim-ci" / "truth", overwrite=True)  # unchanged files are left as they are
    config = EvalConfig(dataset=str(data), protocol="kfold", labels="truth", labels_root=str(labels),
                        splits=str(SPLITS / "kfold.json"), seeds=1)  # one seed: CI's time; the tables publish 3
    return evaluate(config, out=work / "nist-sim-ci-results" / "kfold", jobs=jobs, progress=progress, log=log)


def run_regression(work: str | Path = "data", *, jobs: int = 2, refresh: bool = False, progress: bool = False,
                   expected_path: Path = EXPECTED, log=None) -> Comparison:
    out = _benchmark(Path(work), jobs, progress, log)
    summary = pd.read_csv(out / "summary.csv").set_index("method")
    measured = {m: {k: round(float(summary.loc[m, f"{k}_mean"]), 4) for k in TOLERANCE} for m in summary.index}
    if not refresh and not expected_path.exists():
        raise NistbenchError(f"no expected numbers at {expected_path}; write them on purpose with "
                             f"`nistbench regression --refresh`")
    if refresh:
        write_atomic(expected_path, json.dumps({
            "dataset": "nist-sim-ci", "protocol": "kfold", "tolerance": TOLERANCE,
            "command": "nistbench regression --refresh", "methods": measured}, indent=1) + "\n")
        if log:
            log(f"wrote {expected_path}")
    expected = json.loads(expected_path.read_text())
    rows, failed = [], []
    tol = expected.get("tolerance", TOLERANCE)
    for m in sorted(set(expected["methods"]) | set(measured), key=lambda x: list(summary.index).index(x)
                    if x in summary.index else 99):
        for k in TOLERANCE:
            old = expected["methods"].get(m, {}).get(k)
            new = measured.get(m, {}).get(k)
            ok = old is not None and new is not None and abs(new - old) <= tol[k] + 1e-9
            rows.append({"method": m, "metric": k, "expected": old, "measured": new,
                         "delta": None if old is None or new is None else round(new - old, 4), "ok": ok})
            if not ok:
                failed.append(f"{m} {k}: expected {old}, measured {new} (tolerance {tol[k]})")
    return Comparison(pd.DataFrame(rows), failed, out)
