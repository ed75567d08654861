"""The paper's open-loop insertion policy: primitives Prepare, MakeContact, Search and Insert, chained with
duration limits and hand-tuned motion and force thresholds.

Each primitive turns the robot's own measurements (noisy pose and velocity, the tared wrench) into a Cartesian
impedance command ``F = -K_P (x - x_d) - K_D (xdot - xdot_d) + F_ff``. The primitives know only the nominal hole
pose (the board frame's origin), never the randomized true one. The closed-loop evaluation reuses the same
primitives and replaces the chaining by the state estimate.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from nistbench.sim.scene import Gains
from nistbench.thresholds import CONTACT_FORCE_N, DROP_THRESHOLD_M


@dataclass(frozen=True)
class PolicyConfig:
    """Thresholds and limits of the open-loop policy (SI units). These are also the Manual estimator's."""

    approach_height_m: float = 0.012  # Prepare: tip this high above the nominal surface, over the nominal hole
    prepare_speed_mps: float = 0.01
    prepare_tolerance_m: float = 0.0005
    prepare_limit_s: float = 6.0
    contact_speed_mps: float = 0.004  # MakeContact: descend at this speed ...
    contact_force_n: float = CONTACT_FORCE_N  # ... until the tared axial force exceeds this
    settle_s: float = 1.5  # then hold the press force this long before searching
    contact_limit_s: float = 6.0
    press_force_n: float = 4.0  # Search and Insert press down with this force (randomized per run)
    search_amplitude_m: float = 0.002  # Lissajous amplitude at the start of the search ...
    search_growth_mps: float = 0.0003  # ... widening by this much per second (randomized per run)
    search_freq_hz: float = 0.3
    search_ratio: float = 1.2  # y frequency / x frequency (randomized per run)
    search_phase_rad: float = 0.0  # (randomized per run)
    drop_threshold_m: float = DROP_THRESHOLD_M  # Search ends when the tip falls this far below the contact height
    search_limit_s: float = 25.0
    search_yaw_amplitude_rad: float = 0.0  # nist-sim-v2: Search also rocks the tool about z (0: v1, no rocking)
    search_yaw_freq_hz: float = 1.0
    insert_speed_mps: float = 0.0025
    insert_extra_m: float = 0.002  # Insert's target: the nominal depth plus this, below the contact height
    stall_speed_mps: float = 0.0005  # Insert ends when the tip has moved no faster than this on average ...
    stall_s: float = 0.5  # ... for this long after reaching its target
    insert_limit_s: float = 8.0
    hold_s: float = 3.0  # the run records this long after the last primitive
    free_gains: Gains = field(default_factory=lambda: Gains(k_xy=1500.0, k_z=1500.0))
    search_gains: Gains = field(default_factory=lambda: Gains(k_xy=3000.0, k_z=2500.0))
    insert_gains: Gains = field(default_factory=lambda: Gains(k_xy=600.0, k_z=1000.0))

    def to_dict(self) -> dict:
        """Every setting; without the yaw rocking's two when it is off, so a v1 policy's dictionary (in every v1
        run's metadata) is what it always was."""
        out = asdict(self)
        if self.search_yaw_amplitude_rad == 0.0:
            del out["search_yaw_amplitude_rad"], out["search_yaw_freq_hz"]
        return out

    @classmethod
    def from_dict(cls, data: dict) -> PolicyConfig:
        data = dict(data)
        for key in ("free_gains", "search_gains", "insert_gains"):
            if key in data and isinstance(data[key], dict):
                data[key] = Gains(**data[key])
        return cls(**data)


@dataclass
class Observation:
    """What the robot measures at one control tick (board frame; wrench tared, environment on tool)."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    force: np.ndarray
    torque: np.ndarray


@dataclass
class Command:
    target: np.ndarray  # x_d (m)
    target_velocity: np.ndarray  # xdot_d (m/s)
    force: np.ndarray  # F_ff (N)
    gains: Gains
    yaw: float = 0.0  # the tool's orientation target about z (rad); roll and pitch targets are 0


@dataclass
class Context:
    """What the primitives learn along the way and share (the robot's memory, not the truth)."""

    depth_m: float  # the task's nominal insertion depth
    contact_z: float | None = None
    approach_offset_m: np.ndarray = field(default_factory=lambda: np.zeros(2))  # Prepare's x-y goal (a reset's)
    yaw: float = 0.0  # the tool's yaw where Search ended (Insert keeps it)


class Primitive:
    name = ""
    limit_s = math.inf

    def __init__(self, config: PolicyConfig, context: Context) -> None:
        self.config = config
        self.context = context
        self.t0 = 0.0

    def start(self, obs: Observation) -> None:
        self.t0 = obs.t

    def command(self, obs: Observation) -> Command:
        raise NotImplementedError

    def finished(self, obs: Observation) -> str | None:
        """None while running; otherwise why it ended ("timeout" when its duration limit passed)."""
        if obs.t - self.t0 >= self.limit_s:
            return "timeout"
        return None

    def params(self) -> dict[str, float]:
        return {"duration_limit_s": self.limit_s}


def _zero() -> np.ndarray:
    return np.zeros(3)


class Prepare(Primitive):
    """Move above the nominal hole."""

    name = "Prepare"

    def __init__(self, config, context):
        super().__init__(config, context)
        self.limit_s = config.prepare_limit_s
        self.goal = np.array([*context.approach_offset_m, config.approach_height_m])

    def start(self, obs):
        super().start(obs)
        self.origin = obs.position.copy()
        delta = self.goal - self.origin
        self.distance = float(np.linalg.norm(delta))
        self.direction = delta / max(self.distance, 1e-12)

    def command(self, obs):
        s = min(self.distance, (obs.t - self.t0) * self.config.prepare_speed_mps)
        moving = s < self.distance
        v = self.direction * self.config.prepare_speed_mps if moving else _zero()
        return Command(self.origin + self.direction * s, v, _zero(), self.config.free_gains)

    def finished(self, obs):
        close = np.linalg.norm(obs.position - self.goal) < self.config.prepare_tolerance_m
        if close and np.linalg.norm(obs.velocity) < 0.002:
            return "reached"
        return super().finished(obs)

    def params(self):
        return {**super().params(), "speed_mps": self.config.prepare_speed_mps,
                "tolerance_m": self.config.prepare_tolerance_m}


class MakeContact(Primitive):
    """Move down until the axial force threshold, then press and settle."""

    name = "MakeContact"

    def __init__(self, config, context):
        super().__init__(config, context)
        self.limit_s = config.contact_limit_s

    def start(self, obs):
        super().start(obs)
        self.origin = obs.position.copy()
        self.touched_at: float | None = None

    def command(self, obs):
        c = self.config
        if self.touched_at is None and obs.force[2] > c.contact_force_n:
            self.touched_at = obs.t
            self.context.contact_z = float(obs.position[2])
        if self.touched_at is None:
            z = self.origin[2] - (obs.t - self.t0) * c.contact_speed_mps
            target = np.array([self.origin[0], self.origin[1], z])
            return Command(target, np.array([0, 0, -c.contact_speed_mps]), _zero(), c.free_gains)
        target = np.array([self.origin[0], self.origin[1], self.context.contact_z])
        return Command(target, _zero(), np.array([0, 0, -c.press_force_n]), c.search_gains)

    def finished(self, obs):
        if self.touched_at is not None and obs.t - self.touched_at >= self.config.settle_s:
            return "contact"
        return super().finished(obs)

    def params(self):
        c = self.config
        return {**super().params(), "speed_mps": c.contact_speed_mps, "force_threshold_n": c.contact_force_n,
                "settle_s": c.settle_s}


class Search(Primitive):
    """Lissajous pattern in x-y around the nominal hole while pressing down; widens as it goes."""

    name = "Search"

    def __init__(self, config, context):
        super().__init__(config, context)
        self.limit_s = config.search_limit_s

    def start(self, obs):
        super().start(obs)
        if self.context.contact_z is None:  # MakeContact timed out: search where the robot is
            self.context.contact_z = float(obs.position[2])

    @staticmethod
    def pattern(config: PolicyConfig, s: float) -> tuple[float, float, float, float]:
        """(x, y, vx, vy) of the search pattern ``s`` seconds after it started, around the nominal hole:
        x = A sin(w s + phase), y = A sin(r w s). A ramps up from 0 over the first second, holds the base
        amplitude for one base period, then widens by ``search_growth_mps``."""
        c = config
        w, r, phase = 2 * math.pi * c.search_freq_hz, c.search_ratio, c.search_phase_rad
        widening = s > 1.0 / c.search_freq_hz
        base = c.search_amplitude_m + c.search_growth_mps * max(0.0, s - 1.0 / c.search_freq_hz)
        ramp = min(1.0, s)
        a = ramp * base
        da = (1.0 if s < 1.0 else 0.0) * base + ramp * (c.search_growth_mps if widening else 0.0)
        sx, sy = math.sin(w * s + phase), math.sin(r * w * s)
        return (a * sx, a * sy, da * sx + a * w * math.cos(w * s + phase), da * sy + a * r * w * math.cos(r * w * s))

    @staticmethod
    def rocking(config: PolicyConfig, s: float) -> float:
        """The tool's yaw ``s`` seconds into the search: B sin(2 pi f_yaw s), so a hole yawed by less than B is
        met square at some instant of every rocking period (nist-sim-v2; B = 0 in v1)."""
        return config.search_yaw_amplitude_rad * math.sin(2 * math.pi * config.search_yaw_freq_hz * s)

    def command(self, obs):
        c = self.config
        x, y, vx, vy = self.pattern(c, obs.t - self.t0)
        target = np.array([x, y, self.context.contact_z])
        yaw = self.rocking(c, obs.t - self.t0)
        self.context.yaw = yaw
        return Command(target, np.array([vx, vy, 0.0]), np.array([0, 0, -c.press_force_n]), c.search_gains, yaw)

    def finished(self, obs):
        if obs.position[2] < self.context.contact_z - self.config.drop_threshold_m:
            return "dropped"
        return super().finished(obs)

    def params(self):
        c = self.config
        rocking = {"yaw_amplitude_rad": c.search_yaw_amplitude_rad, "yaw_frequency_hz": c.search_yaw_freq_hz} \
            if c.search_yaw_amplitude_rad else {}
        return {**super().params(), "amplitude_m": c.search_amplitude_m, "growth_mps": c.search_growth_mps,
                "frequency_hz": c.search_freq_hz, "ratio": c.search_ratio, "phase_rad": c.search_phase_rad,
                "press_force_n": c.press_force_n, "drop_threshold_m": c.drop_threshold_m, **rocking}


class Insert(Primitive):
    """Push down where the search stopped, compliant in x-y."""

    name = "Insert"

    def __init__(self, config, context):
        super().__init__(config, context)
        self.limit_s = config.insert_limit_s

    def start(self, obs):
        super().start(obs)
        c = self.config
        top = self.context.contact_z if self.context.contact_z is not None else float(obs.position[2])
        self.xy = obs.position[:2].copy()
        # The target starts where the press force is balanced at the current height under Insert's own
        # stiffness, so switching gains does not plunge the part; then it descends at insert_speed_mps.
        self.z0 = float(obs.position[2]) + c.press_force_n / c.insert_gains.k_z
        self.bottom = top - self.context.depth_m - c.insert_extra_m
        self.still_since: float | None = None

    def _z(self, t):
        return max(self.bottom, self.z0 - (t - self.t0) * self.config.insert_speed_mps)

    def command(self, obs):
        c = self.config
        z = self._z(obs.t)
        vz = -c.insert_speed_mps if z > self.bottom else 0.0
        # nist-sim-v2: rock about the yaw where Search dropped, a quarter as wide, so a part that dropped into the
        # chamfer a little off square finds the hole's yaw while it is pushed down
        yaw = self.context.yaw + Search.rocking(c, obs.t - self.t0) / 4
        return Command(np.array([*self.xy, z]), np.array([0, 0, vz]), np.array([0, 0, -c.press_force_n]),
                       c.insert_gains, yaw)

    def finished(self, obs):
        # Stalled: since the target reached the bottom, the tip has moved less than stall_speed * stall_s
        # over a whole stall_s window (a window of positions, robust to the velocity noise).
        c = self.config
        if self._z(obs.t) > self.bottom:
            self.still_since = None
        elif self.still_since is None or abs(obs.position[2] - self.still_z) > c.stall_speed_mps * c.stall_s:
            self.still_since, self.still_z = obs.t, float(obs.position[2])
        elif obs.t - self.still_since >= c.stall_s:
            return "stalled"
        return super().finished(obs)

    def params(self):
        c = self.config
        return {**super().params(), "speed_mps": c.insert_speed_mps, "press_force_n": c.press_force_n,
                "stall_speed_mps": c.stall_speed_mps}


PRIMITIVES = {p.name: p for p in (Prepare, MakeContact, Search, Insert)}


class OpenLoopPolicy:
    """Prepare -> MakeContact -> Search -> Insert, each ended by its threshold or its duration limit."""

    sequence = ("Prepare", "MakeContact", "Search", "Insert")

    def __init__(self, config: PolicyConfig, *, depth_m: float) -> None:
        self.config = config
        self.context = Context(depth_m=depth_m)
        self.index = -1
        self.active: Primitive | None = None
        self.endings: list[tuple[str, str]] = []  # (primitive, why it ended)
        self.done = False

    def step(self, obs: Observation) -> tuple[Command, Primitive | None]:
        """The command for this tick, and the primitive if it started at this tick (None otherwise)."""
        started = None
        if self.active is None and not self.done:
            started = self._next(obs)
        elif self.active is not None:
            why = self.active.finished(obs)
            if why is not None:
                self.endings.append((self.active.name, why))
                self.last_command = self.active.command(obs)
                started = self._next(obs)
        if self.active is None:  # finished: hold the last command
            return self.last_command, None
        cmd = self.active.command(obs)
        self.last_command = cmd
        return cmd, started

    def _next(self, obs: Observation) -> Primitive | None:
        self.index += 1
        if self.index >= len(self.sequence):
            self.active, self.done = None, True
            return None
        self.active = PRIMITIVES[self.sequence[self.index]](self.config, self.context)
        self.active.start(obs)
        return self.active
