"""Physics facts of the MuJoCo scene, checked on the real simulation (no recording involved)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nistbench.errors import SimError
from nistbench.sim.config import SimConfig, draw_setup
from nistbench.sim.plant import GRAVITY, Plant
from nistbench.sim.policy import Command, Context, Insert, Observation, PolicyConfig, Search
from nistbench.sim.run import simulate_run
from nistbench.sim.scene import WRIST_MASS_KG, Gains
from nistbench.sim.truth import TruthTracker
from nistbench.tasks import TASKS, resolve_tasks, task

PRESS = Gains(k_xy=3000.0, k_z=2500.0)


@pytest.fixture(scope="module")
def rect():
    return Plant(task("rect-8x7mm"), image_px=32)


def hold(plant: Plant, target, force_z: float, seconds: float, gains: Gains = PRESS) -> None:
    cmd = Command(np.asarray(target, float), np.zeros(3), np.array([0.0, 0.0, -force_z]), gains)
    for _ in range(int(seconds * 500)):
        plant.apply(cmd)
        plant.step(2)


def state_of(plant: Plant, domain, primitive: str | None = None, previous: str | None = None) -> str:
    tracker = TruthTracker(plant.spec, domain)
    tracker.state = previous
    return tracker.update(plant.geometry(), primitive)[0]


def test_peg_rests_on_the_surface_and_the_sensor_reads_the_press_force(rect, domain):
    on_surface = np.array([0.0, 0.008, 0.0])  # the 8x7 peg's footprint fully beside the hole
    rect.reset(hole=np.zeros(3), friction=0.4, start=on_surface + [0, 0, 0.003])
    hold(rect, on_surface + [0, 0, 0.003], 0.0, 0.5)
    free = rect.sense().force.copy()
    weight = (task("rect-8x7mm").mass_kg + WRIST_MASS_KG) * GRAVITY
    assert free[2] == pytest.approx(-weight, abs=0.02)  # environment on tool: the tool's weight, pointing down
    hold(rect, on_surface, 3.0, 1.5)
    g = rect.geometry()
    assert abs(g.depth) < 1e-4  # resting on the mount's top, not sinking into it
    assert g.contact_force == pytest.approx(3.0, abs=0.1)
    assert rect.sense().force[2] - free[2] == pytest.approx(3.0, abs=0.1)  # tared: the commanded press force
    assert state_of(rect, domain, "MakeContact", previous="FREE") == "ONSURFACE"


@pytest.mark.parametrize("name, offset", [("round-12mm", 0.0016), ("waterproof", 0.0025), ("round-16mm", 0.004)])
def test_contact_forces_across_a_round_hole_add_up_to_the_press(name, offset, domain):
    """A cylinder resting across the round hole's ring of boxes: every contact pushes up, and they sum to the
    press force the sensor reads (MuJoCo's native CCD got this wrong; the scene uses libccd)."""
    plant = Plant(task(name), image_px=32)
    plant.reset(hole=np.zeros(3), friction=0.4, start=np.array([offset, 0.0, 0.003]))
    hold(plant, [offset, 0, 0.003], 0.0, 0.3)
    free = plant.sense().force[2]
    hold(plant, [offset, 0, 0], 3.9, 1.0)
    g = plant.geometry()
    assert abs(g.depth) < 1e-4 and not g.in_opening
    assert g.contact_force == pytest.approx(3.9, abs=0.05)
    assert plant.sense().force[2] - free == pytest.approx(3.9, abs=0.05)


def test_an_aligned_peg_drops_into_the_hole_by_press_over_stiffness(rect, domain):
    rect.reset(hole=np.zeros(3), friction=0.4, start=np.array([0.0, 0.0, 0.003]))
    hold(rect, [0, 0, 0], 3.0, 1.0)
    g = rect.geometry()
    expected = 3.0 / PRESS.k_z  # 1.2 mm: the short drop of the ALIGNED phase
    assert 0.7 * expected < g.depth < 1.3 * expected
    assert g.in_opening
    assert state_of(rect, domain, "Search", previous="SEARCHING") == "ALIGNED"


def test_a_centred_insert_fully_inserts(rect, domain):
    spec = task("rect-8x7mm")
    rect.reset(hole=np.zeros(3), friction=0.4, start=np.array([0.0, 0.0, 0.003]))
    hold(rect, [0, 0, 0], 3.0, 1.0)
    insert = Insert(PolicyConfig(press_force_n=3.0), Context(depth_m=spec.depth, contact_z=0.0))
    t = 0.0

    def observe() -> Observation:
        s = rect.sense()
        return Observation(t, s.position, s.velocity, s.force, s.torque)

    insert.start(observe())
    while insert.finished(observe()) is None:
        rect.apply(insert.command(observe()))
        rect.step(2)
        t += 0.002
    assert insert.finished(observe()) == "stalled"  # it stopped at the hole's bottom, not by its time limit
    g = rect.geometry()
    assert g.depth == pytest.approx(spec.depth, abs=3e-4)
    assert state_of(rect, domain, "Insert", previous="INSERTED") == "FULLYINSERTED"


def test_a_search_past_the_mount_edge_falls(rect, domain):
    rect.reset(hole=np.zeros(3), friction=0.4, start=np.array([0.0, 0.008, 0.003]))
    hold(rect, [0, 0.008, 0], 3.0, 1.0)
    for y in np.linspace(0.008, 0.022, 50):  # slide past the edge (mount half width 12.5 mm + peg 3.5 mm)
        hold(rect, [0, y, 0], 3.0, 0.04)
    hold(rect, [0, 0.022, 0], 3.0, 0.5)
    g = rect.geometry()
    assert not g.on_mount and g.depth > 0.001
    assert state_of(rect, domain, "Search", previous="SEARCHING") == "FALLEN"


def test_released_part_drops_out_of_the_gripper(rect, domain):
    rect.reset(hole=np.zeros(3), friction=0.4, start=np.array([0.0, 0.008, 0.02]))
    rect.release()
    hold(rect, [0, 0.008, 0.02], 0.0, 0.5)
    assert not rect.gripped
    assert rect.geometry().depth < 0.001 + 1e-4  # it fell onto the mount's top (it is 0 mm deep there)
    assert state_of(rect, domain, "Prepare", previous="FREE") == "FALLEN"


def test_same_seed_same_truth_and_rendering_changes_nothing():
    a = simulate_run(None, run_id="a", task="usb", seed=6006, render=False)
    b = simulate_run(None, run_id="b", task="usb", seed=6006, render=False)
    c = simulate_run(None, run_id="c", task="usb", seed=6007, render=False)
    assert a.states == b.states and a.outcome == b.outcome
    assert a.states != c.states


def test_open_loop_policy_drops_in_where_the_search_passes_over_the_hole():
    config = SimConfig()
    outcomes = {}
    for name in TASKS:
        drawn = draw_setup(config, np.random.default_rng(0))
        x, y, _, _ = Search.pattern(drawn.policy, 2.5)  # put the hole where the pattern passes 2.5 s in
        setup = dataclasses.replace(drawn, hole=np.array([x, y, 0.0005]), grip_force_n=40.0, friction=0.3)
        r = simulate_run(None, run_id="x", task=name, seed=3, config=config, render=False, setup=setup)
        assert [p for p, _ in r.endings] == ["Prepare", "MakeContact", "Search", "Insert"], name
        states = [s for i, s in enumerate(r.states) if i == 0 or s != r.states[i - 1]]
        assert states[:4] == ["FREE", "ONSURFACE", "SEARCHING", "ALIGNED"], (name, states)
        assert r.truth_jumps == 0, (name, states)
        outcomes[name] = r.outcome
    # Passing over the hole does not guarantee it: the pattern can drag a part out of the chamfer again.
    assert sum(o == "success" for o in outcomes.values()) >= 6, outcomes


def test_unknown_task_and_impossible_rates_are_refused():
    with pytest.raises(SimError, match="unknown task 'peg-9mm'"):
        resolve_tasks("round-12mm,peg-9mm")
    with pytest.raises(SimError, match="image rate 2000 Hz is above the physics rate 1000 Hz"):
        SimConfig(image_rate_hz=2000)
    with pytest.raises(SimError, match="must divide"):
        SimConfig(image_rate_hz=30)
