"""Vocabulary of the synthetic rooms: object classes and their parts, materials, colour names, room kinds.

These names are public: the ground truth, the encoder's training captions ("the seat of the chair",
"black leather") and the tests all use them.
"""

from __future__ import annotations

# Object class -> the part classes its part tree may contain (each part instance is one connected piece).
OBJECT_PARTS: dict[str, list[str]] = {
    "chair": ["seat", "backrest", "leg", "armrest"],
    "armchair": ["seat", "backrest", "armrest", "leg"],
    "sofa": ["base", "seat", "backrest", "armrest", "leg"],
    "table": ["top", "leg"],
    "desk": ["top", "leg", "drawer", "handle"],
    "cabinet": ["body", "door", "drawer", "handle"],
    "bookshelf": ["side", "shelf", "back", "book"],
    "bed": ["frame", "mattress", "headboard", "pillow", "blanket"],
    "lamp": ["base", "pole", "shade"],
    "monitor": ["screen", "stand", "base"],
    "washing machine": ["body", "door", "knob"],
    "trash can": ["body", "lid"],
}

# Structure classes: in GroundTruth.object_labels after the object classes, object_instance -1.
STRUCTURE_CLASSES: list[str] = ["floor", "wall", "ceiling"]

MATERIALS: list[str] = [
    "wood",
    "metal",
    "fabric",
    "leather",
    "plastic",
    "marble",
    "glass",
    "paper",
    "plaster",
]

MATERIAL_ADJECTIVES: dict[str, str] = {
    "wood": "wooden",
    "metal": "metal",
    "fabric": "fabric",
    "leather": "leather",
    "plastic": "plastic",
    "marble": "marble",
    "glass": "glass",
    "paper": "paper",
    "plaster": "painted",
}

# Named colours (sRGB). Each part draws a base colour near one of these; the name is its ground truth.
COLORS: dict[str, tuple[int, int, int]] = {
    "red": (178, 34, 34),
    "orange": (222, 120, 40),
    "yellow": (225, 190, 50),
    "green": (60, 130, 70),
    "blue": (45, 80, 165),
    "purple": (110, 60, 140),
    "pink": (220, 140, 160),
    "brown": (120, 75, 40),
    "beige": (215, 190, 150),
    "black": (30, 30, 32),
    "white": (235, 235, 230),
    "gray": (128, 128, 128),
    "silver": (192, 192, 196),
}

# Which colour names are plausible for each material; colours overlap across materials on purpose so
# that colour and material are separately learnable.
MATERIAL_COLORS: dict[str, list[str]] = {
    "wood": ["brown", "beige", "orange"],  # natural tones: painted wood legs looked just like metal ones
    "metal": ["silver", "gray", "black"],
    "fabric": [
        "red",
        "orange",
        "yellow",
        "green",
        "blue",
        "purple",
        "pink",
        "brown",
        "beige",
        "black",
        "white",
        "gray",
    ],
    "leather": ["black", "brown", "red", "beige", "white", "gray", "blue", "green"],
    "plastic": ["red", "orange", "yellow", "green", "blue", "purple", "pink", "black", "white", "gray"],
    "marble": ["white", "gray", "black", "beige", "green"],
    "glass": ["black", "blue"],
    "paper": [
        "red",
        "orange",
        "yellow",
        "green",
        "blue",
        "purple",
        "brown",
        "beige",
        "black",
        "white",
        "gray",
    ],
    "plaster": ["white", "beige", "gray", "blue", "green", "yellow", "pink"],
}

ROOM_KINDS: tuple[str, ...] = ("living_room", "bedroom", "office", "laundry", "small")

# Seeds >= TRAIN_SEED_START are reserved for training the offline encoder; tests, benchmarks and demos
# use seeds below it.
TRAIN_SEED_START = 1000

PART_LABELS: list[str] = list(dict.fromkeys(p for parts in OBJECT_PARTS.values() for p in parts))
OBJECT_LABELS: list[str] = list(OBJECT_PARTS) + STRUCTURE_CLASSES
COLOR_LABELS: list[str] = list(COLORS)
