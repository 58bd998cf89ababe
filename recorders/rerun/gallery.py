"""Render a recording's default tabs to PNGs with Rerun's headless viewer (software Vulkan works).

Needs a Vulkan adapter (on a CPU machine: Mesa lavapipe, `apt-get install mesa-vulkan-drivers libvulkan1`)
and the `rerun` executable of the installed rerun-sdk (looked up next to the running Python first).
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from recorders.rerun import paths as P


@dataclass(frozen=True)
class Shot:
    """One picture: the tab to activate, the time to show (None = the end) and the PNG's file name."""

    tab: str
    file: str
    timeline: str = P.MERGE_STEP
    sequence: int | None = None
    view: str | None = None  # capture only the view of this name (default: the whole viewer)


def merge_sizes(rrd: str | os.PathLike) -> dict[int, tuple[int, int]]:
    """merge step → (vertices of the kept side, of the merged-in side), read from the merge log."""
    from rerun.chunk import RrdReader

    sizes = {}
    for ch in RrdReader(str(rrd)).store().stream():
        if ch.entity_path != P.MERGE_LOG:
            continue
        batch = ch.to_record_batch()
        for step, text in zip(
            batch.column(P.MERGE_STEP).to_pylist(), batch.column("TextLog:text").to_pylist(), strict=True
        ):
            match = re.search(r"(\d+)\+(\d+) verts", text[0] if isinstance(text, list) else text)
            if match:
                sizes[int(step)] = (int(match.group(1)), int(match.group(2)))
    return sizes


def readme_shots(rrd: str | os.PathLike, query: int = 1, merge_every: int = 24) -> list[Shot]:
    """The README's pictures: objects, merging at the step (among those whose state colours are logged,
    multiples of the recorder's `merge_every`) whose smaller side is largest, and query `query`'s answer."""
    sizes = merge_sizes(rrd)
    logged = [s for s in sizes if s % merge_every == 0]
    middle = max(logged, key=lambda s: (min(sizes[s]), -s)) if logged else -1
    return [
        Shot("objects", "viewer_objects.png"),
        Shot("segments & merging", "viewer_merging.png", P.MERGE_STEP, middle),
        Shot("query", "viewer_query.png", P.QUERY, query),
    ]


def vulkan_available() -> bool:
    """Whether a Vulkan loader and at least one ICD (driver manifest) are installed."""
    icd_dirs = ["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d"]
    has_icd = any(Path(d).is_dir() and any(Path(d).glob("*.json")) for d in icd_dirs)
    loader = any(
        Path(p).exists() for p in ("/usr/lib/x86_64-linux-gnu/libvulkan.so.1", "/usr/lib/libvulkan.so.1")
    )
    return has_icd and (loader or shutil.which("vulkaninfo") is not None)


def rerun_executable() -> str | None:
    """The viewer binary of the running environment."""
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _activate_tab(viewer, name: str) -> None:
    """Make the tab named `name` the active one of the layout's Tabs container."""
    bp = viewer.get_blueprint()
    tree = bp.blueprint
    names = {
        path.split("/")[-1]: entry.get("ContainerBlueprint", entry.get("ViewBlueprint", {})).get(
            "display_name"
        )
        for path, entry in tree.items()
    }
    for entry in tree.values():
        container = entry.get("ContainerBlueprint")
        if not container or container.get("container_kind") != "Tabs":
            continue
        contents = container.get("contents") or []
        contents = [contents] if isinstance(contents, str) else contents
        for child in contents:
            if names.get(child.split("/")[-1]) == name:
                container["active_tab"] = child
                viewer.set_blueprint(tree, store_id=bp.store_id)
                return
    raise KeyError(f"no tab named {name!r} in the recording's blueprint")


def view_id(viewer, name: str) -> str:
    """The id of the view whose display name is `name` in the blueprint on screen."""
    for path, entry in viewer.get_blueprint().blueprint.items():
        view = entry.get("ViewBlueprint")
        if view and view.get("display_name") == name and path.startswith("/view/"):
            return path.split("/")[2]
    raise KeyError(f"no view named {name!r} in the recording's blueprint")


def _screenshot(viewer, max_size: int, view: str | None = None, attempts: int = 3) -> bytes:
    """A PNG of the viewer (or one view); the first capture on a software rasterizer may time out: retry."""
    last: Exception | None = None
    for _ in range(attempts):
        try:
            png = viewer.take_screenshot(view_id=view, max_size=max_size)
            if png:
                return png
        except Exception as exc:  # the viewer reports a timeout as a generic error
            last = exc
        time.sleep(1.0)
    raise RuntimeError(f"screenshot failed after {attempts} attempts: {last}")


def compact_png(png: bytes, max_bytes: int) -> bytes:
    """The PNG itself when it fits `max_bytes`, else the same picture with an adaptive 256-colour palette."""
    if len(png) <= max_bytes:
        return png
    import io

    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    out = io.BytesIO()
    img.save(out, format="PNG", optimize=True)
    return out.getvalue()


def render_gallery(
    rrd: str | os.PathLike,
    out_dir: str | os.PathLike,
    shots: list[Shot],
    *,
    max_size: int = 1024,
    max_bytes: int = 300_000,
    settle: float = 2.0,
) -> list[Path]:
    """Open `rrd` in a headless viewer, and for each shot activate its tab, set its time, save a PNG
    (palette-compressed when it would exceed `max_bytes`)."""
    from rerun.experimental import ViewerClient

    if not Path(rrd).is_file():
        raise FileNotFoundError(
            f"{rrd}: no such recording; write one with `search3d-rec run INPUT --out {rrd}`"
        )
    exe = rerun_executable()
    if exe is None:
        raise FileNotFoundError("no `rerun` executable found; install rerun-sdk into this environment")
    os.environ.setdefault("XDG_RUNTIME_DIR", str(Path(out_dir).resolve()))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    with ViewerClient.spawn(
        headless=True, port=_free_port(), hide_welcome_screen=True, executable_path=exe
    ) as viewer:
        viewer.open(str(Path(rrd).resolve()))
        time.sleep(settle)
        for shot in shots:
            _activate_tab(viewer, shot.tab)
            if shot.sequence is None:
                viewer.set_time(shot.timeline, play_state="following")
            else:
                viewer.set_time(shot.timeline, sequence=int(shot.sequence), play_state="paused")
            time.sleep(settle)
            path = out_dir / shot.file
            tmp = path.with_name(f".{path.name}.partial")
            view = None if shot.view is None else view_id(viewer, shot.view)
            tmp.write_bytes(compact_png(_screenshot(viewer, max_size, view), max_bytes))
            os.replace(tmp, path)
            written.append(path)
    return written
