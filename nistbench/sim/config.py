"""Simulation settings (rates, sizes, randomization ranges) and a run's randomization drawn from its seed."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from nistbench.errors import SimError
from nistbench.sim.appearance import AppearanceConfig, AppearanceDraw, draw_appearance
from nistbench.sim.policy import PolicyConfig
from nistbench.sim.scene import Gains
from nistbench.sim.sensors import SensorsConfig, check_ranges, quat_multiply
from nistbench.sim.truth import TruthConfig

PHYSICS_RATE_HZ = 1000  # the MJCF's 1 ms step


@dataclass(frozen=True)
class RandomizationConfig:
    """Per-run ranges: (low, high) are uniform; a single number is the half width (+-) or the std of a bias."""

    hole_offset_m: float = 0.002  # true hole position, +- on every axis, around the nominal one
    friction: tuple[float, float] = (0.3, 0.6)
    start_offset_m: float = 0.005  # start above the hole, +- in x and y ...
    start_height_m: tuple[float, float] = (0.025, 0.045)  # ... at this height
    press_force_n: tuple[float, float] = (3.0, 5.0)
    search_ratio: tuple[float, float] = (1.1, 1.3)
    search_growth_mps: tuple[float, float] = (0.0002, 0.0008)
    force_noise_n: tuple[float, float] = (0.05, 0.2)  # std of the white noise on each force axis
    torque_noise_nm: tuple[float, float] = (0.002, 0.008)
    force_bias_n: float = 0.3  # std of the constant per-run offset of each axis (not tared in the file)
    torque_bias_nm: float = 0.01
    position_noise_m: float = 2e-5
    velocity_noise_mps: float = 5e-4
    angular_velocity_noise_radps: float = 5e-3
    exposure: tuple[float, float] = (0.7, 1.3)  # image gain
    image_noise: tuple[float, float] = (2.0, 6.0)  # std of the pixel noise (0-255)
    grip_force_n: tuple[float, float] = (10.0, 30.0)  # the gripper lets go above this force for 50 ms


@dataclass(frozen=True)
class SceneConfig:
    """nist-sim-v2's scene and grasp, unknown to the policy (docs/simulator-v2-references.md, estimates 5 and 9):
    the board's tilt (a random axis in its plane, an angle uniform in [0, board_tilt_rad]), the hole's yaw
    (uniform within +-hole_yaw_rad), the part's offset in the gripper (+-grasp_offset_m in x and y) and its tilt
    (+-grasp_tilt_rad about x and y). v1 has none of these (``SimConfig.scene`` None)."""

    board_tilt_rad: float = math.radians(0.3)
    hole_yaw_rad: float = math.radians(3.0)
    grasp_offset_m: float = 0.001
    grasp_tilt_rad: float = math.radians(1.0)

    def __post_init__(self) -> None:
        limits = {"board_tilt_rad": math.radians(5), "hole_yaw_rad": math.radians(45), "grasp_offset_m": 0.005,
                  "grasp_tilt_rad": math.radians(10)}
        for name, high in limits.items():
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0 <= value <= high:
                raise SimError(f"sim.scene.{name} must be within [0, {high:.6g}], got {value!r}")


@dataclass(frozen=True)
class GraspConfig:
    """nist-sim-v2's compliant grasp (docs/simulator-v2-references.md, section 3 and estimate 9). The Hand-E's
    fingers close along the wrist's x axis at ``pad_depth_m`` below the part's top; between them and the part:

    * the pads' rotational compliance about the closing axis x, a spring-damper (``k_rot``, N m/rad, damping
      ratio ``zeta`` on the part's moment of inertia about the pads);
    * rotational slip about that axis, elasto-plastic: when the spring's moment exceeds the breakaway moment
      ``tau = mu F_grip r_pad`` (0.03-0.4 N m for the ranges below) the spring's rest angle follows, so the part
      tilts in the grasp and stays tilted (the fingers' brake holds them: the grasp slips, it does not relax);
    * translational slip out of the fingers when the load in the pads' plane (wrist y and z) exceeds
      ``2 mu F_grip`` for 50 ms: the part drops (rare: 12-156 N).

    The pads' translational compliance (2e4-1e5 N/m, estimate 9) is left out: in series with the arm's lateral
    impedance (600-3000 N/m) it changes the tip's compliance by at most 3000/2e4 = 15 %, where the pads'
    rotational compliance (2-20 N m/rad) is as soft as the arm's (30 N m/rad) or softer.

    Per run: F_grip, mu and k_rot uniform in their ranges. v1 has none of this (``SimConfig.grasp`` None): its
    part is rigid in the gripper and drops above a force of 10-30 N."""

    grip_force_n: tuple[float, float] = (20.0, 130.0)
    pad_friction: tuple[float, float] = (0.3, 0.6)
    pad_radius_m: float = 0.005
    pad_depth_m: float = 0.01
    k_rot_nm_per_rad: tuple[float, float] = (2.0, 20.0)
    zeta: float = 0.5

    def __post_init__(self) -> None:
        check_ranges(self, "sim.grasp", {"grip_force_n": (1.0, 185.0), "pad_friction": (0.05, 2.0),
                                         "pad_radius_m": (0.0005, 0.02), "pad_depth_m": (0.002, 0.03),
                                         "k_rot_nm_per_rad": (0.1, 200.0), "zeta": (0.05, 2.0)})


@dataclass(frozen=True)
class GraspDraw:
    """One run's draw of :class:`GraspConfig`."""

    grip_force_n: float
    pad_friction: float
    k_rot_nm_per_rad: float
    slip_moment_nm: float  # mu F_grip r_pad
    drop_force_n: float  # 2 mu F_grip
    zeta: float

    def describe(self) -> dict:
        return dataclasses.asdict(self)


def draw_grasp(config: GraspConfig, rng: np.random.Generator) -> GraspDraw:
    u = lambda lo_hi: float(rng.uniform(*lo_hi))  # noqa: E731
    grip, mu = u(config.grip_force_n), u(config.pad_friction)
    return GraspDraw(grip_force_n=grip, pad_friction=mu, k_rot_nm_per_rad=u(config.k_rot_nm_per_rad),
                     slip_moment_nm=mu * grip * config.pad_radius_m,
                     drop_force_n=2 * mu * grip, zeta=config.zeta)


@dataclass(frozen=True)
class ArmConfig:
    """nist-sim-v2's arm dynamics (docs/simulator-v2-references.md, estimates 3, 7 and 14):

    * the gripper below the wrist's force/torque sensor (a Robotiq Hand-E and its coupling, ``gripper_mass_kg``,
      its centre of mass ``gripper_com_m`` below the sensor): the sensor reads its weight, which the tare in free
      space removes, and its inertia, m (g - a), which no tare removes;
    * the error of the robot's load model: the controller compensates the weight of the gripper and the part
      with a mass off by a fraction drawn per run within +-``load_mass_error``, so the tool pushes up or down by
      that fraction of their weight (in free space a sag of the impedance, in contact a press force off by it);
    * the control loop's latency: a command acts ``control_latency_s`` (drawn per run, in whole physics steps)
      after the observation it was computed from (FRI's period plus the controller's cycle);
    * the Cartesian impedance as a lab sets the iiwa's (estimate 8): every primitive's translational stiffness
      times one factor per run, log-uniform in ``stiffness_scale`` and kept within the controller's limits
      ``stiffness_limits_n_per_m`` (KUKA's 0-5000 N/m; 300 below: a contact task that soft does not track);
      the rotational stiffness uniform in ``rotational_stiffness_nm_per_rad`` (the controller's 50-300 N m/rad)
      and the damping ratio uniform in ``damping_ratio`` (0.5-1.0: KUKA allows 0.1-1.0; below 0.5 a contact
      rings), both per run and for every primitive.

    v1 has none of this (``SimConfig.arm`` None): a 50 g wrist below the sensor, an exact load model, no
    latency, and the policy's gains as they are (30 N m/rad, damping ratio 1)."""

    gripper_mass_kg: float = 1.0
    gripper_com_m: float = 0.04
    load_mass_error: float = 0.05
    control_latency_s: tuple[float, float] = (0.003, 0.007)
    stiffness_scale: tuple[float, float] = (0.5, 2.0)
    stiffness_limits_n_per_m: tuple[float, float] = (300.0, 5000.0)
    rotational_stiffness_nm_per_rad: tuple[float, float] = (50.0, 300.0)
    damping_ratio: tuple[float, float] = (0.5, 1.0)

    def __post_init__(self) -> None:
        check_ranges(self, "sim.arm", {"gripper_mass_kg": (0.01, 5.0), "gripper_com_m": (0.0, 0.2),
                                       "load_mass_error": (0.0, 0.5), "control_latency_s": (0.0, 0.1),
                                       "stiffness_scale": (0.1, 10.0), "stiffness_limits_n_per_m": (10.0, 5000.0),
                                       "rotational_stiffness_nm_per_rad": (1.0, 300.0),
                                       "damping_ratio": (0.1, 1.0)})


@dataclass(frozen=True)
class ArmDraw:
    """One run's draw of :class:`ArmConfig`."""

    gripper_mass_kg: float
    gripper_com_m: float
    load_mass_error: float  # the load model's mass is (1 + this) times the true one
    latency_steps: int  # physics steps (1 ms) from an observation to its command acting
    stiffness_scale: float  # every primitive's translational stiffness times this (within the limits)
    stiffness_limits_n_per_m: tuple[float, float]
    rotational_stiffness_nm_per_rad: float
    damping_ratio: float

    def describe(self) -> dict:
        return {**dataclasses.asdict(self), "stiffness_limits_n_per_m": list(self.stiffness_limits_n_per_m)}

    def gains(self, nominal: Gains) -> Gains:
        """A primitive's gains on this run's arm: its translational stiffness scaled and kept within the
        limits, this run's rotational stiffness and damping ratio."""
        lo, hi = self.stiffness_limits_n_per_m
        k = lambda v: float(min(max(v * self.stiffness_scale, lo), hi))  # noqa: E731
        return Gains(k_xy=k(nominal.k_xy), k_z=k(nominal.k_z), k_rot=self.rotational_stiffness_nm_per_rad,
                     zeta=self.damping_ratio)


def draw_arm(config: ArmConfig, rng: np.random.Generator) -> ArmDraw:
    error = float(rng.uniform(-config.load_mass_error, config.load_mass_error))
    latency = int(round(float(rng.uniform(*config.control_latency_s)) * PHYSICS_RATE_HZ))
    lo, hi = np.log(config.stiffness_scale)
    return ArmDraw(gripper_mass_kg=config.gripper_mass_kg, gripper_com_m=config.gripper_com_m,
                   load_mass_error=error, latency_steps=latency, stiffness_scale=float(np.exp(rng.uniform(lo, hi))),
                   stiffness_limits_n_per_m=config.stiffness_limits_n_per_m,
                   rotational_stiffness_nm_per_rad=float(rng.uniform(*config.rotational_stiffness_nm_per_rad)),
                   damping_ratio=float(rng.uniform(*config.damping_ratio)))


def arm_policy(policy: PolicyConfig, arm: ArmDraw | None) -> PolicyConfig:
    """The policy with each primitive's gains on ``arm`` (:meth:`ArmDraw.gains`); ``policy`` itself without one."""
    if arm is None:
        return policy
    return dataclasses.replace(policy, free_gains=arm.gains(policy.free_gains),
                               search_gains=arm.gains(policy.search_gains),
                               insert_gains=arm.gains(policy.insert_gains))


@dataclass(frozen=True)
class LatchConfig:
    """nist-sim-v2's connector latch (docs/simulator-v2-references.md, estimate 11): the RJ45 plug's latch tab is
    pressed down by the jack's ramp over the last ``length_m`` of the insertion and snaps up into its recess at
    the end. As an axial force on the part along the hole's axis, a detent of potential
    U(x) = F L / (2 pi) (1 - cos(2 pi x / L)) at x = depth - (D - L) in [0, L] (D the full depth): the force
    -dU/dx = -F sin(2 pi x / L) resists the first half (up to ``force_n``) and pushes the part in over the second
    (the snap); pulling out crosses the same bump. ``force_n`` and ``length_m`` are drawn per run. Only the
    ``tasks`` listed have it; v1 has none (``SimConfig.latch`` None)."""

    tasks: tuple[str, ...] = ("rj45",)
    force_n: tuple[float, float] = (2.0, 5.0)
    length_m: tuple[float, float] = (0.001, 0.002)

    def __post_init__(self) -> None:
        from nistbench.tasks import TASKS

        tasks = self.tasks if isinstance(self.tasks, (tuple, list)) else None
        if tasks is None or any(t not in TASKS for t in tasks):
            shown = list(self.tasks) if isinstance(self.tasks, (tuple, list)) else self.tasks
            raise SimError(f"sim.latch.tasks must be a list of tasks ({', '.join(TASKS)}), got {shown!r}")
        object.__setattr__(self, "tasks", tuple(tasks))
        for name, (low, high) in {"force_n": (0.0, 50.0), "length_m": (0.0001, 0.005)}.items():
            value = getattr(self, name)
            if not isinstance(value, (tuple, list)) or len(value) != 2 or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise SimError(f"sim.latch.{name} must be a list of 2 numbers (low, high), got {value!r}")
            if not low <= value[0] <= value[1] <= high:
                raise SimError(f"sim.latch.{name} must be a range [low, high] within [{low:g}, {high:g}], "
                               f"got {list(value)!r}")


@dataclass(frozen=True)
class LatchDraw:
    """One run's draw of :class:`LatchConfig` (for a task that has the latch)."""

    force_n: float
    length_m: float

    def describe(self) -> dict:
        return dataclasses.asdict(self)

    def force(self, depth_m: float, full_depth_m: float) -> float:
        """The detent's axial force on the part at ``depth_m`` (N, positive: out of the hole)."""
        x = depth_m - (full_depth_m - self.length_m)
        if not 0.0 <= x <= self.length_m:
            return 0.0
        return self.force_n * math.sin(2 * math.pi * x / self.length_m)


def draw_latch(config: LatchConfig, task: str, rng: np.random.Generator) -> LatchDraw | None:
    if task not in config.tasks:
        return None
    return LatchDraw(force_n=float(rng.uniform(*config.force_n)), length_m=float(rng.uniform(*config.length_m)))


@dataclass(frozen=True)
class ScenePose:
    """One run's draw of :class:`SceneConfig`: the mount's orientation and the part's pose in the gripper."""

    mount_quat: np.ndarray  # wxyz, board frame
    grasp_offset: np.ndarray  # (x, y) m
    grasp_quat: np.ndarray  # wxyz, in the wrist frame

    def describe(self) -> dict:
        return {"mount_quat_wxyz": [float(v) for v in self.mount_quat],
                "grasp_offset_m": [float(v) for v in self.grasp_offset],
                "grasp_quat_wxyz": [float(v) for v in self.grasp_quat]}


def _axis_angle(axis, angle: float) -> np.ndarray:
    """The xyzw quaternion of a rotation by ``angle`` about ``axis``."""
    axis = np.asarray(axis, float)
    axis = axis / (np.linalg.norm(axis) or 1.0)
    return np.array([*(axis * math.sin(angle / 2)), math.cos(angle / 2)])


def _wxyz(q: np.ndarray) -> np.ndarray:
    return np.array([q[3], q[0], q[1], q[2]])


def draw_scene(config: SceneConfig, rng: np.random.Generator) -> ScenePose:
    """The scene pose of one run (rotation: yaw about the board's normal, then the tilt)."""
    heading = rng.uniform(0, 2 * math.pi)
    tilt = _axis_angle((math.cos(heading), math.sin(heading), 0.0), rng.uniform(0, config.board_tilt_rad))
    yaw = _axis_angle((0, 0, 1), rng.uniform(-config.hole_yaw_rad, config.hole_yaw_rad))
    grasp_offset = rng.uniform(-config.grasp_offset_m, config.grasp_offset_m, 2)
    gx, gy = rng.uniform(-config.grasp_tilt_rad, config.grasp_tilt_rad, 2)
    grasp = quat_multiply(_axis_angle((1, 0, 0), gx), _axis_angle((0, 1, 0), gy))
    return ScenePose(_wxyz(quat_multiply(tilt, yaw)), grasp_offset, _wxyz(grasp))


@dataclass(frozen=True)
class SimConfig:
    control_rate_hz: int = 500
    signal_rate_hz: int = 100  # pose, twist, wrench
    image_rate_hz: int = 10  # camera frames and ground truth
    image_px: int = 128
    jpeg_quality: int = 90
    max_duration_s: float = 45.0
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    truth: TruthConfig = field(default_factory=TruthConfig)
    sensors: SensorsConfig | None = None  # nist-sim-v2's sensor models (nistbench.sim.sensors); None: v1's
    scene: SceneConfig | None = None  # nist-sim-v2's board and grasp poses; None: v1's (level, axis-aligned)
    grasp: GraspConfig | None = None  # nist-sim-v2's compliant grasp that slips; None: v1's rigid grasp
    appearance: AppearanceConfig | None = None  # nist-sim-v2's materials, lighting, camera error; None: v1's
    arm: ArmConfig | None = None  # nist-sim-v2's gripper mass, load model error and control latency; None: v1's
    latch: LatchConfig | None = None  # nist-sim-v2's connector latch detent; None: v1's (no latch)

    def __post_init__(self) -> None:
        rates = (("control", self.control_rate_hz), ("signal", self.signal_rate_hz),
                 ("image", self.image_rate_hz))
        for what, rate in rates:
            if rate <= 0:
                raise SimError(f"the {what} rate must be positive, got {rate} Hz")
            if rate > PHYSICS_RATE_HZ:
                raise SimError(f"the {what} rate {rate} Hz is above the physics rate {PHYSICS_RATE_HZ} Hz")
            if PHYSICS_RATE_HZ % rate:
                raise SimError(f"the {what} rate {rate} Hz must divide the physics rate {PHYSICS_RATE_HZ} Hz")
        if self.signal_rate_hz > self.control_rate_hz or self.control_rate_hz % self.signal_rate_hz:
            raise SimError(f"the signal rate {self.signal_rate_hz} Hz must divide the control rate "
                           f"{self.control_rate_hz} Hz")
        if self.image_rate_hz > self.signal_rate_hz or self.signal_rate_hz % self.image_rate_hz:
            raise SimError(f"the image rate {self.image_rate_hz} Hz must divide the signal rate "
                           f"{self.signal_rate_hz} Hz")
        if not 16 <= self.image_px <= 2048:
            raise SimError(f"image size must be 16..2048 px, got {self.image_px}")
        if not 1 <= self.jpeg_quality <= 100:
            raise SimError(f"jpeg quality must be 1..100, got {self.jpeg_quality}")
        if self.max_duration_s <= 0:
            raise SimError(f"max duration must be positive, got {self.max_duration_s} s")

    def to_dict(self) -> dict:
        """Every setting; without the nist-sim-v2 sections (``sensors``, ``scene``, ``grasp``, ``appearance``,
        ``arm``, ``latch``) that are None, nor the policy's yaw rocking and the truth's edge and lift gap when they
        are off, so a v1 definition's dictionary (kept in every run's metadata) is what it always was."""
        out = asdict(self)
        out["policy"] = self.policy.to_dict()
        out["truth"] = self.truth.to_dict()
        for part in ("sensors", "scene", "grasp", "appearance", "arm", "latch"):
            if getattr(self, part) is None:
                del out[part]
        return out

    @classmethod
    def from_dict(cls, data: dict) -> SimConfig:
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise SimError(f"unknown simulation setting(s) {', '.join(unknown)}")
        try:
            if "policy" in data:
                data["policy"] = PolicyConfig.from_dict(data["policy"])
            if "randomization" in data:
                r = {k: tuple(v) if isinstance(v, list) else v for k, v in data["randomization"].items()}
                data["randomization"] = RandomizationConfig(**r)
            if "truth" in data:
                data["truth"] = _section("truth", TruthConfig, data["truth"])
            if data.get("sensors") is not None:
                data["sensors"] = SensorsConfig.from_dict(data["sensors"])
            for part, kind in (("scene", SceneConfig), ("grasp", GraspConfig), ("appearance", AppearanceConfig),
                               ("arm", ArmConfig), ("latch", LatchConfig)):
                if data.get(part) is not None:
                    data[part] = _section(part, kind, data[part])
            return cls(**data)
        except (TypeError, ValueError, AttributeError) as exc:
            raise SimError(f"invalid simulation setting ({exc})") from None


def _section(part: str, kind: type, values) -> object:
    """A definition's ``sim.<part>`` mapping as ``kind``; an unknown key is refused, naming it and the known ones."""
    if not isinstance(values, dict):
        raise SimError(f"sim.{part} must be a mapping, got {type(values).__name__}")
    known = {f.name for f in dataclasses.fields(kind)}
    extra = sorted(set(values) - known)
    if extra:
        raise SimError(f"unknown setting(s) sim.{part}.{f', sim.{part}.'.join(extra)}; known: "
                       f"{', '.join(sorted(known))}")
    return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


@dataclass(frozen=True)
class RunSetup:
    """Everything random about one run, drawn from its seed."""

    hole: np.ndarray
    friction: float
    start: np.ndarray
    policy: PolicyConfig
    force_noise_n: float
    torque_noise_nm: float
    force_bias_n: np.ndarray
    torque_bias_nm: np.ndarray
    exposure: float
    image_noise: float
    grip_force_n: float
    scene: ScenePose | None = None  # nist-sim-v2 only
    grasp: GraspDraw | None = None  # nist-sim-v2 only
    appearance: AppearanceDraw | None = None  # nist-sim-v2 only
    arm: ArmDraw | None = None  # nist-sim-v2 only
    latch: LatchDraw | None = None  # nist-sim-v2, the tasks with a latch only

    def describe(self) -> dict:
        return {"hole_offset_m": [float(v) for v in self.hole], "friction": self.friction,
                "start_m": [float(v) for v in self.start], "press_force_n": self.policy.press_force_n,
                "search_ratio": self.policy.search_ratio, "search_phase_rad": self.policy.search_phase_rad,
                "search_growth_mps": self.policy.search_growth_mps, "force_noise_n": self.force_noise_n,
                "torque_noise_nm": self.torque_noise_nm, "force_bias_n": [float(v) for v in self.force_bias_n],
                "torque_bias_nm": [float(v) for v in self.torque_bias_nm], "exposure": self.exposure,
                "image_noise": self.image_noise, "grip_force_n": self.grip_force_n,
                **({"scene": self.scene.describe()} if self.scene is not None else {}),
                **({"grasp": self.grasp.describe()} if self.grasp is not None else {}),
                **({"appearance": self.appearance.describe()} if self.appearance is not None else {}),
                **({"arm": self.arm.describe()} if self.arm is not None else {}),
                **({"latch": self.latch.describe()} if self.latch is not None else {})}


def draw_setup(config: SimConfig, rng: np.random.Generator, scene_rng: np.random.Generator | None = None,
               grasp_rng: np.random.Generator | None = None, appearance_rng: np.random.Generator | None = None,
               arm_rng: np.random.Generator | None = None, latch_rng: np.random.Generator | None = None,
               task: str | None = None) -> RunSetup:
    """The run's randomization from ``rng``; with ``config.scene``, its scene pose from ``scene_rng``, with
    ``config.grasp``, its grasp from ``grasp_rng``, with ``config.appearance``, its lighting and camera error
    from ``appearance_rng``, with ``config.arm``, its load model error, latency and impedance from ``arm_rng``,
    with ``config.latch`` and a ``task`` that has one, its latch from ``latch_rng`` (streams of their own, so
    v1's draws are the same with or without them)."""
    r = config.randomization
    u = lambda lo_hi: float(rng.uniform(*lo_hi))  # noqa: E731
    hole = rng.uniform(-r.hole_offset_m, r.hole_offset_m, 3)
    start = np.array([*rng.uniform(-r.start_offset_m, r.start_offset_m, 2), u(r.start_height_m)])
    policy = dataclasses.replace(config.policy, press_force_n=u(r.press_force_n), search_ratio=u(r.search_ratio),
                                 search_phase_rad=float(rng.uniform(0, 2 * np.pi)),
                                 search_growth_mps=u(r.search_growth_mps))
    arm = draw_arm(config.arm, arm_rng) if config.arm is not None else None
    return RunSetup(hole=hole, friction=u(r.friction), start=start, policy=arm_policy(policy, arm),
                    force_noise_n=u(r.force_noise_n), torque_noise_nm=u(r.torque_noise_nm),
                    force_bias_n=rng.normal(0, r.force_bias_n, 3), torque_bias_nm=rng.normal(0, r.torque_bias_nm, 3),
                    exposure=u(r.exposure), image_noise=u(r.image_noise), grip_force_n=u(r.grip_force_n),
                    scene=draw_scene(config.scene, scene_rng) if config.scene is not None else None,
                    grasp=draw_grasp(config.grasp, grasp_rng) if config.grasp is not None else None,
                    appearance=draw_appearance(config.appearance, appearance_rng)
                    if config.appearance is not None else None,
                    arm=arm, latch=draw_latch(config.latch, task, latch_rng)
                    if config.latch is not None and task is not None else None)
