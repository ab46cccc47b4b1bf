"""Angle wrapping, in the three conventions the episodes were built on.

Each is bit-exact to the code it replaced, and each is used where its exact rounding is part of
a recorded behaviour, so they are not merged into one (that would change episodes in the last
bits):

* :func:`wrap_exact` -- (-pi, pi] by the IEEE remainder, exact (no rounding at all): scenario
  validation and localization.
* :func:`wrap_mod` -- (-pi, pi] as ``pi - mod(pi - a, 2 pi)`` with numpy's float modulo (one
  rounding): frame alignment.
* :func:`wrap_shifted` -- [-pi, pi) as ``mod(a + pi, 2 pi) - pi`` (numpy's modulo, two
  roundings): the explorer's steering.

``*_jit`` are the compiled scalar forms, for kernels (numba has no ``math.remainder``).
"""

from __future__ import annotations

import math

import numpy as np

from trackers.numerics.jit import jit

__all__ = ["wrap_exact", "wrap_exact_jit", "wrap_mod", "wrap_mod_jit", "wrap_shifted",
           "wrap_shifted_jit"]

_TWO_PI = 2.0 * math.pi


def wrap_exact(a: float) -> float:
    """``a`` (rad) wrapped to (-pi, pi] by the IEEE remainder by 2 pi: exact."""
    w = math.remainder(float(a), _TWO_PI)
    return math.pi if w == -math.pi else w


@jit
def wrap_exact_jit(a):
    """:func:`wrap_exact` compiled: ``math.remainder(a, 2 pi)`` from the exact ``fmod``, then
    -pi -> pi."""
    p = _TWO_PI
    r = np.fmod(a, 2.0 * p)  # exact; differs from a by an even multiple of p: same parity
    x = abs(r)
    half = 0.5 * p
    if x > half:
        x -= p  # Sterbenz: exact for x in [p/2, 2p]
        if x >= half:
            x -= p
    w = -x if math.copysign(1.0, r) < 0.0 else x  # the sign of a (fmod keeps it)
    return math.pi if w == -math.pi else w


def wrap_mod(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) ``a`` (rad, any shape) wrapped to (-pi, pi] as ``pi - mod(pi - a, 2 pi)``; a
    float for a scalar."""
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)
    return float(w) if np.ndim(w) == 0 else w


@jit
def wrap_mod_jit(a):
    """:func:`wrap_mod` of one float, compiled (numpy's float modulo: fmod, then the sign
    fix-up and -0 -> +0)."""
    m = np.fmod(np.pi - a, 2.0 * np.pi)
    if m < 0.0:
        m += 2.0 * np.pi
    elif m == 0.0:
        m = 0.0
    return np.pi - m


def wrap_shifted(a):
    """Angle(s) ``a`` (rad) wrapped to [-pi, pi) as ``mod(a + pi, 2 pi) - pi``."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


wrap_shifted_jit = jit(inline="always")(wrap_shifted)
wrap_shifted_jit.__doc__ = ":func:`wrap_shifted` of one float, compiled (inlined)."
