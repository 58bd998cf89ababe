"""Room kinds and furniture placement: which objects a room holds and where they stand.

Objects are placed one by one as oriented rectangles on the floor plan, rejecting any overlap (with a
gap, so objects stay geometrically separable from each other and from the walls). Wall objects stand with
their back to a wall, free objects anywhere with a random heading, monitors on a desk or table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from loaders.synthetic.furniture import Furniture

WALL_GAP = 0.03  # metres between a wall object and its wall
OBJECT_GAP = 0.06  # minimum gap between two objects' footprints
CAMERA_MARGIN = 1.0  # the camera loop stays this far from the walls; only low objects may stand near it


@dataclass(frozen=True)
class RoomKind:
    size_x: tuple[float, float]
    size_y: tuple[float, float]
    height: tuple[float, float]
    required: tuple[str, ...]
    pool: tuple[str, ...]  # drawn from (with repetition) after the required ones
    num_objects: int
    floors: tuple[str, ...]  # floor materials
    frames: int = 120
    width: int = 640
    height_px: int = 480


ROOM_SPECS: dict[str, RoomKind] = {
    "living_room": RoomKind(
        (5.0, 6.2),
        (4.2, 5.2),
        (2.5, 2.8),
        ("sofa", "table", "bookshelf", "lamp"),
        (
            "chair",
            "chair",
            "armchair",
            "cabinet",
            "trash can",
            "armchair",
            "lamp",
            "desk",
            "monitor",
            "bookshelf",
            "table",
        ),
        10,
        ("wood", "wood", "marble"),
    ),
    "bedroom": RoomKind(
        (4.2, 5.2),
        (3.8, 4.6),
        (2.4, 2.7),
        ("bed", "cabinet", "lamp"),
        ("desk", "monitor", "chair", "armchair", "bookshelf", "trash can", "cabinet", "lamp"),
        9,
        ("wood", "wood", "fabric"),
    ),
    "office": RoomKind(
        (5.0, 6.5),
        (4.2, 5.4),
        (2.6, 3.0),
        ("desk", "monitor", "chair", "desk", "monitor", "chair"),
        ("bookshelf", "cabinet", "trash can", "table", "chair", "lamp", "armchair", "cabinet"),
        11,
        ("wood", "marble", "fabric"),
    ),
    "laundry": RoomKind(
        (3.8, 4.6),
        (3.4, 4.2),
        (2.4, 2.6),
        ("washing machine", "cabinet", "trash can"),
        ("washing machine", "cabinet", "table", "chair", "bookshelf", "lamp"),
        7,
        ("marble", "marble", "wood"),
    ),
    "small": RoomKind(
        (3.4, 3.8),
        (3.0, 3.4),
        (2.4, 2.5),
        ("table", "chair", "cabinet", "lamp"),
        ("trash can", "armchair", "bookshelf", "chair"),
        4,
        ("wood", "marble"),
        frames=30,
        width=320,
        height_px=240,
    ),
}


@dataclass
class Placement:
    furniture: Furniture
    yaw: float  # rotation about z of the local frame
    position: np.ndarray  # (3,) world position of the local origin
    host: Placement | None = None  # what it stands on (None: the floor)


def choose_classes(kind: RoomKind, rng: np.random.Generator, num_objects: int | None) -> list[str]:
    """The object classes for one room: the kind's required ones first, then random draws from its pool."""
    n = kind.num_objects if num_objects is None else num_objects
    classes = list(kind.required[:n])
    while len(classes) < n:
        classes.append(str(rng.choice(kind.pool)))
    return classes


def _corners(center: np.ndarray, half: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    axes = np.array([[c, s], [-s, c]])  # local x and y in world
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
    return center + (signs * half) @ axes


def _overlap(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Separating-axis test between two convex quads (4, 2), treating them as `gap` larger."""
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
            pa, pb = a @ axis, b @ axis
            if pa.max() + gap <= pb.min() or pb.max() + gap <= pa.min():
                return False
    return True


def _footprint(f: Furniture) -> tuple[np.ndarray, np.ndarray]:
    """Centre offset and half extents of the furniture's true xy bounds in its local frame."""
    verts = np.concatenate([p.vertices for p in f.parts])
    lo, hi = verts[:, :2].min(0), verts[:, :2].max(0)
    return (lo + hi) / 2, (hi - lo) / 2


class FloorPlan:
    """Occupied rectangles of one room; proposes placements and rejects overlapping ones."""

    def __init__(self, size: tuple[float, float], rng: np.random.Generator) -> None:
        self.size = np.asarray(size, dtype=np.float64)
        self.rng = rng
        self.quads: list[np.ndarray] = []
        self.placed: list[Placement] = []

    def _free(self, quad: np.ndarray) -> bool:
        if (quad < -1e-9).any() or (quad > self.size + 1e-9).any():
            return False
        return not any(_overlap(quad, other, OBJECT_GAP) for other in self.quads)

    def _accept(
        self,
        f: Furniture,
        yaw: float,
        centre: np.ndarray,
        offset: np.ndarray,
        half: np.ndarray,
        z: float = 0.0,
    ) -> Placement | None:
        quad = _corners(centre, half + 1e-3, yaw)
        if not self._free(quad):
            return None
        c, s = np.cos(yaw), np.sin(yaw)
        origin = centre - np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])
        placement = Placement(f, yaw, np.array([origin[0], origin[1], z]))
        self.quads.append(quad)
        self.placed.append(placement)
        return placement

    def place(self, f: Furniture, tries: int = 200) -> Placement | None:
        """Place `f` by its placement rule; None when no free spot is found."""
        offset, half = _footprint(f)
        for _ in range(tries):
            proposal = self._propose(f.placement, half)
            if proposal is None:
                return None
            yaw, centre = proposal
            placed = self._accept(f, yaw, centre, offset, half)
            if placed is not None:
                return placed
        return None

    def _propose(self, rule: str, half: np.ndarray) -> tuple[float, np.ndarray] | None:
        rng, (sx, sy) = self.rng, self.size
        if rule in ("wall", "corner"):
            wall = int(rng.integers(4))
            # yaw so that local +y (the back) points into the wall: walls y=0, x=sx, y=sy, x=0
            yaw = (np.pi, -np.pi / 2, 0.0, np.pi / 2)[wall]
            along = sx if wall in (0, 2) else sy
            lo, hi = half[0] + WALL_GAP, along - half[0] - WALL_GAP
            if hi < lo:
                return None
            t = float(rng.choice([lo, hi])) if rule == "corner" else rng.uniform(lo, hi)
            depth = half[1] + WALL_GAP
            centre = {0: (t, depth), 1: (sx - depth, t), 2: (t, sy - depth), 3: (depth, t)}[wall]
            return yaw, np.array(centre, dtype=np.float64)
        # free: somewhere inside, away from the walls by more than a walkway for low objects
        margin = max(half) + 0.3
        if sx - 2 * margin <= 0 or sy - 2 * margin <= 0:
            return None
        centre = np.array([rng.uniform(margin, sx - margin), rng.uniform(margin, sy - margin)])
        return rng.uniform(-np.pi, np.pi), centre

    def place_on(self, f: Furniture, host: Placement, gap: float = 0.01) -> Placement:
        """Stand `f` on the top of `host` (a desk or table), facing the host's front, `gap` above it."""
        offset, half = _footprint(f)
        h_offset, h_half = _footprint(host.furniture)
        yaw = host.yaw
        room_to_host = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        slack = np.maximum(h_half - half - 0.03, 0.0)
        local = h_offset + np.array([self.rng.uniform(-slack[0], slack[0]) * 0.6, slack[1] * 0.5])
        centre = host.position[:2] + room_to_host @ local
        origin = centre - room_to_host @ offset
        placement = Placement(f, yaw, np.array([origin[0], origin[1], host.furniture.top_height + gap]), host)
        self.placed.append(placement)
        return placement

    def place_near(self, f: Furniture, host: Placement, tries: int = 40) -> Placement | None:
        """Place a chair at the front or sides of `host`, facing it."""
        offset, half = _footprint(f)
        h_offset, h_half = _footprint(host.furniture)
        c, s = np.cos(host.yaw), np.sin(host.yaw)
        to_world = np.array([[c, -s], [s, c]])
        sides = [0] if host.furniture.placement == "wall" else [0, 1, 2, 3]
        for _ in range(tries):
            side = int(self.rng.choice(sides))
            # side 0: in front (-y), 1: behind (+y), 2: left (-x), 3: right (+x), in host-local coordinates
            dist = (
                {0: h_half[1], 1: h_half[1], 2: h_half[0], 3: h_half[0]}[side] + half[1] + OBJECT_GAP + 0.02
            )
            span = h_half[0] if side in (0, 1) else h_half[1]
            t = self.rng.uniform(-span * 0.6, span * 0.6)
            local = {0: (t, -dist), 1: (t, dist), 2: (-dist, t), 3: (dist, t)}[side]
            centre = host.position[:2] + to_world @ (h_offset + np.array(local))
            # chair faces the host: its back (+y local) points away from the host
            away = centre - (host.position[:2] + to_world @ h_offset)
            yaw = float(np.arctan2(away[1], away[0]) - np.pi / 2) + self.rng.normal(0, 0.1)
            placed = self._accept(f, yaw, centre, offset, half)
            if placed is not None:
                return placed
        return None
