"""The eight insertion tasks of the paper on the NIST Assembly Task Board 1, as simulated geometry.

Pegs follow the NIST ATB1 dimensions of the public Factory assets (holes 12.199/16.499 mm round, 8.14x7.13 and
12.18x8.14 mm rectangular, pegs 50 mm long, hole blocks 25x25x9 mm). Connectors are boxes or cylinders with
their real plug cross-sections and engagement depths and tighter fits than the pegs; docs/simulator.md lists
every approximation. All lengths are metres.
"""

from __future__ import annotations

from dataclasses import dataclass

from nistbench.errors import SimError
from nistbench.recording import TaskInfo


@dataclass(frozen=True)
class TaskSpec:
    """One task's geometry. ``part`` is (diameter,) for round parts and (x, y) for rectangular ones;
    ``clearance`` is the hole's size minus the part's (diametral, or per axis); ``depth`` is the hole depth,
    which is the full insertion depth; ``mount`` is the footprint (x, y) of the block the hole is cut into."""

    name: str
    family: str  # "round-peg", "rect-peg", "connector"
    shape: str  # "round" or "rect"
    part: tuple[float, ...]
    clearance: tuple[float, ...]
    depth: float
    chamfer: float
    mount: tuple[float, float]
    length: float = 0.05
    mass_kg: float = 0.05
    color: tuple[float, float, float] = (0.72, 0.72, 0.75)
    description: str = ""

    @property
    def hole(self) -> tuple[float, ...]:
        return tuple(p + c for p, c in zip(self.part, self.clearance))

    @property
    def half_extent(self) -> tuple[float, float]:
        """Half size of the part's footprint along board x and y."""
        if self.shape == "round":
            return (self.part[0] / 2, self.part[0] / 2)
        return (self.part[0] / 2, self.part[1] / 2)

    @property
    def info(self) -> TaskInfo:
        return TaskInfo(name=self.name, family=self.family, part_dims_m=self.part, hole_dims_m=self.hole,
                        clearance_m=min(self.clearance), part_length_m=self.length, insertion_depth_m=self.depth,
                        description=self.description)


_PEG_BLOCK = (0.025, 0.025)
_METAL = (0.72, 0.72, 0.75)
_PLASTIC = (0.12, 0.12, 0.13)

TASKS: dict[str, TaskSpec] = {t.name: t for t in (
    TaskSpec("round-12mm", "round-peg", "round", (0.012,), (0.000199,), 0.009, 0.0006, _PEG_BLOCK,
             description="NIST ATB1 round peg 12 mm into a 12.199 mm hole."),
    TaskSpec("round-16mm", "round-peg", "round", (0.016,), (0.000499,), 0.009, 0.0006, _PEG_BLOCK,
             description="NIST ATB1 round peg 16 mm into a 16.499 mm hole."),
    TaskSpec("rect-8x7mm", "rect-peg", "rect", (0.008, 0.007), (0.00014, 0.00013), 0.009, 0.0006, _PEG_BLOCK,
             description="NIST ATB1 rectangular peg 8x7 mm into an 8.14x7.13 mm hole."),
    TaskSpec("rect-12x8mm", "rect-peg", "rect", (0.012, 0.008), (0.00018, 0.00014), 0.009, 0.0006, _PEG_BLOCK,
             description="NIST ATB1 rectangular peg 12x8 mm into a 12.18x8.14 mm hole."),
    TaskSpec("dsub", "connector", "rect", (0.0169, 0.0083), (0.0001, 0.0001), 0.0061, 0.0005, (0.025, 0.014),
             mass_kg=0.03, color=_METAL,
             description="D-sub (DE-9) plug shell, approximated by a 16.9x8.3 mm box, 6.1 mm engagement."),
    TaskSpec("rj45", "connector", "rect", (0.0117, 0.008), (0.0001, 0.0001), 0.013, 0.0005, (0.016, 0.016),
             mass_kg=0.02, color=(0.85, 0.85, 0.8),
             description="RJ45 plug, approximated by an 11.7x8.0 mm box, 13 mm engagement."),
    TaskSpec("usb", "connector", "rect", (0.012, 0.0045), (0.00008, 0.00008), 0.008, 0.0005, (0.015, 0.008),
             mass_kg=0.02, color=_METAL,
             description="USB-A plug shell, a 12.0x4.5 mm box, 8 mm engagement."),
    TaskSpec("waterproof", "connector", "round", (0.010,), (0.0001,), 0.013, 0.0005, (0.018, 0.018),
             mass_kg=0.03, color=_PLASTIC,
             description="Waterproof circular connector, approximated by a 10 mm cylinder, 13 mm engagement."),
)}


def resolve_tasks(names: str | list[str] | tuple[str, ...]) -> list[str]:
    """``"all"``, a comma-separated string or a list of task names -> validated task names, in order."""
    if isinstance(names, str):
        names = list(TASKS) if names.strip() == "all" else [n.strip() for n in names.split(",") if n.strip()]
    unknown = [n for n in names if n not in TASKS]
    if unknown:
        raise SimError(f"unknown task {', '.join(map(repr, unknown))}; tasks are {', '.join(TASKS)} (or 'all')")
    if not names:
        raise SimError(f"no task given; tasks are {', '.join(TASKS)} (or 'all')")
    return list(dict.fromkeys(names))


def task(name: str) -> TaskSpec:
    return TASKS[resolve_tasks([name])[0]]
