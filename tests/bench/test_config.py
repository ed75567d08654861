"""The benchmark's configuration as the library settles it: the published folder or a given one, never both."""

from __future__ import annotations

from pathlib import Path

import pytest

from nistbench.bench.config import EvalConfig, check_publish
from nistbench.errors import EvalError, NistbenchError
from nistbench.estimation.defaults import BENCHMARK_BACKBONE
from nistbench.estimation.registry import BENCHMARK_METHODS


def test_a_results_folder_and_publish_exclude_each_other():
    check_publish(None, True)  # the published folder
    check_publish(Path("r"), False)  # a folder of one's own
    check_publish(None, False)  # the default folder
    with pytest.raises(EvalError, match=r"^give --out or --publish, not both \(--publish writes "
                                        r"benchmarks/results/<dataset>\)$"):
        check_publish(Path("r"), True)
    with pytest.raises(NistbenchError, match="^give --results or --publish, not both"):
        check_publish("r", True, flag="--results")


def test_the_defaults_are_the_published_benchmarks():
    config = EvalConfig(dataset="data/nist-sim-v1", protocol="kfold")
    assert config.methods == BENCHMARK_METHODS and config.backbone == BENCHMARK_BACKBONE == "imagenet-mobilenetv2"
    assert config.splits_path() == Path("labels/splits/nist-sim-v1/kfold.json")
