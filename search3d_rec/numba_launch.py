"""The first launch of a parallel numba kernel, without its threading-layer note.

numba notes an old TBB when it first starts its threads and then picks another threading layer by itself;
that note is noise for a user, so the first parallel launch of the process runs with it silenced.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numba

_TBB_NOTE = "The TBB threading layer requires"
_threads_started = False


def launch(kernel: Callable[..., Any], *args: Any) -> Any:
    """`kernel(*args)`; the process's first call hides numba's TBB version note."""
    global _threads_started
    if _threads_started:
        return kernel(*args)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_TBB_NOTE, category=numba.NumbaWarning)
        out = kernel(*args)
    _threads_started = True
    return out
