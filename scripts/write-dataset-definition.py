"""Write benchmarks/datasets/nist-sim-v1.yaml from the code's defaults (run after changing a default on purpose;
a changed default changes the dataset, so give it a new name). tests/test_sim_dataset.py checks they agree."""

from pathlib import Path

import yaml

from nistbench.sim.dataset import DatasetDefinition

HEADER = """\
# nist-sim-v1: the published simulated dataset. Regenerate it with
#   nistbench record --definition benchmarks/datasets/nist-sim-v1.yaml --out data/nist-sim-v1 --jobs 2
# (the same as: nistbench record --source sim --tasks all --runs-per-task 15 --out data/nist-sim-v1).
# Every setting is spelled out; nistbench/sim/config.py, policy.py and truth.py document each one. Run k of
# task t has seed `seed + 1000 * index(t) + k`, index in the order of TASKS in nistbench/sim/tasks.py.
"""

path = Path(__file__).resolve().parents[1] / "benchmarks" / "datasets" / "nist-sim-v1.yaml"
path.write_text(HEADER + yaml.safe_dump(DatasetDefinition().to_dict(), sort_keys=False))
print(f"wrote {path}")
