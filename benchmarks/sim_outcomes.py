"""Outcomes of a recorded simulated dataset: per task, the runs, successes and each failure's reason, the runs
whose part slipped in the grasp (nist-sim-v2), the frames per ground-truth state, and the (state, primitive)
pairs that occur against those the domain's actions allow.

    python benchmarks/sim_outcomes.py data/nist-sim-v2
    python benchmarks/sim_outcomes.py data/nist-sim-v1

Reads the runs' metadata (outcome and its reason), ground truth and primitives; writes nothing.
"""

from __future__ import annotations

import argparse
import math
from collections import Counter, defaultdict

import numpy as np

from nistbench.dataset import Dataset
from nistbench.progress import track

SLIP_RAD = math.radians(1.0)  # a run "slipped" when its part slipped this far in the grasp at some frame


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    args = ap.parse_args()
    ds = Dataset.open(args.dataset)
    per_task: dict[str, Counter] = defaultdict(Counter)
    reasons: set[str] = set()
    states: Counter = Counter()
    pairs: Counter = Counter()
    slips: list[float] = []
    domain = None
    for run_id in track(ds.run_ids, "reading runs", total=len(ds.run_ids)):
        run = ds.read(run_id, streams=("truth", "primitive"))
        domain = domain or run.domain
        counts = per_task[run.info.task]
        counts["runs"] += 1
        reason = "success" if run.info.outcome == "success" else (run.info.notes or run.info.outcome)
        reasons.add(reason)
        counts[reason] += 1
        truth = run.truth
        if "grasp_slip_rad" in truth:
            slip = float(np.abs(truth["grasp_slip_rad"]).max())
            slips.append(slip)
            counts["slipped"] += slip > SLIP_RAD
        states.update(truth["state"].tolist())
        prim = run.primitive
        if prim is not None and not prim.empty:
            # the primitive running at each truth frame: the last one started at or before it
            idx = np.searchsorted(prim["t_ns"].to_numpy(), truth["t_ns"].to_numpy(), side="right") - 1
            names = np.where(idx >= 0, prim["name"].to_numpy()[np.clip(idx, 0, None)], "")
            pairs.update(zip(truth["state"].tolist(), names.tolist()))
    order = ["success"] + sorted(reasons - {"success"})
    print(f"{args.dataset}: {len(ds.run_ids)} runs\n")
    print("| task | runs | " + " | ".join(order) + (" | slipped > 1 deg |" if slips else " |"))
    print("|---|---:|" + "---:|" * len(order) + ("---:|" if slips else ""))
    total = Counter()
    for task in sorted(per_task):
        c = per_task[task]
        total.update(c)
        print(f"| {task} | {c['runs']} | " + " | ".join(str(c[r]) for r in order)
              + (f" | {c['slipped']} |" if slips else " |"))
    print(f"| all | {total['runs']} | " + " | ".join(str(total[r]) for r in order)
          + (f" | {total['slipped']} |" if slips else " |"))
    if slips:
        print(f"\nlargest slip per run: median {math.degrees(float(np.median(slips))):.2f} deg, "
              f"max {math.degrees(max(slips)):.1f} deg")
    n = sum(states.values())
    print("\nframes per state: " + ", ".join(f"{s} {100 * k / n:.1f}%" for s, k in states.most_common())
          + f" ({n} frames)")
    if domain is not None:
        allowed = {(s.name, a) for s in domain.states for a in s.actions}
        seen = {p for p in pairs if p[1]}
        print(f"(state, primitive) pairs: {len(seen & allowed)} of the {len(allowed)} the domain allows occur; "
              f"not seen: {', '.join(f'{s}/{a}' for s, a in sorted(allowed - seen)) or 'none'}; "
              f"outside the domain: {', '.join(f'{s}/{a}' for s, a in sorted(seen - allowed)) or 'none'}")


if __name__ == "__main__":
    main()
