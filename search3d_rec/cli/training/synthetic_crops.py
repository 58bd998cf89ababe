"""Training and benchmark data for the demo encoder: labelled crops cut from procedural rooms, the
closed vocabulary of that world, and captions phrased from the ground truth.

Object crops use the pipeline's own multi-level boxes (`search3d_rec.object_features.crops.crop_boxes`, levels 0–2 around
the object's visible pixels); part crops are the part's visible-pixel box grown once by 10 %, plus (for
robustness to the pipeline's 2D segments) crops of a sub-region of a part. Structure (floor, wall, ceiling)
gives a few crops too, so 'painted wall' or 'wooden floor' mean something. An object crop's material and
colour are the ones covering most of its visible pixels in that frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from search3d_rec.atomic import atomic_output
from search3d_rec.encoders.demo import Vocabulary
from search3d_rec.errors import InputError
from search3d_rec.object_features.crops import crop_boxes

log = logging.getLogger("search3d_rec")

KIND_OBJECT, KIND_PART, KIND_SUBPART, KIND_STRUCTURE = 0, 1, 2, 3
FUNCTION_WORDS = ["a", "an", "the", "of", "with", "made", "and", "in", "on", "from", "its", "this", "that",
                  "some", "object", "thing", "part", "piece"]


@dataclass
class World:
    """Label names of the synthetic rooms (from `loaders.synthetic`), indexable by the label arrays."""

    objects: list[str]  # object classes, then structure classes
    parts: list[str]
    materials: list[str]
    adjectives: dict[str, str]  # material -> adjective
    colors: list[str]
    object_parts: dict[str, list[str]]
    structure: list[str]

    @classmethod
    def load(cls) -> World:
        from loaders import synthetic as syn

        structure = list(getattr(syn, "STRUCTURE_CLASSES", ["floor", "wall", "ceiling"]))
        objects = list(syn.OBJECT_PARTS) + [s for s in structure if s not in syn.OBJECT_PARTS]
        parts = list(dict.fromkeys(p for ps in syn.OBJECT_PARTS.values() for p in ps))
        return cls(objects, parts, list(syn.MATERIALS), dict(syn.MATERIAL_ADJECTIVES), list(syn.COLORS),
                   {k: list(v) for k, v in syn.OBJECT_PARTS.items()}, structure)


# -- vocabulary -------------------------------------------------------------------------------------------
def plural(word: str) -> str:
    """Simple English plural (shelf → shelves, body → bodies, glass → glasses, leg → legs)."""
    if word.endswith("f"):
        return word[:-1] + "ves"
    if word.endswith("y") and word[-2:-1] not in "aeiou":
        return word[:-1] + "ies"
    if word.endswith(("s", "x", "ch", "sh")):
        return word + "es"
    return word + "s"


def build_vocabulary(world: World) -> Vocabulary:
    """Every word of the world's names plus function words; plurals, material adjectives and 'grey' are
    aliases of the words they stand for (so 'wooden' and 'wood', 'legs' and 'leg' share an embedding)."""
    content = [w for name in world.objects + world.parts + world.materials + world.colors for w in name.split()]
    words = list(dict.fromkeys(content + FUNCTION_WORDS))
    aliases: dict[str, str] = {}
    for name in world.objects + world.parts:
        last = name.split()[-1]
        aliases.setdefault(plural(last), last)
    for material, adjective in world.adjectives.items():
        if adjective != material:
            aliases[adjective] = material
    if "gray" in words:
        aliases["grey"] = "gray"
    return Vocabulary(words, {k: v for k, v in aliases.items() if k not in words})


# -- captions ---------------------------------------------------------------------------------------------
def article(word: str) -> str:
    return "an" if word[0] in "aeiou" else "a"


# (template, weight). Slots: {c} object class, {p} part, {A} material adjective, {m} material noun,
# {k} colour, {a_X} the article for the word in slot X.
OBJECT_TEMPLATES = [
    ("{c}", 3), ("{a_c} {c}", 3), ("the {c}", 1), ("{a_A} {A} {c}", 2), ("{A} {c}", 1), ("{a_k} {k} {c}", 2),
    ("{a_k} {k} {A} {c}", 2), ("the {k} {c}", 1), ("{a_c} {c} made of {m}", 1), ("{k} {c}", 1),
    ("{A}", 2.5), ("{k}", 2.5), ("{k} {A}", 1.5), ("{m}", 0.5), ("made of {m}", 0.5), ("{a_A} {A} object", 0.5),
    ("{a_k} {k} thing", 0.5), ("{a_k} {k} {c} made of {m}", 0.5),
]
PART_TEMPLATES = [
    ("{p}", 2), ("the {p}", 2), ("the {p} of the {c}", 3), ("{p} of the {c}", 1.5), ("the {c} {p}", 1),
    ("{c} {p}", 1), ("the {A} {p}", 1), ("{A} {p}", 1), ("the {k} {p}", 1), ("{A} {p} of the {c}", 1.5),
    ("the {k} {p} of the {c}", 1), ("the {k} {A} {p} of the {c}", 1), ("{A}", 2.5), ("{k}", 2.5),
    ("{k} {A}", 1.5), ("{m}", 0.5), ("{p} made of {m}", 0.5), ("{a_A} {A} part", 0.3),
]


def _compile(templates: list[tuple[str, float]]) -> tuple[list[str], np.ndarray]:
    w = np.array([t[1] for t in templates], dtype=np.float64)
    return [t[0] for t in templates], w / w.sum()


_OBJ, _PART = _compile(OBJECT_TEMPLATES), _compile(PART_TEMPLATES)


def caption(rng: np.random.Generator, world: World, kind: int, obj: int, part: int, mat: int, col: int
            ) -> tuple[str, tuple[int, int, int, int]]:
    """A random phrasing of a crop's labels and the attributes it mentions (obj, part, mat, col; -1 = not
    mentioned), which decide which other crops it also describes."""
    texts, probs = _PART if kind in (KIND_PART, KIND_SUBPART) else _OBJ
    t = texts[int(rng.choice(len(texts), p=probs))]
    m = world.materials[mat]
    slots = {"c": world.objects[obj], "p": world.parts[part] if part >= 0 else "", "m": m,
             "A": world.adjectives.get(m, m), "k": world.colors[col]}
    if "{p}" in t and rng.random() < 0.25 and "of the" in t:
        slots["p"] = plural(slots["p"])  # "legs of the table"
    slots.update({f"a_{k}": article(v) for k, v in slots.items() if v})
    attrs = (obj if "{c}" in t else -1, part if "{p}" in t else -1,
             mat if ("{A}" in t or "{m}" in t) else -1, col if "{k}" in t else -1)
    return " ".join(t.format(**slots).split()), attrs


# -- crops from rendered frames ---------------------------------------------------------------------------
@dataclass
class CropSet:
    """Crops: a 1-D object array of raw RGB crops (each h×w×3 uint8, as the pipeline would cut them; the
    encoder makes its own inputs from them); labels (n, 5) int32:
    kind, object class, part class (-1), material, colour; `instance` (n, 3) int32: scene seed, object
    instance, part instance (for calibration); `coverage` (n,) float32: the fraction of the crop's pixels
    that belong to the labelled object or part (a crop that is mostly something else has ambiguous
    material and colour)."""

    images: np.ndarray
    labels: np.ndarray
    instance: np.ndarray
    coverage: np.ndarray

    FIELDS = ("images", "labels", "instance", "coverage")

    def __len__(self) -> int:
        return len(self.images)

    @staticmethod
    def concat(sets: list[CropSet]) -> CropSet:
        sets = [s for s in sets if len(s)]
        return CropSet(*(np.concatenate([getattr(s, f) for s in sets]) for f in CropSet.FIELDS))

    def subset(self, keep: np.ndarray) -> CropSet:
        return CropSet(*(getattr(self, f)[keep] for f in CropSet.FIELDS))

    def save(self, path) -> None:
        """One .npz, written under a temporary name and renamed when complete (raw crops are stored as
        an object array, so loading them needs allow_pickle: a cache for this project's own use)."""
        with atomic_output(path) as fh:
            np.savez(fh, **{f: getattr(self, f) for f in CropSet.FIELDS})

    @staticmethod
    def cached(path, make) -> CropSet:
        """The crops stored at `path` when it exists, else `make()` (saved to `path` when one is given)."""
        if path and Path(path).exists():
            return CropSet.load(path)
        data = make()
        if path:
            data.save(path)
        return data

    @staticmethod
    def load(path) -> CropSet:
        z = np.load(path, allow_pickle=True)
        missing = [f for f in CropSet.FIELDS if f not in z]
        if missing:
            raise InputError(f"{path} is a crop cache from an older version (no {', '.join(missing)}); delete it")
        return CropSet(*(z[f] for f in CropSet.FIELDS))


@dataclass
class PartInfo:
    obj_instance: int
    obj_class: int
    part_class: int
    material: int
    color: int


def label_tables(scene, world: World) -> tuple[dict[int, tuple[int, int, int]], dict[int, PartInfo]]:
    """From a SyntheticScene's object list: object instance → (class, material, colour) of its largest part
    (the fallback when a frame has no per-pixel material maps) and part instance → PartInfo."""
    objects, parts = {}, {}
    for o in scene.objects:
        ci = world.objects.index(o.cls)
        objects[o.instance] = (ci, world.materials.index(o.material), world.colors.index(o.color))
        for p in o.parts:
            parts[p.instance] = PartInfo(o.instance, ci, world.parts.index(p.name), world.materials.index(p.material),
                                         world.colors.index(p.color))
    return objects, parts


def _boxes(label_map: np.ndarray) -> dict[int, tuple[int, int, int, int, int]]:
    """id → (x1, y1, x2, y2, pixel count) for every id ≥ 0 of a label map (exclusive boxes)."""
    from scipy import ndimage

    shifted = label_map.astype(np.int64) + 1
    counts = np.bincount(shifted.ravel())
    out = {}
    for i, sl in enumerate(ndimage.find_objects(shifted)):  # entry i is label value i + 1, i.e. id i
        if sl is not None:
            out[i] = (sl[1].start, sl[0].start, sl[1].stop, sl[0].stop, int(counts[i + 1]))
    return out


def frame_crops(rgb: np.ndarray, labels: dict[str, np.ndarray], objects: dict[int, tuple[int, int, int]],
                parts: dict[int, PartInfo], world: World,
                rng: np.random.Generator, scene: int, min_object_px: int = 150,
                min_part_px: int = 40) -> CropSet:
    """All labelled crops of one rendered frame (see the module docstring)."""
    H, W = rgb.shape[:2]
    obj_map, part_map = labels["object_instance"], labels["part_instance"]
    images, labs, inst, cover = [], [], [], []

    def add(box, lab, ids, mask: np.ndarray) -> None:
        x1, y1, x2, y2 = (int(v) for v in box)
        if x2 - x1 >= 4 and y2 - y1 >= 4:
            crop = rgb[y1:y2, x1:x2]
            images.append(np.ascontiguousarray(crop))
            labs.append(lab)
            inst.append(ids)
            cover.append(float(mask[y1:y2, x1:x2].mean()))

    part_boxes = _boxes(part_map)
    for oid, (x1, y1, x2, y2, n) in _boxes(obj_map).items():
        if n < min_object_px or oid not in objects:
            continue
        ci, mat, col = objects[oid]
        mask = obj_map == oid
        mat, col = _visible_majority(labels, mask[y1:y2, x1:x2], (y1, y2, x1, x2), mat, col)
        for box in crop_boxes(x1, y1, x2, y2, W, H, levels=3, ratio=0.1):
            add(box, (KIND_OBJECT, ci, -1, mat, col), (scene, oid, -1), mask)
    for pid, (x1, y1, x2, y2, n) in part_boxes.items():
        info = parts.get(pid)
        if info is None or n < min_part_px or min(info.obj_class, info.part_class, info.material, info.color) < 0:
            continue
        lab = (KIND_PART, info.obj_class, info.part_class, info.material, info.color)
        mask = part_map == pid
        ids = (scene, info.obj_instance, pid)
        add(crop_boxes(x1, y1, x2, y2, W, H, levels=2, ratio=0.1)[1], lab, ids, mask)
        if n >= 8 * min_part_px and rng.random() < 0.5:
            sub = _sub_region_box(mask, rng)
            add(crop_boxes(*sub, W, H, levels=2, ratio=0.1)[1], (KIND_SUBPART, *lab[1:]), ids, mask)
    _structure_crops(rgb, labels, world, rng, add, scene, min_object_px)
    if not images:
        return CropSet(np.empty(0, dtype=object), np.zeros((0, 5), np.int32), np.zeros((0, 3), np.int32),
                       np.zeros(0, np.float32))
    return CropSet(_object_array(images), np.asarray(labs, np.int32), np.asarray(inst, np.int32),
                   np.asarray(cover, np.float32))


def _visible_majority(labels: dict[str, np.ndarray], mask: np.ndarray, window: tuple[int, int, int, int],
                      material: int, color: int) -> tuple[int, int]:
    """Material and colour covering most of the object's visible pixels in this frame — what "a wooden
    chair" names in this view (a bookshelf seen full of books is paper-coloured); the object's largest
    part decides when the per-pixel maps are missing."""
    if "material" not in labels or "color_name" not in labels or not mask.any():
        return material, color
    y1, y2, x1, x2 = window
    mats = labels["material"][y1:y2, x1:x2][mask]
    cols = labels["color_name"][y1:y2, x1:x2][mask]
    mats, cols = mats[mats >= 0], cols[cols >= 0]
    return (int(np.bincount(mats).argmax()) if len(mats) else material,
            int(np.bincount(cols).argmax()) if len(cols) else color)


def _object_array(images: list[np.ndarray]) -> np.ndarray:
    """A 1-D object array of differently sized crops (np.array would try to stack them)."""
    out = np.empty(len(images), dtype=object)
    out[:] = images
    return out


def _sub_region_box(mask: np.ndarray, rng: np.random.Generator) -> tuple[int, int, int, int]:
    """Box of the part pixels near a random part pixel (a stand-in for one 2D segment of the part)."""
    ys, xs = np.nonzero(mask)
    i = int(rng.integers(len(xs)))
    r = 0.5 * np.sqrt(len(xs))
    near = (np.abs(xs - xs[i]) <= r) & (np.abs(ys - ys[i]) <= r)
    return int(xs[near].min()), int(ys[near].min()), int(xs[near].max()) + 1, int(ys[near].max()) + 1


def _structure_crops(rgb, labels, world, rng, add, scene, min_px) -> None:
    """One random window per visible structure class (needs per-pixel object_class/material/colour maps)."""
    keys = ("object_class", "material", "color_name")
    if not all(k in labels for k in keys):
        return
    cls_map = labels["object_class"]
    H, W = cls_map.shape
    for name in world.structure:
        ci = world.objects.index(name)
        mask = (cls_map == ci) & (labels["object_instance"] < 0)
        if mask.sum() < 4 * min_px:
            continue
        x1, y1, x2, y2 = _sub_region_box(mask, rng)
        win = mask[y1:y2, x1:x2]
        mat = int(np.bincount(labels["material"][y1:y2, x1:x2][win].clip(0)).argmax())
        col = int(np.bincount(labels["color_name"][y1:y2, x1:x2][win].clip(0)).argmax())
        add((x1, y1, x2, y2), (KIND_STRUCTURE, ci, -1, mat, col), (scene, -1, -1), mask)


def render_crops(seeds: list[int], *, frames: int, width: int, height: int, seed: int = 0) -> CropSet:
    """Crops of every frame of the rooms with these seeds (room kinds cycled); `instance[:, 0]` is the
    room seed. The result depends only on the arguments, not on how seeds are split across workers."""
    from loaders import synthetic as syn

    world = World.load()
    sets = []
    for s in seeds:
        rng = np.random.default_rng([seed, s])
        scene = syn.make_scene(syn.ROOM_KINDS[s % len(syn.ROOM_KINDS)], s, frames=frames, width=width, height=height)
        objects, parts = label_tables(scene, world)
        for i in range(len(scene.poses)):
            rgb, _ = scene.render(i)
            labels = _to_world_labels(scene.render_labels(i), scene.gt, world)
            sets.append(frame_crops(rgb, labels, objects, parts, world, rng, s))
        log.info("room seed %d (%s): %d crops so far", s, scene.kind, sum(map(len, sets)))
    return CropSet.concat(sets)


def _to_world_labels(labels: dict[str, np.ndarray], gt, world: World) -> dict[str, np.ndarray]:
    """Per-pixel class maps re-indexed from the scene's label lists into `world`'s (-1 stays -1)."""
    for key, names, target in (("object_class", gt.object_labels, world.objects),
                               ("material", gt.material_labels, world.materials),
                               ("color_name", gt.color_labels, world.colors)):
        lut = np.array([target.index(n) if n in target else -1 for n in names] + [-1], dtype=np.int32)
        labels[key] = lut[labels[key]]
    return labels


def render_crops_parallel(seeds: list[int], *, workers: int, **kwargs) -> CropSet:
    """`render_crops` over `workers` processes (one room per task), concatenated in seed order."""
    if workers <= 1 or len(seeds) < 2:
        return render_crops(seeds, **kwargs)
    from concurrent.futures import ProcessPoolExecutor
    from functools import partial
    from multiprocessing import get_context

    init = (logging.getLogger().level, log.getEffectiveLevel())
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_init_worker, initargs=init) as pool:
        parts = list(pool.map(partial(_render_one, **kwargs), seeds))
    return CropSet.concat(parts)


def _init_worker(root_level: int, level: int) -> None:
    """Workers report progress like the parent (spawned processes start without logging handlers)."""
    logging.basicConfig(level=root_level, format="%(asctime)s %(message)s")
    log.setLevel(level)


def _render_one(s: int, **kwargs) -> CropSet:
    return render_crops([s], **kwargs)
