"""Write benchmarks/datasets/nist-sim-v1.yaml, nist-sim-ci.yaml and nist-sim-v2.yaml from the code's defaults (run after changing a
default on purpose; a changed default changes the dataset, so give it a new name). tests/sim/test_dataset.py and
tests/bench/test_regression.py check they agree."""

from pathlib import Path

import yaml

from nistbench.bench.regression import ci_definition
from nistbench.sim.dataset import DatasetDefinition, v2_definition

HEADER = """\
# nist-sim-v1: the published simulated dataset. Regenerate it with
#   nistbench record --definition benchmarks/datasets/nist-sim-v1.yaml --out data/nist-sim-v1 --jobs 2
# (the same as: nistbench record --source sim --tasks all --runs-per-task 15 --out data/nist-sim-v1).
# Every setting is spelled out; nistbench/sim/config.py, policy.py and truth.py document each one. Run k of
# task t has seed `seed + 1000 * index(t) + k`, index in the order of TASKS in nistbench/tasks.py.
"""

path = Path(__file__).resolve().parents[1] / "benchmarks" / "datasets" / "nist-sim-v1.yaml"
path.write_text(HEADER + yaml.safe_dump(DatasetDefinition().to_dict(), sort_keys=False))
print(f"wrote {path}")

CI_HEADER = """\
# nist-sim-ci: the small deterministic dataset of the CI regression benchmark (`nistbench regression`), the
# test scale of nist-sim-v1 (64 px images, a 10 s search, 25 s runs) with 5 runs per task and its own seeds.
#   nistbench record --definition benchmarks/datasets/nist-sim-ci.yaml --out data/nist-sim-ci --jobs 2
"""
ci = path.parent / "nist-sim-ci.yaml"
ci.write_text(CI_HEADER + yaml.safe_dump(ci_definition().to_dict(), sort_keys=False))
print(f"wrote {ci}")

V2_HEADER = """\
# nist-sim-v2: nist-sim-v1's tasks with what a real NIST board and the paper's hardware add: the sensor models
# (the F/T sensor, the arm's pose, the camera: nistbench/sim/sensors.py), the board's tilt, the hole's yaw and
# the part's pose in the gripper, unknown to the policy (SceneConfig in nistbench/sim/config.py), the compliant
# grasp that slips (GraspConfig), the appearance (materials, lighting, camera error:
# nistbench/sim/appearance.py), the arm's dynamics and impedance (ArmConfig), the RJ45's latch (LatchConfig)
# and the truth's rules at the mount's edge (TruthConfig, nistbench/sim/truth.py), each parameter from the
# real-world references in docs/simulator-v2-references.md, and seeds of its own.
#   nistbench record --definition benchmarks/datasets/nist-sim-v2.yaml --out data/nist-sim-v2 --jobs 2
"""
v2 = path.parent / "nist-sim-v2.yaml"
v2.write_text(V2_HEADER + yaml.safe_dump(v2_definition().to_dict(), sort_keys=False))
print(f"wrote {v2}")
