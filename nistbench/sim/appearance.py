"""nist-sim-v2's appearance: the parts' and board's materials, per-run lighting and the wrist camera's extrinsic
error (docs/simulator-v2-references.md, estimates 10 and 11 and 13).

Lighting. One directional light from above, its direction at elevation ``e`` uniform in ``light_elevation_deg``
and azimuth uniform in [0, 2 pi), its colour the chromaticity of a black body at temperature ``T`` uniform in
``colour_temperature_k``, seen by a camera white-balanced once at ``white_balance_k`` (the lab's mixed light),
and its intensity uniform in ``light_intensity``:

    (x, y) = Planckian locus at T (Kang et al. 2002, cubic in 1/T for x, cubic in x for y)
    XYZ = (x / y, 1, (1 - x - y) / y),    rgb_lin = M_sRGB XYZ (IEC 61966-2-1, D65)
    colour = intensity * (rgb_lin(T) / rgb_lin(T_wb)) / max_c (rgb_lin(T) / rgb_lin(T_wb))_c

Materials (estimate 11). Anodised aluminium pegs, the D-sub's and USB's plated steel shells, the RJ45's white
plastic, the waterproof connector's black plastic, the dark anodised board and mount: RGBA, specular and
shininess per task, fixed (a real part does not change colour from run to run).

Camera (estimate 13). The camera's pose on the wrist, offset by up to ``camera_offset_m`` along each axis and
rotated by up to ``camera_tilt_rad`` about each axis, per run: what remains of a hand-eye calibration.

v1 has none of this (``SimConfig.appearance`` None): one white light, a grey mount on a green checker board.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from nistbench.errors import SimError
from nistbench.sim.sensors import check_ranges

# linear sRGB from CIE XYZ (IEC 61966-2-1)
XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986],
                        [-0.9689, 1.8758, 0.0415],
                        [0.0557, -0.2040, 1.0570]])


@dataclass(frozen=True)
class Material:
    rgba: tuple[float, float, float, float]
    specular: float
    shininess: float


_ANODISED = Material((0.60, 0.61, 0.63, 1.0), 0.3, 0.3)
_PLATED = Material((0.80, 0.80, 0.82, 1.0), 0.8, 0.8)
PART_MATERIALS: dict[str, Material] = {
    "round-12mm": _ANODISED, "round-16mm": _ANODISED, "rect-8x7mm": _ANODISED, "rect-12x8mm": _ANODISED,
    "dsub": _PLATED, "usb": _PLATED,
    "rj45": Material((0.90, 0.90, 0.86, 1.0), 0.3, 0.5),
    "waterproof": Material((0.08, 0.08, 0.09, 1.0), 0.2, 0.3),
}
MOUNT_MATERIAL = Material((0.18, 0.19, 0.21, 1.0), 0.2, 0.3)  # dark anodised aluminium
RISER_MATERIAL = Material((0.15, 0.16, 0.18, 1.0), 0.1, 0.2)
BOARD_RGBA = (0.45, 0.45, 0.50, 1.0)  # multiplies the board plane's checker texture: a dark plate


def planckian_xy(temperature_k: float) -> tuple[float, float]:
    """CIE 1931 (x, y) of a black body at ``temperature_k`` (1667-25000 K), Kang et al.'s cubic splines."""
    t = float(temperature_k)
    if not 1667 <= t <= 25000:
        raise SimError(f"colour temperature must be within [1667, 25000] K, got {temperature_k!r}")
    if t <= 4000:
        x = -0.2661239e9 / t ** 3 - 0.2343589e6 / t ** 2 + 0.8776956e3 / t + 0.179910
    else:
        x = -3.0258469e9 / t ** 3 + 2.1070379e6 / t ** 2 + 0.2226347e3 / t + 0.240390
    if t <= 2222:
        y = -1.1063814 * x ** 3 - 1.34811020 * x ** 2 + 2.18555832 * x - 0.20219683
    elif t <= 4000:
        y = -0.9549476 * x ** 3 - 1.37418593 * x ** 2 + 2.09137015 * x - 0.16748867
    else:
        y = 3.0817580 * x ** 3 - 5.87338670 * x ** 2 + 3.75112997 * x - 0.37001483
    return x, y


def linear_srgb(temperature_k: float) -> np.ndarray:
    """(3,) linear sRGB of a black body's light at luminance Y = 1."""
    x, y = planckian_xy(temperature_k)
    return XYZ_TO_SRGB @ np.array([x / y, 1.0, (1 - x - y) / y])


def light_colour(temperature_k: float, white_balance_k: float) -> np.ndarray:
    """(3,) the light's colour as a camera white-balanced at ``white_balance_k`` sees it, brightest channel 1."""
    rgb = linear_srgb(temperature_k) / linear_srgb(white_balance_k)
    return rgb / rgb.max()


@dataclass(frozen=True)
class AppearanceConfig:
    """Per-run ranges of the lighting and the camera's extrinsic error; the materials are fixed per task."""

    light_elevation_deg: tuple[float, float] = (45.0, 90.0)
    light_intensity: tuple[float, float] = (0.5, 1.0)
    colour_temperature_k: tuple[float, float] = (3000.0, 6500.0)
    white_balance_k: float = 4750.0
    camera_offset_m: float = 0.001
    camera_tilt_rad: float = math.radians(1.0)

    def __post_init__(self) -> None:
        check_ranges(self, "sim.appearance", {"light_elevation_deg": (10.0, 90.0), "light_intensity": (0.05, 2.0),
                                              "colour_temperature_k": (1667.0, 25000.0),
                                              "white_balance_k": (1667.0, 25000.0), "camera_offset_m": (0.0, 0.01),
                                              "camera_tilt_rad": (0.0, math.radians(10))})


@dataclass(frozen=True)
class AppearanceDraw:
    """One run's draw: the light's direction (unit, pointing from the light) and colour, the camera's error."""

    light_dir: np.ndarray
    light_diffuse: np.ndarray
    colour_temperature_k: float
    camera_offset: np.ndarray
    camera_rotvec: np.ndarray

    def describe(self) -> dict:
        return {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in dataclasses.asdict(self).items()}


def draw_appearance(config: AppearanceConfig, rng: np.random.Generator) -> AppearanceDraw:
    elevation = math.radians(rng.uniform(*config.light_elevation_deg))
    azimuth = rng.uniform(0, 2 * math.pi)
    towards = np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                        math.sin(elevation)])  # from the scene up to the light
    temperature = float(rng.uniform(*config.colour_temperature_k))
    intensity = float(rng.uniform(*config.light_intensity))
    return AppearanceDraw(light_dir=-towards, light_diffuse=intensity * light_colour(temperature,
                                                                                      config.white_balance_k),
                          colour_temperature_k=temperature,
                          camera_offset=rng.uniform(-config.camera_offset_m, config.camera_offset_m, 3),
                          camera_rotvec=rng.uniform(-config.camera_tilt_rad, config.camera_tilt_rad, 3))


def rotvec_quat(rotvec: np.ndarray) -> np.ndarray:
    """The wxyz quaternion of the rotation vector ``rotvec`` (axis times angle)."""
    angle = float(np.linalg.norm(rotvec))
    if angle == 0.0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.array([math.cos(angle / 2), *(np.asarray(rotvec) / angle * math.sin(angle / 2))])
