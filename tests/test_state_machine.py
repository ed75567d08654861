"""The closed loop's state machine on scripted beliefs and observations (no simulation)."""

from __future__ import annotations

import numpy as np
import pytest

from nistbench.online.state_machine import EstimatedPolicy
from nistbench.sim.policy import Observation, PolicyConfig


def _obs(t, z=0.012, fz=0.0, v=0.0):
    return Observation(t, np.array([0.0, 0.0, z]), np.array([0.0, 0.0, v]), np.array([0.0, 0.0, fz]), np.zeros(3))


@pytest.fixture
def machine(domain):
    return EstimatedPolicy(PolicyConfig(), depth_m=0.02, states=domain.state_names, rng=np.random.default_rng(0))


def _belief(domain, state):
    b = np.full(len(domain.states), 0.01)
    b[domain.state_index(state)] = 1.0
    return b / b.sum()


def test_the_estimate_drives_search_insert_and_success(machine, domain):
    _, started = machine.step(_obs(0.0))
    assert started.name == "Prepare"
    _, started = machine.step(_obs(0.1))  # at the approach pose, still: Prepare's own criterion
    assert started.name == "MakeContact"
    machine.step(_obs(0.2, fz=2.0))  # contact ...
    _, started = machine.step(_obs(0.2 + PolicyConfig().settle_s, fz=2.0))  # ... settled
    assert started.name == "Search"
    machine.observe(2.0, _belief(domain, "SEARCHING"))
    assert machine.step(_obs(2.0))[1] is None
    machine.observe(2.1, _belief(domain, "ALIGNED"))
    assert machine.step(_obs(2.1))[1].name == "Insert"
    machine.observe(2.5, _belief(domain, "ONSURFACE"))  # not in the hole after all: back to searching
    assert machine.step(_obs(2.5))[1].name == "Search"
    machine.observe(3.0, _belief(domain, "ALIGNED"))
    machine.step(_obs(3.0))
    machine.observe(4.0, _belief(domain, "FULLYINSERTED"))
    assert machine.done and machine.outcome == "success"
    cmd, started = machine.step(_obs(4.1))
    assert started is None and cmd is not None  # holds the last command
    assert [d.target for d in machine.decisions] == ["Prepare", "MakeContact", "Search", "Insert", "Search",
                                                     "Insert", "success"]
    assert machine.decisions[3].reason == "estimate ALIGNED"


def test_fallen_resets_to_a_perturbed_prepare_and_the_time_limit_fails(machine, domain):
    machine.step(_obs(0.0))
    machine.step(_obs(0.1))
    machine.observe(0.5, _belief(domain, "FALLEN"))
    _, started = machine.step(_obs(0.5))
    assert started.name == "Prepare" and machine.resets == 1
    offset = machine.context.approach_offset_m
    assert 0 < np.abs(offset).max() <= 0.002 and machine.context.contact_z is None
    assert np.allclose(started.goal[:2], offset)
    machine.step(_obs(60.0))
    assert machine.done and machine.outcome == "time-out"
    assert machine.decisions[-1].reason == "past 60 s"


def test_alignment_is_ignored_outside_search_and_make_contact(machine, domain):
    machine.step(_obs(0.0))  # Prepare
    machine.observe(0.05, _belief(domain, "ALIGNED"))
    assert machine.pending is None and machine.active.name == "Prepare"


def test_fallen_during_prepare_does_not_reset_again(machine, domain):
    machine.step(_obs(0.0))
    machine.observe(0.05, _belief(domain, "FALLEN"))
    assert machine.pending is None and machine.resets == 0
