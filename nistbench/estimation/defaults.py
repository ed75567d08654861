"""The image backbones used when none is named, by name (``nistbench.estimation.backbone.load_backbone`` reads
them). A module of its own, importing nothing, so that a command's help can show them without loading numpy.

* ``DEFAULT_BACKBONE``: an estimator's own (its ``backbone`` parameter), and that of ``fit``, ``online``, the
  labeler's pre-labels and ``backbone info``: the small SimCLR network shipped with the package, pretrained on
  simulated runs of all eight tasks.
* ``BENCHMARK_BACKBONE``: the published benchmark's (``eval``, ``efficiency``): the paper's choice of an
  ImageNet-pretrained network, so that no task's images are in pretraining (leave-one-task-out needs that).
"""

from __future__ import annotations

DEFAULT_BACKBONE = "nist-simclr"
BENCHMARK_BACKBONE = "imagenet-mobilenetv2"
