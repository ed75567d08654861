"""The end-effector's velocity from its poses, for runs that record no twist (format v1.1's twist is optional).

Backward differences, so no value looks ahead of its sample time: between poses k-1 and k (times t, positions p,
orientations R),

    v_k = (p_k - p_{k-1}) / (t_k - t_{k-1}),        w_k = log(R_k R_{k-1}^T) / (t_k - t_{k-1}),

linear velocity in the pose's frame and angular velocity (the rotation vector of the step, in the same frame); the
first pose has none, and a pose at the time of the previous one is skipped.
"""

from __future__ import annotations

import numpy as np


def backward_twist(t_ns: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(kept, twist): ``kept`` (M,) the indices into ``t_ns`` (N,) of the poses that get a twist (from the second
    on, a repeated time skipped), ``twist`` (M, 6) m/s and rad/s; ``pose`` is (N, 7): x y z, quaternion x y z w."""
    from scipy.spatial.transform import Rotation

    t_ns = np.asarray(t_ns, dtype=np.int64)
    pose = np.asarray(pose, dtype=float)
    if t_ns.ndim != 1 or pose.shape != (len(t_ns), 7):
        raise ValueError(f"backward_twist needs (N,) times and (N, 7) poses, got {t_ns.shape} and {pose.shape}")
    keep = np.flatnonzero(np.concatenate([[True], np.diff(t_ns) > 0]))
    if len(keep) < 2:
        return keep[:0], np.empty((0, 6))
    t, values = t_ns[keep], pose[keep]
    dt = np.diff(t).astype(float)[:, None] / 1e9
    linear = np.diff(values[:, :3], axis=0) / dt
    rot = Rotation.from_quat(values[:, 3:7])
    angular = (rot[1:] * rot[:-1].inv()).as_rotvec() / dt
    return keep[1:], np.hstack([linear, angular])
