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


def _see(machine, domain, t, state):
    """The estimate for two frames in a row (the machine's default confirmation)."""
    machine.observe(t - 0.1, _belief(domain, state))
    return machine.observe(t, _belief(domain, state))


def test_the_estimate_drives_search_insert_and_success(machine, domain):
    _, started = machine.step(_obs(0.0))
    assert started.name == "Prepare"
    _, started = machine.step(_obs(0.1))  # at the approach pose, still: Prepare's own criterion
    assert started.name == "MakeContact"
    machine.step(_obs(0.2, fz=2.0))  # contact ...
    _, started = machine.step(_obs(0.2 + PolicyConfig().settle_s, fz=2.0))  # ... settled
    assert started.name == "Search"
    _see(machine, domain, 2.0, "SEARCHING")
    assert machine.step(_obs(2.0))[1] is None
    _see(machine, domain, 2.1, "ALIGNED")
    assert machine.step(_obs(2.1))[1].name == "Insert"
    _see(machine, domain, 2.5, "ONSURFACE")  # not in the hole after all: back to searching
    assert machine.step(_obs(2.5))[1].name == "Search"
    _see(machine, domain, 3.0, "ALIGNED")
    machine.step(_obs(3.0))
    _see(machine, domain, 4.0, "FULLYINSERTED")
    assert machine.done and machine.outcome == "success"
    cmd, started = machine.step(_obs(4.1))
    assert started is None and cmd is not None  # holds the last command
    assert [d.target for d in machine.decisions] == ["Prepare", "MakeContact", "Search", "Insert", "Search",
                                                     "Insert", "success"]
    assert machine.decisions[3].reason == "estimate ALIGNED"


def test_fallen_resets_to_a_perturbed_prepare_and_the_time_limit_fails(machine, domain):
    machine.step(_obs(0.0))
    machine.step(_obs(0.1))
    _see(machine, domain, 0.5, "FALLEN")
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
    _see(machine, domain, 0.05, "ALIGNED")
    assert machine.pending is None and machine.active.name == "Prepare"


def test_fallen_during_prepare_does_not_reset_again(machine, domain):
    machine.step(_obs(0.0))
    _see(machine, domain, 0.05, "FALLEN")
    assert machine.pending is None and machine.resets == 0


def test_a_one_frame_blip_of_the_estimate_does_not_switch(machine, domain):
    machine.step(_obs(0.0))
    machine.step(_obs(0.1))  # MakeContact
    machine.observe(0.5, _belief(domain, "ALIGNED"))
    machine.observe(0.6, _belief(domain, "ONSURFACE"))
    machine.observe(0.7, _belief(domain, "ALIGNED"))
    assert machine.pending is None
    machine.observe(0.8, _belief(domain, "ALIGNED"))  # twice in a row: acted on
    assert machine.pending == ("Insert", "estimate ALIGNED")
    raw = EstimatedPolicy(PolicyConfig(), depth_m=0.02, states=domain.state_names, rng=np.random.default_rng(0),
                          confirm_frames=1)
    raw.step(_obs(0.0))
    raw.step(_obs(0.1))
    raw.observe(0.5, _belief(domain, "ALIGNED"))
    assert raw.pending == ("Insert", "estimate ALIGNED")


def test_too_many_falls_give_up_and_failures_are_categorized(machine, domain):
    def at_goal(t):  # still at the (perturbed) approach pose: Prepare's own criterion ends it
        o = _obs(t)
        o.position[:] = machine.active.goal[:3]
        return o

    machine.step(_obs(0.0))
    for k in range(machine.max_resets):
        assert machine.step(at_goal(0.1 + k))[1].name == "MakeContact"
        _see(machine, domain, 0.5 + k, "FALLEN")
        assert machine.step(_obs(0.5 + k))[1].name == "Prepare"
    machine.step(at_goal(10.0))
    _see(machine, domain, 10.5, "FALLEN")
    assert machine.done and machine.outcome == "gave up" and machine.resets == machine.max_resets
    assert machine.run_outcome(["FREE", "FALLEN"]) == ("failure", "repeated falls")

    def ended_in(primitive_states, truth, *, gripped=True):
        m = EstimatedPolicy(PolicyConfig(), depth_m=0.02, states=domain.state_names, rng=np.random.default_rng(0))
        m.step(_obs(0.0))
        m.step(_obs(0.1))
        m.step(_obs(0.2, fz=2.0))
        m.step(_obs(0.2 + PolicyConfig().settle_s, fz=2.0))  # Search
        for t, state in primitive_states:
            _see(m, domain, t, state)
            m.step(_obs(t))
        m.step(_obs(60.0))
        return m.run_outcome(truth, gripped)

    assert ended_in([], ["SEARCHING"]) == ("failure", "time-out while searching")
    assert ended_in([], ["SEARCHING", "ALIGNED", "SEARCHING"]) == ("failure", "missed ALIGNED")
    assert ended_in([], ["SEARCHING", "FALLEN"]) == ("failure", "missed FALLEN")
    assert ended_in([(3.0, "ALIGNED")], ["ALIGNED"]) == ("failure", "time-out while inserting")
    assert ended_in([(3.0, "FULLYINSERTED")], ["SEARCHING"]) == ("failure", "false insert")
    assert ended_in([(3.0, "FULLYINSERTED")], ["ALIGNED", "FULLYINSERTED"]) == ("success", "fully inserted")
    assert ended_in([], ["SEARCHING"], gripped=False) == ("failure", "dropped from the gripper")


def _to_search(machine):
    machine.step(_obs(0.0))
    machine.step(_obs(0.1))
    machine.step(_obs(0.2, fz=2.0))
    _, started = machine.step(_obs(0.2 + PolicyConfig().settle_s, fz=2.0))
    assert started.name == "Search"
    return machine.context.contact_z


@pytest.mark.parametrize("drop_trigger", [False, True])
def test_the_search_drop_trigger_switches_to_insert_only_when_on(domain, drop_trigger):
    machine = EstimatedPolicy(PolicyConfig(), depth_m=0.02, states=domain.state_names,
                              rng=np.random.default_rng(0), drop_trigger=drop_trigger)
    contact_z = _to_search(machine)
    _see(machine, domain, 2.0, "SEARCHING")  # the estimate has not seen the drop
    _, started = machine.step(_obs(2.0, z=contact_z - 2 * PolicyConfig().drop_threshold_m, fz=2.0))
    if drop_trigger:
        assert started.name == "Insert" and machine.decisions[-1].reason == "dropped"
    else:
        assert started is None and machine.active.name == "Search"


def test_max_resets_zero_gives_up_at_the_first_fall(domain):
    machine = EstimatedPolicy(PolicyConfig(), depth_m=0.02, states=domain.state_names,
                              rng=np.random.default_rng(0), max_resets=0)
    _to_search(machine)
    _see(machine, domain, 2.0, "FALLEN")
    assert machine.done and machine.outcome == "gave up" and machine.resets == 0
    with pytest.raises(ValueError, match="max_resets must be at least 0"):
        EstimatedPolicy(PolicyConfig(), depth_m=0.02, states=domain.state_names, rng=np.random.default_rng(0),
                        max_resets=-1)
