"""The robot's sensors as a real cell measures them (nist-sim-v2): the wrist force/torque sensor, the arm's pose
and velocity from its joint encoders and kinematic model, and the camera's photometry.

nist-sim-v1 adds white noise and a constant bias to the true signals (``nistbench.sim.run``); a definition with a
``sim.sensors`` section replaces that by the models below. Their parameters and the datasheets they come from
are in docs/simulator.md ("nist-sim-v2") and docs/simulator-v2-references.md. Every model is deterministic given
its random generator: all noise of a run is drawn up front, so the same seed gives the same bytes.

**Force/torque** (per axis, control period ``dt``; ``w`` the true wrench on the tool, part weight included)::

    s_k = clip(w_k, -R, R)                          saturation at the calibrated range R
    y_k = y_{k-1} + a (s_k - y_{k-1})               the interface's first-order low-pass, a = 1 - exp(-2 pi f_c dt)
    d_k = d_{k-1} + sigma_rw sqrt(dt) e_k           drift: a random walk (thermal and strain-gauge creep)
    c_k = rho c_{k-1} + sigma_c sqrt(1 - rho^2) n_k coloured noise, rho = exp(-dt / tau), stationary std sigma_c
    m_k = q(y_{k-L} + b + d_k + g (c_k + sigma_w x_k))  L control periods of latency, b the per-run offset,
                                                    q(v) = r round(v / r) the resolution r

with e, n, x independent standard normals and g a per-run noise scale. ``y`` starts at the first true sample (the sensor was on before the
run); ``d`` and ``c`` start at 0 and at a stationary draw.

**Pose and twist.** The arm reports the tool pose its kinematic model computes from the joint encoders. Over the
few centimetres of one insertion, the model's configuration-dependent error is its first-order expansion around
the start ``p0``: an offset ``a`` (the absolute accuracy) and a gradient ``G`` (the error's change per metre
moved), drawn per run. Encoders quantize::

    p_meas = q(p + a + G (p - p0) + sigma_p x)      q with the Cartesian step of the encoders' resolution
    v_k = v_{k-1} + a_v ((p_meas_k - p_meas_{k-1}) / dt - v_{k-1})   velocity: differentiated and low-passed

the orientation carries a constant per-run rotation error (angle ``orientation_error_rad``, random axis) and the
angular velocity white noise.

**Camera.** Per run: an exposure gain, white-balance gains of the red and blue channels (green is the
reference), an exposure time; per frame: linear motion blur along the camera's image-plane velocity (its length
``|v_xy| t_exp f / Z`` pixels for focal length ``f`` in pixels and viewing distance ``Z``), then shot and read
noise, ``sigma^2 = sigma_read^2 + k_shot I`` in 8-bit units at the sensor's pixel, divided by the binning
``sensor_px / image_px`` (a rendered pixel averages that many sensor pixels per side). Not modelled: the image's
capture time earlier than its log time (25-40 ms, docs/simulator-v2-references.md estimate 10), lighting
direction and colour, the periodic transmission error of the joints.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.signal import lfilter

from nistbench.errors import SimError

FT_AXES = ("fx", "fy", "fz", "tx", "ty", "tz")


def _check(label: str, value, lo: float, hi: float) -> None:
    """A number in [lo, hi]; a list or tuple: each entry, and a pair (low, high) must be ordered."""
    values = value if isinstance(value, (tuple, list)) else (value,)
    for v in values:
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or not lo <= v <= hi:
            raise SimError(f"{label} must be within [{lo:g}, {hi:g}], got {_show(value)}")


def check_ranges(obj, prefix: str, limits: dict[str, tuple[float, float]]) -> None:
    """Every field of ``obj`` within its limits; a field whose default is a pair is a per-run range (low, high)
    and one whose default has three entries is per axis (x, y, z)."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        label = f"{prefix}.{f.name}"
        entries = len(f.default) if isinstance(f.default, tuple) else 0
        if entries and (not isinstance(value, (tuple, list)) or len(value) != entries):
            raise SimError(f"{label} must be a list of {entries} numbers "
                           f"({'low, high' if entries == 2 else 'x, y, z'}), got {_show(value)}")
        if not entries and isinstance(value, (tuple, list)):
            raise SimError(f"{label} must be a number, got {_show(value)}")
        _check(label, value, *limits[f.name])
        if entries == 2 and value[0] > value[1]:
            raise SimError(f"{label} must be a range [low, high] with low <= high, got {_show(value)}")


def _show(value) -> str:
    return repr(list(value)) if isinstance(value, tuple) else repr(value)


@dataclass(frozen=True)
class ForceTorqueConfig:
    """The wrist F/T sensor (an ATI Mini45, SI-145-5 calibration, on a Net F/T box). Forces in N, torques in N m.
    Three numbers are per axis (x, y, z); a pair (low, high) is drawn per run. The references (S1...) are those
    of docs/simulator-v2-references.md, section 1 and estimates 1, 2 and 4."""

    range_n: tuple[float, float, float] = (145.0, 145.0, 290.0)  # calibrated range, +- (S6, S8)
    range_nm: tuple[float, float, float] = (5.0, 5.0, 5.0)
    resolution_n: tuple[float, float, float] = (1 / 16, 1 / 16, 1 / 16)  # (S5, S8)
    resolution_nm: tuple[float, float, float] = (1 / 752, 1 / 752, 1 / 1504)
    white_noise_n: tuple[float, float, float] = (0.0077, 0.0077, 0.012)  # std per logged sample (S5, est. 1)
    white_noise_nm: tuple[float, float, float] = (2e-4, 2e-4, 2e-4)
    coloured_noise_n: tuple[float, float, float] = (0.002, 0.002, 0.015)  # what a 0.1 s mean keeps (S5, S6)
    coloured_noise_nm: tuple[float, float, float] = (1.5e-4, 1.5e-4, 1.5e-4)
    coloured_tau_s: float = 0.5
    noise_scale: tuple[float, float] = (0.8, 1.25)  # per run, on every noise std (another sensor, cable, box)
    drift_n_per_sqrt_s: tuple[float, float, float] = (0.0032, 0.0032, 0.0065)  # 0.05 N/sqrt(min) in Fz (S5, S6)
    drift_nm_per_sqrt_s: tuple[float, float, float] = (1e-4, 1e-4, 1e-4)
    offset_n: float = 0.3  # std of the per-run offset of each force axis (tared by the robot, kept in the file)
    offset_nm: float = 0.01
    cutoff_hz: float = 35.0  # the Net F/T filter option below the 50 Hz Nyquist of the 100 Hz log (S3)
    latency_s: float = 0.0013  # 0.3 ms to the Ethernet output (S1) + 1 ms transport; the filter's delay is its own

    def validate(self, prefix: str = "sim.sensors.force_torque") -> None:
        check_ranges(self, prefix, {
            "range_n": (1.0, 10_000.0), "range_nm": (0.01, 1_000.0), "resolution_n": (0.0, 10.0),
            "resolution_nm": (0.0, 1.0), "white_noise_n": (0.0, 10.0), "white_noise_nm": (0.0, 1.0),
            "coloured_noise_n": (0.0, 10.0), "coloured_noise_nm": (0.0, 1.0), "coloured_tau_s": (1e-4, 100.0),
            "noise_scale": (0.0, 100.0), "drift_n_per_sqrt_s": (0.0, 1.0), "drift_nm_per_sqrt_s": (0.0, 0.1),
            "offset_n": (0.0, 50.0), "offset_nm": (0.0, 5.0), "cutoff_hz": (0.1, 10_000.0),
            "latency_s": (0.0, 0.5)})


@dataclass(frozen=True)
class PoseConfig:
    """The arm's (a KUKA LBR iiwa 7 R800) pose and twist from its encoders and kinematic model. Lengths in m.
    References: docs/simulator-v2-references.md, section 2 and estimates 5 and 6."""

    accuracy_m: float = 1e-4  # std of the per-run offset of each axis: the error field's amplitude (est. 5)
    error_gradient: float = 1e-3  # std of each entry of G: 0.1 mm of change over 10 cm of motion (est. 5)
    orientation_error_rad: float = 1e-3  # 0.1 mm over a 0.1 m lever
    noise_m: float = 1e-5  # white noise of each axis (est. 5)
    resolution_m: float = 5e-6  # 2^-20 rev encoders at 0.8 m (est. 6)
    velocity_cutoff_hz: float = 20.0  # the differentiated velocity's low-pass (est. 6)
    angular_velocity_noise_radps: float = 5e-3

    def validate(self, prefix: str = "sim.sensors.pose") -> None:
        check_ranges(self, prefix, {
            "accuracy_m": (0.0, 0.01), "error_gradient": (0.0, 0.1), "orientation_error_rad": (0.0, 0.1),
            "noise_m": (0.0, 1e-3), "resolution_m": (0.0, 1e-3), "velocity_cutoff_hz": (0.1, 1_000.0),
            "angular_velocity_noise_radps": (0.0, 1.0)})


@dataclass(frozen=True)
class CameraConfig:
    """The wrist camera's (a Basler acA1920-50gc, Sony IMX174, global shutter) photometry; a pair (low, high) is
    drawn per run. References: docs/simulator-v2-references.md, section 4 and estimate 10."""

    exposure_gain: tuple[float, float] = (0.7, 1.3)  # auto-exposure's spread over lab light (as v1)
    white_balance: tuple[float, float] = (0.92, 1.08)  # red and blue gain, green = 1 (est. 10)
    exposure_time_s: tuple[float, float] = (0.002, 0.015)  # (est. 10)
    read_noise: tuple[float, float] = (0.03, 0.06)  # std in 8-bit units at the sensor's pixel: 7 e- of 32 ke- (C3)
    shot_noise: float = 0.008  # variance per 8-bit unit of intensity at the sensor's pixel: 32 ke- full well (C3)
    sensor_px: int = 1200  # the sensor's short side: a rendered pixel averages (sensor_px / size)^2 of them
    viewing_distance_m: float = 0.1

    def validate(self, prefix: str = "sim.sensors.camera") -> None:
        check_ranges(self, prefix, {
            "exposure_gain": (0.05, 20.0), "white_balance": (0.2, 5.0), "exposure_time_s": (1e-5, 0.5),
            "read_noise": (0.0, 50.0), "shot_noise": (0.0, 10.0), "sensor_px": (16, 100_000),
            "viewing_distance_m": (0.01, 2.0)})


@dataclass(frozen=True)
class SensorsConfig:
    force_torque: ForceTorqueConfig = field(default_factory=ForceTorqueConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)

    def __post_init__(self) -> None:
        self.force_torque.validate()
        self.pose.validate()
        self.camera.validate()

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SensorsConfig:
        if not isinstance(data, dict):
            raise SimError(f"sim.sensors must be a mapping, got {type(data).__name__}")
        parts = {"force_torque": ForceTorqueConfig, "pose": PoseConfig, "camera": CameraConfig}
        unknown = sorted(set(data) - set(parts))
        if unknown:
            raise SimError(f"unknown setting(s) sim.sensors.{', sim.sensors.'.join(unknown)}; known: "
                           f"{', '.join(parts)}")
        built = {}
        for name, kind in parts.items():
            given = data.get(name, {})
            if not isinstance(given, dict):
                raise SimError(f"sim.sensors.{name} must be a mapping, got {type(given).__name__}")
            known = {f.name for f in dataclasses.fields(kind)}
            extra = sorted(set(given) - known)
            if extra:
                raise SimError(f"unknown setting(s) sim.sensors.{name}.{f', sim.sensors.{name}.'.join(extra)}")
            values = {k: tuple(v) if isinstance(v, list) else v for k, v in given.items()}
            built[name] = kind(**values)
        return cls(**built)


def _draw(rng: np.random.Generator, value) -> float:
    return float(rng.uniform(*value)) if isinstance(value, tuple) and len(value) == 2 else float(value)


def _quantize(x: np.ndarray, step) -> np.ndarray:
    """``step * round(x / step)``, per axis for an array of steps; a step of 0 leaves the axis as it is."""
    step = np.broadcast_to(np.asarray(step, float), np.shape(x))
    safe = np.where(step > 0, step, 1.0)
    return np.where(step > 0, np.round(x / safe) * safe, x)


class ForceTorqueSensor:
    """One run's F/T sensor (see the module docstring); :meth:`measure` once per control period, in order."""

    def __init__(self, config: ForceTorqueConfig, dt: float, n: int, rng: np.random.Generator) -> None:
        c = config
        self.dt = dt
        self.range = np.array([*c.range_n, *c.range_nm], float)
        self.resolution = np.array([*c.resolution_n, *c.resolution_nm], float)
        scale = _draw(rng, c.noise_scale)
        self.white = scale * np.array([*c.white_noise_n, *c.white_noise_nm], float)
        self.coloured = scale * np.array([*c.coloured_noise_n, *c.coloured_noise_nm], float)
        self.drift = np.array([*c.drift_n_per_sqrt_s, *c.drift_nm_per_sqrt_s], float)
        self.offset = np.concatenate([rng.normal(0, c.offset_n, 3), rng.normal(0, c.offset_nm, 3)])
        self.alpha = 1.0 - math.exp(-2 * math.pi * c.cutoff_hz * dt)
        self.rho = math.exp(-dt / c.coloured_tau_s)
        self.latency = round(c.latency_s / dt)
        z = rng.standard_normal((3, n, 6))
        walk = np.cumsum(self.drift * math.sqrt(dt) * z[0], axis=0)
        start = self.coloured * rng.standard_normal(6)  # a stationary start: c_{-1}
        gain = self.coloured * math.sqrt(1 - self.rho ** 2)
        coloured, _ = lfilter([1.0], [1.0, -self.rho], gain * z[1], axis=0, zi=(self.rho * start)[None, :])
        self.additive = self.offset + walk + coloured + self.white * z[2]
        self._y: np.ndarray | None = None
        self._delay: list[np.ndarray] = []
        self._k = 0

    def measure(self, force: np.ndarray, torque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(np.concatenate([force, torque]), -self.range, self.range)
        self._y = s.copy() if self._y is None else self._y + self.alpha * (s - self._y)
        self._delay.append(self._y.copy())
        delayed = self._delay[0] if len(self._delay) <= self.latency else self._delay.pop(0)
        k = min(self._k, len(self.additive) - 1)
        self._k += 1
        m = _quantize(delayed + self.additive[k], self.resolution)
        return m[:3], m[3:]


class PoseSensor:
    """One run's pose and twist measurement (see the module docstring); :meth:`measure` once per control period."""

    def __init__(self, config: PoseConfig, dt: float, n: int, rng: np.random.Generator) -> None:
        c = config
        self.config = c
        self.dt = dt
        self.offset = rng.normal(0, c.accuracy_m, 3)
        self.gradient = rng.normal(0, c.error_gradient, (3, 3))
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        half = 0.5 * c.orientation_error_rad
        self.rotation = np.array([*(axis * math.sin(half)), math.cos(half)])  # xyzw
        self.alpha_v = 1.0 - math.exp(-2 * math.pi * c.velocity_cutoff_hz * dt)
        self.noise = rng.standard_normal((n, 6)) * np.array([c.noise_m] * 3 + [c.angular_velocity_noise_radps] * 3)
        self._p0: np.ndarray | None = None
        self._last: np.ndarray | None = None
        self._v = np.zeros(3)
        self._k = 0

    def measure(self, position: np.ndarray, orientation: np.ndarray, angular_velocity: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position, orientation xyzw, velocity, angular velocity) as the arm reports them."""
        k = min(self._k, len(self.noise) - 1)
        self._k += 1
        if self._p0 is None:
            self._p0 = np.array(position, float)
        p = position + self.offset + self.gradient @ (position - self._p0) + self.noise[k, :3]
        p = _quantize(p, self.config.resolution_m)
        if self._last is not None:
            self._v = self._v + self.alpha_v * ((p - self._last) / self.dt - self._v)
        self._last = p
        return p, quat_multiply(self.rotation, orientation), self._v.copy(), angular_velocity + self.noise[k, 3:]


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton product a * b of two xyzw quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


class Camera:
    """One run's camera photometry (see the module docstring): :meth:`expose` turns a rendered frame into the
    camera's frame, given the camera's velocity in the board plane."""

    def __init__(self, config: CameraConfig, focal_px: float, rng: np.random.Generator) -> None:
        c = config
        self.config = c
        self.focal_px = focal_px
        self.gain = _draw(rng, c.exposure_gain)
        self.balance = np.array([_draw(rng, c.white_balance), 1.0, _draw(rng, c.white_balance)], np.float32)
        self.exposure_s = _draw(rng, c.exposure_time_s)
        self.read_noise = _draw(rng, c.read_noise)
        self.rng = rng

    def blur_px(self, velocity_xy: np.ndarray) -> float:
        return float(np.linalg.norm(velocity_xy)) * self.exposure_s * self.focal_px / self.config.viewing_distance_m

    def expose(self, image: np.ndarray, velocity_xy: np.ndarray) -> np.ndarray:
        x = image.astype(np.float32)
        length = self.blur_px(velocity_xy)
        if length >= 1.0:
            x = motion_blur(x, velocity_xy, length)
        x = x * (self.gain * self.balance)
        binning = max(1.0, self.config.sensor_px / image.shape[0])  # sensor pixels per rendered pixel, per side
        sigma = np.sqrt(self.read_noise ** 2 + self.config.shot_noise * np.clip(x, 0, None)) / binning
        x += self.rng.standard_normal(x.shape, dtype=np.float32) * sigma
        return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def motion_blur(image: np.ndarray, direction: np.ndarray, length_px: float) -> np.ndarray:
    """The image averaged along a line of ``length_px`` pixels in the image direction of ``direction`` (x, y):
    a linear motion-blur kernel of unit sum."""
    import cv2

    n = math.ceil(length_px) | 1  # odd, so the kernel is centred
    kernel = np.zeros((n, n), np.float32)
    d = np.asarray(direction, float)
    d = d / (np.linalg.norm(d) or 1.0)
    c = n // 2
    for t in np.linspace(-length_px / 2, length_px / 2, max(2 * n, 2)):
        kernel[round(c + t * d[1]), round(c + t * d[0])] = 1.0
    kernel /= kernel.sum()
    return cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT)
