"""The shipped SimCLR backbone's pretraining runs: simulated with the benchmark's settings and seeds disjoint from
every benchmark dataset's (``PRETRAIN_DEFINITION``), recorded into a folder (resumed when there), then the backbone
trained on their images (``nistbench.estimation.simclr``).

``nistbench backbone pretrain`` runs :func:`pretrain_backbone`; with the defaults it reproduces
``nistbench/estimation/weights/nist-simclr.pt`` (same seeds; torch's CPU kernels make the bytes machine-dependent,
not the method).
"""

from __future__ import annotations

from pathlib import Path

from nistbench.estimation.simclr import SimCLRConfig, train_backbone
from nistbench.sim.dataset import DatasetDefinition, record_dataset

# The pretraining runs: the benchmark's settings, other seeds (nist-sim-v1 uses 0..7014; the CI dataset 100000+).
PRETRAIN_DEFINITION = {"name": "nist-simclr-pretrain", "runs_per_task": 4, "seed": 500_000,
                       "description": "Unlabelled images for the SimCLR backbone; seeds disjoint from the "
                                      "benchmark datasets."}


def pretrain_backbone(out: str | Path, *, dataset_dir: str | Path, config: SimCLRConfig = SimCLRConfig(),
                      jobs: int = 1, progress: bool = False, log=None) -> Path:
    """Record the pretraining runs into ``dataset_dir`` (resumed if there), train, and write the weights."""
    definition = DatasetDefinition.from_dict(PRETRAIN_DEFINITION, label="pretraining definition")
    record_dataset(dataset_dir, definition, jobs=jobs, progress=progress)
    return train_backbone(out, dataset_dir=dataset_dir, config=config, dataset_info=definition.to_dict(),
                          progress=progress, log=log)
