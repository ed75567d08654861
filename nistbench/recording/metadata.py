"""Typed twins of the MCAP metadata records of a run: ``run`` and ``task``.

MCAP metadata values are strings; ``to_metadata`` / ``from_metadata`` convert, and reading refuses unknown keys,
missing keys and values that do not parse, so a file's metadata is either valid or a clear error.
"""

from __future__ import annotations

import json
import time
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any, ClassVar

from nistbench import __version__
from nistbench.errors import FormatError
from nistbench.recording.schema import FORMAT_VERSION, READABLE_VERSIONS

OUTCOMES = ("success", "failure", "incomplete", "unknown")
SOURCES = ("sim", "robot", "ros2bag", "scripted")


def _parse(cls: type, name: str, data: dict[str, str]) -> dict[str, Any]:
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise FormatError(f"metadata '{name}' has unknown keys {unknown}")
    missing = [n for n, f in known.items() if n not in data and f.default is MISSING and f.default_factory is MISSING]
    if missing:
        raise FormatError(f"metadata '{name}' lacks keys {missing}")
    out: dict[str, Any] = {}
    for key, value in data.items():
        if known[key].type == "str":
            out[key] = value
            continue
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError as exc:
            raise FormatError(f"metadata '{name}' key '{key}' is not valid JSON: {value!r}") from exc
    return out


class _Record:
    metadata_name: ClassVar[str]

    def to_metadata(self) -> dict[str, str]:
        """Each field as a string: text as is, everything else as JSON (MCAP metadata maps strings to strings)."""
        return {k: v if isinstance(v, str) else json.dumps(v) for k, v in asdict(self).items()}  # type: ignore[call-overload]

    @classmethod
    def from_metadata(cls, data: dict[str, str]):
        try:
            return cls(**_parse(cls, cls.metadata_name, data))
        except (TypeError, ValueError) as exc:
            raise FormatError(f"metadata '{cls.metadata_name}' is invalid: {exc}") from exc


@dataclass(frozen=True)
class RunInfo(_Record):
    """Who, what and how of one run. ``start_time_ns`` is the source time of the run's start (Unix epoch, ns)."""

    metadata_name: ClassVar[str] = "run"

    run_id: str
    task: str
    source: str
    seed: int | None = None
    outcome: str = "incomplete"
    start_time_ns: int = field(default_factory=time.time_ns)
    end_time_ns: int | None = None
    toolkit_version: str = __version__
    format_version: str = FORMAT_VERSION  # "1" or "1.1" (a v1 file's JSON 1 reads as "1")
    notes: str = ""

    def __post_init__(self) -> None:
        if not self.run_id or any(c in self.run_id for c in "/\\ \t\n"):
            raise ValueError(f"run_id must be a non-empty name without slashes or spaces, got {self.run_id!r}")
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        if self.outcome not in OUTCOMES:
            raise ValueError(f"outcome must be one of {OUTCOMES}, got {self.outcome!r}")
        object.__setattr__(self, "format_version", str(self.format_version))
        if self.format_version not in READABLE_VERSIONS:
            raise ValueError(
                f"recording format v{self.format_version} is not supported by nistbench {__version__} "
                f"(reads v{' and v'.join(READABLE_VERSIONS)})"
            )


@dataclass(frozen=True)
class TaskInfo(_Record):
    """The insertion task: part and hole dimensions in metres (round: (diameter,), rectangular: (x, y))."""

    metadata_name: ClassVar[str] = "task"

    name: str
    family: str  # "round-peg", "rect-peg" or "connector"
    part_dims_m: tuple[float, ...]
    hole_dims_m: tuple[float, ...]
    clearance_m: float
    part_length_m: float
    insertion_depth_m: float
    description: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "part_dims_m", tuple(float(v) for v in self.part_dims_m))
        object.__setattr__(self, "hole_dims_m", tuple(float(v) for v in self.hole_dims_m))
        if any(v <= 0 for v in (*self.part_dims_m, *self.hole_dims_m, self.part_length_m, self.insertion_depth_m)):
            raise ValueError("task dimensions must be positive (metres)")
        if self.clearance_m < 0:
            raise ValueError("clearance_m must be >= 0")
