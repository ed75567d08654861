"""MJCF of one task's scene: the board, the raised mount with its chamfered hole, the floating end-effector with
its wrist force/torque sensor and camera, and the part, held rigidly by the gripper until it lets go.

Frames: the world is the recording's ``board`` frame (origin at the nominal hole centre on the mount's top
surface, z up). The end-effector body's origin is the tool centre point, the nominal tip of the held part; the
wrist (force/torque sensor, flange) sits one part length above it. The held part is a body fixed to the wrist
(the grasp is rigid; the compliance is the arm's impedance); when the gripper lets go, the plant hands its pose and
velocity to an identical free body, ``loose``, parked off-camera until then. (A weld equality is not used: its
rotational stiffness scales with the part's tiny inertia, about 3 Nm/rad here, so friction tilts the part 20
mrad in the grasp.) Convex collisions use libccd (``nativeccd`` off): MuJoCo 4.0.1's native CCD returned
downward normals for a cylinder resting across the round hole's coplanar ring boxes, doubling the contact force
(and the friction) against the sensor's reading; libccd gives the exact sum at the same speed. Contact settings
come from
../shared/NOTES.md: stiff, damped contacts (solref 0.002 1, solimp 0.99 0.999 0.0001), elliptic cones with
impratio 10 and noslip iterations, which keep 0.1 mm clearances stable without multi-CCD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nistbench.tasks import TaskSpec

FLOOR_Z = -0.04  # the board plate below the mount (m); the mount's top is at z = 0 +- the hole's z offset
RING_SEGMENTS = 24  # faces of a round hole's polygon (its inner faces are tangent to the hole's circle)
CAMERA_FOVY_DEG = 45.0
CAMERA_POS = (0.0, -0.045, 0.04)  # in the end-effector frame: behind and above the tip, looking at it
CAMERA_XYAXES = (1, 0, 0, 0, 0.6644, 0.7474)  # optical axis points at the tip


def _f(values) -> str:
    return " ".join(f"{v:.7g}" for v in values)


class _Geoms:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def box(self, centre, half, xaxis=(1, 0, 0), yaxis=(0, 1, 0), material="mount") -> None:
        self.lines.append(f'<geom type="box" pos="{_f(centre)}" size="{_f(half)}" '
                          f'xyaxes="{_f((*xaxis, *yaxis))}" material="{material}"/>')

    def chamfer(self, u: np.ndarray, w: np.ndarray, inner: float, side_half: float, c: float) -> None:
        """A box whose face is the 45-degree chamfer from (inner + c, z=0) down to (inner, z=-c) along the
        outward horizontal direction ``u``; its body lies inside the wall, so nothing sticks out of the top."""
        z = np.array([0.0, 0.0, 1.0])
        slope = (u + z) / math.sqrt(2)
        into_wall = (u - z) / math.sqrt(2)
        face = (inner + c / 2) * u - (c / 2) * z
        t = c
        self.box(face + (t / 2) * into_wall, (c / math.sqrt(2), side_half, t / 2), slope, w)


def _rect_hole(g: _Geoms, spec: TaskSpec) -> None:
    hx, hy = spec.hole[0] / 2, spec.hole[1] / 2
    mx, my = spec.mount[0] / 2, spec.mount[1] / 2
    c, d = spec.chamfer, spec.depth
    for lo, hi, ex in ((-c, 0.0, c), (-d, -c, 0.0)):  # upper layer (opening widened by the chamfer), lower layer
        zc, zh = (lo + hi) / 2, (hi - lo) / 2
        ax, ay = hx + ex, hy + ex
        for s in (1, -1):
            g.box((s * (ax + mx) / 2, 0, zc), ((mx - ax) / 2, my, zh))
            g.box((0, s * (ay + my) / 2, zc), (ax, (my - ay) / 2, zh))
    for u, w, inner, side in (((1, 0, 0), (0, 1, 0), hx, hy + c), ((-1, 0, 0), (0, -1, 0), hx, hy + c),
                              ((0, 1, 0), (-1, 0, 0), hy, hx + c), ((0, -1, 0), (1, 0, 0), hy, hx + c)):
        g.chamfer(np.array(u, float), np.array(w, float), inner, side, c)


def _round_hole(g: _Geoms, spec: TaskSpec) -> None:
    r = spec.hole[0] / 2
    mx, my = spec.mount[0] / 2, spec.mount[1] / 2
    c, d = spec.chamfer, spec.depth
    square = r + c + 1e-4  # the fill boxes leave this square free; the ring covers it
    ring = square * math.sqrt(2) + 1e-4
    tan = math.tan(math.pi / RING_SEGMENTS)
    for k in range(RING_SEGMENTS):
        th = 2 * math.pi * k / RING_SEGMENTS
        u = np.array([math.cos(th), math.sin(th), 0.0])
        w = np.array([-math.sin(th), math.cos(th), 0.0])
        outer = min(ring, mx / max(abs(u[0]), 1e-9), my / max(abs(u[1]), 1e-9))
        for inner, lo, hi in ((r + c, -c, 0.0), (r, -d, -c)):
            centre = (inner + outer) / 2 * u + np.array([0, 0, (lo + hi) / 2])
            g.box(centre, ((outer - inner) / 2, outer * tan, (hi - lo) / 2), u, w)
        g.chamfer(u, w, r, (r + c) * tan * 1.05, c)
    for s in (1, -1):
        g.box((s * (square + mx) / 2, 0, -d / 2), ((mx - square) / 2, my, d / 2))
        g.box((0, s * (square + my) / 2, -d / 2), (square, (my - square) / 2, d / 2))


@dataclass(frozen=True)
class Gains:
    """Cartesian impedance: stiffness (N/m, Nm/rad) and damping ratio; damping is 2 zeta sqrt(K m)."""

    k_xy: float = 1500.0
    k_z: float = 2500.0
    k_rot: float = 30.0
    zeta: float = 1.0


EE_MASS_KG = 0.5
WRIST_MASS_KG = 0.05  # below the force/torque sensor (gripper): the sensor reads its weight with the part's
HIDDEN_GROUP = 5  # geom group the renderer does not draw (the part not in play)
PARKED = (0.25, 0.25, FLOOR_Z + 0.025)  # where the loose part waits, standing on the board, out of the camera's view


GRASP_ARMATURE = 1e-6  # kg m^2 on the grasp hinge: the fingers' share; keeps the mass matrix positive definite
# when the released part's mass is zeroed
GRASP_STOP_RAD = 0.5  # the grasp hinge's stop: a part slipped this far leans on a finger's edge (estimate)


def _held_part(spec: TaskSpec, shape: str, pad_depth_m: float | None) -> str:
    """The held part below the wrist: fixed to it (v1) or, with ``pad_depth_m`` (nist-sim-v2's compliant grasp),
    on one hinge about the fingers' closing axis x at the pads, ``pad_depth_m`` below the part's top
    (``grasp_rx``, with a stop at +-``GRASP_STOP_RAD``). Its spring (the pads' rotational compliance), damping and the spring's rest angle (moved by
    the plant when the grasp slips) are set per run (``Plant``)."""
    half_len = spec.length / 2
    part = f"""<inertial pos="0 0 0" mass="{spec.mass_kg:.7g}" diaginertia="{_f(_part_inertia(spec))}"/>
          <geom name="part" {shape} material="part"/>
          <site name="tip" pos="0 0 {-half_len:.7g}" group="{HIDDEN_GROUP}"/>"""
    joint = "" if pad_depth_m is None else \
        f"""<joint name="grasp_rx" axis="1 0 0" pos="0 0 {half_len - pad_depth_m:.7g}" armature="{GRASP_ARMATURE:.7g}"
                 limited="true" range="-{GRASP_STOP_RAD} {GRASP_STOP_RAD}" solreflimit="0.002 1"
                 solimplimit="0.99 0.999 0.0001"/>
          """
    return f"""<body name="held" pos="0 0 {-half_len:.7g}">
          {joint}{part}
        </body>"""


def build_mjcf(spec: TaskSpec, *, image_px: int = 128, pad_depth_m: float | None = None) -> str:
    """The task's scene; ``pad_depth_m`` gives nist-sim-v2's compliant grasp (:func:`_held_part`)."""
    g = _Geoms()
    (_rect_hole if spec.shape == "rect" else _round_hole)(g, spec)
    mx, my = spec.mount[0] / 2, spec.mount[1] / 2
    riser_top, riser_bottom = -spec.depth, FLOOR_Z - 0.02  # the riser reaches below the board plate
    g.box((0, 0, (riser_top + riser_bottom) / 2), (mx, my, (riser_top - riser_bottom) / 2), material="riser")
    half_len = spec.length / 2
    if spec.shape == "round":
        shape = f'type="cylinder" size="{spec.part[0] / 2:.7g} {half_len:.7g}"'
    else:
        shape = f'type="box" size="{spec.part[0] / 2:.7g} {spec.part[1] / 2:.7g} {half_len:.7g}"'
    mount_geoms = "\n      ".join(g.lines)
    rgba = _f((*spec.color, 1))
    return f"""<mujoco model="nistbench-{spec.name}">
  <compiler angle="radian"/>
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="10" noslip_iterations="3">
    <flag nativeccd="disable"/>
  </option>
  <visual><global offwidth="{max(image_px, 64)}" offheight="{max(image_px, 64)}"/><quality shadowsize="0"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1=".26 .30 .28" rgb2=".22 .26 .24"/>
    <material name="board" texture="grid" texrepeat="40 40" reflectance="0"/>
    <material name="mount" rgba=".62 .64 .68 1" specular=".2"/>
    <material name="riser" rgba=".40 .42 .46 1" specular="0.05"/>
    <material name="part" rgba="{rgba}" specular=".5"/>
  </asset>
  <default>
    <geom solref="0.002 1" solimp="0.99 0.999 0.0001" friction="0.4 0.005 0.0001" condim="4"/>
    <position ctrlrange="-.3 .3" ctrllimited="true"/>
    <motor ctrlrange="-60 60" ctrllimited="true"/>
  </default>
  <worldbody>
    <light pos="0.05 -0.1 0.4" dir="-0.1 0.25 -1" directional="true" diffuse=".8 .8 .8"/>
    <geom name="board" type="plane" pos="0 0 {FLOOR_Z}" size=".3 .3 .01" material="board"/>
    <body name="mount" pos="0 0 0">
      {mount_geoms}
    </body>
    <body name="ee" pos="0 0 0" gravcomp="1">
      <joint name="x" type="slide" axis="1 0 0" armature="0.01"/>
      <joint name="y" type="slide" axis="0 1 0" armature="0.01"/>
      <joint name="z" type="slide" axis="0 0 1" armature="0.01"/>
      <joint name="rx" axis="1 0 0" armature="1e-4"/>
      <joint name="ry" axis="0 1 0" armature="1e-4"/>
      <joint name="rz" axis="0 0 1" armature="1e-4"/>
      <inertial pos="0 0 {spec.length + 0.02:.7g}" mass="{EE_MASS_KG}" diaginertia="1e-3 1e-3 1e-3"/>
      <camera name="wrist" pos="{_f(CAMERA_POS)}" xyaxes="{_f(CAMERA_XYAXES)}" fovy="{CAMERA_FOVY_DEG}"/>
      <geom type="cylinder" pos="0 0 {spec.length + 0.012:.7g}" size=".018 .012" rgba=".85 .85 .87 1"
            contype="0" conaffinity="0" mass="0"/>
      <body name="wrist" pos="0 0 {spec.length:.7g}" gravcomp="1">
        <inertial pos="0 0 0" mass="{WRIST_MASS_KG}" diaginertia="1e-5 1e-5 1e-5"/>
        <site name="ft" group="{HIDDEN_GROUP}"/>
        {_held_part(spec, shape, pad_depth_m)}
      </body>
    </body>
    <body name="loose" pos="{_f(PARKED)}">
      <freejoint/>
      <inertial pos="0 0 0" mass="{spec.mass_kg:.7g}" diaginertia="{_f(_part_inertia(spec))}"/>
      <geom name="loose" {shape} material="part" group="{HIDDEN_GROUP}"/>
      <site name="loose_tip" pos="0 0 {-half_len:.7g}" group="{HIDDEN_GROUP}"/>
    </body>
  </worldbody>
  <actuator>
    <position name="px" joint="x" kp="1"/><position name="py" joint="y" kp="1"/><position name="pz" joint="z" kp="1"/>
    <position name="prx" joint="rx" kp="1" ctrlrange="-1 1"/><position name="pry" joint="ry" kp="1" ctrlrange="-1 1"/>
    <position name="prz" joint="rz" kp="1" ctrlrange="-1 1"/>
    <motor name="fx" joint="x"/><motor name="fy" joint="y"/><motor name="fz" joint="z"/>
  </actuator>
  <sensor><force name="F" site="ft"/><torque name="T" site="ft"/></sensor>
</mujoco>
"""


def _part_inertia(spec: TaskSpec) -> tuple[float, float, float]:
    m, h = spec.mass_kg, spec.length
    if spec.shape == "round":
        r = spec.part[0] / 2
        i = m * (3 * r * r + h * h) / 12
        return (i, i, m * r * r / 2)
    a, b = spec.part
    return (m * (b * b + h * h) / 12, m * (a * a + h * h) / 12, m * (a * a + b * b) / 12)


def mounted_frames(spec: TaskSpec) -> dict[str, tuple[tuple[float, ...], tuple[float, ...]]]:
    """The nominal poses, in the end-effector frame (the tool centre point), of the wrist force/torque sensor
    (the ``ft`` site at the wrist, axes the end-effector's) and the camera's optical frame (x right, y down, z
    forward: MuJoCo's camera axes with y and z turned over): name -> (translation (m), quaternion x y z w).
    They are the calibration a lab would record; nist-sim-v2's per-run extrinsic error is not in them."""
    from scipy.spatial.transform import Rotation

    x_axis = np.asarray(CAMERA_XYAXES[:3], dtype=float)
    up = np.asarray(CAMERA_XYAXES[3:], dtype=float)
    x_axis, up = x_axis / np.linalg.norm(x_axis), up / np.linalg.norm(up)
    backward = np.cross(x_axis, up)  # MuJoCo's camera looks along its -z
    optical = np.column_stack([x_axis, -up, -backward])
    quat = Rotation.from_matrix(optical).as_quat()
    return {"ft_sensor": ((0.0, 0.0, float(spec.length)), (0.0, 0.0, 0.0, 1.0)),
            "wrist_camera_optical": (tuple(map(float, CAMERA_POS)), tuple(map(float, quat)))}
