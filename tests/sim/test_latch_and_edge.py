"""nist-sim-v2's RJ45 latch detent (LatchConfig; Plant.latch_force) against its closed form, read by the wrist
sensor, and the truth's rules at the mount's edge and for a hop off the surface (TruthConfig.edge, lift_gap_m),
each beside v1's rule on the same geometry."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from nistbench.errors import SimError
from nistbench.sim.config import LatchConfig, LatchDraw, SimConfig, draw_latch, draw_setup
from nistbench.sim.plant import Plant
from nistbench.sim.policy import Command
from nistbench.sim.scene import Gains
from nistbench.sim.truth import Geometry, TruthConfig, TruthTracker
from nistbench.tasks import task

HOLD = Gains(k_xy=3000.0, k_z=3000.0)


def test_the_detent_is_a_bump_of_height_f_over_the_last_l():
    latch = LatchDraw(force_n=4.0, length_m=0.0015)
    depth = 0.013
    x = np.linspace(depth - 0.003, depth + 0.001, 40001)
    f = np.array([latch.force(v, depth) for v in x])
    assert f[x < depth - latch.length_m].max() == 0 and f[x > depth].max() == 0
    assert f.max() == pytest.approx(4.0, abs=1e-6) and f.min() == pytest.approx(-4.0, abs=1e-6)
    assert x[f.argmax()] == pytest.approx(depth - 0.75 * latch.length_m, abs=2e-7)  # resists first, then snaps
    work = np.trapezoid(f, x)  # a detent stores and gives back the same energy: no net work over the band
    assert abs(work) < 1e-9
    half = x < depth - latch.length_m / 2
    assert np.trapezoid(f[half], x[half]) == pytest.approx(4.0 * latch.length_m / math.pi, rel=1e-3)


def test_the_draw_and_the_config():
    config = LatchConfig()
    draws = [draw_latch(config, "rj45", np.random.default_rng(s)) for s in range(200)]
    assert all(2.0 <= d.force_n <= 5.0 and 0.001 <= d.length_m <= 0.002 for d in draws)
    assert draw_latch(config, "usb", np.random.default_rng(0)) is None
    sim = dataclasses.replace(SimConfig(), latch=config)
    assert SimConfig.from_dict(sim.to_dict()) == sim and "latch" not in SimConfig().to_dict()
    rj45 = draw_setup(sim, np.random.default_rng(0), latch_rng=np.random.default_rng(1), task="rj45")
    assert rj45.latch is not None and "latch" in rj45.describe()
    assert draw_setup(sim, np.random.default_rng(0), latch_rng=np.random.default_rng(1), task="usb").latch is None
    with pytest.raises(SimError, match=r"sim\.latch\.force_n must be a range .* within \[0, 50\]"):
        LatchConfig(force_n=(2.0, 80.0))
    with pytest.raises(SimError, match=r"sim\.latch\.tasks"):
        LatchConfig(tasks=("hdmi",))
    with pytest.raises(SimError, match=r"unknown setting\(s\) sim\.latch\.spring"):
        SimConfig.from_dict({"latch": {"spring": 1}})


@pytest.fixture(scope="module")
def rj45():
    p = Plant(task("rj45"), image_px=32)
    yield p
    p.close()


def _hold_in_hole(p: Plant, depth: float, seconds: float = 0.6) -> float:
    """Hold the part centred in the hole with its tip at ``depth``; the latch force at the end."""
    target = np.array([0.0, 0.0, -depth])
    force = 0.0
    for _ in range(int(seconds * 500)):
        p.advance(Command(target, np.zeros(3), np.zeros(3), HOLD), 2)
        force = p.latch_force()
    return force


@pytest.mark.parametrize("quarter", [0.25, 0.75])
def test_the_sensor_reads_the_detent_before_its_peak(rj45, quarter):
    """Held with the target at a quarter and three quarters of the band, coming from above, the wrist reads the
    latch's force along the hole's axis on top of the part's weight (without the latch, the weight alone), and
    the part stops before the peak: the hold's push there, k (target - peak) <= 2.4 N, is below the 4 N detent."""
    latch = LatchDraw(force_n=4.0, length_m=0.0016)
    depth = rj45.spec.depth - latch.length_m * (1 - quarter)
    rj45.reset(hole=np.zeros(3), friction=0.4, start=np.array([0.0, 0.0, 0.01]))
    _hold_in_hole(rj45, depth)
    weight = rj45.sense().force[2]
    assert rj45.latch_force() == 0.0
    rj45.reset(hole=np.zeros(3), friction=0.4, start=np.array([0.0, 0.0, 0.01]), latch=latch)
    applied = _hold_in_hole(rj45, depth)
    assert applied > 0.5  # resisting, the part about F / k shallower than the target, before the peak
    assert rj45.contact_force() < 1e-6  # centred in the clearance: no wall carries it
    assert rj45.sense().force[2] - weight == pytest.approx(applied, rel=0.02)


def test_past_its_peak_the_detent_pulls_the_part_in(rj45):
    """Started at three quarters of the band and held there stiffly, the part is pulled deeper (the snap): the
    latch's force is negative (into the hole) and the wrist reads it."""
    latch = LatchDraw(force_n=4.0, length_m=0.0016)
    depth = rj45.spec.depth - latch.length_m / 4
    stiff = Gains(k_xy=3000.0, k_z=20000.0)
    start = np.array([0.0, 0.0, -depth])

    def hold() -> float:
        force = 0.0
        for _ in range(300):
            rj45.advance(Command(start, np.zeros(3), np.zeros(3), stiff), 2)
            force = rj45.latch_force()
        return force

    rj45.reset(hole=np.zeros(3), friction=0.4, start=start)
    hold()
    weight = rj45.sense().force[2]
    rj45.reset(hole=np.zeros(3), friction=0.4, start=start, latch=latch)
    applied = hold()
    assert applied < -1.0 and rj45.contact_force() < 1e-6
    assert rj45.sense().force[2] - weight == pytest.approx(applied, rel=0.02)
    assert rj45.geometry().depth > depth  # pulled in beyond the target


def test_no_detent_beside_the_mount_at_the_bands_depth(rj45):
    """The detent acts only in the hole's opening: a part beside the mount, at the band's depth below the mount's
    top, feels none."""
    latch = LatchDraw(force_n=4.0, length_m=0.0016)
    depth = rj45.spec.depth - latch.length_m / 2
    rj45.reset(hole=np.array([0.03, 0.0, 0.0]), friction=0.4, start=np.array([0.0, 0.0, 0.01]), latch=latch)
    for _ in range(300):
        rj45.advance(Command(np.array([0.0, 0.0, -depth]), np.zeros(3), np.zeros(3), HOLD), 2)
        assert rj45.latch_force() == 0.0
    g = rj45.geometry()
    assert not g.in_opening and abs(g.depth - depth) < 5e-4  # at the band's depth, outside the opening
    assert not rj45.data.xfrc_applied.any()


def test_a_released_part_takes_the_force_with_it(rj45):
    latch = LatchDraw(force_n=4.0, length_m=0.0016)
    rj45.reset(hole=np.zeros(3), friction=0.4, start=np.array([0.0, 0.0, 0.01]), latch=latch)
    _hold_in_hole(rj45, rj45.spec.depth - latch.length_m * 0.75)
    assert rj45.data.xfrc_applied[rj45.held].any()
    rj45.release()
    assert not rj45.data.xfrc_applied[rj45.held].any()  # nothing left on the emptied held body
    assert rj45.latch_force() != 0.0 and rj45.data.xfrc_applied[rj45.loose].any()  # the dropped part feels it


def test_a_v2_run_that_reaches_the_band_is_moved_by_the_latch():
    """rj45-007 of nist-sim-v2 (seed 305007) sticks 12.1 mm deep, in the latch's band: without the latch the
    same seed runs otherwise."""
    from nistbench.sim.dataset import v2_definition
    from nistbench.sim.run import setup_for, simulate_run

    config = v2_definition().sim
    setup = setup_for(305007, config, "rj45")
    assert setup.latch is not None
    runs = [simulate_run(None, run_id="rj45-007", task="rj45", seed=305007, config=config, render=False, setup=s)
            for s in (setup, dataclasses.replace(setup, latch=None))]
    assert runs[0].states != runs[1].states or runs[0].duration_s != runs[1].duration_s


def _geometry(depth: float, force: float = 0.0, on_mount: bool = True, in_opening: bool = False) -> Geometry:
    return Geometry(depth=depth, lateral=np.array([0.01, 0.0]), tip_vz=0.0, contact_force=force,
                    in_opening=in_opening, on_mount=on_mount, gripped=True, tilt=0.0)


V2 = TruthConfig(edge=True, lift_gap_m=0.001)


def _state(config: TruthConfig, g: Geometry, previous: str = "SEARCHING", domain=None) -> str:
    from nistbench.domain import load_domain

    tracker = TruthTracker(task("dsub"), domain or load_domain(), config)
    tracker.state, tracker.searched = previous, True
    return tracker.update(g, "Insert")[0]


@pytest.mark.parametrize("geometry, v1, v2", [
    (_geometry(1.7e-5, force=11.6, on_mount=False), "FREE", "SEARCHING"),  # pressing on the mount's edge
    (_geometry(4.3e-4, on_mount=False), "FREE", "FALLEN"),  # going over the edge, not 0.5 mm down yet
    (_geometry(-3.9e-4), "FREE", "SEARCHING"),  # a 0.4 mm hop off the surface
    (_geometry(-1.2e-3), "FREE", "FREE"),  # lifted clear
    (_geometry(-1.0e-4), "SEARCHING", "SEARCHING"),
    (_geometry(6e-4, on_mount=False), "FALLEN", "FALLEN"),
    (_geometry(-1e-3, on_mount=False), "FREE", "FREE"),  # beside the mount, above its top
])
def test_the_edge_and_hop_rules_beside_v1s(geometry, v1, v2):
    assert _state(TruthConfig(), geometry) == v1
    assert _state(V2, geometry) == v2


def test_a_part_popping_out_of_the_chamfer_is_back_on_the_surface():
    """ALIGNED -> FREE is not a transition the domain allows: a part that bounces 0.2 mm out of the chamfer is on
    the surface again (v2), where v1 calls it FREE (and counts a jump)."""
    g = _geometry(-2.2e-4, in_opening=True)
    assert _state(TruthConfig(), g, previous="ALIGNED") == "FREE"
    assert _state(V2, g, previous="ALIGNED") == "SEARCHING"


def test_a_fallen_part_touching_the_mounts_side_stays_fallen():
    g = _geometry(4.1e-4, force=1.7, on_mount=False)  # past the edge, grazing the mount's side
    assert _state(V2, g, previous="SEARCHING") == "SEARCHING"
    assert _state(V2, g, previous="FALLEN") == "FALLEN"  # FALLEN -> SEARCHING: not a transition of the domain


def test_a_hop_counts_only_once_on_the_surface():
    assert _state(V2, _geometry(-3.9e-4), previous="FREE") == "FREE"  # approaching: not yet on the surface
    assert _state(V2, _geometry(-1.0e-4), previous="FREE") == "ONSURFACE"


def test_v1s_truth_dictionary_is_unchanged():
    assert set(TruthConfig().to_dict()) == {"fall_depth_m", "aligned_depth_m", "inserted_extra_m", "full_margin_m",
                                            "contact_force_n", "surface_gap_m", "dropping_speed_mps"}
    assert V2.to_dict()["edge"] is True and V2.to_dict()["lift_gap_m"] == 0.001
    sim = dataclasses.replace(SimConfig(), truth=V2)
    assert SimConfig.from_dict(sim.to_dict()) == sim


def test_truth_settings_out_of_range_are_refused_by_name():
    with pytest.raises(SimError, match=r"sim\.truth\.lift_gap_m must be a number within \[0, 0\.01\]"):
        TruthConfig(lift_gap_m=-0.5)
    with pytest.raises(SimError, match=r"sim\.truth\.edge must be true or false"):
        TruthConfig(edge="yes")
    with pytest.raises(SimError, match=r"unknown setting\(s\) sim\.truth\.hop_gap_m"):
        SimConfig.from_dict({"truth": {"hop_gap_m": 0.001}})
