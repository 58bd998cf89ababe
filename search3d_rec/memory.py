"""Keeping the process's resident memory close to what it really uses.

Two sources of resident memory that nothing in the pipeline needs:

* glibc keeps freed heap memory mapped for reuse. The pipeline's steps allocate many short-lived
  arrays of 1–30 MB (per-frame images, edge lists, projected vertices, encoder activations); freed,
  they stay resident, and the next step's arrays land elsewhere, so the peak is the sum of the
  leftovers. `release_free_heap` hands free pages back (glibc's `malloc_trim`) at step and batch
  boundaries, where little is live.
* `import open3d` also imports Open3D's Plotly/Dash viewer (`open3d.visualization.draw_plotly`: Dash,
  Werkzeug, Plotly, Pydantic, about 30 MB and 0.3 s) although this project never draws with it.
  `defer_open3d_plotly` puts a stand-in in its place that loads the real module on first use.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import importlib
import sys
import types
from functools import lru_cache

_PLOTLY_MODULE = "open3d.visualization.draw_plotly"
_PLOTLY_NAMES = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


@lru_cache(maxsize=1)
def _malloc_trim():
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc.malloc_trim
    except (OSError, AttributeError):  # not glibc (musl has no malloc_trim)
        return None


def release_free_heap() -> None:
    """Return the allocator's free pages to the system (glibc; a no-op elsewhere)."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def _real_plotly_module():
    """Replace the stand-in with Open3D's own module (imported now) and return it."""
    stand_in = sys.modules.pop(_PLOTLY_MODULE, None)
    try:
        return importlib.import_module(_PLOTLY_MODULE)
    except Exception:
        if stand_in is not None:
            sys.modules[_PLOTLY_MODULE] = stand_in
        raise


def defer_open3d_plotly() -> None:
    """Make `import open3d` skip its Plotly/Dash viewer until one of its functions is called."""
    if "open3d" in sys.modules or _PLOTLY_MODULE in sys.modules:
        return  # too late, or already done
    stand_in = types.ModuleType(_PLOTLY_MODULE, "Stand-in: Open3D's Plotly viewer, imported on first use.")

    def forward(name: str):
        def call(*args, **kwargs):
            return getattr(_real_plotly_module(), name)(*args, **kwargs)

        call.__name__ = name
        return call

    for name in _PLOTLY_NAMES:
        setattr(stand_in, name, forward(name))
    def other(name: str):
        if name.startswith("__"):  # the import system probes __path__ and the like: not a use
            raise AttributeError(name)
        return getattr(_real_plotly_module(), name)

    stand_in.__getattr__ = other  # type: ignore[attr-defined]
    sys.modules[_PLOTLY_MODULE] = stand_in
