"""nist-sim-v2's appearance (nistbench.sim.appearance) against published colorimetry (CIE Illuminant A is a
black body at 2856 K; D65's white point maps to equal linear sRGB), and in real renders: the light's colour
reaches the image, each task gets its material, and a v1 reset after a v2 one renders v1's pixels again."""

import dataclasses
import math

import numpy as np
import pytest

from nistbench.errors import SimError
from nistbench.sim.appearance import (
    PART_MATERIALS,
    XYZ_TO_SRGB,
    AppearanceConfig,
    draw_appearance,
    light_colour,
    planckian_xy,
)
from nistbench.sim.config import SimConfig
from nistbench.sim.plant import Plant
from nistbench.tasks import TASKS, task

# CIE 15:2004: Illuminant A (2856 K); Planckian locus points of the CIE 1931 observer
LOCUS = {2856: (0.44757, 0.40745), 4000: (0.3805, 0.3768), 5000: (0.3451, 0.3516), 6500: (0.3135, 0.3236)}


def test_the_planckian_locus_matches_published_points():
    for t, (x, y) in LOCUS.items():
        got = planckian_xy(t)
        assert got == pytest.approx((x, y), abs=1.5e-3), t
    with pytest.raises(SimError, match=r"colour temperature must be within \[1667, 25000\] K"):
        planckian_xy(1000)


def test_the_srgb_matrix_maps_d65_to_grey_and_warm_light_is_red():
    x, y = 0.3127, 0.3290  # D65
    rgb = XYZ_TO_SRGB @ np.array([x / y, 1.0, (1 - x - y) / y])
    np.testing.assert_allclose(rgb, 1.0, atol=2e-3)
    np.testing.assert_allclose(light_colour(4750, 4750), 1.0, atol=1e-12)
    warm, cool = light_colour(3000, 4750), light_colour(6500, 4750)
    assert warm[0] == 1.0 and warm[0] > warm[1] > warm[2]
    assert cool[2] == 1.0 and cool[2] > cool[1] > cool[0]


def test_draws_stay_in_their_ranges():
    config = AppearanceConfig()
    for s in range(300):
        d = draw_appearance(config, np.random.default_rng(s))
        assert np.linalg.norm(d.light_dir) == pytest.approx(1.0)
        elevation = math.degrees(math.asin(-d.light_dir[2]))
        assert 45.0 - 1e-9 <= elevation <= 90.0 + 1e-9
        assert 3000 <= d.colour_temperature_k <= 6500
        assert 0.5 - 1e-12 <= d.light_diffuse.max() <= 1.0 + 1e-12
        assert np.abs(d.camera_offset).max() <= config.camera_offset_m
        assert np.abs(d.camera_rotvec).max() <= config.camera_tilt_rad


def _render(plant, draw, spec):
    plant.reset(hole=np.zeros(3), friction=0.4, start=np.array([0.0, 0.0, 0.004]), appearance=draw)
    return plant.render().astype(float)


def test_the_light_colour_reaches_the_image_and_v1_looks_come_back():
    spec = task("round-12mm")
    plant = Plant(spec, image_px=48)
    fresh = Plant(spec, image_px=48)
    v1 = _render(fresh, None, spec)
    base = draw_appearance(AppearanceConfig(), np.random.default_rng(0))
    warm = dataclasses.replace(base, light_diffuse=light_colour(3000, 4750), light_dir=np.array([0.0, 0.0, -1.0]))
    cool = dataclasses.replace(warm, light_diffuse=light_colour(6500, 4750))
    r_warm, r_cool = _render(plant, warm, spec), _render(plant, cool, spec)
    ratio = lambda img: img[..., 0].mean() / img[..., 2].mean()  # noqa: E731
    assert ratio(r_warm) > 1.2 * ratio(r_cool)
    assert np.array_equal(_render(plant, None, spec), v1)  # the same plant, back to v1's looks, pixel for pixel
    plant.close()
    fresh.close()


def test_each_task_gets_its_material_and_the_camera_moves():
    assert set(PART_MATERIALS) == set(TASKS)
    draw = draw_appearance(AppearanceConfig(camera_offset_m=0.002), np.random.default_rng(3))
    for name in ("waterproof", "usb"):
        plant = Plant(task(name), image_px=32)
        default_pos = plant.model.cam_pos[plant.camera].copy()
        plant.reset(hole=np.zeros(3), friction=0.4, start=np.array([0.0, 0.0, 0.03]), appearance=draw)
        part = plant.mujoco.mj_name2id(plant.model, plant.mujoco.mjtObj.mjOBJ_MATERIAL, "part")
        np.testing.assert_allclose(plant.model.mat_rgba[part], PART_MATERIALS[name].rgba, atol=1e-7)
        np.testing.assert_allclose(plant.model.cam_pos[plant.camera], default_pos + draw.camera_offset)
        assert np.linalg.norm(plant.model.cam_quat[plant.camera]) == pytest.approx(1.0)
        plant.close()


def test_bad_appearance_settings_are_refused_naming_the_key():
    with pytest.raises(SimError, match=r"sim.appearance.colour_temperature_k must be within \[1667, 25000\]"):
        AppearanceConfig(colour_temperature_k=(1000.0, 6500.0))
    with pytest.raises(SimError, match=r"sim.appearance.light_intensity must be a range \[low, high\]"):
        AppearanceConfig(light_intensity=(1.0, 0.5))
    with pytest.raises(SimError, match="unknown setting.*sim.appearance.fog"):
        SimConfig.from_dict({**SimConfig().to_dict(), "appearance": {"fog": 1}})
    assert "appearance" not in SimConfig().to_dict()
