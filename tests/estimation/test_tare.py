"""The closed loop's reset keeps the force tare of the run's start: a reset during contact (a false FALLEN while
pressing) does not re-tare on a frame that carries the press force (issue 18). ``reset`` (a new run) still
forgets it."""

import numpy as np
import pytest

from nistbench.estimation.features import NAMES, MFFeatures

BIAS = np.array([0.2, -0.1, 1.0])  # the sensor's offset: what the tare removes
PRESS = 5.0  # N on the tool, pushing up (the tared axial force of a press)


def _frame(fz_extra: float, z: float) -> dict:
    f = BIAS + np.array([0.0, 0.0, fz_extra])
    return {"fx_n_mean": f[0], "fy_n_mean": f[1], "fz_n_mean": f[2], "torque_norm_nm_mean": 0.0,
            "vz_mps_mean": 0.0, "lateral_speed_mps_mean": 0.0, "x_m": 0.0, "y_m": 0.0, "z_m": z,
            "action": "Search", "task": "round-12mm", "frame": 0}


def _steps(tracker, frames):
    return [tracker.step(f) for f in frames]


@pytest.mark.parametrize("how", ["restart", "reset"])
def test_features_after_a_reset_during_contact(how):
    mf = MFFeatures(contact_force_n=1.5)
    _steps(mf, [_frame(0.0, 0.03 - 0.001 * k) for k in range(5)])  # free space: the tare is the bias
    out = _steps(mf, [_frame(PRESS, 0.02)] * 3)
    fz, in_contact = NAMES.index("fz"), NAMES.index("in_contact")
    assert out[-1][fz] == pytest.approx(PRESS) and out[-1][in_contact] == 1.0
    getattr(mf, how)()  # the state machine's reset, while still pressing
    after = mf.step(_frame(PRESS, 0.02))
    if how == "restart":
        assert after[fz] == pytest.approx(PRESS)  # the press is still seen as force
        assert after[in_contact] == 1.0  # the new attempt finds its contact again, at once
        assert after[NAMES.index("drop_since_contact")] == 0.0  # measured from the new contact
    else:  # a new run: tared on this frame, the press reads as zero force
        assert after[fz] == pytest.approx(0.0) and after[in_contact] == 0.0


def test_manual_tracker_keeps_its_tare_on_restart():
    from nistbench.estimation.registry import create

    manual = create("Manual").fit()  # nothing to learn: the policy's thresholds
    tracker = manual.online()
    free = [_frame(0.0, 0.03 - 0.001 * k) for k in range(5)]
    for f in free:
        tracker.step(f)
    tracker.step(_frame(PRESS, 0.02))
    tracker.restart()
    restarted = manual.states_[int(np.argmax(tracker.step(_frame(PRESS, 0.02))))]
    tracker.reset()
    reset = manual.states_[int(np.argmax(tracker.step(_frame(PRESS, 0.02))))]
    assert restarted in ("ONSURFACE", "SEARCHING")  # the press is contact
    assert reset == "FREE"  # re-tared on the pressing frame: no force, no contact

