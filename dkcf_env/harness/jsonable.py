"""Plain JSON data from the nested values the harness writes (scenario dicts, trial fields, rows).

One cleaner for every file the harness writes, so a value reads back the same from a recording's
scenario, a sweep trial file and ``trials.csv``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["jsonable"]


def jsonable(value: Any) -> Any:
    """Plain-Python copy of ``value``: mappings -> dicts with ``str`` keys, tuples, lists and
    numpy arrays -> lists, numpy scalars -> Python scalars; anything else as it is.

    Infinite and NaN floats stay floats: Python's json writes and reads them as ``Infinity``
    and ``NaN``.
    """
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    return value
