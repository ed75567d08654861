"""nist-sim-v2's yaw rocking in Search and Insert (PolicyConfig.search_yaw_*) against its closed form, the
yaw target reaching the plant's rotational actuator, and v1's policy (no rocking) serialized as it always was."""

import dataclasses
import math

import numpy as np
import pytest

from nistbench.sim.config import SimConfig
from nistbench.sim.policy import Context, Insert, Observation, PolicyConfig, Search


def _obs(t, z=0.0):
    return Observation(t, np.array([0.0, 0.0, z]), np.zeros(3), np.zeros(3), np.zeros(3))


def test_search_rocks_and_insert_rocks_a_quarter_as_wide_about_where_search_ended():
    config = PolicyConfig(search_yaw_amplitude_rad=math.radians(4), search_yaw_freq_hz=2.0)
    context = Context(depth_m=0.009, contact_z=0.0)
    search = Search(config, context)
    search.start(_obs(10.0))
    for s in (0.0, 0.1, 0.37, 1.3):
        cmd = search.command(_obs(10.0 + s))
        assert cmd.yaw == pytest.approx(math.radians(4) * math.sin(2 * math.pi * 2.0 * s))
    ended = context.yaw
    insert = Insert(config, context)
    insert.start(_obs(12.0))
    for s in (0.0, 0.05, 0.6):
        cmd = insert.command(_obs(12.0 + s))
        assert cmd.yaw == pytest.approx(ended + math.radians(1) * math.sin(2 * math.pi * 2.0 * s))
    assert search.params()["yaw_amplitude_rad"] == pytest.approx(math.radians(4))


def test_without_rocking_the_yaw_is_zero_and_v1_dictionaries_are_unchanged():
    config = PolicyConfig()
    context = Context(depth_m=0.009, contact_z=0.0)
    search = Search(config, context)
    search.start(_obs(0.0))
    assert search.command(_obs(0.3)).yaw == 0.0
    assert "yaw_amplitude_rad" not in search.params()
    assert "search_yaw_amplitude_rad" not in SimConfig().to_dict()["policy"]
    rocking = dataclasses.replace(SimConfig(), policy=PolicyConfig(search_yaw_amplitude_rad=0.05))
    assert SimConfig.from_dict(rocking.to_dict()) == rocking


def test_the_yaw_target_turns_the_tool():
    from nistbench.sim.plant import Plant
    from nistbench.sim.policy import Command
    from nistbench.sim.scene import Gains
    from nistbench.tasks import task

    plant = Plant(task("rect-12x8mm"), image_px=32)
    start = np.array([0.0, 0.0, 0.03])
    plant.reset(hole=np.zeros(3), friction=0.4, start=start)
    for _ in range(500):
        plant.apply(Command(start, np.zeros(3), np.zeros(3), Gains(), 0.05))
        plant.step(2)
    q = plant.data.xquat[plant.ee]
    assert 2 * math.atan2(q[3], q[0]) == pytest.approx(0.05, abs=1e-3)
    plant.close()
