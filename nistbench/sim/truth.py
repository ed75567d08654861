"""Ground truth from the geometry: the symbolic state and every predicate of the domain at a camera frame.

Quantities (board frame, metres): ``depth`` is how far the part's tip is below the hole's top surface (the
mount's top); ``lateral`` is the tip's offset from the hole's axis; ``in_opening`` means the part's footprint
fits inside the hole's chamfered opening; ``on_mount`` means the footprint overlaps the mount's top. The rules,
first match wins (docs/simulator.md has the table):

1. In the opening and more than ``aligned_depth`` deep: FULLYINSERTED within ``full_margin`` of the hole's
   bottom, INSERTED deeper than the chamfer plus ``inserted_extra``, ALIGNED otherwise (the short drop of a
   pressed part into the chamfer, before Insert pushes it in). This holds whether or not the gripper holds it.
2. FALLEN: the part is out of the gripper, or its tip is more than ``fall_depth`` below the surface outside the
   opening (it went past the mount's edge).
3. On the surface (on the mount, with a contact force above ``contact_force``, or the tip within
   ``surface_gap`` of the surface; over the opening, at or below the surface, i.e. on the chamfer): SEARCHING once the Search primitive has run, ONSURFACE before; a frame that follows FREE is
   ONSURFACE, as the domain's transitions require.
4. FREE otherwise.

nist-sim-v2 (``TruthConfig.edge``) adds what a person sees at the mount's edge, where the footprint test (the
part's axis-aligned half extents, no yaw or tilt) is a fraction of a millimetre off: a part pressing on the
mount (contact force above ``contact_force``) is on the surface even where its footprint has just left it, and a
part off the mount with its tip below the mount's top and no such contact has gone over the edge: FALLEN, and
stays FALLEN while off the mount (touching the mount's side as it falls).
And with ``lift_gap`` a part on the surface or in the opening's chamfer (ONSURFACE, SEARCHING or ALIGNED) stays
on the surface until its tip is more than ``lift_gap`` above it: the hop of a fraction of a millimetre that a part rocked or pressed on the surface makes
is not FREE to a person looking at the camera (about 0.4 mm per pixel at the tip at 128 px).

A jump between two frames that the domain does not allow (SEARCHING straight to INSERTED: the drop went
through ALIGNED within 100 ms) is reported as the one state that bridges it, one frame late.

Predicates take the domain's value for the state where it specifies one, and the geometric definition below
where the state leaves it unspecified, so every sample is consistent with the domain by construction.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nistbench.domain import Domain
from nistbench.tasks import TaskSpec


@dataclass(frozen=True)
class TruthConfig:
    fall_depth_m: float = 0.0005
    aligned_depth_m: float = 0.0003
    inserted_extra_m: float = 0.001
    full_margin_m: float = 0.0005
    contact_force_n: float = 0.2
    surface_gap_m: float = 0.0002
    dropping_speed_mps: float = 0.002
    edge: bool = False  # nist-sim-v2's rules at the mount's edge (module docstring); v1: off
    lift_gap_m: float = 0.0  # nist-sim-v2: a part on the surface leaves it above this gap; v1: 0 (surface_gap_m)

    def __post_init__(self) -> None:
        from nistbench.errors import SimError

        for name in ("fall_depth_m", "aligned_depth_m", "inserted_extra_m", "full_margin_m", "contact_force_n",
                     "surface_gap_m", "dropping_speed_mps", "lift_gap_m"):
            value, high = getattr(self, name), (10.0 if name == "contact_force_n" else 0.01 if name.endswith("_m")
                                                 else 0.1)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= high:
                raise SimError(f"sim.truth.{name} must be a number within [0, {high:g}], got {value!r}")
        if not isinstance(self.edge, bool):
            raise SimError(f"sim.truth.edge must be true or false, got {self.edge!r}")

    def to_dict(self) -> dict:
        """Every setting; without ``edge`` and ``lift_gap_m`` when they are off, so a v1 dictionary is what it
        always was."""
        out = asdict(self)
        if not self.edge:
            del out["edge"]
        if not self.lift_gap_m:
            del out["lift_gap_m"]
        return out


@dataclass(frozen=True)
class Geometry:
    """The measured facts behind one truth sample."""

    depth: float
    lateral: np.ndarray  # (2,) tip minus hole axis
    tip_vz: float
    contact_force: float
    in_opening: bool
    on_mount: bool
    gripped: bool
    tilt: float

    def measures(self) -> dict[str, float]:
        return {"depth_m": self.depth, "lateral_error_m": float(np.linalg.norm(self.lateral)),
                "lateral_x_m": float(self.lateral[0]), "lateral_y_m": float(self.lateral[1]),
                "tip_vz_mps": self.tip_vz, "contact_force_n": self.contact_force,
                "in_opening": float(self.in_opening), "on_mount": float(self.on_mount),
                "gripped": float(self.gripped), "tilt_rad": self.tilt}


def footprint_checks(spec: TaskSpec, tip: np.ndarray, hole: np.ndarray) -> tuple[np.ndarray, bool, bool]:
    """(lateral offset, in the chamfered opening, overlapping the mount's top) of a tip position."""
    lateral = tip[:2] - hole[:2]
    px, py = spec.half_extent
    if spec.shape == "round":
        in_opening = bool(np.linalg.norm(lateral) <= spec.clearance[0] / 2 + spec.chamfer)
    else:
        slack = np.array(spec.clearance) / 2 + spec.chamfer
        in_opening = bool(np.all(np.abs(lateral) <= slack))
    on_mount = bool(abs(lateral[0]) < spec.mount[0] / 2 + px and abs(lateral[1]) < spec.mount[1] / 2 + py)
    return lateral, in_opening, on_mount


class TruthTracker:
    """Applies the rules frame by frame (the surface states need the previous state and the primitive)."""

    def __init__(self, spec: TaskSpec, domain: Domain, config: TruthConfig = TruthConfig()) -> None:
        self.spec = spec
        self.domain = domain
        self.config = config
        self.state: str | None = None
        self.searched = False
        self.jumps = 0  # transitions the domain does not allow and no single state bridges

    def update(self, g: Geometry, primitive: str | None) -> tuple[str, dict[str, bool]]:
        c, spec = self.config, self.spec
        self.searched = self.searched or primitive == "Search"
        if g.in_opening and g.depth > c.aligned_depth_m:
            if g.depth >= spec.depth - c.full_margin_m:
                state = "FULLYINSERTED"
            elif g.depth > spec.chamfer + c.inserted_extra_m:
                state = "INSERTED"
            else:
                state = "ALIGNED"
        elif not g.gripped or g.depth > c.fall_depth_m:  # below the surface outside the opening: off the mount
            state = "FALLEN"
        elif c.edge and not g.on_mount and (self.state == "FALLEN" or (
                g.depth > 0.0 and g.contact_force <= c.contact_force_n)):
            state = "FALLEN"  # over the mount's edge (and touching its side after, still fallen)
        elif (g.on_mount or (c.edge and g.contact_force > c.contact_force_n)) and (
                g.contact_force > c.contact_force_n or g.depth > -self._gap(g.in_opening)):
            if self.state in (None, "FREE") or not self.searched:
                state = "ONSURFACE"
            else:
                state = "SEARCHING"
        else:
            state = "FREE"
        state = self._bridge(state, g)
        self.state = state
        return state, self.predicates(state, g)

    def _gap(self, over_opening: bool) -> float:
        """How far above the surface a part without contact force still counts as on it: ``lift_gap_m`` once
        on it or in the chamfer, where set; else ``surface_gap_m``, and 0 over the opening (a part there rests
        on the chamfer)."""
        c = self.config
        if c.lift_gap_m and self.state in ("ONSURFACE", "SEARCHING", "ALIGNED"):
            return max(c.surface_gap_m, c.lift_gap_m)
        return 0.0 if over_opening else c.surface_gap_m

    def _bridge(self, state: str, g: Geometry) -> str:
        """Frames are 100 ms apart: a part that drops from SEARCHING straight past the ALIGNED band went through
        ALIGNED between two frames. Report the state in between (one frame late) when the domain does not
        allow the jump and exactly one state bridges it; count the jumps nothing bridges."""
        prev = self.state
        if prev is None or state == prev or state in self.domain.state(prev).next:
            return state
        fallen_possible = not g.gripped or not g.on_mount  # FALLEN bridges only a part that can have fallen
        bridges = [s for s in self.domain.state(prev).next if state in self.domain.state(s).next
                   and (s != "FALLEN" or fallen_possible)]
        if len(bridges) == 1:
            return bridges[0]
        self.jumps += 1
        return state

    def predicates(self, state: str, g: Geometry) -> dict[str, bool]:
        c, spec = self.config, self.spec
        deep = g.in_opening and g.depth > c.aligned_depth_m
        geometric = {
            "motion-force-in-contact": g.contact_force > c.contact_force_n,
            "motion-force-axis-aligned": deep,
            "motion-force-dropping": deep and g.tip_vz < -c.dropping_speed_mps,
            "motion-force-fully-inserted": deep and g.depth >= spec.depth - c.full_margin_m,
            "visual-above": g.depth <= c.aligned_depth_m,
            "visual-below": g.depth > c.aligned_depth_m,
            "visual-inserted": deep and g.depth > spec.chamfer + c.inserted_extra_m,
            "visual-fully-inserted": deep and g.depth >= spec.depth - c.full_margin_m,
            "visual-fallen": state == "FALLEN",
        }
        row = self.domain.state(state).values
        return {name: bool(geometric.get(name, False) if v is None else v)
                for name, v in zip(self.domain.predicate_names, row)}
