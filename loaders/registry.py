"""The loader registry: each input format has a name, a detector and what it expects.

Like kiss-icp's datasets/ folder: `open_scan` picks the first loader whose detector accepts the input
(highest priority first), or the one the user names. The built-in loader modules are listed here by name
and imported on first use; each declares its formats in a module-level `LOADERS` tuple of `LoaderSpec`, so
no loader imports the registry (no import cycle). Other code can add a format with `register`. Loader
modules keep heavy imports inside functions so that detection stays cheap.
"""

from __future__ import annotations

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
    "loaders.colmap",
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
    raise InputError(f"no loader recognises {uri!r}. Supported inputs — {supported_inputs()}")


def open_scan(uri: str, loader: str | None = None, **options) -> Scan:
    """Open any supported input as a `Scan` (frames read lazily)."""
    spec = find_loader(str(uri), loader)
    scan = spec.open(str(uri), **options)
    scan.loader = scan.loader or spec.name
    return scan
