"""nist-sim-v2's compliant grasp (GraspConfig, Plant.slip) against closed forms: Hooke's law below the breakaway
moment, the elasto-plastic residual tilt (M - tau) / k after a moment above it, the breakaway moment mu F r, a
drop above 2 mu F in the pads' plane; and against the v1 rigid grasp, which stays byte for byte what it was."""

import dataclasses
import math

import numpy as np
import pytest

from nistbench.errors import SimError
from nistbench.sim.config import GraspConfig, SimConfig, draw_grasp
from nistbench.sim.plant import Plant
from nistbench.sim.policy import Command
from nistbench.sim.scene import Gains, build_mjcf
from nistbench.tasks import TASKS, task

START = np.array([0.0, 0.0, 0.03])


@pytest.fixture(scope="module")
def plant():
    p = Plant(task("usb"), image_px=32, pad_depth_m=0.01)
    yield p
    p.close()


def _grasp(k=10.0, tau=0.1):
    g = draw_grasp(GraspConfig(), np.random.default_rng(0))
    return dataclasses.replace(g, k_rot_nm_per_rad=k, slip_moment_nm=tau)


def _hold(p: Plant, moment: float, seconds: float = 0.4) -> None:
    """The arm holds its pose in free space while ``moment`` (N m) acts on the grasp hinge."""
    p.data.qfrc_applied[p._grasp_dof] = moment
    for _ in range(int(seconds * 500)):
        p.apply(Command(START, np.zeros(3), np.zeros(3), Gains()))
        p.step(2)
        p.slip()


def _gravity_moment(p: Plant) -> float:
    """The part's weight about the hinge at its tilt: m g l sin(theta) (a small correction)."""
    lever = p.spec.length / 2 - p.pad_depth_m
    return p.spec.mass_kg * 9.81 * lever * math.sin(p.grasp_state()["grasp_rx_rad"])


def test_below_breakaway_the_grasp_is_a_spring_and_returns(plant):
    k, tau = 10.0, 0.1
    plant.reset(hole=np.zeros(3), friction=0.4, start=START, grasp=_grasp(k, tau))
    for moment in (0.03, 0.06, 0.09):
        _hold(plant, moment)
        theta = plant.grasp_state()["grasp_rx_rad"]
        assert theta == pytest.approx((moment - _gravity_moment(plant)) / k, rel=1e-3)
        assert plant.grasp_state()["slip_rad"] == 0.0
    _hold(plant, 0.0)
    assert abs(plant.grasp_state()["grasp_rx_rad"]) < 1e-6


def test_above_breakaway_the_part_slips_to_the_stop_and_stays_tilted(plant):
    """Spring k in series with a Coulomb slider tau: a moment above tau slides the part until the hinge's stop
    (0.5 rad), where the spring holds tau, so the rest angle is 0.5 - tau / k; unloaded, the part springs back
    to that angle only, and its truth tilt shows it."""
    k, tau = 10.0, 0.1
    plant.reset(hole=np.zeros(3), friction=0.4, start=START, grasp=_grasp(k, tau))
    _hold(plant, 0.5 * tau)
    assert plant.grasp_state()["slip_rad"] == 0.0
    _hold(plant, 1.5 * tau, 1.0)
    assert plant.grasp_state()["grasp_rx_rad"] == pytest.approx(0.5, abs=2e-3)
    # the rest angle follows the largest angle reached, which the stiff stop exceeds by a few mrad on impact
    assert plant.grasp_state()["slip_rad"] == pytest.approx(0.5 - tau / k, abs=5e-3)
    _hold(plant, 0.0)
    slipped = plant.grasp_state()["slip_rad"]
    assert slipped == pytest.approx(0.5 - tau / k, abs=5e-3)
    theta = plant.grasp_state()["grasp_rx_rad"]
    assert theta == pytest.approx(slipped - _gravity_moment(plant) / k, abs=1e-4)  # the weight pulls it back
    assert plant.geometry().tilt == pytest.approx(theta, abs=2e-4)  # plus the arm's own small tilt


def test_breakaway_moment_and_drop_force_follow_the_references():
    config = GraspConfig()
    draws = [draw_grasp(config, np.random.default_rng(s)) for s in range(200)]
    for g in draws:
        assert g.slip_moment_nm == pytest.approx(g.pad_friction * g.grip_force_n * config.pad_radius_m)
        assert g.drop_force_n == pytest.approx(2 * g.pad_friction * g.grip_force_n)
    moments = [g.slip_moment_nm for g in draws]
    assert 0.03 <= min(moments) and max(moments) <= 0.39  # estimate 9: 0.03-0.4 N m
    assert min(g.drop_force_n for g in draws) >= 12.0


def test_a_load_above_two_mu_f_in_the_pads_plane_drops_the_part(tmp_path):
    """A real v2 run whose drop force is below the part's weight: the part drops in the first 50 ms of load."""
    from nistbench.sim.run import setup_for, simulate_run

    config = dataclasses.replace(SimConfig(), grasp=GraspConfig(), max_duration_s=2.0, image_px=32)
    setup = setup_for(3, config)
    weak = dataclasses.replace(setup, grasp=dataclasses.replace(setup.grasp, drop_force_n=0.1))
    result = simulate_run(None, run_id="drop", task="usb", seed=3, config=config, setup=weak, render=False)
    assert result.reason == "dropped from the gripper"
    held = simulate_run(None, run_id="held", task="usb", seed=3, config=config, render=False)
    assert held.reason != "dropped from the gripper"


def test_v1_scene_and_plant_are_unchanged_without_a_grasp_section():
    for spec in TASKS.values():
        assert "grasp_rx" not in build_mjcf(spec)
        assert 'joint name="grasp_rx"' in build_mjcf(spec, pad_depth_m=0.01)
    assert "grasp" not in SimConfig().to_dict()
    p = Plant(task("usb"), image_px=32)
    with pytest.raises(ValueError, match="compliant grasp"):
        p.reset(hole=np.zeros(3), friction=0.4, start=START, grasp=_grasp())
    p.close()


def test_bad_grasp_settings_are_refused_naming_the_key():
    with pytest.raises(SimError, match=r"sim.grasp.grip_force_n must be within \[1, 185\]"):
        GraspConfig(grip_force_n=(20.0, 300.0))
    with pytest.raises(SimError, match=r"sim.grasp.zeta must be within"):
        GraspConfig(zeta=-1.0)
    with pytest.raises(SimError, match="unknown setting.*sim.grasp.slip_speed"):
        SimConfig.from_dict({**SimConfig().to_dict(), "grasp": {"slip_speed": 1.0}})
    loaded = SimConfig.from_dict({**SimConfig().to_dict(), "grasp": {"grip_force_n": [30, 60]}})
    assert loaded.grasp == GraspConfig(grip_force_n=(30, 60))


def test_a_run_with_the_compliant_grasp_is_deterministic(tmp_path):
    from nistbench.sim.dataset import quick, v2_definition
    from nistbench.sim.run import simulate_run

    def run(name, grasp):
        config = dataclasses.replace(quick(v2_definition()).sim, grasp=grasp, max_duration_s=6.0)
        simulate_run(tmp_path / name, run_id="usb-000", task="usb", seed=6000, config=config, overwrite=True)
        return (tmp_path / name).read_bytes()

    assert run("a.mcap", GraspConfig()) == run("b.mcap", GraspConfig())
    assert run("b.mcap", GraspConfig()) != run("c.mcap", None)
