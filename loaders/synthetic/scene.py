"""`make_scene`: one procedural room (structure + furniture), its ground truth, camera path and renderer."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from loaders.synthetic import furniture, shapes
from loaders.synthetic.camera import intrinsics, look_at_trajectory, perturb_poses
from loaders.synthetic.catalog import (
    COLOR_LABELS,
    MATERIALS,
    OBJECT_LABELS,
    PART_LABELS,
    ROOM_KINDS,
)
from loaders.synthetic.furniture import Furniture, Style, build, pick_style, vary_rgb
from loaders.synthetic.layout import ROOM_SPECS, FloorPlan, Placement, choose_classes
from loaders.synthetic.materials import PATTERN_PLAIN, PATTERN_PLANKS, PATTERN_TILES
from loaders.synthetic.render import Lighting, Renderer, TextureTable
from loaders.synthetic.sensor import KinectSensor, incidence_angles, interpolate_pose, make_sensor
from search3d_rec.errors import InputError
from search3d_rec.scan import FrameInfo, GroundTruth, Mesh, Scan

FURNITURE_SPACING = 0.02  # metres between neighbouring vertices on furniture
STRUCTURE_SPACING = 0.03  # ... on floor, walls and ceiling
FPS = 30

# Placement order: big wall pieces first, then free pieces, chairs next to their tables, monitors last.
_PLACEMENT_ORDER = [
    "bed",
    "sofa",
    "desk",
    "bookshelf",
    "cabinet",
    "washing machine",
    "table",
    "armchair",
    "lamp",
    "trash can",
    "chair",
    "monitor",
]


# What an object that stands on furniture may stand on, in order of preference.
_HOSTS: dict[str, tuple[str, ...]] = {"monitor": ("desk", "table"), "lamp": ("cabinet", "table", "desk")}


@dataclass
class PartInfo:
    instance: int  # GroundTruth.part_instance id
    name: str  # part class
    material: str
    color: str


@dataclass
class ObjectInfo:
    instance: int  # GroundTruth.object_instance id
    cls: str
    parts: list[PartInfo]
    material: str  # of the object's largest part (what a caption like "a wooden chair" names)
    color: str
    yaw: float
    position: np.ndarray  # (3,) world position of the object's local origin (bottom centre of its footprint)
    standing_on: int = -1  # instance of the furniture it stands on (a monitor on a desk); -1: the floor


@dataclass
class _Surface:
    """One connected piece of the mesh with its texture frame, before concatenation."""

    vertices: np.ndarray
    faces: np.ndarray
    style: Style
    axes: np.ndarray  # (3, 3) texture axes (columns) in world
    origin: np.ndarray
    pattern: int = PATTERN_PLAIN
    object_instance: int = -1
    part_instance: int = -1
    object_class: int = -1
    part_class: int = -1


@dataclass
class SyntheticScene:
    """A procedural room with exact ground truth; frames are rendered on demand."""

    kind: str
    seed: int
    mesh: Mesh
    gt: GroundTruth
    K: np.ndarray
    width: int
    height: int
    poses: list[np.ndarray]  # true cam_to_world used for rendering
    reported_poses: list[np.ndarray]  # what `scan()` reports: poses plus `pose_noise`
    objects: list[ObjectInfo]
    room_size: tuple[float, float, float]
    depth_noise: float = 0.0
    pose_noise: float = 0.0
    sensor: KinectSensor | None = None  # None: exact depth and clean colour
    face_surface: np.ndarray = field(repr=False, default=None)
    textures: TextureTable = field(repr=False, default=None)
    lighting: Lighting = field(default_factory=Lighting)
    _renderer: Renderer | None = field(repr=False, default=None)
    _last_cast: tuple[int, dict] | None = field(repr=False, default=None)
    _labels_by_surface: dict[str, np.ndarray] | None = field(repr=False, default=None)

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            self._renderer = Renderer(
                self.mesh.vertices, self.mesh.faces, self.face_surface, self.textures, self.lighting
            )
        return self._renderer

    def __len__(self) -> int:
        return len(self.poses)

    def _pose(self, i: int) -> np.ndarray:
        if not 0 <= i < len(self.poses):
            raise InputError(f"frame {i} out of range: this synthetic scene has {len(self.poses)} frames")
        return self.poses[i]

    def _cast(self, i: int) -> dict[str, np.ndarray]:
        """Ray hits of frame i; the last frame's are kept, since colour and labels are often asked together."""
        cached = self._last_cast  # read once: safe when frames are rendered from several threads
        if cached is not None and cached[0] == i:
            return cached[1]
        cast = self.renderer.cast(self.K, self._pose(i), self.width, self.height)
        self._last_cast = (i, cast)
        return cast

    def render(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(colour uint8 RGB HxWx3, depth float32 HxW metres, 0 = no hit) of frame i."""
        cast = self._cast(i)
        color = self.renderer.shade(cast, float(self.K[0, 0]))
        if self.sensor is not None:
            return self._sensor_frame(i, cast, color)
        depth = cast["t"].reshape(self.height, self.width).copy()
        if self.depth_noise > 0:
            rng = np.random.default_rng([self.seed, i, 1])
            noisy = depth + rng.normal(0.0, 1.0, depth.shape).astype(np.float32) * self.depth_noise * depth**2
            depth = np.where(depth > 0, np.maximum(noisy, 1e-3), 0.0).astype(np.float32)
        return color, depth

    def _sensor_frame(self, i: int, cast: dict, color: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Colour and depth of frame i through the sensor model (depth rendered `depth_lag` frames late)."""
        sensor, shape = self.sensor, (self.height, self.width)
        rng = np.random.default_rng([self.seed, i, 2])
        if sensor.depth_lag > 0:
            later = i + sensor.depth_lag
            a = self.poses[min(int(later), len(self.poses) - 1)]
            b = self.poses[min(int(later) + 1, len(self.poses) - 1)]
            pose = interpolate_pose(a, b, later - int(later))
            cast = self.renderer.cast(self.K, pose, self.width, self.height)
        incidence = incidence_angles(cast["rays"], cast["normal"], cast["hit"]).reshape(shape)
        depth = sensor.degrade_depth(cast["t"].reshape(shape), incidence, self.width / 640.0, rng)
        return sensor.degrade_color(color, rng), depth

    def render_labels(self, i: int) -> dict[str, np.ndarray]:
        """Per-pixel ground truth of frame i (H×W int32, -1 = structure or no hit): object_instance,
        part_instance, object_class, part_class, material, color_name (as in `gt`), face, and vertex
        (the hit triangle's nearest corner)."""
        cast = self._cast(i)
        face = cast["face"]
        hit = face >= 0
        uv = cast["uv"][hit]
        corner = np.where(uv[:, 0] > uv[:, 1], 1, 2)
        corner[1.0 - uv[:, 0] - uv[:, 1] >= np.maximum(uv[:, 0], uv[:, 1])] = 0
        vertex = np.full(face.shape, -1, dtype=np.int32)
        vertex[hit] = self.mesh.faces[face[hit], corner]
        surface = self.face_surface[face[hit]]
        out = {"face": face.astype(np.int32), "vertex": vertex}
        for name, per_surface in self._surface_labels().items():
            values = np.full(face.shape, -1, dtype=np.int32)
            values[hit] = per_surface[surface]
            out[name] = values
        return {k: v.reshape(self.height, self.width) for k, v in out.items()}

    def _surface_labels(self) -> dict[str, np.ndarray]:
        """Ground-truth label of each surface (labels are constant over a surface)."""
        if self._labels_by_surface is None:
            first_vertex = self.mesh.faces[
                np.searchsorted(self.face_surface, np.arange(self.face_surface.max() + 1)), 0
            ]
            self._labels_by_surface = {
                name: getattr(self.gt, name)[first_vertex].astype(np.int32)
                for name in (
                    "object_instance",
                    "part_instance",
                    "object_class",
                    "part_class",
                    "material",
                    "color_name",
                )
            }
        return self._labels_by_surface

    def scan(self, source: str = "") -> Scan:
        """The scene as a lazily rendered `Scan` (30 Hz timestamps, mesh and ground truth attached)."""
        infos = [
            FrameInfo(
                index=i,
                timestamp=int(round(i * 1e9 / FPS)),
                K=self.K.copy(),
                cam_to_world=pose.copy(),
                width=self.width,
                height=self.height,
                name=f"frame_{i:05d}",
            )
            for i, pose in enumerate(self.reported_poses)
        ]
        metadata = {
            "kind": self.kind,
            "seed": self.seed,
            "frames": len(self.poses),
            "width": self.width,
            "height": self.height,
            "objects": len(self.objects),
            "depth_noise": self.depth_noise,
            "pose_noise": self.pose_noise,
            "sensor": "clean" if self.sensor is None else "kinect",
            "depth_lag": 0.0 if self.sensor is None else self.sensor.depth_lag,
            "room_size": list(self.room_size),
            "fps": FPS,
        }
        return Scan(
            name=f"synthetic-{self.kind}-seed{self.seed}",
            source=source or f"synthetic:{self.kind}?seed={self.seed}",
            infos=infos,
            read_pixels=lambda info: self.render(info.index),
            mesh=self.mesh,
            gt=self.gt,
            metadata=metadata,
            loader="synthetic",
            pose_source="ground truth" if self.pose_noise == 0 else "ground truth + noise",
        )


def _check_args(
    kind: str,
    seed: int,
    frames: int,
    width: int,
    height: int,
    num_objects: int | None,
    depth_noise: float,
    pose_noise: float,
) -> None:
    if kind not in ROOM_SPECS:
        raise InputError(f"unknown synthetic room kind {kind!r}; choose one of: {', '.join(ROOM_KINDS)}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"synthetic seed must be a non-negative integer, got {seed!r}")
    if frames < 1 or frames > 100_000:
        raise InputError(f"synthetic frames must be between 1 and 100000, got {frames}")
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise InputError(f"synthetic image size must be 16..4096 pixels per side, got {width}x{height}")
    if num_objects is not None and not 1 <= num_objects <= 40:
        raise InputError(f"synthetic objects must be between 1 and 40, got {num_objects}")
    if depth_noise < 0 or pose_noise < 0:
        raise InputError("synthetic depth_noise and pose_noise must be >= 0")


def _grain_axes(vertices: np.ndarray) -> np.ndarray:
    """Texture axes for a part in its local frame: texture x along the longest extent (wood grain)."""
    extent = vertices.max(0) - vertices.min(0)
    order = np.argsort(-extent, kind="stable")
    return np.eye(3)[:, order]


def _structure(
    size: tuple[float, float, float], rng: np.random.Generator, floor_material: str
) -> list[_Surface]:
    sx, sy, sz = size
    h = STRUCTURE_SPACING
    floor_colors = {
        "wood": ["brown", "brown", "beige"],
        "marble": ["white", "gray", "beige", "black"],
        "fabric": ["gray", "beige", "blue", "green", "red", "brown"],
    }[floor_material]
    floor_style = pick_style(rng, [floor_material], floor_colors)
    wall_style = pick_style(rng, ["plaster"])
    if wall_style.color not in ("white", "beige", "gray"):  # paint is pastel: mix towards white
        wall_style.rgb = 0.45 * wall_style.rgb + 0.55 * np.array([0.93, 0.93, 0.9])
    ceiling_style = Style("plaster", "white", vary_rgb(rng, "white"))
    pattern = {"wood": PATTERN_PLANKS, "marble": PATTERN_TILES}.get(floor_material, PATTERN_PLAIN)
    floor_yaw = float(rng.choice([0.0, np.pi / 2]))
    floor_axes = shapes.rotation_z(floor_yaw)
    eye = np.eye(3)
    floor_cls, wall_cls, ceil_cls = (OBJECT_LABELS.index(n) for n in ("floor", "wall", "ceiling"))
    surfaces = [
        _Surface(
            *shapes.plane((0, 0, 0), (sx, 0, 0), (0, sy, 0), h),
            floor_style,
            floor_axes,
            np.zeros(3),
            pattern,
            object_class=floor_cls,
        ),
        _Surface(
            *shapes.plane((0, 0, sz), (0, sy, 0), (sx, 0, 0), h),
            ceiling_style,
            eye,
            np.zeros(3),
            object_class=ceil_cls,
        ),
    ]
    corners = [(0, 0), (sx, 0), (sx, sy), (0, sy)]
    for k in range(4):
        a, b = np.array([*corners[k], 0.0]), np.array([*corners[(k + 1) % 4], 0.0])
        u, v = b - a, np.array([0.0, 0.0, sz])
        # normal u x v points into the room for counter-clockwise corners
        axes = np.stack(
            [u / np.linalg.norm(u), v / sz, np.cross(u, v) / np.linalg.norm(np.cross(u, v))], axis=1
        )
        surfaces.append(_Surface(*shapes.plane(a, u, v, h), wall_style, axes, a, object_class=wall_cls))
    return surfaces


def _furnish(
    kind: str, size: tuple[float, float, float], rng: np.random.Generator, num_objects: int | None
) -> list[Placement]:
    spec = ROOM_SPECS[kind]
    classes = choose_classes(spec, rng, num_objects)
    built = [build(c, rng, FURNITURE_SPACING) for c in classes]
    # things that stand on others go last, monitors before table lamps
    built.sort(key=lambda f: (f.placement == "on", f.cls != "monitor", _PLACEMENT_ORDER.index(f.cls)))
    plan = FloorPlan(size[:2], rng)
    hosts_used: set[int] = set()
    chaired: dict[int, int] = {}
    for f in built:
        placed = None
        if f.placement == "on":
            allowed = _HOSTS[f.cls]
            hosts = [
                p
                for p in plan.placed
                if p.furniture.cls in allowed and 0 < p.furniture.top_height < 1.2 and id(p) not in hosts_used
            ]
            hosts.sort(key=lambda p: allowed.index(p.furniture.cls))
            if hosts:
                placed = plan.place_on(f, hosts[0])
                hosts_used.add(id(hosts[0]))
            elif f.cls == "lamp":  # no furniture to stand on: a floor lamp instead
                plan.place(furniture.lamp(rng, FURNITURE_SPACING, variant="floor"))
        elif f.cls == "chair":
            hosts = [p for p in plan.placed if p.furniture.cls in ("desk", "table")]
            hosts.sort(key=lambda p: (chaired.get(id(p), 0), p.furniture.cls != "desk"))
            for host in hosts:
                if chaired.get(id(host), 0) >= (1 if host.furniture.cls == "desk" else 4):
                    continue
                placed = plan.place_near(f, host)
                if placed is not None:
                    chaired[id(host)] = chaired.get(id(host), 0) + 1
                    break
            if placed is None:
                placed = plan.place(f)
        else:
            placed = plan.place(f)
    return plan.placed


def _object_surfaces(placements: list[Placement]) -> tuple[list[_Surface], list[ObjectInfo]]:
    surfaces, objects = [], []
    part_id = 0
    instance_of = {id(p): i for i, p in enumerate(placements)}
    for instance, placement in enumerate(placements):
        f: Furniture = placement.furniture
        rotation = shapes.rotation_z(placement.yaw)
        cls = OBJECT_LABELS.index(f.cls)
        parts, sizes = [], []
        for part in f.parts:
            world = shapes.transform(part.vertices, rotation, placement.position)
            axes = rotation @ _grain_axes(part.vertices)
            origin = shapes.transform(part.vertices.min(0, keepdims=True), rotation, placement.position)[0]
            surfaces.append(
                _Surface(
                    world,
                    part.faces,
                    part.style,
                    axes,
                    origin,
                    object_instance=instance,
                    part_instance=part_id,
                    object_class=cls,
                    part_class=PART_LABELS.index(part.name),
                )
            )
            parts.append(PartInfo(part_id, part.name, part.style.material, part.style.color))
            sizes.append(len(part.vertices))
            part_id += 1
        main = parts[int(np.argmax(sizes))]
        objects.append(
            ObjectInfo(
                instance,
                f.cls,
                parts,
                main.material,
                main.color,
                placement.yaw,
                placement.position.copy(),
                standing_on=-1 if placement.host is None else instance_of[id(placement.host)],
            )
        )
    return surfaces, objects


def _assemble(
    surfaces: list[_Surface], rng: np.random.Generator
) -> tuple[Mesh, GroundTruth, np.ndarray, TextureTable]:
    counts = np.array([len(s.vertices) for s in surfaces])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    vertices = np.concatenate([s.vertices for s in surfaces])
    faces = np.concatenate([s.faces + start for s, start in zip(surfaces, starts, strict=True)])
    face_surface = np.repeat(np.arange(len(surfaces)), [len(s.faces) for s in surfaces])
    vertex_surface = np.repeat(np.arange(len(surfaces)), counts)

    def per_vertex(values: list[int]) -> np.ndarray:
        return np.asarray(values, dtype=np.int32)[vertex_surface]

    textures = TextureTable(
        material=np.array([MATERIALS.index(s.style.material) for s in surfaces]),
        base_rgb=np.stack([s.style.rgb for s in surfaces]),
        origin=np.stack([s.origin for s in surfaces]),
        axes=np.stack([s.axes for s in surfaces]),
        offset=rng.uniform([0.0, 0.2, 0.1], [64.0, 1.5, 1.0], (len(surfaces), 3)),
        pattern=np.array([s.pattern for s in surfaces]),
    )
    albedo = textures.albedo_at(vertex_surface, vertices, np.full(len(vertices), FURNITURE_SPACING))
    mesh = Mesh(vertices.astype(np.float32), faces.astype(np.int32), (albedo * 255 + 0.5).astype(np.uint8))
    gt = GroundTruth(
        object_instance=per_vertex([s.object_instance for s in surfaces]),
        part_instance=per_vertex([s.part_instance for s in surfaces]),
        object_class=per_vertex([s.object_class for s in surfaces]),
        part_class=per_vertex([s.part_class for s in surfaces]),
        material=per_vertex([MATERIALS.index(s.style.material) for s in surfaces]),
        color_name=per_vertex([COLOR_LABELS.index(s.style.color) for s in surfaces]),
        object_labels=list(OBJECT_LABELS),
        part_labels=list(PART_LABELS),
        material_labels=list(MATERIALS),
        color_labels=list(COLOR_LABELS),
    )
    return mesh, gt, face_surface, textures


def _object_centres(mesh: Mesh, gt: GroundTruth) -> np.ndarray:
    """(K, 3) bounding-box centre of each object instance."""
    ids = np.unique(gt.object_instance[gt.object_instance >= 0])
    centres = []
    for i in ids:
        p = mesh.vertices[gt.object_instance == i]
        centres.append((p.min(0) + p.max(0)) / 2)
    return np.array(centres, dtype=np.float64).reshape(-1, 3)


def make_scene(
    kind: str = "living_room",
    seed: int = 0,
    frames: int | None = None,
    width: int | None = None,
    height: int | None = None,
    num_objects: int | None = None,
    depth_noise: float = 0.0,
    pose_noise: float = 0.0,
    sensor: str | None = None,
    depth_lag: float = 0.0,
) -> SyntheticScene:
    """Build one procedural room. None picks the kind's default (120 frames at 640×480 for every kind but
    "small", which is 30 frames at 320×240 with 4 objects). `sensor="kinect"` renders frames through the
    depth-camera model of `loaders.synthetic.sensor` (`depth_lag`: depth that many frames behind colour);
    None keeps the exact renderer. The same arguments give identical output."""
    spec = ROOM_SPECS.get(kind)
    frames = frames if frames is not None else (spec.frames if spec else 120)
    width = width if width is not None else (spec.width if spec else 640)
    height = height if height is not None else (spec.height_px if spec else 480)
    _check_args(kind, seed, frames, width, height, num_objects, depth_noise, pose_noise)
    sensor_model = make_sensor(sensor, depth_lag)
    if sensor_model is not None and depth_noise > 0:
        raise InputError("synthetic depth_noise and sensor=kinect both add depth noise; give only one")
    streams = np.random.SeedSequence([int(seed), ROOM_KINDS.index(kind)]).spawn(5)
    layout_rng, style_rng, texture_rng, camera_rng, light_rng = (np.random.default_rng(s) for s in streams)
    size = (
        layout_rng.uniform(*spec.size_x),
        layout_rng.uniform(*spec.size_y),
        layout_rng.uniform(*spec.height),
    )
    size = tuple(float(round(v, 2)) for v in size)
    floor_material = str(style_rng.choice(spec.floors))
    placements = _furnish(kind, size, layout_rng, num_objects)
    object_surfaces, objects = _object_surfaces(placements)
    mesh, gt, face_surface, textures = _assemble(
        _structure(size, style_rng, floor_material) + object_surfaces, texture_rng
    )
    K = intrinsics(width, height)
    scene = SyntheticScene(
        kind,
        int(seed),
        mesh,
        gt,
        K,
        width,
        height,
        [],
        [],
        objects,
        size,
        float(depth_noise),
        float(pose_noise),
        sensor_model,
        face_surface,
        textures,
        Lighting.random(light_rng),
    )
    scene.renderer.bake_occlusion(mesh.vertices, light_rng)
    scene.poses = look_at_trajectory(
        size, frames, camera_rng, _object_centres(mesh, gt), scene.renderer.distance
    )
    scene.reported_poses = perturb_poses(scene.poses, pose_noise, np.random.default_rng([int(seed), 7]))
    return scene
