"""A TF tree read from a bag's /tf and /tf_static, and lookups of one frame's pose in another at given times.

Each edge is the transform T_parent_child (the child's pose in its parent: translation in m, unit quaternion
x y z w) over time. A static edge (from /tf_static, or a /tf edge with one message) is constant; a moving edge is
interpolated at a time t between its messages, linearly for the translation and by slerp for the rotation, and
is not defined outside [its first, its last] message time (no extrapolation). The pose of ``child`` in
``parent`` is T_parent_child = inv(T_lca_parent) T_lca_child, each side the product of the edges from the two
frames' lowest common ancestor down to the frame. A pose (p, R) composes as (p1, R1)(p2, R2) = (p1 + R1 p2, R1 R2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nistbench.io.bagmap import BagError


@dataclass
class Edge:
    """T_parent_child over time: ``t_ns`` (N,), ``translation_m`` (N, 3), ``rotation_xyzw`` (N, 4)."""

    parent: str
    child: str
    static: bool
    t_ns: list[int] = field(default_factory=list)
    translation_m: list[tuple[float, float, float]] = field(default_factory=list)
    rotation_xyzw: list[tuple[float, float, float, float]] = field(default_factory=list)

    @property
    def moving(self) -> bool:
        return not self.static and len(set(self.t_ns)) > 1


class TfTree:
    """Edges added message by message (:meth:`add`), then looked up (:meth:`lookup`)."""

    def __init__(self) -> None:
        self.edges: dict[str, Edge] = {}  # by child frame: a frame has one parent

    def add(self, parent: str, child: str, t_ns: int, translation_m, rotation_xyzw, *, static: bool) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        edge = self.edges.get(child)
        if edge is None:
            edge = self.edges[child] = Edge(parent, child, static)
        elif edge.parent != parent:
            raise BagError(f"TF frame {child!r} has two parents, {edge.parent!r} and {parent!r}")
        if static:  # /tf_static holds the latest value of each static transform
            edge.static = True
            edge.t_ns, edge.translation_m, edge.rotation_xyzw = [], [], []
        edge.t_ns.append(int(t_ns))
        edge.translation_m.append(tuple(map(float, translation_m)))
        edge.rotation_xyzw.append(tuple(map(float, rotation_xyzw)))

    @property
    def frames(self) -> list[str]:
        return sorted({*self.edges, *(e.parent for e in self.edges.values())})

    def root(self, frame: str) -> str:
        seen = set()
        while frame in self.edges:
            if frame in seen:
                raise BagError(f"TF has a cycle through frame {frame!r}")
            seen.add(frame)
            frame = self.edges[frame].parent
        return frame

    @property
    def roots(self) -> list[str]:
        return sorted({self.root(f) for f in self.frames})

    def chain(self, frame: str) -> list[Edge]:
        """The edges from ``frame`` up to its root, nearest first."""
        out = []
        while frame in self.edges:
            out.append(self.edges[frame])
            frame = out[-1].parent
        return out

    def path(self, parent: str, child: str) -> tuple[list[Edge], list[Edge]]:
        """(edges from ``parent`` up to the common ancestor, edges from ``child`` up to it); BagError naming both
        frames and the tree's roots when there is none."""
        frames = self.frames
        for frame in (parent, child):
            if frame not in frames:
                listing = ", ".join(frames) or "none"
                raise BagError(f"pose: TF frame {frame!r} is not in /tf or /tf_static (frames: {listing})")
        up, down = self.chain(parent), self.chain(child)
        up_frames = [parent, *(e.parent for e in up)]
        down_frames = [child, *(e.parent for e in down)]
        common = next((f for f in up_frames if f in down_frames), None)
        if common is None:
            raise BagError(f"pose: no TF path from {parent!r} to {child!r}: {parent!r} is under root "
                           f"{up_frames[-1]!r}, {child!r} under root {down_frames[-1]!r} (the tree's roots: "
                           f"{', '.join(self.roots)})")
        return up[:up_frames.index(common)], down[:down_frames.index(common)]

    def moving_edges(self, parent: str, child: str) -> list[Edge]:
        up, down = self.path(parent, child)
        return [e for e in (*up, *down) if e.moving]

    def lookup(self, parent: str, child: str, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pose of ``child`` in ``parent`` at each time of ``t_ns`` (T,): positions (T, 3) in m and unit
        quaternions (T, 4) x y z w. Every time must lie within each moving edge's messages (see
        :meth:`covered`)."""
        t_ns = np.asarray(t_ns, dtype=np.int64)
        if t_ns.ndim != 1 or not len(t_ns):
            raise ValueError(f"lookup needs a (T,) array of times, T >= 1, got shape {t_ns.shape}")
        up, down = self.path(parent, child)
        p_up, r_up = self._compose(up, t_ns)
        p_down, r_down = self._compose(down, t_ns)
        inv = r_up.inv()
        position = inv.apply(p_down - p_up)
        rotation = inv * r_down
        return position.reshape(len(t_ns), 3), rotation.as_quat().reshape(len(t_ns), 4)

    def covered(self, parent: str, child: str) -> tuple[int, int] | None:
        """[first, last] time (ns) at which every moving edge of the lookup is defined; None if all are static."""
        moving = self.moving_edges(parent, child)
        if not moving:
            return None
        return max(min(e.t_ns) for e in moving), min(max(e.t_ns) for e in moving)

    @staticmethod
    def _compose(edges: list[Edge], t_ns: np.ndarray):
        """The product of ``edges`` listed nearest-the-frame first: the frame's pose in the top edge's parent."""
        from scipy.spatial.transform import Rotation

        n = len(t_ns)
        position = np.zeros((n, 3))
        rotation = Rotation.from_quat(np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
        for edge in edges:  # T_top_frame = T_e(k) ... T_e(1): apply each parent's edge on the left
            p_e, r_e = _edge_at(edge, t_ns)
            position = p_e + r_e.apply(position)
            rotation = r_e * rotation
        return position, rotation


def _edge_at(edge: Edge, t_ns: np.ndarray):
    """The edge's translation (T, 3) and rotation (a Rotation of T) at ``t_ns``."""
    from scipy.spatial.transform import Rotation, Slerp

    n = len(t_ns)
    if not edge.moving:
        return np.tile(edge.translation_m[-1], (n, 1)), Rotation.from_quat(np.tile(edge.rotation_xyzw[-1], (n, 1)))
    times = np.asarray(edge.t_ns, dtype=np.int64)
    order = np.argsort(times, kind="stable")
    times = times[order]
    keep = np.append(times[1:] != times[:-1], True)  # of messages at one time, the last
    times = times[keep]
    translation = np.asarray(edge.translation_m, dtype=float)[order][keep]
    rotation = np.asarray(edge.rotation_xyzw, dtype=float)[order][keep]
    rel = (t_ns - times[0]).astype(float)
    knots = (times - times[0]).astype(float)
    position = np.column_stack([np.interp(rel, knots, translation[:, j]) for j in range(3)])
    return position, Slerp(knots, Rotation.from_quat(rotation))(rel)
