"""The loader registry: each input format registers a name, a detector and what it expects.

Like kiss-icp's datasets/ folder: `open_scan` picks the first loader whose detector accepts the input
(highest priority first), or the one the user names. Loader modules keep heavy imports inside functions so
that detection stays cheap.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from search3d_rec.errors import InputError
from search3d_rec.scan import Scan


@dataclass(frozen=True)
class LoaderSpec:
    name: str
    detect: Callable[[str], bool]
    open: Callable[..., Scan]
    expects: str  # one phrase: what the input looks like
    priority: int = 0


_LOADERS: dict[str, LoaderSpec] = {}


def register(name: str, detect: Callable[[str], bool], expects: str, priority: int = 0):
    """Decorator for a loader function `open(path_or_uri, **options) -> Scan`."""

    def wrap(fn: Callable[..., Scan]) -> Callable[..., Scan]:
        _LOADERS[name] = LoaderSpec(name, detect, fn, expects, priority)
        return fn

    return wrap


def loaders() -> list[LoaderSpec]:
    """All registered loaders, in detection order."""
    return sorted(_LOADERS.values(), key=lambda s: (-s.priority, s.name))


def supported_inputs() -> str:
    return "; ".join(f"{s.name}: {s.expects}" for s in loaders())


def find_loader(uri: str, loader: str | None = None) -> LoaderSpec:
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
