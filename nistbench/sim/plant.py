"""The simulated robot and board of one task: MuJoCo model and data, impedance command, sensors, camera.

One :class:`Plant` per task is built per process and reused across runs; :meth:`Plant.reset` applies a run's
randomization (hole pose, friction, start pose) to the model's fields, so no run recompiles the model.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from nistbench.sim import appearance as looks
from nistbench.sim import gl
from nistbench.sim.config import AppearanceDraw, ArmDraw, GraspDraw, LatchDraw, ScenePose
from nistbench.sim.policy import Command
from nistbench.sim.scene import EE_MASS_KG, HIDDEN_GROUP, WRIST_MASS_KG, Gains, build_mjcf
from nistbench.sim.truth import Geometry, footprint_checks
from nistbench.tasks import TaskSpec

GRAVITY = 9.81
_TRANSLATION_MASS = EE_MASS_KG + WRIST_MASS_KG + 0.05 + 0.01  # end-effector, wrist, part, joint armature: K_D
GRIPPER_SIZE_M = (0.08, 0.06, 0.08)  # the gripper's box for its inertia (a Hand-E's size class, nist-sim-v2)


@dataclass(frozen=True)
class Sensed:
    """True (noise-free) robot-side signals; the run adds noise and bias."""

    position: np.ndarray  # tool centre point (nominal tip), board frame
    orientation: np.ndarray  # xyzw
    velocity: np.ndarray
    angular_velocity: np.ndarray
    force: np.ndarray  # environment on tool (including the part's weight), sensor frame
    torque: np.ndarray


class Plant:
    def __init__(self, spec: TaskSpec, *, image_px: int = 128, pad_depth_m: float | None = None) -> None:
        """``pad_depth_m`` builds nist-sim-v2's compliant grasp (``scene._held_part``); None, v1's rigid one."""
        mujoco = gl.import_mujoco()
        self.mujoco = mujoco
        self.spec = spec
        self.image_px = image_px
        self.pad_depth_m = pad_depth_m
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(spec, image_px=image_px, pad_depth_m=pad_depth_m))
        self.data = mujoco.MjData(self.model)
        m = self.model
        name = lambda kind, n: mujoco.mj_name2id(m, kind, n)  # noqa: E731
        self.mount = name(mujoco.mjtObj.mjOBJ_BODY, "mount")
        self.ee = name(mujoco.mjtObj.mjOBJ_BODY, "ee")
        self.held = name(mujoco.mjtObj.mjOBJ_BODY, "held")
        self.wrist = name(mujoco.mjtObj.mjOBJ_BODY, "wrist")
        self.loose = name(mujoco.mjtObj.mjOBJ_BODY, "loose")
        self.held_geom = name(mujoco.mjtObj.mjOBJ_GEOM, "part")
        self.loose_geom = name(mujoco.mjtObj.mjOBJ_GEOM, "loose")
        self.held_tip = name(mujoco.mjtObj.mjOBJ_SITE, "tip")
        self.loose_tip = name(mujoco.mjtObj.mjOBJ_SITE, "loose_tip")
        self.camera = name(mujoco.mjtObj.mjOBJ_CAMERA, "wrist")
        self.mount_geoms = np.flatnonzero(m.geom_bodyid == self.mount)
        self.loose_qpos = m.jnt_qposadr[m.body_jntadr[self.loose]]
        self.loose_dof = m.jnt_dofadr[m.body_jntadr[self.loose]]
        self._held_defaults = (m.body_mass[self.held].copy(), m.body_inertia[self.held].copy(),
                               int(m.geom_contype[self.held_geom]), int(m.geom_conaffinity[self.held_geom]))
        self._held_pose = (m.body_pos[self.held].copy(), m.body_quat[self.held].copy())
        self._wrist_defaults = (m.body_mass[self.wrist].copy(), m.body_inertia[self.wrist].copy(),
                                m.body_ipos[self.wrist].copy())
        self.arm: ArmDraw | None = None  # nist-sim-v2's arm dynamics
        self.latch: LatchDraw | None = None  # nist-sim-v2's connector latch
        self._translation_mass = _TRANSLATION_MASS
        self._pending: deque = deque()  # (physics step it acts at, command): the control latency
        self._steps = 0
        self.grasp = None  # the compliant grasp's draw (nist-sim-v2)
        self.grasp_joint = None
        if pad_depth_m is not None:
            self.grasp_joint = name(mujoco.mjtObj.mjOBJ_JOINT, "grasp_rx")
            self._grasp_dof = m.jnt_dofadr[self.grasp_joint]
            self._grasp_qpos = m.jnt_qposadr[self.grasp_joint]
        self._mount_quat = m.body_quat[self.mount].copy()
        mat = lambda n: name(mujoco.mjtObj.mjOBJ_MATERIAL, n)  # noqa: E731
        self._materials = {n: mat(n) for n in ("part", "mount", "riser", "board")}
        self._looks = (m.mat_rgba.copy(), m.mat_specular.copy(), m.mat_shininess.copy(), m.light_dir.copy(),
                       m.light_diffuse.copy(), m.cam_pos.copy(), m.cam_quat.copy())
        self._tilted = False  # a v2 scene: the mount is rotated, so truth is measured in the hole's frame
        self.gripped = True
        self._force_adr = m.sensor_adr[name(mujoco.mjtObj.mjOBJ_SENSOR, "F")]
        self._torque_adr = m.sensor_adr[name(mujoco.mjtObj.mjOBJ_SENSOR, "T")]
        self._gains: Gains | None = None
        self._kv = np.zeros(3)
        self._renderer = None
        self._force6 = np.zeros(6)

    # --- run setup ---------------------------------------------------------------------------------------

    def reset(self, *, hole: np.ndarray, friction: float, start: np.ndarray, scene: ScenePose | None = None,
              grasp: GraspDraw | None = None, appearance: AppearanceDraw | None = None,
              arm: ArmDraw | None = None, latch: LatchDraw | None = None) -> None:
        """A run's randomization: the hole's position, friction and the start; with ``scene`` (nist-sim-v2), the
        mount's orientation and the part's pose in the gripper; with ``grasp`` (a plant built with
        ``pad_depth_m``), the pads' stiffness and damping and the slip moment; with ``appearance``, the task's
        materials, the run's light and the camera's pose error (without: v1's looks); with ``arm``, the gripper's
        mass below the sensor, the load model's error and the control latency (without: v1's); with ``latch``, the
        connector's latch detent (:meth:`latch_force`)."""
        if (grasp is None) != (self.grasp_joint is None):
            raise ValueError("a compliant grasp needs a plant built with pad_depth_m, and only such a plant")
        mj, m, d = self.mujoco, self.model, self.data
        mj.mj_resetData(m, d)
        m.body_pos[self.mount] = hole
        pos, quat = self._held_pose
        if scene is None:
            m.body_quat[self.mount], m.body_pos[self.held], m.body_quat[self.held] = self._mount_quat, pos, quat
        else:
            m.body_quat[self.mount] = scene.mount_quat
            m.body_pos[self.held] = pos + np.array([*scene.grasp_offset, 0.0])
            m.body_quat[self.held] = scene.grasp_quat
        self._tilted = scene is not None
        m.geom_friction[self.mount_geoms, 0] = friction
        m.geom_friction[[self.held_geom, self.loose_geom], 0] = friction
        mass, inertia, contype, conaffinity = self._held_defaults
        m.body_mass[self.held], m.body_inertia[self.held] = mass, inertia
        m.geom_contype[self.held_geom], m.geom_conaffinity[self.held_geom] = contype, conaffinity
        m.geom_group[self.held_geom], m.geom_group[self.loose_geom] = 0, HIDDEN_GROUP
        self.grasp = None
        if grasp is not None:
            self._set_grasp(grasp)
        self._set_looks(appearance)
        self._set_arm(arm)
        self.latch = latch
        self.gripped = True
        d.qpos[0:3] = start
        d.qpos[3:6] = 0.0
        self._gains = None
        self.apply(Command(start.copy(), np.zeros(3), np.zeros(3), Gains()))
        mj.mj_forward(m, d)

    def _set_arm(self, arm: ArmDraw | None) -> None:
        """The wrist body below the sensor: v1's 50 g at the sensor, or the gripper of ``arm`` (its mass at
        ``gripper_com_m`` below the sensor, the inertia of a uniform box of ``GRIPPER_SIZE_M``); the gravity
        compensation of the wrist body (``gravcomp``) is the robot's exact model of the gripper's weight, and
        :meth:`apply` adds the load model's error."""
        m = self.model
        mass, inertia, ipos = self._wrist_defaults
        if arm is not None:
            a, b, c = GRIPPER_SIZE_M
            mass = arm.gripper_mass_kg
            inertia = mass / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
            ipos = np.array([0.0, 0.0, -arm.gripper_com_m])
        if m.body_mass[self.wrist] != mass or not np.array_equal(m.body_ipos[self.wrist], ipos):
            m.body_mass[self.wrist], m.body_inertia[self.wrist], m.body_ipos[self.wrist] = mass, inertia, ipos
            self.mujoco.mj_setConst(m, self.data)  # the subtree masses and the solver's weights of the new mass
        self.arm = arm
        self._translation_mass = _TRANSLATION_MASS if arm is None else \
            _TRANSLATION_MASS - WRIST_MASS_KG + float(mass)
        self._pending.clear()
        self._steps = 0

    def _set_looks(self, draw: AppearanceDraw | None) -> None:
        """v1's materials, light and camera pose, then, with ``draw``, nist-sim-v2's: the task's part material,
        the dark board, the run's light (direction, colour) and the camera offset and rotated in the end-effector
        frame."""
        m = self.model
        rgba, specular, shininess, light_dir, light_diffuse, cam_pos, cam_quat = self._looks
        m.mat_rgba[:], m.mat_specular[:], m.mat_shininess[:] = rgba, specular, shininess
        m.light_dir[:], m.light_diffuse[:], m.cam_pos[:], m.cam_quat[:] = light_dir, light_diffuse, cam_pos, cam_quat
        if draw is None:
            return
        for material, key in ((looks.PART_MATERIALS[self.spec.name], "part"), (looks.MOUNT_MATERIAL, "mount"),
                              (looks.RISER_MATERIAL, "riser")):
            i = self._materials[key]
            m.mat_rgba[i], m.mat_specular[i], m.mat_shininess[i] = material.rgba, material.specular, material.shininess
        m.mat_rgba[self._materials["board"]] = looks.BOARD_RGBA
        m.light_dir[0], m.light_diffuse[0] = draw.light_dir, draw.light_diffuse
        c = self.camera
        m.cam_pos[c] = cam_pos[c] + draw.camera_offset
        self.mujoco.mju_mulQuat(m.cam_quat[c], looks.rotvec_quat(draw.camera_rotvec), cam_quat[c].copy())

    def _set_grasp(self, grasp: GraspDraw) -> None:
        """The grasp hinge's stiffness k, damping 2 zeta sqrt(k I) with I the part's moment of inertia about the
        hinge, and the spring's rest angle at 0 (no slip yet)."""
        m = self.model
        lever = self.spec.length / 2 - self.pad_depth_m  # the hinge to the part's centre of mass
        inertia = float(m.body_inertia[self.held][0]) + self.spec.mass_kg * lever ** 2
        m.jnt_stiffness[self.grasp_joint] = grasp.k_rot_nm_per_rad
        m.dof_damping[self._grasp_dof] = 2 * grasp.zeta * math.sqrt(grasp.k_rot_nm_per_rad * inertia)
        m.qpos_spring[self._grasp_qpos] = 0.0
        self.grasp = grasp

    def slip(self) -> None:
        """Elasto-plastic slip of the grasp: where the pads' spring moment k (theta - theta_0) exceeds the
        breakaway moment tau, the rest angle theta_0 follows to theta -+ tau / k (the part slips, keeping the
        elastic deflection the friction holds)."""
        if self.grasp is None or not self.gripped:
            return
        k, tau = self.grasp.k_rot_nm_per_rad, self.grasp.slip_moment_nm
        theta = float(self.data.qpos[self._grasp_qpos])
        rest = float(self.model.qpos_spring[self._grasp_qpos])
        moment = k * (theta - rest)
        if abs(moment) > tau:
            self.model.qpos_spring[self._grasp_qpos] = theta - math.copysign(tau / k, moment)

    def latch_force(self) -> float:
        """Set the latch's detent force (``LatchDraw.force``) on the part, along the hole's axis at the part's
        centre of mass, for the part's depth now while its tip is in the hole's opening (held or dropped);
        it acts over the next control tick. Returns it (N, positive: out of the hole); 0 without a latch."""
        if self.latch is None:
            return 0.0
        d = self.data
        body, site = (self.held, self.held_tip) if self.gripped else (self.loose, self.loose_tip)
        frame = d.xmat[self.mount].reshape(3, 3)
        local = frame.T @ (d.site_xpos[site] - d.xpos[self.mount])
        _, in_opening, _ = footprint_checks(self.spec, local, np.zeros(3))
        force = self.latch.force(float(-local[2]), self.spec.depth) if in_opening else 0.0
        d.xfrc_applied[[self.held, self.loose]] = 0.0
        d.xfrc_applied[body, 0:3] = force * frame[:, 2]
        return force

    def grasp_state(self) -> dict[str, float]:
        """The part's tilt in the pads (rad): all of it (``grasp_rx_rad``) and what slipped (``slip_rad``, the
        spring's rest angle); {} for v1's rigid grasp."""
        if self.grasp_joint is None:
            return {}
        return {"grasp_rx_rad": float(self.data.qpos[self._grasp_qpos]),
                "slip_rad": float(self.model.qpos_spring[self._grasp_qpos])}

    def release(self) -> None:
        """The gripper lets go: the held part becomes the free ``loose`` body, same pose and velocity."""
        if not self.gripped:
            return
        mj, m, d = self.mujoco, self.model, self.data
        velocity = np.zeros(6)  # angular, linear (world frame, at the body's origin)
        mj.mj_objectVelocity(m, d, mj.mjtObj.mjOBJ_BODY, self.held, velocity, 0)
        q, v = self.loose_qpos, self.loose_dof
        d.qpos[q:q + 3] = d.xpos[self.held]
        d.qpos[q + 3:q + 7] = d.xquat[self.held]
        d.qvel[v:v + 3] = velocity[3:]
        d.qvel[v + 3:v + 6] = d.xmat[self.held].reshape(3, 3).T @ velocity[:3]  # free joint: local angular
        m.body_mass[self.held], m.body_inertia[self.held] = 0.0, 0.0
        d.xfrc_applied[self.held] = 0.0  # the latch's force acts on the part, which is the loose body now
        if self.grasp_joint is not None:  # the pads' spring now acts on the fingers' armature alone
            m.jnt_stiffness[self.grasp_joint] = 0.0
        m.geom_contype[self.held_geom] = m.geom_conaffinity[self.held_geom] = 0
        m.geom_group[self.held_geom], m.geom_group[self.loose_geom] = HIDDEN_GROUP, 0
        self.gripped = False
        mj.mj_forward(m, d)

    # --- control -----------------------------------------------------------------------------------------

    def _set_gains(self, g: Gains) -> None:
        m = self.model
        k = np.array([g.k_xy, g.k_xy, g.k_z, g.k_rot, g.k_rot, g.k_rot])
        inertia = 3.5e-3  # about the tip: the end-effector's mass sits ~70 mm above it
        mass = np.array([self._translation_mass] * 3 + [inertia] * 3)
        kv = 2 * g.zeta * np.sqrt(k * mass)
        m.actuator_gainprm[0:6, 0] = k
        m.actuator_biasprm[0:6, 1] = -k
        m.actuator_biasprm[0:6, 2] = -kv
        self._kv = kv[:3]
        self._gains = g

    def apply(self, cmd: Command) -> None:
        """F = -K_P (x - x_d) - K_D (xdot - xdot_d) + F_ff, plus the weight of the held part as the robot's load
        model has it (with nist-sim-v2's arm, the gripper's and the part's weight times the model's error on top
        of the gripper's exact compensation)."""
        if cmd.gains != self._gains:
            self._set_gains(cmd.gains)
        d = self.data
        d.ctrl[0:3] = cmd.target
        d.ctrl[3:5] = 0.0
        d.ctrl[5] = cmd.yaw
        d.ctrl[6:9] = cmd.force + self._kv * cmd.target_velocity
        d.ctrl[8] += self.spec.mass_kg * GRAVITY  # the payload model: the robot does not know it dropped the part
        if self.arm is not None:
            d.ctrl[8] += self.arm.load_mass_error * (self.arm.gripper_mass_kg + self.spec.mass_kg) * GRAVITY

    def step(self, n: int) -> None:
        self.mujoco.mj_step(self.model, self.data, nstep=n)
        self._steps += n

    def advance(self, cmd: Command, n: int) -> None:
        """``cmd``, computed now, acts after the arm's control latency (at once without nist-sim-v2's arm); then
        ``n`` physics steps, the commands computed before acting at their own steps within them."""
        latency = 0 if self.arm is None else self.arm.latency_steps
        if latency == 0:
            self.apply(cmd)
            self.step(n)
            return
        self._pending.append((self._steps + latency, cmd))
        end = self._steps + n
        while self._steps < end:
            while self._pending and self._pending[0][0] <= self._steps:
                self.apply(self._pending.popleft()[1])
            due = self._pending[0][0] if self._pending else end
            self.step(min(max(due, self._steps + 1), end) - self._steps)

    @property
    def time(self) -> float:
        return float(self.data.time)

    # --- sensing -----------------------------------------------------------------------------------------

    def sense(self) -> Sensed:
        d = self.data
        q = d.xquat[self.ee]  # wxyz
        s = d.sensordata
        return Sensed(d.qpos[0:3].copy(), np.array([q[1], q[2], q[3], q[0]]), d.qvel[0:3].copy(),
                      d.qvel[3:6].copy(), -s[self._force_adr:self._force_adr + 3].copy(),
                      -s[self._torque_adr:self._torque_adr + 3].copy())

    def contact_force(self) -> float:
        """Total normal force of the contacts on the part (N)."""
        mj, m, d = self.mujoco, self.model, self.data
        total = 0.0
        part = self.held_geom if self.gripped else self.loose_geom
        for i in range(d.ncon):
            c = d.contact[i]
            if part in (c.geom1, c.geom2):
                mj.mj_contactForce(m, d, i, self._force6)
                total += self._force6[0]
        return float(total)

    def geometry(self) -> Geometry:
        d = self.data
        body, site = (self.held, self.held_tip) if self.gripped else (self.loose, self.loose_tip)
        tip = d.site_xpos[site]
        hole = d.xpos[self.mount]
        if self._tilted:  # in the hole's frame: its axis is the mount's z
            frame = d.xmat[self.mount].reshape(3, 3)
            local = frame.T @ (tip - hole)
            lateral, in_opening, on_mount = footprint_checks(self.spec, local, np.zeros(3))
            depth = float(-local[2])
            axis_z = float(d.xmat[body].reshape(3, 3)[:, 2] @ frame[:, 2])
        else:
            lateral, in_opening, on_mount = footprint_checks(self.spec, tip, hole)
            depth = float(hole[2] - tip[2])
            axis_z = d.xmat[body].reshape(3, 3)[2, 2]
        velocity = np.zeros(6)
        self.mujoco.mj_objectVelocity(self.model, d, self.mujoco.mjtObj.mjOBJ_SITE, site, velocity, 0)
        return Geometry(depth=depth, lateral=lateral, tip_vz=float(velocity[5]),
                        contact_force=self.contact_force(), in_opening=in_opening, on_mount=on_mount,
                        gripped=self.gripped, tilt=float(math.acos(min(1.0, max(-1.0, axis_z)))))

    # --- camera ------------------------------------------------------------------------------------------

    def render(self) -> np.ndarray:
        if self._renderer is None:
            self._renderer = gl.renderer(self.model, self.image_px)
        self._renderer.update_scene(self.data, camera=self.camera)
        return self._renderer.render()

    def camera_matrix(self) -> list[float]:
        """Pinhole intrinsics of the wrist camera (row-major 3x3, pixels)."""
        px = self.image_px
        f = (px / 2) / math.tan(math.radians(self.model.cam_fovy[self.camera]) / 2)
        return [f, 0.0, px / 2, 0.0, f, px / 2, 0.0, 0.0, 1.0]

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
