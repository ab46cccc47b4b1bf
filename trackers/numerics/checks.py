"""Finite-number tests for validation code (plain Python, cheap on hot paths)."""

from __future__ import annotations

import numpy as np

__all__ = ["REAL_TYPES", "is_real"]

#: The scalar types accepted as real numbers: Python and numpy ints and floats (bool excluded
#: by :func:`is_real`). A plain isinstance on a tuple: far cheaper than ``numbers.Real``.
REAL_TYPES = (int, float, np.integer, np.floating)


def is_real(value: object) -> bool:
    """Whether ``value`` is a real number: an int or float (Python or numpy), not a bool. It
    may still be NaN or infinite: callers check finiteness with the bounds they need."""
    return isinstance(value, REAL_TYPES) and not isinstance(value, bool)
