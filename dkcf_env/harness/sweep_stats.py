"""Confidence intervals over seeds: a mean's, and a paired difference's (numpy and scipy only,
shared by ``sweep_summary`` and ``plots_sweep``)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy import stats as _st

#: Level of every confidence interval of the sweep outputs.
CI_LEVEL = 0.95


@dataclass(frozen=True)
class MeanCI:
    """Mean of the finite values and its two-sided t interval (``n - 1`` degrees of freedom).

    ``lo``/``hi`` are NaN when ``n < 2`` (no spread to estimate); ``mean`` is NaN when ``n == 0``.
    """

    n: int
    mean: float
    lo: float
    hi: float

    @classmethod
    def of(cls, values: Iterable[float | None], level: float = CI_LEVEL) -> MeanCI:
        v = np.asarray([np.nan if x is None else x for x in values], dtype=np.float64)
        v = v[np.isfinite(v)]
        nan = float("nan")
        if len(v) == 0:
            return cls(0, nan, nan, nan)
        mean = float(np.mean(v))
        if len(v) < 2:
            return cls(1, mean, nan, nan)
        half = float(_st.t.ppf(0.5 + level / 2, len(v) - 1) * np.std(v, ddof=1) / np.sqrt(len(v)))
        return cls(len(v), mean, mean - half, mean + half)


def per_seed(pairs: Iterable[tuple[int, float | None]]) -> dict[int, float]:
    """``{seed: mean of its finite values}`` from ``(seed, value)`` pairs (seeds with none left
    out)."""
    acc: dict[int, list[float]] = {}
    for seed, value in pairs:
        if value is not None and np.isfinite(value):
            acc.setdefault(seed, []).append(float(value))
    return {s: float(np.mean(v)) for s, v in acc.items()}


def paired_difference(
    values: Mapping[int, float], baseline: Mapping[int, float], level: float = CI_LEVEL
) -> MeanCI:
    """Mean of ``values[s] - baseline[s]`` over the seeds ``s`` both have, with its t interval."""
    common = sorted(set(values) & set(baseline))
    return MeanCI.of([values[s] - baseline[s] for s in common], level)
