"""Simulator throughput: simulated seconds per wall second, with and without recording and images, and with
nist-sim-v2's realism features added one at a time (sensor models, scene and grasp poses, compliant grasp,
appearance).

    python benchmarks/sim_throughput.py            # 2 runs of each of the 8 tasks per variant
    python benchmarks/sim_throughput.py --quick    # 1 run of 3 tasks per variant

Every variant simulates the same runs (same tasks and seeds, so the same physics) in this process, task by
task with every variant on each task's runs before the next task; the baseline is the physics and policy alone
(no file, no rendering). Ratios are wall time per simulated second over the baseline's (the sensor models change what the policy measures, so their runs last
differently long). The 120-run dataset itself is timed with the real command (docs/simulator.md):

    time nistbench record --tasks all --runs-per-task 15 --out data/nist-sim-v1 --jobs 2
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import statistics
import tempfile
import time
from pathlib import Path

from nistbench.sim import gl
from nistbench.sim.appearance import AppearanceConfig
from nistbench.sim.config import GraspConfig, SceneConfig, SimConfig
from nistbench.sim.dataset import SEED_STRIDE
from nistbench.sim.run import simulate_run
from nistbench.sim.sensors import SensorsConfig
from nistbench.tasks import TASKS

BENCH_SEED = 900_000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=2, help="runs per task and variant")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    tasks = ["round-12mm", "rect-8x7mm", "usb"] if args.quick else list(TASKS)
    runs = 1 if args.quick else args.runs
    order = list(TASKS)
    # Seeds far from the published dataset's (seed + 1000 * task index + k), so no published run is reused.
    cells = [(t, BENCH_SEED + SEED_STRIDE * order.index(t) + k) for t in tasks for k in range(runs)]
    v2 = {"sensors": SensorsConfig()}
    variants = [  # name, written to a file, rendered, the SimConfig's changes
        ("physics only (baseline)", None, False, {}),
        ("recorded, no images", "file", False, {}),
        ("recorded, 128 px at 10 Hz", "file", True, {}),
        ("recorded, 500 px at 10 Hz", "file", True, {"image_px": 500}),
        ("recorded, 128 px, v2 sensor models", "file", True, v2),
        ("... + v2 scene and grasp poses", "file", True, {**v2, "scene": SceneConfig()}),
        ("... + v2 compliant grasp", "file", True, {**v2, "scene": SceneConfig(), "grasp": GraspConfig()}),
        ("... + v2 appearance", "file", True,
         {**v2, "scene": SceneConfig(), "grasp": GraspConfig(), "appearance": AppearanceConfig()}),
    ]
    mujoco = gl.import_mujoco()  # chooses the headless GL backend before mujoco is imported
    print(f"{platform.node()} {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
          f"mujoco {mujoco.__version__}; {len(cells)} runs per variant ({', '.join(tasks)}), one process")
    for t, seed in cells[:3]:  # warm up: build each task's plant and renderer outside the timing
        simulate_run(None, run_id="w", task=t, seed=seed, render=False)
    totals = {name: [0.0, 0.0, []] for name, *_ in variants}  # simulated s, wall s, file sizes
    with tempfile.TemporaryDirectory() as tmp:
        # task by task, every variant on that task's runs: a change of the machine's load while the benchmark
        # runs reaches every variant alike
        for task in tasks:
            for name, mode, render, changes in variants:
                config = dataclasses.replace(SimConfig(), **changes)
                for i, (t, seed) in enumerate(cells):
                    if t != task:
                        continue
                    path = Path(tmp) / f"{i}.mcap" if mode else None
                    t0 = time.perf_counter()
                    r = simulate_run(path, run_id=f"r{i}", task=t, seed=seed, config=config, render=render,
                                     overwrite=True)
                    totals[name][1] += time.perf_counter() - t0
                    totals[name][0] += r.duration_s
                    if path is not None:
                        totals[name][2].append(path.stat().st_size)
                        path.unlink()
    results = [(name, *totals[name]) for name, *_ in variants]
    base_wall = results[0][2] / results[0][1]
    print()
    print("| variant | simulated s | wall s | sim s / wall s | time / baseline | MB per run (mean) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, sim, wall, sizes in results:
        mb = f"{statistics.mean(sizes) / 1e6:.2f}" if sizes else "-"
        print(f"| {name} | {sim:.1f} | {wall:.1f} | {sim / wall:.1f} | {wall / sim / base_wall:.2f}x | {mb} |")
    mean_run = results[0][1] / len(cells)
    print(f"\nmean simulated run: {mean_run:.1f} s; at the 128 px rate, 120 such runs take "
          f"{120 * mean_run / (results[2][1] / results[2][2]) / 60:.1f} min on one core")


if __name__ == "__main__":
    main()
