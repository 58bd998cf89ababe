"""Procedural rooms with exact ground truth — the built-in default input, test and benchmark data.

`make_scene(kind, seed, ...)` builds a room (floor, walls, ceiling) furnished with objects made of parts,
each part with a material and a named colour, a camera walk through it and a ray-casting renderer. The
loader "synthetic" opens URIs like ``synthetic``, ``synthetic:small`` or
``synthetic:bedroom?seed=3&frames=60&width=320&height=240&objects=6&depth_noise=0.01&pose_noise=0.005``;
``sensor=kinect`` (optionally ``&depth_lag=0.5``) renders through a structured-light depth-camera model
(axial and lateral noise, disparity quantisation, missing depth, colour exposure, white balance and blur).

Module map: catalog (vocabulary), shapes (dense primitives), furniture (part trees), materials (solid
textures), layout (room kinds, placement), camera (intrinsics, trajectory), render (ray casting),
scene (assembly, ground truth, `SyntheticScene`).
"""

from __future__ import annotations

from urllib.parse import parse_qsl

from loaders.spec import LoaderSpec
from loaders.synthetic.catalog import (
    COLORS,
    MATERIAL_ADJECTIVES,
    MATERIAL_COLORS,
    MATERIALS,
    OBJECT_PARTS,
    ROOM_KINDS,
    STRUCTURE_CLASSES,
    TRAIN_SEED_START,
)
from loaders.synthetic.scene import ObjectInfo, PartInfo, SyntheticScene, make_scene
from search3d_rec.errors import InputError
from search3d_rec.scan import Scan

DEFAULT_KIND = "living_room"

# URI query key -> (make_scene argument, type)
URI_KEYS: dict[str, tuple[str, type]] = {
    "seed": ("seed", int),
    "frames": ("frames", int),
    "width": ("width", int),
    "height": ("height", int),
    "objects": ("num_objects", int),
    "depth_noise": ("depth_noise", float),
    "pose_noise": ("pose_noise", float),
    "sensor": ("sensor", str),
    "depth_lag": ("depth_lag", float),
}


def is_synthetic_uri(uri: str) -> bool:
    """True for ``synthetic``, ``synthetic:<kind>`` and either with a ``?key=value`` query."""
    uri = str(uri)
    return uri == "synthetic" or uri.startswith(("synthetic:", "synthetic?"))


def _convert(key: str, value, kind: type):
    try:
        return kind(value)
    except (TypeError, ValueError):
        raise InputError(f"synthetic option {key}={value!r} is not a valid {kind.__name__}") from None


def parse_uri(uri: str) -> dict:
    """make_scene keyword arguments from a synthetic URI; InputError names the valid kinds and keys."""
    uri = str(uri)
    if not is_synthetic_uri(uri):
        raise InputError(f"not a synthetic URI: {uri!r}; use e.g. 'synthetic:living_room?seed=3'")
    rest = uri[len("synthetic") :]
    rest = rest[1:] if rest.startswith(":") else rest
    kind, _, query = rest.partition("?")
    kind = kind.strip("/") or DEFAULT_KIND
    if kind not in ROOM_KINDS:
        raise InputError(f"unknown synthetic room kind {kind!r}; choose one of: {', '.join(ROOM_KINDS)}")
    args: dict = {"kind": kind}
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError:
        raise InputError(
            f"malformed synthetic query {query!r}; write key=value pairs joined by '&'"
        ) from None
    for key, value in pairs:
        if key not in URI_KEYS:
            raise InputError(f"unknown synthetic option {key!r}; valid options: {', '.join(URI_KEYS)}")
        name, kind_type = URI_KEYS[key]
        args[name] = _convert(key, value, kind_type)
    return args


def _options_to_args(options: dict) -> dict:
    """Loader **options (URI key names, make_scene names, or 'kind') as make_scene arguments."""
    valid = {**URI_KEYS, **{name: (name, type_) for name, type_ in URI_KEYS.values()}, "kind": ("kind", str)}
    args = {}
    for key, value in options.items():
        if key not in valid:
            raise InputError(
                f"unknown synthetic option {key!r}; valid options: {', '.join([*URI_KEYS, 'kind'])}"
            )
        name, kind_type = valid[key]
        args[name] = value if value is None else _convert(key, value, kind_type)
    return args


def open_synthetic(uri: str = "synthetic", **options) -> Scan:
    """Open a synthetic room as a lazily rendered Scan; **options override the URI's query values."""
    args = parse_uri(uri)
    args.update({k: v for k, v in _options_to_args(options).items() if v is not None})
    return make_scene(**args).scan(source=str(uri))


LOADERS = (
    LoaderSpec(
        "synthetic",
        is_synthetic_uri,
        open_synthetic,
        "'synthetic' or 'synthetic:<kind>?seed=0&frames=120&width=640&height=480&objects=N' "
        f"(kinds: {', '.join(ROOM_KINDS)})",
        100,
    ),
)


__all__ = [
    "COLORS",
    "MATERIALS",
    "MATERIAL_ADJECTIVES",
    "MATERIAL_COLORS",
    "OBJECT_PARTS",
    "ROOM_KINDS",
    "STRUCTURE_CLASSES",
    "TRAIN_SEED_START",
    "ObjectInfo",
    "PartInfo",
    "SyntheticScene",
    "make_scene",
    "open_synthetic",
    "parse_uri",
    "is_synthetic_uri",
]
