"""nist-sim-v2's arm dynamics (ArmConfig; Plant.advance) against closed forms: the sensor reads the gripper's
weight and inertia, m (g - a) from the gripper's and the part's centres of mass; the load model's error is a
sag of the impedance, e m g / k; the control latency delays the whole motion by exactly its steps; v1's arm is
what it was."""

import dataclasses

import numpy as np
import pytest

from nistbench.errors import SimError
from nistbench.sim.config import ArmConfig, ArmDraw, SimConfig, draw_arm
from nistbench.sim.plant import Plant
from nistbench.sim.policy import Command
from nistbench.sim.scene import WRIST_MASS_KG, Gains
from nistbench.tasks import task

START = np.array([0.0, 0.0, 0.03])
G = 9.81


@pytest.fixture(scope="module")
def plant():
    p = Plant(task("usb"), image_px=32)
    yield p
    p.close()


def _arm(error=0.0, latency=0, mass=1.0) -> ArmDraw:
    return ArmDraw(gripper_mass_kg=mass, gripper_com_m=0.04, load_mass_error=error, latency_steps=latency,
                   stiffness_scale=1.0, stiffness_limits_n_per_m=(300.0, 5000.0),
                   rotational_stiffness_nm_per_rad=30.0, damping_ratio=1.0)


def _hold(p: Plant, target, seconds: float) -> None:
    for _ in range(int(seconds * 500)):
        p.advance(Command(np.asarray(target, float), np.zeros(3), np.zeros(3), Gains()), 2)


def test_the_sensor_reads_the_grippers_weight_and_inertia(plant):
    """In free space the force on the tool is -(m_g + m_p)(a - g) with a the acceleration of the gripper's and
    the part's common centre of mass (second differences of its position, one physics step apart)."""
    m, d = plant.model, plant.data
    plant.reset(hole=np.zeros(3), friction=0.4, start=START, arm=_arm())
    assert m.body_mass[plant.wrist] == 1.0
    mass = m.body_mass[plant.wrist] + m.body_mass[plant.held]
    assert plant.sense().force == pytest.approx([0, 0, -mass * G], abs=1e-3)
    plant.apply(Command(START + [0.002, 0.001, 0.001], np.zeros(3), np.zeros(3), Gains()))
    com, force = [], []
    for _ in range(100):
        plant.mujoco.mj_forward(m, d)
        com.append((m.body_mass[plant.wrist] * d.xipos[plant.wrist] + m.body_mass[plant.held] * d.xipos[plant.held])
                   / mass)
        force.append(plant.sense().force)
        plant.step(1)
    com, force = np.array(com), np.array(force)
    acc = (com[2:] - 2 * com[1:-1] + com[:-2]) / 1e-6
    expected = -mass * (acc - [0, 0, -G])
    dynamic = force[1:-1] - [0, 0, -mass * G]
    assert np.abs(acc[:, 0]).max() > 1.0  # the step accelerates the gripper by m/s^2: ~1 N of inertia
    err = force[1:-1] - expected
    rms = lambda x: np.sqrt((x[5:] ** 2).mean(axis=0))  # noqa: E731 - after the step's first steps
    assert (rms(err) < 0.1 * rms(dynamic)).all(), (rms(err), rms(dynamic))


def test_v1s_wrist_and_a_reset_after_v2_restore_the_50_g(plant):
    plant.reset(hole=np.zeros(3), friction=0.4, start=START, arm=_arm(mass=2.0))
    assert plant.model.body_subtreemass[plant.wrist] == pytest.approx(2.0 + plant.model.body_mass[plant.held])
    plant.reset(hole=np.zeros(3), friction=0.4, start=START)
    assert plant.model.body_mass[plant.wrist] == WRIST_MASS_KG
    assert plant.model.body_subtreemass[plant.wrist] == pytest.approx(WRIST_MASS_KG + plant.spec.mass_kg)
    assert plant.sense().force == pytest.approx([0, 0, -(WRIST_MASS_KG + plant.spec.mass_kg) * G], abs=1e-3)


@pytest.mark.parametrize("error", [-0.05, 0.05])
def test_the_load_models_error_sags_the_impedance_by_its_share_of_the_weight(plant, error):
    plant.reset(hole=np.zeros(3), friction=0.4, start=START, arm=_arm(error=error))
    _hold(plant, START, 1.0)
    load = (1.0 + plant.spec.mass_kg) * G
    assert plant.sense().position[2] - START[2] == pytest.approx(error * load / Gains().k_z, rel=1e-3)
    assert np.abs(plant.sense().position[:2]).max() < 1e-9


def test_the_latency_delays_the_motion_by_exactly_its_steps(plant):
    """From rest under one command, the plant is time invariant: with a latency of L steps its trajectory is the
    one without latency, L steps later."""
    target = START + [0.003, -0.002, 0.001]
    paths = {}
    for latency in (0, 5):
        plant.reset(hole=np.zeros(3), friction=0.4, start=START, arm=_arm(latency=latency))
        path = []
        for _ in range(60):  # commands at 500 Hz, positions at every 1 ms step
            plant.advance(Command(target, np.zeros(3), np.zeros(3), Gains()), 1)
            path.append(plant.data.qpos[0:3].copy())
            plant.advance(Command(target, np.zeros(3), np.zeros(3), Gains()), 1)
            path.append(plant.data.qpos[0:3].copy())
        paths[latency] = np.array(path)
    assert np.abs(paths[0][-1] - START).max() > 5e-4  # it moved
    assert np.abs(paths[5][:4] - START).max() < 1e-12  # the first command acts after step 5
    np.testing.assert_allclose(paths[5][5:], paths[0][:-5], rtol=0, atol=1e-12)


def test_commands_act_in_order_within_a_tick(plant):
    """A latency that is not a whole number of control ticks (3 steps at 2 steps per tick): each command acts at
    its own step, the earlier one first."""
    plant.reset(hole=np.zeros(3), friction=0.4, start=START, arm=_arm(latency=3))
    acted = []
    apply = plant.apply
    plant.apply = lambda cmd: (acted.append((plant._steps, float(cmd.target[0]))), apply(cmd))
    try:
        for k in range(4):
            plant.advance(Command(START + [k * 1e-3, 0, 0], np.zeros(3), np.zeros(3), Gains()), 2)
    finally:
        del plant.apply
    assert acted == [(3, 0.0), (5, 0.001), (7, 0.002)]  # issued at steps 0, 2, 4 (step 6's acts at 9)


def test_the_impedance_is_the_iiwas_within_its_limits():
    """Estimate 8: one log-uniform stiffness factor per run on every primitive's translational stiffness,
    clipped to the controller's 300-5000 N/m; rotational stiffness and damping ratio uniform per run; the
    run's policy carries them (draw_setup), the thresholds unchanged."""
    from nistbench.sim.config import arm_policy, draw_setup

    draws = [draw_arm(ArmConfig(), np.random.default_rng(s)) for s in range(400)]
    scale = np.log([d.stiffness_scale for d in draws])
    assert scale.min() >= np.log(0.5) and scale.max() <= np.log(2.0)
    assert abs(scale.mean()) < 0.08 and scale.std() == pytest.approx(np.log(4) / np.sqrt(12), rel=0.1)
    k_rot = np.array([d.rotational_stiffness_nm_per_rad for d in draws])
    zeta = np.array([d.damping_ratio for d in draws])
    assert 50 <= k_rot.min() and k_rot.max() <= 300 and 0.5 <= zeta.min() and zeta.max() <= 1.0
    policy = SimConfig().policy
    for d in draws:
        tuned = arm_policy(policy, d)
        for name in ("free_gains", "search_gains", "insert_gains"):
            nominal, g = getattr(policy, name), getattr(tuned, name)
            for axis in ("k_xy", "k_z"):
                assert getattr(g, axis) == pytest.approx(min(max(getattr(nominal, axis) * d.stiffness_scale, 300),
                                                             5000))
            assert (g.k_rot, g.zeta) == (d.rotational_stiffness_nm_per_rad, d.damping_ratio)
        assert dataclasses.replace(tuned, free_gains=policy.free_gains, search_gains=policy.search_gains,
                                   insert_gains=policy.insert_gains) == policy
    assert arm_policy(policy, None) is policy
    sim = dataclasses.replace(SimConfig(), arm=ArmConfig())
    setup = draw_setup(sim, np.random.default_rng(0), arm_rng=np.random.default_rng(1))
    assert setup.policy.search_gains == setup.arm.gains(sim.policy.search_gains)
    v1 = draw_setup(SimConfig(), np.random.default_rng(0))
    assert v1.policy.search_gains == SimConfig().policy.search_gains and v1.arm is None
    with pytest.raises(SimError, match=r"sim\.arm\.rotational_stiffness_nm_per_rad"):
        ArmConfig(rotational_stiffness_nm_per_rad=(50.0, 400.0))
    with pytest.raises(SimError, match=r"sim\.arm\.damping_ratio"):
        ArmConfig(damping_ratio=(-0.1, 1.0))


def test_draw_and_config():
    draws = [draw_arm(ArmConfig(), np.random.default_rng(s)) for s in range(200)]
    assert {d.latency_steps for d in draws} == {3, 4, 5, 6, 7}
    errors = np.array([d.load_mass_error for d in draws])
    assert errors.min() >= -0.05 and errors.max() <= 0.05 and errors.std() > 0.02
    sim = dataclasses.replace(SimConfig(), arm=ArmConfig())
    assert SimConfig.from_dict(sim.to_dict()) == sim
    assert "arm" not in SimConfig().to_dict()
    with pytest.raises(SimError, match=r"sim\.arm\.gripper_mass_kg"):
        ArmConfig(gripper_mass_kg=-1.0)
    with pytest.raises(SimError, match=r"sim\.arm\.control_latency_s must be a range"):
        ArmConfig(control_latency_s=(0.007, 0.003))
    with pytest.raises(SimError, match=r"unknown setting\(s\) sim\.arm\.cable"):
        SimConfig.from_dict({"arm": {"cable": 1}})
