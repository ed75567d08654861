"""nist-sim-v2's sensor models (nistbench.sim.sensors) against independent references: scipy's filter for the
F/T low-pass and latency, sample statistics for the noise processes, the first-order pose error in closed form;
a v2 run is deterministic and v1's bytes are unchanged."""

import dataclasses
import hashlib
import math

import numpy as np
import pytest
from scipy.signal import lfilter

from nistbench.errors import SimError
from nistbench.sim.config import SceneConfig, SimConfig, draw_scene
from nistbench.sim.sensors import (
    Camera,
    CameraConfig,
    ForceTorqueConfig,
    ForceTorqueSensor,
    PoseConfig,
    PoseSensor,
    SensorsConfig,
    motion_blur,
)

DT = 1 / 500

ZERO = (0.0, 0.0, 0.0)
QUIET_FT = {"white_noise_n": ZERO, "white_noise_nm": ZERO, "coloured_noise_n": ZERO, "coloured_noise_nm": ZERO,
            "drift_n_per_sqrt_s": ZERO, "drift_nm_per_sqrt_s": ZERO, "offset_n": 0.0, "offset_nm": 0.0,
            "resolution_n": ZERO, "resolution_nm": ZERO}


def _measure_all(sensor, wrench):
    return np.array([np.concatenate(sensor.measure(w[:3], w[3:])) for w in wrench])


def test_ft_low_pass_latency_and_saturation_match_scipy():
    config = ForceTorqueConfig(**QUIET_FT, cutoff_hz=35.0, latency_s=0.004)
    rng = np.random.default_rng(0)
    n = 400
    wrench = np.cumsum(rng.normal(0, 2.0, (n, 6)), axis=0)
    wrench[150:160, 2] = 1000.0  # beyond the 290 N range of Fz
    measured = _measure_all(ForceTorqueSensor(config, DT, n, np.random.default_rng(1)), wrench)
    limits = np.array([*config.range_n, *config.range_nm])
    clipped = np.clip(wrench, -limits, limits)
    a = 1 - math.exp(-2 * math.pi * config.cutoff_hz * DT)
    # y[k] = (1 - a) y[k-1] + a x[k], started at x[0]
    ref, _ = lfilter([a], [1, -(1 - a)], clipped, axis=0, zi=(1 - a) * clipped[:1])
    lag = round(config.latency_s / DT)
    assert lag == 2
    np.testing.assert_allclose(measured[lag:], ref[:-lag], rtol=0, atol=1e-9)
    np.testing.assert_allclose(measured[:lag], np.repeat(ref[:1], lag, axis=0), atol=1e-9)
    assert measured[:, 2].max() <= config.range_n[2] + 1e-9


def test_ft_noise_statistics_and_resolution():
    n = 200_000
    config = ForceTorqueConfig(white_noise_n=(0.05,) * 3, coloured_noise_n=(0.04,) * 3, coloured_tau_s=0.05,
                               noise_scale=(1.0, 1.0), drift_n_per_sqrt_s=ZERO, offset_n=0.0, resolution_n=ZERO)
    sensor = ForceTorqueSensor(config, DT, n, np.random.default_rng(3))
    x = sensor.additive[:, 0]
    rho = math.exp(-DT / 0.05)
    assert np.std(x) == pytest.approx(math.hypot(0.05, 0.04), rel=0.03)
    # lag-1 autocovariance: only the coloured part is correlated
    cov1 = np.mean((x[1:] - x.mean()) * (x[:-1] - x.mean()))
    assert cov1 == pytest.approx(rho * 0.04 ** 2, rel=0.08)

    drift = ForceTorqueConfig(**{**QUIET_FT, "drift_n_per_sqrt_s": (0.02, 0.02, 0.02)})
    walks = np.stack([ForceTorqueSensor(drift, DT, 5_000, np.random.default_rng(s)).additive[-1, :3]
                      for s in range(300)])
    # a random walk's variance after T seconds is sigma^2 T
    assert np.var(walks) == pytest.approx(0.02 ** 2 * 5_000 * DT, rel=0.15)

    coarse = ForceTorqueConfig()  # the Mini45's steps: 1/16 N, 1/752 N m (Tx, Ty), 1/1504 N m (Tz)
    out = _measure_all(ForceTorqueSensor(coarse, DT, 50, np.random.default_rng(4)), np.full((50, 6), 1.234))
    steps = np.array([16, 16, 16, 752, 752, 1504])
    np.testing.assert_allclose(out * steps, np.round(out * steps), atol=1e-6)


def test_pose_error_is_first_order_in_the_distance_moved():
    config = PoseConfig(noise_m=0.0, resolution_m=0.0, velocity_cutoff_hz=1000.0)
    n = 300
    sensor = PoseSensor(config, DT, n, np.random.default_rng(5))
    p0 = np.array([0.01, -0.02, 0.05])
    velocity = np.array([0.004, -0.002, -0.003])
    q = np.array([0.0, 0.0, 0.0, 1.0])
    out = [sensor.measure(p0 + velocity * k * DT, q, np.zeros(3)) for k in range(n)]
    positions = np.array([o[0] for o in out])
    true = p0 + velocity * np.arange(n)[:, None] * DT
    expected = true + sensor.offset + (true - p0) @ sensor.gradient.T
    np.testing.assert_allclose(positions, expected, atol=1e-12)
    # the differentiated velocity of the measured positions: (I + G) v, reached through the low-pass
    np.testing.assert_allclose(out[-1][2], velocity + sensor.gradient @ velocity, rtol=1e-6)
    # the orientation error: a rotation by the configured angle
    angle = 2 * math.acos(min(1.0, abs(out[0][1][3])))
    assert angle == pytest.approx(config.orientation_error_rad, rel=1e-9)


def test_pose_quantization():
    config = PoseConfig(noise_m=0.0, resolution_m=1e-5)
    sensor = PoseSensor(config, DT, 10, np.random.default_rng(6))
    p = sensor.measure(np.array([0.0123456, 0.0, 0.0]), np.array([0, 0, 0, 1.0]), np.zeros(3))[0]
    np.testing.assert_allclose(p / 1e-5, np.round(p / 1e-5), atol=1e-6)


def test_motion_blur_spreads_along_the_motion_and_keeps_the_mean():
    image = np.zeros((41, 41, 3), np.float32)
    image[20, 20] = 255.0
    blurred = motion_blur(image, np.array([1.0, 0.0]), 9.0)
    assert blurred.sum() == pytest.approx(image.sum(), rel=1e-5)
    lit_rows, lit_cols = np.nonzero(blurred[..., 0] > 0)
    assert set(lit_rows) == {20}  # horizontal motion: one row
    assert lit_cols.max() - lit_cols.min() + 1 == 9

    camera = Camera(CameraConfig(read_noise=(0.0, 0.0), shot_noise=0.0, exposure_gain=(1.0, 1.0),
                                 white_balance=(1.0, 1.0), exposure_time_s=(0.01, 0.01)), 100.0,
                    np.random.default_rng(7))
    assert camera.blur_px(np.array([0.003, 0.004])) == pytest.approx(0.005 * 0.01 * 100 / 0.1)
    flat = np.full((16, 16, 3), 100, np.uint8)
    np.testing.assert_array_equal(camera.expose(flat, np.zeros(2)), flat)  # no noise, no gain: unchanged

    # shot and read noise at the sensor's pixel, averaged over the rendering's binning (sensor_px / size per side)
    noisy = Camera(CameraConfig(read_noise=(2.0, 2.0), shot_noise=0.5, sensor_px=256, exposure_gain=(1.0, 1.0),
                                white_balance=(1.0, 1.0)), 100.0, np.random.default_rng(8))
    out = noisy.expose(np.full((128, 128, 3), 100, np.uint8), np.zeros(2)).astype(float)
    expected = math.sqrt(2.0 ** 2 + 0.5 * 100) / 2  # binning 256 / 128 = 2
    assert out.mean() == pytest.approx(100, abs=0.05)
    assert out.std() == pytest.approx(math.sqrt(expected ** 2 + 1 / 12), rel=0.05)  # + rounding to integers


def test_definitions_out_of_physical_range_are_refused_by_name():
    base = SimConfig(sensors=SensorsConfig()).to_dict()
    cases = {"force_torque": {"white_noise_n": [-0.1, 0.2, 0.2]}, "pose": {"accuracy_m": 0.5},
             "camera": {"white_balance": [1.2, 0.8]}}
    messages = {"force_torque": "sim.sensors.force_torque.white_noise_n must be within [0, 10]",
                "pose": "sim.sensors.pose.accuracy_m must be within [0, 0.01]",
                "camera": "sim.sensors.camera.white_balance must be a range [low, high] with low <= high"}
    for part, bad in cases.items():
        with pytest.raises(SimError, match=messages[part].replace("[", r"\[").replace("]", r"\]")):
            SimConfig.from_dict({**base, "sensors": {part: bad}})
    with pytest.raises(SimError, match=r"sim.sensors.force_torque.range_n must be a list of 3 numbers \(x, y, z\)"):
        SimConfig.from_dict({**base, "sensors": {"force_torque": {"range_n": [100, 200]}}})
    with pytest.raises(SimError, match="unknown setting.*sim.sensors.pose.tilt"):
        SimConfig.from_dict({**base, "sensors": {"pose": {"tilt": 1}}})
    assert "sensors" not in SimConfig().to_dict()  # v1's dictionary, as every v1 run's metadata holds it


def _quick_run(tmp_path, name, sensors, scene=None, task="usb", seed=6000, duration=6.0):
    from nistbench.sim.dataset import DatasetDefinition, quick
    from nistbench.sim.run import simulate_run

    config = dataclasses.replace(quick(DatasetDefinition()).sim, sensors=sensors, scene=scene,
                                 max_duration_s=duration)
    path = tmp_path / f"{name}.mcap"
    result = simulate_run(path, run_id=f"{task}-000", task=task, seed=seed, config=config)
    return path.read_bytes() if duration == 6.0 else (path, result)


def test_a_v2_run_is_deterministic_and_v1_bytes_are_unchanged(tmp_path):
    v2 = SensorsConfig()
    assert _quick_run(tmp_path, "a", v2, SceneConfig()) == _quick_run(tmp_path, "b", v2, SceneConfig())
    assert _quick_run(tmp_path, "c", v2) != _quick_run(tmp_path, "d", v2, SceneConfig())
    v1 = _quick_run(tmp_path, "v1", None)
    # the bytes of this nist-sim-v1 run as recording format v1.1 writes them (a v1 dataset stays reproducible)
    assert hashlib.sha256(v1).hexdigest()[:16] == V1_DIGEST


# nistbench 0.1.0, recording format v1.1, mujoco 4.0.1 (constraints.txt): a pin changes it. Format v1 wrote
# 957aab5f33ae7505: v1.1 adds the TF tree and the rosbag2 record, and the frames table is the same
# (recordings_schema/README.md, Versioning).
V1_DIGEST = "cc9d4112ebcfea9f"


def test_the_v2_definition_file_is_the_code_default():
    from pathlib import Path

    from nistbench.sim.dataset import DatasetDefinition, v2_definition

    path = Path(__file__).resolve().parents[2] / "benchmarks/datasets/nist-sim-v2.yaml"
    assert DatasetDefinition.load(path) == v2_definition()  # scripts/write-dataset-definition.py writes it


def _angle(wxyz_a, axis):
    """The angle (rad) between the z axis rotated by a wxyz quaternion and ``axis``."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = wxyz_a
    return math.acos(min(1.0, float(Rotation.from_quat([x, y, z, w]).apply([0, 0, 1]) @ np.asarray(axis))))


def test_scene_poses_stay_within_their_ranges():
    from scipy.spatial.transform import Rotation

    config = SceneConfig()
    rng = np.random.default_rng(9)
    poses = [draw_scene(config, rng) for _ in range(500)]
    tilts = [_angle(p.mount_quat, (0, 0, 1)) for p in poses]
    assert max(tilts) <= config.board_tilt_rad + 1e-12 and max(tilts) > 0.8 * config.board_tilt_rad
    yaws = [Rotation.from_quat([*p.mount_quat[1:], p.mount_quat[0]]).as_euler("ZYX")[0] for p in poses]
    assert max(map(abs, yaws)) <= config.hole_yaw_rad + config.board_tilt_rad  # yaw, then a small tilt
    assert max(abs(p.grasp_offset).max() for p in poses) <= config.grasp_offset_m
    assert max(_angle(p.grasp_quat, (0, 0, 1)) for p in poses) <= math.sqrt(2) * config.grasp_tilt_rad + 1e-12
    with pytest.raises(SimError, match=r"sim.scene.board_tilt_rad must be within \[0, 0.0872665\]"):
        SceneConfig(board_tilt_rad=0.2)
    with pytest.raises(SimError, match="unknown setting.*sim.scene.roll"):
        SimConfig.from_dict({**SimConfig(scene=SceneConfig()).to_dict(), "scene": {"roll": 0.1}})


def test_truth_in_a_tilted_yawed_scene_follows_the_domain(tmp_path):
    """A run on a tilted board with a yawed hole and an offset grasp: its truth (measured in the hole's frame)
    never jumps where the domain forbids, and the part reaches the surface and the hole."""
    from nistbench.domain import load_domain
    from nistbench.recording import read_run

    scene = SceneConfig(board_tilt_rad=math.radians(2.0), hole_yaw_rad=math.radians(10.0))
    path, result = _quick_run(tmp_path, "tilted", SensorsConfig(), scene, task="round-12mm", seed=11, duration=25.0)
    assert result.truth_jumps == 0
    states = read_run(path).truth["state"].tolist()
    domain = load_domain()
    for a, b in zip(states, states[1:]):
        assert a == b or b in domain.state(a).next, (a, b)
    assert "ONSURFACE" in states and {"ALIGNED", "INSERTED", "FULLYINSERTED"} & set(states)


def test_geometry_is_measured_in_the_hole_frame():
    """With the mount yawed by 30 degrees and tilted by 4, a tip placed at (3 mm, 0) in the hole's frame, 1 mm
    below its surface, is measured there (a world-frame measure would give (2.6, 1.5) mm and another depth)."""
    from nistbench.sim.plant import Plant
    from nistbench.tasks import task

    spec = task("rect-12x8mm")
    plant = Plant(spec, image_px=32)
    pose = draw_scene(SceneConfig(board_tilt_rad=math.radians(4), hole_yaw_rad=math.radians(30), grasp_offset_m=0.0,
                                  grasp_tilt_rad=0.0), np.random.default_rng(12))
    plant.reset(hole=np.array([0.001, -0.002, 0.0]), friction=0.4, start=np.array([0.0, 0.0, 0.03]), scene=pose)
    mj, m, d = plant.mujoco, plant.model, plant.data
    frame = d.xmat[plant.mount].reshape(3, 3)
    wanted = d.xpos[plant.mount] + frame @ np.array([0.003, 0.0, -0.001])
    d.qpos[0:3] += wanted - d.site_xpos[plant.held_tip]
    mj.mj_forward(m, d)
    g = plant.geometry()
    np.testing.assert_allclose(g.lateral, [0.003, 0.0], atol=1e-9)
    assert g.depth == pytest.approx(0.001, abs=1e-9)
    assert g.tilt == pytest.approx(_angle(pose.mount_quat, (0, 0, 1)), abs=1e-9)  # the vertical part vs the hole axis
    plant.close()
