"""One place for how the per-scan kernels are compiled.

The agents run several hundred tiny array operations per control period (a 360-beam scan,
a handful of tracks, 2x2 and 4x4 matrices). At that size numpy's per-call overhead, not
arithmetic, dominates, so the hot loops are compiled with numba instead.

Settings, and why:

* ``cache=True``: compiled machine code is stored beside the module (``__pycache__``) and
  reused by later processes (sweep workers, tests), so only the first run on a machine pays
  the compile time.
* ``error_model="numpy"``: division by zero gives inf / nan as numpy does, instead of raising
  ``ZeroDivisionError``; callers validate their inputs and check results as before.
* ``fastmath`` stays off: IEEE arithmetic in source order keeps episodes bit-for-bit
  reproducible across runs and machines with the same build.
* ``nogil=True``: kernels hold no Python state, so threads may run them side by side.
"""

from __future__ import annotations

import numba

__all__ = ["jit"]


def jit(func=None, **options):
    """``numba.njit`` with the project's settings; use as ``@jit`` or ``@jit(inline=...)``."""
    settings = {"cache": True, "error_model": "numpy", "fastmath": False, "nogil": True}
    settings.update(options)
    if func is None:
        return numba.njit(**settings)
    return numba.njit(**settings)(func)
