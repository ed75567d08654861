"""What `--executor ray` costs against the local pool, in the same run, and what it predicts on a cluster.

    python benchmarks/ray_overhead.py            # quick-scale eval + 40 closed-loop trials, 2 workers
    python benchmarks/ray_overhead.py --trials 4 # a shorter closed-loop part

Measured (each engine on the same work, one after the other, Ray's start-up and shutdown included):

1. the quick-scale eval: a 4-task x 3-run quick dataset, leave-one-task-out, Manual + Pred-MF + State-MF,
   1 seed (12 fold units), ``--jobs 2``;
2. closed-loop trials: Manual and Oracle on dsub and usb, ``--trials`` each (40 by default), ``--jobs 2``;
3. Ray's own cost per task: 200 empty tasks on the running local Ray;
4. how a fold's frames reach a task: 8 tasks that each need a frames table of nist-sim-v1's shape at a quarter of
   its rows (7,500 frames x 3 views of 1,280 embedding dims, float32: about 115 MB), through Ray's object store
   (``ray.put`` once, as ``--executor ray`` does) against each task reading the table's Parquet file.

Then the scaling prediction of the full published benchmark (both protocols, the ten benchmark methods, 3 seeds)
and of a 1,200-run recording on 8, 32 and 128 cores, from the published cells' fit and predict seconds (the cost of
each fold unit, benchmarks/results/nist-sim-v1), the recording cost per run measured here, and Ray's per-task
overhead: wall = max(total cost / cores, the largest unit) + start-up + units x overhead / cores. The ratio
check fails (exit 1) when Ray costs more than 1.15x the local pool.
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
import tempfile
import time
from pathlib import Path

LIMIT = 1.15
RESULTS = Path(__file__).parent / "results" / "nist-sim-v1"


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def fold_costs(protocol: str, seeds: int = 3) -> list[float]:
    """Seconds of each fold unit (every method of one fold, ``seeds`` seeds) of a published benchmark, from its
    cells' fit and predict times (scaled from the seeds it was published with)."""
    published = json.loads((RESULTS / protocol / "config.json").read_text())["seeds"]
    units: dict[str, float] = {}
    for p in (RESULTS / protocol / "cells").glob("*.json.gz"):
        with gzip.open(p, "rt") as f:
            cell = json.load(f)
        unit = p.name.split("__")[1]
        units[unit] = units.get(unit, 0.0) + (cell["fit_s"] + cell["predict_s"]) * seeds / published
    return sorted(units.values())


def predict(costs: list[float], cores: int, startup_s: float, overhead_s: float) -> float:
    return max(sum(costs) / cores, max(costs)) + startup_s + len(costs) * overhead_s / cores


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=10, help="trials per task and method (2 x 2 x this)")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()

    import ray

    from nistbench.bench import splits as sp
    from nistbench.bench.config import EvalConfig
    from nistbench.bench.evaluate import evaluate
    from nistbench.dataset import Dataset
    from nistbench.executors import Engine, Task, run_tasks
    from nistbench.labels import from_truth
    from nistbench.online.config import OnlineConfig
    from nistbench.online.experiment import run_online
    from nistbench.sim.dataset import DatasetDefinition, quick, record_dataset

    rows, failed = [], False
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        d = quick(DatasetDefinition()).replace(tasks=("usb", "dsub", "rect-8x7mm", "round-16mm"), runs_per_task=3)
        record_s = _timed(lambda: record_dataset(tmp / "d", d, jobs=args.jobs))
        ds = Dataset.open(tmp / "d")
        from_truth(ds, tmp / "labels" / ds.name / "truth")
        runs = dict(zip(ds.manifest.run_id, ds.manifest.task))
        sp.write(tmp / "labels" / "splits" / ds.name / "loto.json", ds.name, "loto",
                 sp.make("loto", list(runs), list(runs.values())), seed=0)
        config = EvalConfig(dataset=str(ds.root), protocol="loto", methods=("Manual", "Pred-MF", "State-MF"),
                            labels_root=str(tmp / "labels"), seeds=1)
        online = OnlineConfig(dataset=str(ds.root), tasks=("dsub", "usb"), trials=args.trials,
                              methods=("Manual", "Oracle"), labels_root=str(tmp / "labels"), quick=True,
                              time_limit_s=20.0)
        work = {
            "quick eval (12 fold units)": lambda engine, k: evaluate(config, out=tmp / f"eval-{k}", jobs=args.jobs,
                                                                    engine=engine),
            f"closed loop ({4 * args.trials} trials)": lambda engine, k: run_online(online, tmp / f"online-{k}",
                                                                                  jobs=args.jobs, engine=engine),
        }
        for label, run in work.items():
            local = _timed(lambda: run(Engine("local"), "local"))
            on_ray = _timed(lambda: run(Engine("ray"), "ray"))
            rows.append((label, local, on_ray, on_ray / local))
            failed |= on_ray / local > LIMIT

        startup_s = _timed(lambda: ray.init(num_cpus=args.jobs, include_dashboard=False, log_to_driver=False,
                                            _node_ip_address="127.0.0.1"))
        n = 200
        empty = [Task(f"t{i}", _nothing) for i in range(n)]
        overhead_s = _timed(lambda: list(run_tasks(empty, jobs=args.jobs, engine=Engine("ray")))) * args.jobs / n
        store_s, parquet_s, mb = _shared_input(tmp, ray, args.jobs)
        ray.shutdown()
        record_per_run = record_s * args.jobs / len(ds.run_ids)

    print(f"{'work':32} {'local s':>8} {'ray s':>8} {'ray/local':>9}")
    for label, local, on_ray, ratio in rows:
        print(f"{label:32} {local:8.1f} {on_ray:8.1f} {ratio:9.2f}")
    print(f"Ray start-up {startup_s:.1f} s; per task {overhead_s * 1e3:.1f} ms of a core; quick recording "
          f"{record_per_run:.2f} s of a core per run (64 px)")
    print(f"a {mb:.0f} MB frames table to 8 tasks: object store {store_s:.2f} s, Parquet read per task "
          f"{parquet_s:.2f} s ({parquet_s / store_s:.1f}x)")
    kfold, loto = fold_costs("kfold"), fold_costs("loto")
    print("\npredicted wall time (published nist-sim-v1 cells; fold units: kfold "
          f"{len(kfold)}, loto {len(loto)}; largest {max(kfold + loto) / 60:.1f} min)")
    print(f"{'cores':>5} {'kfold+loto (3 seeds) min':>25} {'1,200-run recording min':>24}")
    published_record_per_run = 2 * 134 / 120  # nist-sim-v1 at 128 px: 120 runs in 2 min 14 s with --jobs 2
    for cores in (8, 32, 128):
        bench = predict(kfold, cores, startup_s, overhead_s) + predict(loto, cores, startup_s, overhead_s)
        rec = predict([published_record_per_run] * 1200, cores, startup_s, overhead_s)
        print(f"{cores:5d} {bench / 60:25.1f} {rec / 60:24.1f}")
    if failed:
        print(f"FAILED: Ray costs more than {LIMIT}x the local pool", file=sys.stderr)
    return 1 if failed else 0


def _nothing(_shared) -> None:
    return None


def _rows(table) -> int:
    return len(table)


def _read_rows(_shared, path: str) -> int:
    import pandas as pd

    return len(pd.read_parquet(path))


def _shared_input(tmp: Path, ray, jobs: int) -> tuple[float, float, float]:
    """Wall seconds for 8 tasks to get the table: through the object store, and by reading Parquet each."""
    import numpy as np
    import pandas as pd

    from nistbench.executors import Engine, Shared, Task, run_tasks

    rng = np.random.default_rng(0)
    table = pd.DataFrame(rng.normal(size=(7_500, 3 * 1280)).astype(np.float32),
                         columns=[f"emb:{v}:{i}" for v in range(3) for i in range(1280)])
    path = tmp / "frames.parquet"
    table.to_parquet(path)
    tasks = [Task(f"t{i}", _rows_task) for i in range(8)]
    store_s = _timed(lambda: list(run_tasks(tasks, jobs=jobs, shared=Shared(table), engine=Engine("ray"))))
    reads = [Task(f"r{i}", _read_rows, (str(path),)) for i in range(8)]
    parquet_s = _timed(lambda: list(run_tasks(reads, jobs=jobs, engine=Engine("ray"))))
    return store_s, parquet_s, table.memory_usage().sum() / 1e6


def _rows_task(shared) -> int:
    return _rows(shared)


if __name__ == "__main__":
    sys.exit(main())
