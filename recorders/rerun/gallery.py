"""Render a recording's default tabs to PNGs with Rerun's headless viewer (software Vulkan works).

Needs a Vulkan adapter (on a CPU machine: Mesa lavapipe, `apt-get install mesa-vulkan-drivers libvulkan1`)
and the `rerun` executable of the installed rerun-sdk (looked up next to the running Python first).
"""

from __future__ import annotations

import os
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


def vulkan_available() -> bool:
    """Whether a Vulkan loader and at least one ICD (driver manifest) are installed."""
    icd_dirs = ["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d"]
    has_icd = any(Path(d).is_dir() and any(Path(d).glob("*.json")) for d in icd_dirs)
    loader = any(Path(p).exists() for p in ("/usr/lib/x86_64-linux-gnu/libvulkan.so.1", "/usr/lib/libvulkan.so.1"))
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
        path.split("/")[-1]: entry.get("ContainerBlueprint", entry.get("ViewBlueprint", {})).get("display_name")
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


def _screenshot(viewer, max_size: int, attempts: int = 3) -> bytes:
    """The whole viewer as PNG; the first capture on a software rasterizer may time out, so retry."""
    last: Exception | None = None
    for _ in range(attempts):
        try:
            png = viewer.take_screenshot(max_size=max_size)
            if png:
                return png
        except Exception as exc:  # the viewer reports a timeout as a generic error
            last = exc
        time.sleep(1.0)
    raise RuntimeError(f"screenshot failed after {attempts} attempts: {last}")


def render_gallery(
    rrd: str | os.PathLike, out_dir: str | os.PathLike, shots: list[Shot], *, max_size: int = 1024, settle: float = 2.0
) -> list[Path]:
    """Open `rrd` in a headless viewer, and for each shot activate its tab, set its time, save a PNG."""
    from rerun.experimental import ViewerClient

    exe = rerun_executable()
    if exe is None:
        raise FileNotFoundError("no `rerun` executable found; install rerun-sdk into this environment")
    os.environ.setdefault("XDG_RUNTIME_DIR", str(Path(out_dir).resolve()))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    with ViewerClient.spawn(headless=True, port=_free_port(), hide_welcome_screen=True, executable_path=exe) as viewer:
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
            tmp.write_bytes(_screenshot(viewer, max_size))
            os.replace(tmp, path)
            written.append(path)
    return written
