"""numba set-up shared by the compiled kernels (import ``njit``/``prange`` from here).

Threading layer: numba's kernels and torch's own ops alternate many times per training
step. torch runs its ops on an OpenMP pool whose threads keep spinning for a while after
each op; numba's default layer (``tbb`` or ``workqueue``) runs threads that then compete with them for the cores.
With numba's ``omp`` layer both sides use OpenMP and hand the cores over cleanly: a full
training step (benchmarks/raster.py, 100k Gaussians, 2 cores) went 0.161 s → 0.145 s.
``NUMBA_THREADING_LAYER`` in the environment still wins.

GNU OpenMP is not fork-safe (neither is torch's own pool): Tessera starts its worker
processes with ``spawn`` everywhere.
"""

from __future__ import annotations

import os

import numba
from numba import njit, prange  # noqa: F401  (re-exported)


def _prefer_openmp() -> None:
    if "NUMBA_THREADING_LAYER" in os.environ:
        return
    try:
        from numba.np.ufunc import omppool  # noqa: F401  (raises where numba has no OpenMP)
    except ImportError:
        return
    # numba re-reads its configuration from the environment (``reload_config``), so the
    # choice is made there; child processes inherit it.
    os.environ["NUMBA_THREADING_LAYER"] = "omp"
    numba.config.THREADING_LAYER = "omp"


_prefer_openmp()
