"""Small closed-form linear algebra for kernels: 2x2 inverses and positive-definiteness tests.

Each test answers a different question, named for it, and each is exact to the code it
replaced (episodes depend on their decisions bit for bit):

* :func:`symmetric_positive_definite_2x2` -- exact symmetry and positive leading minors of
  many 2x2 matrices (detection and measurement covariances);
* :func:`clearly_positive_definite_3x3` -- a proof with margins that a symmetric 3x3 matrix is
  positive definite (False: undecided, let an eigenvalue test decide);
* :func:`cholesky_succeeds` -- whether ``A - shift I`` has a Cholesky factorisation, the test
  ``np.linalg.cholesky`` makes.
"""

from __future__ import annotations

import math

import numpy as np

from trackers.numerics.jit import jit

__all__ = ["ADJ_SIGN", "cholesky_succeeds", "clearly_positive_definite_3x3", "inv_2x2",
           "inv_2x2_parts", "symmetric_positive_definite_2x2"]


#: Signs of the 2x2 adjugate: adj([[a, b], [c, d]]) = [[d, -b], [-c, a]] = reversed * ADJ_SIGN.
ADJ_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])
ADJ_SIGN.flags.writeable = False


def inv_2x2(S: np.ndarray) -> np.ndarray:
    """Closed-form inverses of invertible 2x2 matrices ``S (q, 2, 2)``: the adjugate
    ``[[d, -b], [-c, a]]`` over the determinant (exactly symmetric when ``S`` is)."""
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    return S[:, ::-1, ::-1].swapaxes(1, 2) * ADJ_SIGN / det[:, None, None]


@jit
def inv_2x2_parts(a: float, b: float, c: float, d: float) -> tuple[float, float, float, float]:
    """Closed-form inverse of ``[[a, b], [c, d]]`` (compiled code): the adjugate
    ``[[d, -b], [-c, a]]`` over ``det = a d - b c``, as ``(i00, i01, i10, i11)``; the same
    operations as :func:`inv_2x2` (inf / nan for a singular matrix)."""
    det = a * d - b * c
    return d / det, -b / det, -c / det, a / det


@jit
def cholesky_succeeds(A: np.ndarray, shift: float, L: np.ndarray) -> bool:
    """Whether ``A - shift I`` (symmetric ``(d, d)``, only its lower triangle read) has a
    Cholesky factorisation: every pivot > 0 (False for NaN). Compiled; the test of
    ``np.linalg.cholesky`` (LAPACK's potrf) up to rounding of the pivots. ``L`` is a
    ``(d, d)`` scratch array (its lower triangle receives the factor)."""
    d = A.shape[0]
    for j in range(d):
        s = A[j, j] - shift
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, d):
            v = A[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    return True


@jit
def symmetric_positive_definite_2x2(R: np.ndarray) -> bool:
    """Whether every finite float64 ``R (k, 2, 2)`` is exactly symmetric with positive leading
    minors (a minor that overflows to NaN counts as a failure, quietly). Compiled."""
    for i in range(R.shape[0]):
        r00 = R[i, 0, 0]
        r01 = R[i, 0, 1]
        # NaN (an overflowed minor) fails both comparisons
        if not (r00 > 0 and r00 * R[i, 1, 1] - r01 * r01 > 0 and r01 == R[i, 1, 0]):
            return False
    return True


@jit
def clearly_positive_definite_3x3(
    a: float, b: float, c: float, d: float, e: float, f: float, scale: float
) -> bool:
    """Whether the symmetric 3x3 matrix ``[[a, b, c], [b, d, e], [c, e, f]]`` is positive
    definite with its smallest eigenvalue above ~1e-8 ``scale`` (``scale`` = its largest
    absolute entry), so far above rounding that an eigendecomposition cannot find a negative
    one; False means "undecided", not "indefinite".

    Sylvester's criterion with margins far above the rounding of the minors makes it positive
    definite, and then ``lambda_min = det / (lambda_2 lambda_3) >= 4 det / trace^2``.
    """
    # on the matrix divided by its scale (entries in [-1, 1]), so that no product underflows
    # or overflows whatever the units
    a, b, c, d, e, f = a / scale, b / scale, c / scale, d / scale, e / scale, f / scale
    minor2 = a * d - b * b
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    tr = a + d + f
    return a > 1e-8 and minor2 > 1e-8 and det > 1e-8 and 4.0 * det > 1e-8 * tr * tr
