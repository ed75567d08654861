"""The closed loop's sensitivity to the state machine's own settings: the success rate per method
with confirm-frames 1/2/4, max-resets 1/3/5 and the search's drop trigger off/on, one setting varied at a time
around the published values (confirm 2, resets 3, no drop trigger, fixed in advance: docs/online.md).

    python benchmarks/online_sensitivity.py --dataset data/nist-sim-v1 --out results/sensitivity --jobs 2
    python benchmarks/online_sensitivity.py --dataset data/nist-sim-ci --quick --trials 5 \\
        --methods manual,manual-retry,oracle --out /tmp/sens     # minutes: no model to train

Each setting runs the experiment (``nistbench.online.experiment.run_online``) into ``OUT/<setting>/`` on the same paired
trial seeds; the models do not depend on the machine's settings, so they are trained once (in the first folder)
and reused. Writes ``OUT/sensitivity.csv`` and ``OUT/sensitivity.md`` (mean success over the tasks, and the
Wilson 95% interval of the pooled trials).
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import pandas as pd

from nistbench.online.config import OnlineConfig
from nistbench.online.experiment import run_online
from nistbench.online.report import wilson

DEFAULT = {"confirm_frames": 2, "max_resets": 3, "drop_trigger": False}
GRID = [("published", {}), ("confirm 1", {"confirm_frames": 1}), ("confirm 4", {"confirm_frames": 4}),
        ("resets 1", {"max_resets": 1}), ("resets 5", {"max_resets": 5}), ("drop trigger", {"drop_trigger": True})]
NAMES = [name.replace(" ", "-") for name, _ in GRID]  # the settings' folder names, as --settings takes them


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="data/nist-sim-v1")
    ap.add_argument("--out", required=True)
    ap.add_argument("--methods", default="pred,state,filter,manual,manual-retry,oracle")
    ap.add_argument("--tasks", default="dsub,usb,rj45")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="the test scale of `nistbench online --quick`")
    ap.add_argument("--settings", default=",".join(NAMES),
                    help="comma-separated settings of the grid, in its order (default: all)")
    args = ap.parse_args()
    out = Path(args.out)
    chosen = args.settings.split(",")
    unknown = sorted(set(chosen) - set(NAMES))
    if unknown:
        ap.error(f"unknown setting(s) {', '.join(unknown)}; the grid: {', '.join(NAMES)}")
    grid = [(name, change) for (name, change), folder in zip(GRID, NAMES) if folder in chosen]
    rows = []
    first: Path | None = None
    for name, change in grid:
        folder = out / name.replace(" ", "-")
        if first is not None and (first / "models").is_dir() and not (folder / "models").exists():
            shutil.copytree(first / "models", folder / "models")  # keyed: reused as they are
        config = OnlineConfig(dataset=args.dataset, tasks=tuple(args.tasks.split(",")), trials=args.trials,
                              methods=tuple(args.methods.split(",")), quick=args.quick,
                              time_limit_s=30.0 if args.quick else 60.0,
                              params={m: {"epochs": 3} for m in ("State", "Filter")} if args.quick else {},
                              **{**DEFAULT, **change})
        t0 = time.perf_counter()
        result = run_online(config, folder, jobs=args.jobs, progress=True)
        first = first or folder
        for method, g in result.trials.groupby("method", sort=False):
            low, high = wilson(int(g["success"].sum()), len(g))
            rows.append({"setting": name, "method": method, "success": g.groupby("task")["success"].mean().mean(),
                         "ci_low": low, "ci_high": high, "trials": len(g), "seconds": time.perf_counter() - t0})
        print(f"{name}: {result.ran} trials run in {time.perf_counter() - t0:.0f} s")
    table = pd.DataFrame(rows)
    table.to_csv(out / "sensitivity.csv", index=False)
    wide = table.pivot(index="setting", columns="method", values="success").reindex([n for n, _ in grid])
    cells = table.assign(text=lambda t: t.success.map("{:.2f}".format) + " [" + t.ci_low.map("{:.2f}".format)
                         + ", " + t.ci_high.map("{:.2f}".format) + "]")
    text = cells.pivot(index="setting", columns="method", values="text").reindex(wide.index)
    title = (f"Success (mean over tasks) [Wilson 95% of the pooled trials], {args.trials} trials per task, "
             f"{args.dataset}{' (quick)' if args.quick else ''}")
    lines = [title, "",
             "| setting | " + " | ".join(text.columns) + " |", "|---|" + "---|" * len(text.columns)]
    lines += [f"| {s} | " + " | ".join(text.loc[s]) + " |" for s in text.index]
    (out / "sensitivity.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
