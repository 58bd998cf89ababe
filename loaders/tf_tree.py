"""A small offline TF buffer with tf2's lookup rules.

Each edge is `T_parent_child` (the child's pose in the parent, as in `geometry_msgs/TransformStamped`).
Static edges (from `/tf_static`) hold at all times. Dynamic edges are looked up between the two samples
that bracket the requested time: translation linearly interpolated, rotation slerped. A time outside an
edge's samples, or inside a gap much longer than the edge's usual period, is refused — never
extrapolated. Frame ids are compared without a leading '/'.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation


class TfLookupError(LookupError):
    """A transform is not available (base class)."""


class TfConnectError(TfLookupError):
    """The two frames are not in one tree at all."""


class TfExtrapolationError(TfLookupError):
    """The frames are connected, but a dynamic edge has no samples bracketing the requested time."""


def clean_frame(frame_id: str) -> str:
    """Frame id without the ROS 1 leading '/' and surrounding spaces."""
    return frame_id.strip().lstrip("/")


def make_transform(translation, quaternion_xyzw) -> np.ndarray:
    """4×4 matrix from a translation and an (x, y, z, w) quaternion (normalised here)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(quaternion_xyzw, dtype=np.float64)).as_matrix()
    T[:3, 3] = np.asarray(translation, dtype=np.float64)
    return T


def split_transform(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translation, quaternion xyzw) of a 4×4 rigid transform."""
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions along the shorter arc."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly parallel: normalised lerp is exact enough
        q = q0 + alpha * (q1 - q0)
    else:
        theta = np.arccos(dot)
        q = (np.sin((1 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / np.sin(theta)
    return q / np.linalg.norm(q)


@dataclass
class _Edge:
    parent: str
    static: bool = False
    # samples packed flat (stamp; tx ty tz qx qy qz qw) so a long log costs 64 bytes per sample
    stamps: array = field(default_factory=lambda: array("q"))
    values: array = field(default_factory=lambda: array("d"))
    _sorted: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    period_ns: float = 0.0  # median sample spacing, set by arrays()

    def add(self, stamp: int, t: np.ndarray, q: np.ndarray) -> None:
        self.stamps.append(int(stamp))
        self.values.extend(np.concatenate([t, q]).tolist())
        self._sorted = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(stamps, translations, quaternions) sorted by stamp; for a repeated stamp the last sample wins."""
        if self._sorted is None:
            stamps = np.frombuffer(self.stamps, dtype=np.int64)
            values = np.frombuffer(self.values, dtype=np.float64).reshape(-1, 7)
            order = np.argsort(stamps, kind="stable")
            stamps = stamps[order]
            keep = np.append(stamps[1:] != stamps[:-1], True)  # last of each run of equal stamps
            values = values[order[keep]]
            self._sorted = (stamps[keep], values[:, :3], values[:, 3:])
            self.period_ns = float(np.median(np.diff(self._sorted[0]))) if len(self._sorted[0]) > 1 else 0.0
        return self._sorted


class TfBuffer:
    """Transforms between frames over time; `lookup(target, source, t)` → `T_target_source`."""

    def __init__(self, min_gap_ns: int = 200_000_000, gap_factor: float = 5.0) -> None:
        # A dynamic edge is interpolated over a gap only when the gap is at most
        # max(min_gap_ns, gap_factor × the edge's median sample period).
        self._edges: dict[str, _Edge] = {}
        self.min_gap_ns = int(min_gap_ns)
        self.gap_factor = float(gap_factor)

    # --- filling -------------------------------------------------------------------------------
    def add(self, parent: str, child: str, stamp_ns: int, translation, quaternion_xyzw, static: bool = False):
        """Add one sample of T_parent_child. A static sample replaces any earlier samples of the edge."""
        parent, child = clean_frame(parent), clean_frame(child)
        if not parent or not child or parent == child:
            return
        q = np.asarray(quaternion_xyzw, dtype=np.float64)
        norm = np.linalg.norm(q)
        if not np.isfinite(norm) or norm < 1e-9:
            return
        t = np.asarray(translation, dtype=np.float64)
        edge = self._edges.get(child)
        if static:
            edge = self._edges[child] = _Edge(parent=parent, static=True)
        elif edge is not None and edge.static:
            return  # a static edge is not overridden by dynamic samples
        elif edge is None or edge.parent != parent:  # new edge, or re-parented: the latest parent wins
            edge = self._edges[child] = _Edge(parent=parent)
        edge.add(stamp_ns, t, q / norm)

    def add_matrix(self, parent: str, child: str, stamp_ns: int, T: np.ndarray, static: bool = False):
        t, q = split_transform(T)
        self.add(parent, child, stamp_ns, t, q, static=static)

    def remove_edge(self, child: str) -> None:
        self._edges.pop(clean_frame(child), None)

    # --- structure -----------------------------------------------------------------------------
    def frames(self) -> list[str]:
        names = set(self._edges)
        names.update(e.parent for e in self._edges.values())
        return sorted(names)

    def __contains__(self, frame: str) -> bool:
        frame = clean_frame(frame)
        return frame in self._edges or any(e.parent == frame for e in self._edges.values())

    def __len__(self) -> int:
        return len(self._edges)

    def edges(self) -> list[tuple[str, str, bool, int]]:
        """(parent, child, static, number of samples) per edge."""
        return [(e.parent, c, e.static, len(e.arrays()[0])) for c, e in sorted(self._edges.items())]

    def path_to_root(self, frame: str) -> list[str]:
        """[frame, parent, grandparent, …, root]."""
        path = [clean_frame(frame)]
        while path[-1] in self._edges:
            parent = self._edges[path[-1]].parent
            if parent in path:  # a cycle: stop rather than loop forever
                break
            path.append(parent)
        return path

    def root_of(self, frame: str) -> str:
        return self.path_to_root(frame)[-1]

    def is_dynamic_path(self, frame: str) -> bool:
        """Whether any edge between `frame` and its root is dynamic."""
        return any(not self._edges[f].static for f in self.path_to_root(frame)[:-1])

    def time_range(self, frame: str, target: str | None = None) -> tuple[int, int] | None:
        """[first, last] stamp at which every dynamic edge from `frame` up to `target` (default: the
        root) has samples, or None when the path is static."""
        lo, hi = None, None
        for f in self.path_to_root(frame)[:-1]:
            if target is not None and f == clean_frame(target):
                break
            edge = self._edges[f]
            if edge.static:
                continue
            stamps = edge.arrays()[0]
            lo = int(stamps[0]) if lo is None else max(lo, int(stamps[0]))
            hi = int(stamps[-1]) if hi is None else min(hi, int(stamps[-1]))
        return None if lo is None else (lo, hi)

    # --- lookups -------------------------------------------------------------------------------
    def _edge_at(self, child: str, t: int) -> np.ndarray:
        edge = self._edges[child]
        stamps, ts, qs = edge.arrays()
        if edge.static:
            return make_transform(ts[-1], qs[-1])
        if t == 0:  # tf2: time 0 means "latest"
            t = int(stamps[-1])
        if t < stamps[0] or t > stamps[-1]:
            raise TfExtrapolationError(
                f"{edge.parent} → {child} has samples only in [{stamps[0]}, {stamps[-1]}] ns, not at {t}"
            )
        i = int(np.searchsorted(stamps, t, side="right")) - 1
        if stamps[i] == t:
            return make_transform(ts[i], qs[i])
        gap = int(stamps[i + 1] - stamps[i])
        limit = max(self.min_gap_ns, self.gap_factor * edge.period_ns)
        if gap > limit:
            raise TfExtrapolationError(
                f"{edge.parent} → {child} has a {gap / 1e9:.3f} s gap in its samples around {t} ns"
            )
        alpha = (t - int(stamps[i])) / gap
        trans = (1 - alpha) * ts[i] + alpha * ts[i + 1]
        return make_transform(trans, slerp(qs[i], qs[i + 1], alpha))

    def _to_ancestor(self, frame: str, ancestor: str, t: int) -> np.ndarray:
        """T_ancestor_frame by composing edges up the tree."""
        T = np.eye(4)
        f = frame
        while f != ancestor:
            T = self._edge_at(f, t) @ T
            f = self._edges[f].parent
        return T

    def lookup(self, target: str, source: str, t_ns: int) -> np.ndarray:
        """T_target_source at time t_ns (maps points in `source` to `target`).

        Raises TfConnectError when the frames are not in one tree and TfExtrapolationError when a
        dynamic edge on the way has no samples bracketing t_ns.
        """
        target, source = clean_frame(target), clean_frame(source)
        if target == source:
            return np.eye(4)
        up_source = self.path_to_root(source)
        up_target = self.path_to_root(target)
        common = next((f for f in up_source if f in set(up_target)), None)
        if common is None:
            raise TfConnectError(
                f"frames {source!r} and {target!r} are not connected; known frames: {', '.join(self.frames())}"
            )
        T_common_source = self._to_ancestor(source, common, t_ns)
        T_common_target = self._to_ancestor(target, common, t_ns)
        return np.linalg.inv(T_common_target) @ T_common_source
