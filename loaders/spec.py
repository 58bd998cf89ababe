"""What a loader declares about itself: a name, a detector, the function that opens it, what it expects."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from search3d_rec.scan import Scan


@dataclass(frozen=True)
class LoaderSpec:
    """One input format. A loader module lists its formats in a module-level `LOADERS` tuple."""

    name: str
    detect: Callable[[str], bool]
    open: Callable[..., Scan]
    expects: str  # one phrase: what the input looks like
    priority: int = 0
