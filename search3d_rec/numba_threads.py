"""numba's threading layer for this package's parallel kernels: a thread-safe one, without its noise.

The 2D segmenter runs on a worker thread while the main thread renders or projects frames, so two threads
can launch parallel kernels at the same time; numba's fallback `workqueue` layer aborts the process when
that happens. Unless the user chose a layer (`NUMBA_THREADING_LAYER`), a thread-safe one is asked for
(TBB or OpenMP). numba notes an old TBB when it starts its threads and then takes OpenMP by itself; that
note is noise for a user and is silenced. Every module with a parallel kernel imports this one first.
"""

from __future__ import annotations

import os
import warnings

import numba

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "threadsafe"
warnings.filterwarnings("ignore", message="The TBB threading layer requires", category=numba.NumbaWarning)
