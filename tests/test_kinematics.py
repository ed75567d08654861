"""Velocities from poses: backward differences against a motion whose velocity is known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from nistbench.kinematics import backward_twist


def _quat_about(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.column_stack([np.outer(np.sin(angle / 2), axis), np.cos(angle / 2)])


def test_a_constant_velocity_motion_differentiates_to_its_velocity():
    """p(t) = p0 + v t and R(t) = exp(t w [a]) (a fixed axis in the parent frame): a backward difference of
    either is exact, whatever the step."""
    t_ns = np.cumsum(np.r_[0, np.random.default_rng(0).integers(5_000_000, 15_000_000, 49)])
    t = t_ns / 1e9
    v, w, axis = np.array([0.01, -0.02, 0.005]), 0.7, np.array([1.0, 1.0, 0.0])
    pose = np.column_stack([0.1 + np.outer(t, v), _quat_about(axis, w * t)])
    kept, twist = backward_twist(t_ns, pose)
    assert kept.tolist() == list(range(1, 50)) and twist.shape == (49, 6)
    assert np.allclose(twist[:, :3], v, atol=1e-12)
    assert np.allclose(twist[:, 3:], w * axis / np.linalg.norm(axis), atol=1e-9)


def test_a_repeated_time_is_skipped_and_too_few_poses_give_none():
    pose = np.tile([0.0, 0, 0, 0, 0, 0, 1], (4, 1))
    pose[:, 0] = [0.0, 0.0, 0.01, 0.03]
    kept, twist = backward_twist(np.array([0, 0, 10**7, 2 * 10**7]), pose)
    assert kept.tolist() == [2, 3] and np.allclose(twist[:, 0], [1.0, 2.0])
    kept, twist = backward_twist(np.array([5]), pose[:1])
    assert kept.size == 0 and twist.shape == (0, 6)
    with pytest.raises(ValueError, match=r"\(N, 7\) poses"):
        backward_twist(np.arange(3), pose)


def test_the_frames_table_of_a_run_without_twist_uses_the_poses(tmp_path, domain):
    """A run that records no twist: its frames' twist is the poses' backward differences, sample by sample."""
    from nistbench.dataset import Dataset, frames
    from nistbench.recording import Recorder, RunInfo

    t0 = 1_767_225_600_000_000_000
    (tmp_path / "runs").mkdir()
    x = np.cumsum(np.random.default_rng(1).normal(0, 1e-4, 200))
    with Recorder(tmp_path / "runs" / "a.mcap", run=RunInfo(run_id="a", task="usb", source="robot",
                                                            start_time_ns=t0), domain=domain, clock="stamp") as rec:
        for k in range(200):
            rec.pose(t0 + k * 10**7, (x[k], 0.0, 0.02), (0, 0, 0, 1))
            rec.wrench(t0 + k * 10**7, (0, 0, 1.0), (0, 0, 0))
            if k % 10 == 9:
                rec.image(t0 + k * 10**7, np.zeros((16, 16, 3), np.uint8))
        rec.set_outcome("success")
    table = frames(Dataset.open(tmp_path))
    speed = np.diff(x) / 0.01  # the twist of pose k (k >= 1), in time order
    for j, row in enumerate(table.itertuples()):
        k = 10 * j + 9  # the frame's last pose
        assert row.vx_mps == pytest.approx(speed[k - 1], abs=1e-12)
        first = max(1, k - 9)
        assert row.vx_mps_mean == pytest.approx(speed[first - 1:k].mean(), abs=1e-12)
