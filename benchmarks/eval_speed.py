"""Eval cells' time, the baseline's code against this tree's, on the same fold, seeds and frames table.

    python benchmarks/eval_speed.py --protocol kfold --fold 0 --seeds 0,1     # fold 0 of kfold, seeds 0 and 1
    python benchmarks/eval_speed.py --protocol loto --fold 0 --seeds 0,1      # the first leave-one-task-out fold
    python benchmarks/eval_speed.py --methods Manual,State --seeds 0          # a quick look
    python benchmarks/eval_speed.py --published --seeds 0                      # this tree against the published cells

The frames table (with the cached image embeddings) is built once, by this tree's ``evaluate.prepare``. The
baseline's ``nistbench`` package is extracted from git (``--baseline``, default the commit before the speed work)
into a temporary folder. Two worker processes then compute the same cells with the project's cell runner
(``cells.run_fold``, one call per seed, in seed order: what one ``eval`` worker does for a fold), one with each
package on its ``PYTHONPATH``, each on one torch and BLAS thread (``cells.init_worker``). By default they run at
the same time, one per core, as ``eval --jobs 2`` runs two folds, so both see the same load from the rest of the
machine; ``--sequential`` runs the baseline first, then this tree.

It prints, per seed and per cell, each worker's CPU and wall seconds and their ratio (CPU seconds are the
measure on a shared machine: a worker's wall time there includes the time other processes held its core), whether
each cell's per-frame output (estimates, log belief of the true state, confidence, predicate outputs, what the
method chose on validation runs) is identical, and if not the accuracy and mean F1 of both. From the measured
fold it estimates the protocol's ``eval --jobs 2 --seeds 3`` time: seed 0 (which fits what a fold's seeds share,
e.g. Pred's predicate classifiers) plus twice the mean of the later seeds, times the rounds of two folds at a
time (ceil(folds / 2)). The exit status is 1 when a cell differs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "616755c"  # the commit before the speed work (issue 13)
CHOSEN = ("transform", "outlier", "temperature", "best_epoch")  # what a method chose on validation runs


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", default="data/nist-sim-v1")
    p.add_argument("--labels-root", default="labels", help="the folder of label sets and splits (as for eval)")
    p.add_argument("--jobs", type=int, default=2, help="processes embedding the images not cached yet")
    p.add_argument("--protocol", default="kfold")
    p.add_argument("--fold", type=int, default=0, help="index of the fold in the split file")
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--methods", default=None, help="comma-separated (default: the benchmark's)")
    p.add_argument("--baseline", default=BASELINE, help="git commit of the code to compare with")
    p.add_argument("--sequential", action="store_true", help="the baseline first, then this tree")
    p.add_argument("--published", action="store_true",
                   help="compare with the published cells of the dataset and protocol, not a baseline's code")
    p.add_argument("--out", default=None, help="folder for both workers' cells (default: a temporary one)")
    p.add_argument("--worker", nargs=2, metavar=("WORK", "TAG"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        return worker(Path(args.worker[0]), args.worker[1])

    from nistbench.estimation.registry import BENCHMARK_METHODS

    methods = tuple(args.methods.split(",")) if args.methods else BENCHMARK_METHODS
    seeds = [int(s) for s in args.seeds.split(",")]
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        return compare(Path(args.out), args, methods, seeds)
    with tempfile.TemporaryDirectory(prefix="eval-speed-") as work:  # the table alone is about 500 MB
        return compare(Path(work), args, methods, seeds)


def compare(work: Path, args, methods: tuple[str, ...], seeds: list[int]) -> int:
    """Both workers' cells of the job in ``work``, timed and compared."""
    from nistbench.bench.config import EvalConfig
    from nistbench.bench.evaluate import prepare

    t0 = time.perf_counter()
    prep = prepare(EvalConfig(dataset=args.dataset, protocol=args.protocol, methods=methods,
                              labels_root=args.labels_root), jobs=args.jobs)
    fold = prep.folds[args.fold]
    prep.table.to_parquet(work / "table.parquet")
    job = {"dataset": args.dataset, "protocol": args.protocol, "fold": fold, "methods": list(methods),
           "seeds": seeds, "labels_root": str(Path(args.labels_root).resolve())}
    (work / "job.json").write_text(json.dumps(job))
    print(f"{args.protocol} fold {args.fold} ({len(fold['train'])} training, {len(fold['val'])} validation, "
          f"{len(fold['test'])} test runs), seeds {seeds}, {len(methods)} methods; frames table "
          f"{prep.table.shape} in {time.perf_counter() - t0:.0f} s; work folder {work}", flush=True)
    packages = {"this tree": ROOT} if args.published else \
        {"baseline": extract(args.baseline, work / "baseline-code"), "this tree": ROOT}
    logs = {}
    procs = {}
    for tag, root in packages.items():
        env = {**os.environ, "PYTHONPATH": str(root)}
        logs[tag] = open(work / f"{slug(tag)}.log", "w")  # noqa: SIM115 - closed below
        procs[tag] = subprocess.Popen([sys.executable, __file__, "--worker", str(work), slug(tag)], env=env,
                                      cwd=work, stdout=subprocess.PIPE, stderr=logs[tag], text=True)
        if args.sequential:
            procs[tag].wait()
    results = {}
    for tag, proc in procs.items():
        out, _ = proc.communicate()
        logs[tag].close()
        if proc.returncode:
            tail = (work / f"{slug(tag)}.log").read_text().splitlines()[-20:]
            print(f"the {tag} worker failed (exit {proc.returncode}):\n" + "\n".join(tail))
            return 2
        results[tag] = json.loads(out.strip().splitlines()[-1])
    if args.published:
        return compare_published(job, results["this tree"], ROOT / "benchmarks" / "results" /
                                 Path(args.dataset).name / args.protocol / "cells")
    return report(work, job, results, args.baseline)


def slug(tag: str) -> str:
    return tag.replace(" ", "-")


def extract(commit: str, folder: Path) -> Path:
    """The ``nistbench`` package of ``commit``, in ``folder``."""
    data = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "nistbench"], check=True,
                          capture_output=True).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(folder, filter="data")
    return folder


def worker(work: Path, tag: str) -> int:
    """Compute the job's cells with the ``nistbench`` on this process's path; print the timings as JSON."""
    import pandas as pd

    import nistbench
    from nistbench.bench import cells

    try:
        from nistbench.bench.config import EvalConfig
    except ImportError:  # a baseline before the configuration had a module of its own
        from nistbench.bench.evaluate import EvalConfig

    job = json.loads((work / "job.json").read_text())
    cells.init_worker()
    table = pd.read_parquet(work / "table.parquet")
    config = EvalConfig(dataset=job["dataset"], protocol=job["protocol"], methods=tuple(job["methods"]))
    out = work / tag
    out.mkdir(exist_ok=True)
    seeds, per_cell = [], {}
    run_cell = cells.run_cell

    def timed_cell(table, method, fold, config, seed=None, **kw):  # what run_fold calls for each cell
        wall, cpu = time.perf_counter(), time.process_time()
        cell = run_cell(table, method, fold, config, seed, **kw)
        per_cell[cells.cell_name(method, fold, seed)] = {"wall_s": time.perf_counter() - wall,
                                                        "cpu_s": time.process_time() - cpu}
        return cell

    cells.run_cell = timed_cell
    for seed in job["seeds"]:
        wall, cpu = time.perf_counter(), time.process_time()
        cells.run_fold(table, job["fold"], [(seed, m, tag) for m in config.methods], config, str(out))
        seeds.append({"seed": seed, "wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu})
    print(json.dumps({"package": str(Path(nistbench.__file__).parent), "seeds": seeds, "cells": str(out),
                      "per_cell": per_cell}))
    return 0


def cell_files(folder: Path) -> dict[str, Path]:
    return {p.name: p for p in sorted(folder.glob("*.json.gz"))}


def same_output(a: dict, b: dict) -> bool:
    """Whether two cells hold the same per-frame output and the same choices made on validation runs."""
    return a["runs"] == b["runs"] and all(a.get(k) == b.get(k) for k in CHOSEN)


def compare_published(job: dict, result: dict, published: Path) -> int:
    """This tree's cells against the published cells of the same names."""
    from nistbench.bench.cells import read_cell

    files = cell_files(Path(result["cells"]))
    differ = missing = 0
    print(f"\nthis tree: {result['package']}\npublished: {published}\n")
    print("| cell | CPU s | output |")
    print("|---|---:|---|")
    for name, path in files.items():
        cell = name.removesuffix(".json.gz")
        if not (published / name).exists():
            missing += 1
            verdict = "not published"
        else:
            same = same_output(read_cell(path), read_cell(published / name))
            differ += not same
            verdict = "identical" if same else "differs"
        print(f"| {cell} | {result['per_cell'][cell]['cpu_s']:.1f} | {verdict} |")
    print(f"\n{len(files) - differ - missing} of {len(files)} cells identical to the published ones"
          + (f" ({missing} not published)" if missing else ""))
    return 1 if differ or missing else 0


def report(work: Path, job: dict, results: dict, baseline: str) -> int:
    from nistbench.bench.cells import read_cell
    from nistbench.bench.report import cell_scores
    from nistbench.domain import load_domain

    states = load_domain("insertion").state_names
    old, new = results["baseline"], results["this tree"]
    print(f"\nbaseline {baseline}: {old['package']}\nthis tree: {new['package']}\n")
    print("| seed | baseline wall s | this tree wall s | wall ratio | baseline CPU s | this tree CPU s | CPU ratio |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for a, b in zip(old["seeds"], new["seeds"]):
        print(f"| {a['seed']} | {a['wall_s']:.1f} | {b['wall_s']:.1f} | {a['wall_s'] / b['wall_s']:.2f}x | "
              f"{a['cpu_s']:.1f} | {b['cpu_s']:.1f} | {a['cpu_s'] / b['cpu_s']:.2f}x |")
    files_old, files_new = cell_files(Path(old["cells"])), cell_files(Path(new["cells"]))
    differ = 0
    print("\n| cell | baseline CPU s | this tree CPU s | CPU ratio | baseline wall s | this tree wall s | output |")
    print("|---|---:|---:|---:|---:|---:|---|")
    for name, path in files_old.items():
        a, b = read_cell(path), read_cell(files_new[name])
        same = same_output(a, b)
        if not same:
            differ += 1
            sa, sb = cell_scores(a, states), cell_scores(b, states)
            verdict = (f"differs: accuracy {sa['accuracy']:.4f} -> {sb['accuracy']:.4f}, mean F1 "
                       f"{sa['mean_f1']:.4f} -> {sb['mean_f1']:.4f}")
        else:
            verdict = "identical"
        cell = name.removesuffix(".json.gz")
        ta, tb = old["per_cell"][cell], new["per_cell"][cell]
        print(f"| {cell} | {ta['cpu_s']:.1f} | {tb['cpu_s']:.1f} | {ta['cpu_s'] / max(tb['cpu_s'], 1e-9):.2f}x | "
              f"{ta['wall_s']:.1f} | {tb['wall_s']:.1f} | {verdict} |")
    n_folds = len(json.loads((Path(job["labels_root"]) / "splits" / Path(job["dataset"]).name /
                              f"{job['protocol']}.json").read_text())["folds"])
    print()
    for tag, r in (("baseline", old), ("this tree", new)):
        for clock in ("wall_s", "cpu_s"):
            first, later = r["seeds"][0][clock], [s[clock] for s in r["seeds"][1:]]
            per_fold = first + 2 * (sum(later) / len(later) if later else first)
            total = math.ceil(n_folds / 2) * per_fold
            print(f"{tag}, {clock.removesuffix('_s')} clock: a fold with 3 seeds ~ {per_fold:.0f} s; {job['protocol']} "
                  f"({n_folds} folds, 2 at a time) ~ {total / 60:.0f} min")
    print(f"\n{len(files_old) - differ} of {len(files_old)} cells identical")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
