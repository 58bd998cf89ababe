"""Procedural furniture: one builder per object class, each returning its parts in a local frame.

Local frame: x across the object, y from front (-y) to back (+y), z up from the floor (z = 0); the
footprint is centred on the origin. Every part is one connected mesh with a material and a named colour.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from loaders.synthetic import shapes
from loaders.synthetic.catalog import COLORS, MATERIAL_COLORS

Rng = np.random.Generator


@dataclass
class Style:
    """A material with a named colour and the slightly varied RGB actually used."""

    material: str
    color: str
    rgb: np.ndarray  # (3,) float in [0, 1]


@dataclass
class Part:
    name: str
    vertices: np.ndarray  # (N, 3) float64, local frame
    faces: np.ndarray  # (F, 3) int64
    style: Style


@dataclass
class Furniture:
    cls: str
    parts: list[Part]
    size: tuple[float, float, float]  # footprint width (x), depth (y), height (z)
    placement: str  # "wall" (back to a wall), "corner", "free", "on" (on a desk/table top)
    top_height: float = 0.0  # height of a surface others may stand on (desks, tables)
    meta: dict = field(default_factory=dict)


def pick_style(rng: Rng, materials: list[str], colors: list[str] | None = None) -> Style:
    """Random material from `materials` and a plausible colour for it, with a little tone variation."""
    material = str(rng.choice(materials))
    options = [c for c in (colors or MATERIAL_COLORS[material]) if c in MATERIAL_COLORS[material]]
    color = str(rng.choice(options or MATERIAL_COLORS[material]))
    return Style(material, color, vary_rgb(rng, color))


def vary_rgb(rng: Rng, color: str) -> np.ndarray:
    """The named colour with random brightness and a small hue shift, so one name covers many tones."""
    base = np.asarray(COLORS[color], dtype=np.float64) / 255.0
    rgb = base * rng.uniform(0.9, 1.1) * (1.0 + rng.normal(0.0, 0.04, 3)) + rng.normal(0.0, 0.008, 3)
    return np.clip(rgb, 0.02, 0.98)


def _part(name: str, geometry: shapes.Geometry, style: Style) -> Part:
    return Part(name, geometry[0], geometry[1], style)


def _leg(
    spacing: float, x: float, y: float, height: float, thickness: float, round_: bool, z0: float = 0.0
) -> shapes.Geometry:
    if round_:
        return shapes.cylinder(thickness / 2, height, spacing, (x, y, z0))
    return shapes.box((thickness, thickness, height), spacing, (x, y, z0 + height / 2))


def _four_legs(
    spacing: float,
    style: Style,
    w: float,
    d: float,
    height: float,
    thickness: float,
    inset: float,
    z0: float = 0.0,
    round_: bool | None = None,
) -> list[Part]:
    """Legs at the corners of a w × d rectangle; round (cylinders) for metal unless told otherwise."""
    round_ = style.material == "metal" if round_ is None else round_
    xs = (-w / 2 + inset, w / 2 - inset)
    ys = (-d / 2 + inset, d / 2 - inset)
    return [_part("leg", _leg(spacing, x, y, height, thickness, round_, z0), style) for x in xs for y in ys]


def _soft(rng: Rng) -> Style:
    return pick_style(rng, ["fabric", "fabric", "leather"])


def chair(rng: Rng, spacing: float) -> Furniture:
    w, d = rng.uniform(0.42, 0.5), rng.uniform(0.42, 0.5)
    seat_h, seat_t, back_h = rng.uniform(0.43, 0.48), rng.uniform(0.03, 0.06), rng.uniform(0.35, 0.5)
    frame = pick_style(rng, ["wood", "wood", "metal", "plastic"])
    seat_style = frame if rng.random() < 0.4 else pick_style(rng, ["fabric", "leather", "plastic", "wood"])
    back_style = seat_style if rng.random() < 0.8 else frame
    leg_t = 0.026 if frame.material == "metal" else rng.uniform(0.03, 0.045)
    round_legs = frame.material == "metal" or rng.random() < 0.3
    parts = _four_legs(spacing, frame, w, d, seat_h - seat_t, leg_t, leg_t / 2 + 0.01, round_=round_legs)
    seat_box = (w, d, seat_t)
    seat_centre = (0.0, 0.0, seat_h - seat_t / 2)
    if seat_style.material in ("fabric", "leather"):
        seat = shapes.rounded_box(seat_box, 0.012, spacing, seat_centre)
    else:
        seat = shapes.box(seat_box, spacing, seat_centre)
    parts.append(_part("seat", seat, seat_style))
    back_t = 0.03
    # the backrest leans back by up to 12° about its bottom edge
    back_v, back_f = shapes.box((w, back_t, back_h), spacing, (0.0, 0.0, back_h / 2))
    lean = shapes.rotation_x(-np.radians(rng.uniform(0.0, 12.0)))
    back_v = shapes.transform(back_v, lean, (0.0, d / 2 - back_t / 2, seat_h))
    parts.append(_part("backrest", (back_v, back_f), back_style))
    if rng.random() < 0.3:
        arm_h, arm_t = 0.2, 0.03
        for sx in (-1, 1):
            centre = (sx * (w / 2 - arm_t / 2), -back_t / 2, seat_h + arm_h / 2)
            parts.append(_part("armrest", shapes.box((arm_t, d - back_t, arm_h), spacing, centre), frame))
    return Furniture("chair", parts, (w, d, seat_h + back_h), "free")


def armchair(rng: Rng, spacing: float) -> Furniture:
    w, d = rng.uniform(0.72, 0.9), rng.uniform(0.72, 0.86)
    leg_h, seat_t = rng.uniform(0.07, 0.14), rng.uniform(0.3, 0.36)
    arm_w, arm_h = rng.uniform(0.1, 0.17), rng.uniform(0.55, 0.66)
    back_t, back_h = rng.uniform(0.14, 0.2), rng.uniform(0.78, 0.95)
    cover = _soft(rng)
    cushion = cover if rng.random() < 0.7 else pick_style(rng, [cover.material])
    legs = pick_style(rng, ["wood", "metal"])
    parts = _four_legs(spacing, legs, w, d, leg_h, 0.035, 0.06)
    inner_w = w - 2 * arm_w
    parts.append(
        _part(
            "seat",
            shapes.rounded_box(
                (inner_w, d - back_t, seat_t), 0.04, spacing, (0.0, -back_t / 2, leg_h + seat_t / 2)
            ),
            cushion,
        )
    )
    parts.append(
        _part(
            "backrest",
            shapes.rounded_box(
                (w, back_t, back_h - leg_h), 0.05, spacing, (0.0, d / 2 - back_t / 2, (leg_h + back_h) / 2)
            ),
            cover,
        )
    )
    for sx in (-1, 1):
        centre = (sx * (w / 2 - arm_w / 2), -back_t / 2, (leg_h + arm_h) / 2)
        parts.append(
            _part(
                "armrest",
                shapes.rounded_box((arm_w, d - back_t, arm_h - leg_h), 0.04, spacing, centre),
                cover,
            )
        )
    return Furniture("armchair", parts, (w, d, back_h), "free")


def sofa(rng: Rng, spacing: float) -> Furniture:
    w, d = rng.uniform(1.6, 2.2), rng.uniform(0.82, 0.95)
    leg_h, base_t, seat_t = 0.1, rng.uniform(0.16, 0.22), rng.uniform(0.13, 0.17)
    arm_w, arm_h = rng.uniform(0.15, 0.24), rng.uniform(0.55, 0.65)
    back_t, back_h = rng.uniform(0.18, 0.25), rng.uniform(0.75, 0.9)
    cover = _soft(rng)
    cushions = cover if rng.random() < 0.6 else pick_style(rng, [cover.material])
    legs = pick_style(rng, ["wood", "metal"])
    parts = _four_legs(spacing, legs, w, d, leg_h, 0.04, 0.08)
    inner_w = w - 2 * arm_w
    base_top = leg_h + base_t
    parts.append(
        _part(
            "base",
            shapes.rounded_box((inner_w, d, base_t), 0.02, spacing, (0.0, 0.0, leg_h + base_t / 2)),
            cover,
        )
    )
    for sx in (-1, 1):
        centre = (sx * (w / 2 - arm_w / 2), 0.0, (leg_h + arm_h) / 2)
        parts.append(
            _part("armrest", shapes.rounded_box((arm_w, d, arm_h - leg_h), 0.05, spacing, centre), cover)
        )
    parts.append(
        _part(
            "backrest",
            shapes.rounded_box(
                (inner_w, back_t, back_h - base_top),
                0.05,
                spacing,
                (0.0, d / 2 - back_t / 2, (base_top + back_h) / 2),
            ),
            cover,
        )
    )
    n_seats = 3 if inner_w > 1.5 else 2
    seat_w = inner_w / n_seats
    for i in range(n_seats):
        x = -inner_w / 2 + seat_w * (i + 0.5)
        geometry = shapes.rounded_box(
            (seat_w - 0.01, d - back_t, seat_t),
            0.04,
            spacing,
            (x, -back_t / 2, base_top + seat_t / 2),
            bulge=0.15,
        )
        parts.append(_part("seat", geometry, cushions))
    return Furniture("sofa", parts, (w, d, back_h), "wall")


def table(rng: Rng, spacing: float) -> Furniture:
    coffee = rng.random() < 0.3
    h = rng.uniform(0.4, 0.5) if coffee else rng.uniform(0.72, 0.77)
    t = rng.uniform(0.03, 0.05)
    top_style = pick_style(rng, ["wood", "wood", "marble", "plastic"])
    leg_style = (
        top_style
        if top_style.material == "wood" and rng.random() < 0.6
        else pick_style(rng, ["wood", "metal"])
    )
    if rng.random() < 0.25:  # round table on a pedestal
        r = rng.uniform(0.35, 0.55)
        top = shapes.cylinder(r, t, spacing, (0.0, 0.0, h - t))
        foot = min(0.25, r * 0.6)
        pedestal = shapes.lathe(
            [(0, 0), (foot, 0), (foot, 0.03), (0.04, 0.04), (0.04, h - t), (0, h - t)], spacing
        )
        parts = [_part("top", top, top_style), _part("leg", pedestal, leg_style)]
        return Furniture("table", parts, (2 * r, 2 * r, h), "free", top_height=h)
    w = rng.uniform(0.8, 1.2) if coffee else rng.uniform(0.9, 1.6)
    d = rng.uniform(0.5, 0.7) if coffee else rng.uniform(0.7, 0.9)
    parts = [_part("top", shapes.box((w, d, t), spacing, (0.0, 0.0, h - t / 2)), top_style)]
    parts += _four_legs(spacing, leg_style, w, d, h - t, rng.uniform(0.04, 0.06), 0.06)
    return Furniture("table", parts, (w, d, h), "free", top_height=h)


def desk(rng: Rng, spacing: float) -> Furniture:
    w, d, h, t = rng.uniform(1.1, 1.6), rng.uniform(0.6, 0.8), rng.uniform(0.72, 0.76), 0.03
    top_style = pick_style(
        rng, ["wood", "wood", "plastic"], ["brown", "beige", "white", "black", "gray", "orange"]
    )
    leg_style = pick_style(rng, ["metal", "wood"])
    parts = [_part("top", shapes.box((w, d, t), spacing, (0.0, 0.0, h - t / 2)), top_style)]
    parts += _four_legs(spacing, leg_style, w, d, h - t, 0.04, 0.03)
    drawer_style = top_style if rng.random() < 0.7 else pick_style(rng, ["wood", "plastic"])
    handle_style = pick_style(rng, ["metal", "plastic"], ["silver", "black", "gray"])
    dw, dh = rng.uniform(0.35, 0.45), 0.14
    x0 = w / 2 - 0.06 - dw / 2
    parts.append(
        _part("drawer", shapes.box((dw, d - 0.06, dh), spacing, (x0, -0.02, h - t - dh / 2)), drawer_style)
    )
    parts.append(
        _part(
            "handle",
            shapes.box((0.12, 0.02, 0.02), spacing, (x0, -d / 2 + 0.01 - 0.01, h - t - dh / 2)),
            handle_style,
        )
    )
    return Furniture("desk", parts, (w, d, h), "wall", top_height=h)


def cabinet(rng: Rng, spacing: float) -> Furniture:
    w, d = rng.uniform(0.6, 1.2), rng.uniform(0.4, 0.6)
    h = rng.uniform(0.8, 1.0) if rng.random() < 0.5 else rng.uniform(1.5, 1.9)
    body_style = pick_style(rng, ["wood", "wood", "plastic", "metal"])
    front_style = body_style if rng.random() < 0.6 else pick_style(rng, ["wood", "plastic"])
    handle_style = pick_style(rng, ["metal", "metal", "plastic"], ["silver", "black", "gray", "white"])
    front_t = 0.02
    parts = [_part("body", shapes.box((w, d - front_t, h), spacing, (0.0, front_t / 2, h / 2)), body_style)]
    y_front = -d / 2 + front_t / 2
    drawer_h = 0.16 if rng.random() < 0.5 else 0.0
    gap, plinth = 0.004, 0.04
    door_top = h - 0.01 - (drawer_h + gap if drawer_h else 0.0)
    n_doors = 1 if w < 0.7 else 2
    door_w = (w - 0.02 - gap * (n_doors - 1)) / n_doors
    for i in range(n_doors):
        x = -w / 2 + 0.01 + door_w * (i + 0.5) + gap * i
        door_h = door_top - plinth
        parts.append(
            _part(
                "door",
                shapes.box((door_w, front_t, door_h), spacing, (x, y_front, plinth + door_h / 2)),
                front_style,
            )
        )
        hx = x + (door_w / 2 - 0.05) * (1 if (i == 0 and n_doors == 2) else -1 if n_doors == 2 else 1)
        hz = plinth + door_h * (0.5 if h < 1.2 else 0.45)
        parts.append(
            _part(
                "handle",
                shapes.box((0.016, 0.02, 0.12), spacing, (hx, y_front - front_t / 2 - 0.01, hz)),
                handle_style,
            )
        )
    if drawer_h:
        n_drawers = 1 if w < 0.9 else 2
        dw = (w - 0.02 - gap * (n_drawers - 1)) / n_drawers
        z = h - 0.01 - drawer_h / 2
        for i in range(n_drawers):
            x = -w / 2 + 0.01 + dw * (i + 0.5) + gap * i
            parts.append(
                _part("drawer", shapes.box((dw, front_t, drawer_h), spacing, (x, y_front, z)), front_style)
            )
            parts.append(
                _part(
                    "handle",
                    shapes.box((0.12, 0.02, 0.016), spacing, (x, y_front - front_t / 2 - 0.01, z)),
                    handle_style,
                )
            )
    return Furniture("cabinet", parts, (w, d + 0.02, h), "wall", top_height=h)


def bookshelf(rng: Rng, spacing: float) -> Furniture:
    w, d, h, t = rng.uniform(0.6, 1.2), rng.uniform(0.26, 0.38), rng.uniform(1.2, 2.0), 0.02
    style = pick_style(
        rng, ["wood", "wood", "wood", "plastic", "metal"], ["brown", "beige", "white", "black", "orange"]
    )
    back_style = style if rng.random() < 0.7 else pick_style(rng, ["wood", "plastic"])
    back_t = 0.01
    parts = [
        _part("side", shapes.box((t, d, h), spacing, (sx * (w / 2 - t / 2), 0.0, h / 2)), style)
        for sx in (-1, 1)
    ]
    inner_w = w - 2 * t
    parts.append(
        _part("back", shapes.box((inner_w, back_t, h), spacing, (0.0, d / 2 - back_t / 2, h / 2)), back_style)
    )
    n_levels = max(3, int(h / 0.34))
    levels = np.linspace(0.04, h - t, n_levels)
    for z in levels:
        parts.append(
            _part(
                "shelf", shapes.box((inner_w, d - back_t, t), spacing, (0.0, -back_t / 2, z + t / 2)), style
            )
        )
    for z0, z1 in zip(levels[:-1], levels[1:], strict=True):
        parts += _books(rng, spacing, inner_w, d - back_t, z0 + t, z1 - z0 - t)
    return Furniture("bookshelf", parts, (w, d, h), "wall")


def _books(rng: Rng, spacing: float, inner_w: float, depth: float, z0: float, clearance: float) -> list[Part]:
    """A row of books standing on one shelf, with gaps; front edges roughly aligned."""
    parts = []
    x = -inner_w / 2 + rng.uniform(0.005, 0.1)
    while True:
        bw = rng.uniform(0.018, 0.05)
        if x + bw > inner_w / 2 - 0.005:
            break
        if rng.random() < 0.12:  # an empty stretch
            x += rng.uniform(0.05, 0.2)
            continue
        bh = min(rng.uniform(0.15, 0.3), clearance - 0.03)
        bd = min(rng.uniform(0.14, 0.24), depth - 0.02)
        if bh > 0.08:
            style = pick_style(rng, ["paper"])
            centre = (x + bw / 2, -depth / 2 + 0.01 + rng.uniform(0, 0.02) + bd / 2 - 0.005, z0 + bh / 2)
            parts.append(_part("book", shapes.box((bw, bd, bh), spacing, centre), style))
        x += bw + rng.uniform(0.002, 0.006)
    return parts


def bed(rng: Rng, spacing: float) -> Furniture:
    w, length = rng.uniform(0.9, 1.8), rng.uniform(2.0, 2.15)
    frame_h, mattress_t = rng.uniform(0.25, 0.35), rng.uniform(0.18, 0.25)
    head_t, head_h = 0.06, rng.uniform(0.9, 1.2)
    frame_style = pick_style(rng, ["wood", "wood", "fabric", "leather", "metal"])
    head_style = frame_style if rng.random() < 0.8 else pick_style(rng, ["wood", "fabric", "leather"])
    inner_l = length - head_t
    y_mid = -head_t / 2
    parts = [
        _part("frame", shapes.box((w, inner_l, frame_h), spacing, (0.0, y_mid, frame_h / 2)), frame_style),
        _part(
            "headboard",
            shapes.box((w + 0.04, head_t, head_h), spacing, (0.0, length / 2 - head_t / 2, head_h / 2)),
            head_style,
        ),
    ]
    mattress_style = pick_style(rng, ["fabric"], ["white", "beige", "gray", "blue"])
    top = frame_h + mattress_t
    parts.append(
        _part(
            "mattress",
            shapes.rounded_box(
                (w - 0.04, inner_l - 0.02, mattress_t), 0.05, spacing, (0.0, y_mid, frame_h + mattress_t / 2)
            ),
            mattress_style,
        )
    )
    pillow_style = pick_style(rng, ["fabric"])
    n_pillows = 1 if w < 1.2 else 2
    pw = min(0.6, (w - 0.1) / n_pillows - 0.04)
    for i in range(n_pillows):
        x = -w / 2 + 0.05 + (w - 0.1) / n_pillows * (i + 0.5)
        centre = (x, length / 2 - head_t - 0.24, top + 0.05)
        parts.append(
            _part(
                "pillow", shapes.rounded_box((pw, 0.36, 0.1), 0.045, spacing, centre, bulge=0.3), pillow_style
            )
        )
    if rng.random() < 0.75:
        blanket_l = inner_l * rng.uniform(0.5, 0.65)
        centre = (0.0, -length / 2 + blanket_l / 2, top + 0.015)
        parts.append(
            _part(
                "blanket",
                shapes.rounded_box((w - 0.02, blanket_l, 0.03), 0.012, spacing, centre),
                pick_style(rng, ["fabric"]),
            )
        )
    return Furniture("bed", parts, (w + 0.04, length, head_h), "wall")


def lamp(rng: Rng, spacing: float, variant: str | None = None) -> Furniture:
    """A floor lamp (in a corner) or, 40 % of the time or when `variant="table"`, a table lamp that stands
    on a cabinet, table or desk."""
    variant = variant or ("table" if rng.random() < 0.4 else "floor")
    if variant == "table":
        base_r, pole_h, pole_r = rng.uniform(0.06, 0.09), rng.uniform(0.3, 0.45), 0.008
        r_bottom, r_top, shade_h = rng.uniform(0.11, 0.15), rng.uniform(0.07, 0.1), rng.uniform(0.14, 0.2)
        base_t, placement = 0.025, "on"
    else:
        base_r, pole_h, pole_r = rng.uniform(0.12, 0.17), rng.uniform(1.3, 1.6), 0.012
        r_bottom, r_top, shade_h = rng.uniform(0.18, 0.24), rng.uniform(0.1, 0.15), rng.uniform(0.22, 0.3)
        base_t, placement = 0.03, "corner"
    metal = pick_style(rng, ["metal", "metal", "plastic", "marble"], ["silver", "black", "gray", "white"])
    pole_style = metal if metal.material != "marble" else pick_style(rng, ["metal"], ["silver", "black"])
    shade_style = pick_style(
        rng,
        ["fabric", "paper", "fabric"],
        ["white", "beige", "yellow", "gray", "black", "red", "green", "blue", "orange"],
    )
    shade_z = pole_h - shade_h * 0.6
    parts = [
        _part("base", shapes.cylinder(base_r, base_t, spacing), metal),
        _part("pole", shapes.cylinder(pole_r, pole_h - base_t, spacing, (0.0, 0.0, base_t)), pole_style),
        _part(
            "shade",
            shapes.frustum(r_bottom, r_top, shade_h, spacing, (0.0, 0.0, shade_z), closed=False),
            shade_style,
        ),
    ]
    size = 2 * max(base_r, r_bottom)
    return Furniture("lamp", parts, (size, size, pole_h + shade_h * 0.4), placement)


def monitor(rng: Rng, spacing: float) -> Furniture:
    w, h, t = rng.uniform(0.5, 0.7), rng.uniform(0.3, 0.42), 0.03
    neck_h, base_t = rng.uniform(0.08, 0.14), 0.015
    screen_style = pick_style(rng, ["glass"], ["black"])
    stand_style = pick_style(rng, ["plastic", "metal"], ["black", "silver", "gray", "white"])
    base_style = (
        stand_style if rng.random() < 0.8 else pick_style(rng, ["plastic", "metal"], ["black", "silver"])
    )
    screen_z = base_t + neck_h + h / 2
    parts = [
        _part("screen", shapes.box((w, t, h), spacing, (0.0, 0.0, screen_z)), screen_style),
        _part(
            "stand",
            shapes.box(
                (0.05, 0.025, neck_h + h / 2), spacing, (0.0, t / 2 + 0.0125, base_t + (neck_h + h / 2) / 2)
            ),
            stand_style,
        ),
        _part("base", shapes.box((0.24, 0.18, base_t), spacing, (0.0, 0.03, base_t / 2)), base_style),
    ]
    return Furniture("monitor", parts, (w, 0.2, screen_z + h / 2), "on")


def washing_machine(rng: Rng, spacing: float) -> Furniture:
    w, d, h = rng.uniform(0.58, 0.62), rng.uniform(0.55, 0.62), rng.uniform(0.84, 0.88)
    body_style = pick_style(rng, ["plastic", "metal"], ["white", "silver", "gray", "black"])
    door_style = pick_style(rng, ["glass", "plastic"], ["black", "blue", "gray", "silver", "white"])
    knob_style = pick_style(rng, ["plastic", "metal"], ["silver", "black", "gray", "white"])
    door_r = rng.uniform(0.17, 0.21)
    flip = shapes.rotation_x(np.pi / 2)  # z axis -> -y: discs face the front
    door_v, door_f = shapes.cylinder(door_r, 0.03, spacing)
    knob_v, knob_f = shapes.cylinder(0.03, 0.025, spacing)
    parts = [
        _part("body", shapes.box((w, d, h), spacing, (0.0, 0.0, h / 2)), body_style),
        _part("door", (shapes.transform(door_v, flip, (0.0, -d / 2, h * 0.47)), door_f), door_style),
        _part("knob", (shapes.transform(knob_v, flip, (w / 2 - 0.09, -d / 2, h - 0.08)), knob_f), knob_style),
    ]
    return Furniture("washing machine", parts, (w, d + 0.03, h), "wall")


def trash_can(rng: Rng, spacing: float) -> Furniture:
    r, h = rng.uniform(0.12, 0.18), rng.uniform(0.3, 0.55)
    body_style = pick_style(rng, ["metal", "plastic", "plastic"])
    lid_style = body_style if rng.random() < 0.6 else pick_style(rng, ["metal", "plastic"])
    if rng.random() < 0.6:
        body = shapes.frustum(r * 0.85, r, h - 0.03, spacing)
        lid = shapes.cylinder(r + 0.01, 0.03, spacing, (0.0, 0.0, h - 0.03))
    else:
        body = shapes.box((2 * r, 2 * r * 0.8, h - 0.03), spacing, (0.0, 0.0, (h - 0.03) / 2))
        lid = shapes.box((2 * r + 0.02, 2 * r * 0.8 + 0.02, 0.03), spacing, (0.0, 0.0, h - 0.015))
    parts = [_part("body", body, body_style), _part("lid", lid, lid_style)]
    size = 2 * r + 0.02
    return Furniture("trash can", parts, (size, size, h), "wall" if rng.random() < 0.6 else "free")


BUILDERS: dict[str, Callable[[Rng, float], Furniture]] = {
    "chair": chair,
    "armchair": armchair,
    "sofa": sofa,
    "table": table,
    "desk": desk,
    "cabinet": cabinet,
    "bookshelf": bookshelf,
    "bed": bed,
    "lamp": lamp,
    "monitor": monitor,
    "washing machine": washing_machine,
    "trash can": trash_can,
}


def build(cls: str, rng: Rng, spacing: float) -> Furniture:
    """One random instance of `cls`; every part name is one of OBJECT_PARTS[cls]."""
    return BUILDERS[cls](rng, spacing)
