"""The loader registry: each input format has a name, a detector and what it expects.

Like kiss-icp's datasets/ folder: `open_scan` picks the first loader whose detector accepts the input
(highest priority first), or the one the user names. The built-in loader modules are listed here by name
and imported on first use; each declares its formats in a module-level `LOADERS` tuple of `LoaderSpec`, so
no loader imports the registry (no import cycle). Other code can add a format with `register`. Loader
modules keep heavy imports inside functions so that detection stays cheap.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from importlib import import_module

from loaders.spec import LoaderSpec
from search3d_rec.errors import InputError
from search3d_rec.scan import Scan

# The modules that declare the built-in formats (in `LOADERS`), imported when a loader is first looked up.
BUILTIN_MODULES = (
    "loaders.synthetic",
    "loaders.scan_folder.scannet",
    "loaders.scan_folder.threerscan",
    "loaders.scan_folder.redwood",
    "loaders.scan_folder.tum",
    "loaders.mcap.reader",
    "loaders.rosbag.reader",
    "loaders.rrd.reader",
    "loaders.colmap",
    "loaders.captures.sens",
    "loaders.captures.record3d",
    "loaders.captures.arkitscenes",
    "loaders.captures.scannetpp",
    "loaders.captures.nerfstudio",
)

_LOADERS: dict[str, LoaderSpec] = {}
_builtins_loaded = False


def _load_builtins() -> None:
    global _builtins_loaded
    if _builtins_loaded:
        return
    for module_name in BUILTIN_MODULES:
        try:
            module = import_module(module_name)
        except ModuleNotFoundError as err:  # a loader left out of this installation; its deps must import
            if err.name != module_name:
                raise
            continue
        for spec in module.LOADERS:
            _LOADERS.setdefault(spec.name, spec)
    _builtins_loaded = True


def register(name: str, detect: Callable[[str], bool], expects: str, priority: int = 0):
    """Decorator that adds a format from outside `loaders/`: `open(path_or_uri, **options) -> Scan`."""

    def wrap(fn: Callable[..., Scan]) -> Callable[..., Scan]:
        _load_builtins()
        _LOADERS[name] = LoaderSpec(name, detect, fn, expects, priority)
        return fn

    return wrap


def loaders() -> list[LoaderSpec]:
    """All registered loaders, in detection order."""
    _load_builtins()
    return sorted(_LOADERS.values(), key=lambda s: (-s.priority, s.name))


def supported_inputs() -> str:
    return "; ".join(f"{s.name}: {s.expects}" for s in loaders())


def find_loader(uri: str, loader: str | None = None) -> LoaderSpec:
    _load_builtins()
    if loader:
        if loader not in _LOADERS:
            raise InputError(f"unknown loader {loader!r}; choose one of: {', '.join(sorted(_LOADERS))}")
        return _LOADERS[loader]
    for spec in loaders():
        try:
            if spec.detect(uri):
                return spec
        except OSError:
            continue
    raise InputError(
        f"no loader recognises {_short(uri)!r}{_near_miss(uri)}; supported: "
        f"{', '.join(s.name for s in loaders())} (`search3d-rec inspect --help` says what each expects)"
    )


_FRAME_DIRS = ("color", "depth", "pose", "intrinsic", "rgb", "image", "images", "sequence", "sparse")


def _near_miss(uri: str) -> str:
    """A hint when a path does not exist, or is a folder with part of a known layout."""
    import os

    if "://" in uri or uri.startswith("synthetic"):
        return ""
    if not os.path.exists(uri):
        return " (no such file or folder)"
    if os.path.isdir(uri):
        present = [d for d in _FRAME_DIRS if os.path.isdir(os.path.join(uri, d))]
        if {"color", "pose"} <= set(present) and "depth" not in present:
            return " (it has color/ and pose/ but no depth/: a ScanNet-style folder needs pose/ color/ depth/ intrinsic/)"
        if present:
            return f" (it has {', '.join(p + '/' for p in present)}, which is not a complete layout)"
        if not os.listdir(uri):
            return " (the folder is empty)"
    return ""


POSITIVE_OPTIONS = {  # loader options that only make sense above zero (a division by them follows)
    "depth_scale": "raw depth units per metre, 1000 for millimetres",
    "fps": "frames per second, used to synthesise timestamps",
}


def check_options(spec: LoaderSpec, options: dict) -> None:
    """Refuse options the loader does not take, and numbers that are not numbers (before any reading)."""
    params = list(inspect.signature(spec.open).parameters.values())[1:]
    open_ended = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)
    known = {p.name: p for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    for key, value in options.items():
        if key not in known:
            if open_ended:
                continue
            names = ", ".join(sorted(known)) or "none"
            raise InputError(f"the {spec.name} loader has no option {_short(key)!r}; its options: {names}")
        default = known[key].default
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise InputError(f"--opt {key} must be true or false, got {_short(value)!r}")
        elif isinstance(default, (int, float)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"--opt {key} must be a number, got {_short(value)!r}")
    for key, meaning in POSITIVE_OPTIONS.items():
        value = options.get(key)
        if value is not None and (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not value > 0
            or not math.isfinite(value)
        ):
            raise InputError(f"--opt {key} must be a positive number ({meaning}), got {_short(value)!r}")


def _short(value) -> str:
    text = str(value)
    text = "".join(ch if ch.isprintable() else "?" for ch in text)
    return text if len(text) <= 60 else text[:57] + "..."


def open_scan(uri: str, loader: str | None = None, **options) -> Scan:
    """Open any supported input as a `Scan` (frames read lazily)."""
    spec = find_loader(str(uri), loader)
    check_options(spec, options)
    scan = spec.open(str(uri), **options)
    scan.loader = scan.loader or spec.name
    return scan
