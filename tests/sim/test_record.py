"""Recording from ``nistbench record``'s options as the library settles them (``nistbench.sim.record``): which
options apply to which source, the definition the simulation follows, and a scripted recording end to end."""

from __future__ import annotations

import pytest

from nistbench.errors import NistbenchError
from nistbench.sim import record as rec


def test_the_sources():
    assert rec.SOURCES == ("sim", "scripted") and rec.DEFAULT_SOURCE == "sim"


def test_the_options_that_apply_to_the_simulation_only():
    assert rec.sim_only_options() == []
    assert rec.sim_only_options(jobs=1, quick=False, executor="local") == []
    assert rec.sim_only_options(definition="d.yaml", tasks="usb", runs_per_task=2, image_px=64, image_rate=5,
                                signal_rate=50, quick=True, jobs=2, executor="ray") == [
        "--definition", "--tasks", "--runs-per-task", "--image-px", "--image-rate", "--signal-rate", "--quick",
        "--jobs", "--executor"]


def test_the_definition_a_simulation_follows():
    from nistbench.sim.dataset import DatasetDefinition

    assert rec.sim_definition() == DatasetDefinition()  # the published settings keep their name
    d = rec.sim_definition(quick=True, tasks="usb", image_px=96, seed=9)
    assert d.name == "nist-sim-v1-quick-custom" and d.tasks == ("usb",) and d.seed == 9
    assert d.sim.image_px == 96 and d.sim.policy.search_limit_s == 10.0
    assert "tasks usb" in d.description and "sim.image_px 96" in d.description


def test_a_scripted_recording_refuses_the_simulations_options_before_recording(tmp_path):
    with pytest.raises(NistbenchError, match=r"^--quick, --jobs apply to --source sim only$"):
        rec.record(tmp_path / "d", source="scripted", quick=True, jobs=2)
    assert not (tmp_path / "d" / "runs").exists()
    with pytest.raises(NistbenchError, match="unknown source 'bag'"):
        rec.record(tmp_path / "d", source="bag")
    with pytest.raises(NistbenchError, match="unknown executor 'slurm'"):
        rec.record(tmp_path / "d", source="scripted", executor="slurm")


def test_a_scripted_recording_writes_then_keeps_its_runs(tmp_path):
    r = rec.record(tmp_path / "d", source="scripted", runs=2, seed=5)
    assert (r.source, r.written, r.kept, r.runs) == ("scripted", 2, 0, 2)
    assert len(list((tmp_path / "d" / "runs").glob("*.mcap"))) == 2  # run k with seed 5 + k
    r = rec.record(tmp_path / "d", source="scripted", runs=3, seed=5)
    assert (r.written, r.kept, r.runs) == (1, 2, 3)
