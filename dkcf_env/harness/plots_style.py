"""What every figure of :mod:`dkcf_env.harness.plots` shares: the palettes, the Agg canvas, the
PNG writer and the row helpers.

Objects, robots and obstacles have palettes of their own, so no robot ever takes an object's
colour: :func:`object_colors` and :func:`robot_colors` give ``n`` distinct colours for any ``n``
(the qualitative base palette first, then golden-angle hues of another lightness for each
group, never a repeat), and obstacles and walls are neutral greys.
"""

from __future__ import annotations

import colorsys
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

#: Colour cycle for objects (truth and the tracks assigned to them): matplotlib's tab10.
PALETTE = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
)  # fmt: skip
#: Colours of robots: dark, saturated, none of them red (the objects of the MuJoCo scene are
#: red spheres) and none in :data:`PALETTE`.
ROBOT_PALETTE = (
    "#08519c", "#1b9e77", "#6a3d9a", "#d95f02", "#4d9221", "#b8860b", "#01665e", "#5e3c99",
)  # fmt: skip
UNASSIGNED_COLOR = "#555555"
#: Walls and obstacles in the top-down plots (fill, edge).
WALL_COLOR = "#3a3a3a"
OBSTACLE_COLOR = "#b0b0b0"
OBSTACLE_EDGE = "#6b6b6b"

# lightness of the generated colours past the base palette, per group: (saturation, value)
_OBJECT_SV = (0.70, 0.90)
_ROBOT_SV = (0.85, 0.50)


def _generated(k: int, sv: tuple[float, float], phase: float) -> str:
    h = (phase + 0.6180339887498949 * k) % 1.0
    r, g, b = colorsys.hsv_to_rgb(h, *sv)
    return "#{:02x}{:02x}{:02x}".format(*(round(255 * c) for c in (r, g, b)))


def _colors(n: int, base: tuple[str, ...], sv: tuple[float, float], phase: float) -> list[str]:
    out = list(base[:n])
    seen, k = set(out) | set(PALETTE) | set(ROBOT_PALETTE), 0
    while len(out) < n:
        c = _generated(k, sv, phase)
        k += 1
        if c not in seen:
            seen.add(c)
            out.append(c)
    return out


def object_colors(n: int) -> list[str]:
    """``n`` distinct object colours: :data:`PALETTE`, then generated light hues."""
    return _colors(n, PALETTE, _OBJECT_SV, 0.05)


def robot_colors(n: int) -> list[str]:
    """``n`` distinct robot colours, disjoint from every object colour: :data:`ROBOT_PALETTE`,
    then generated dark hues."""
    return _colors(n, ROBOT_PALETTE, _ROBOT_SV, 0.55)


def new_figure(width_in: float, height_in: float, dpi: float) -> Figure:
    """A matplotlib Figure on its own Agg canvas (no pyplot, no display)."""
    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, path: str | os.PathLike, **kwargs: Any) -> Path:
    """Write ``fig`` as PNG to exactly ``path`` (parent folders created) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", **kwargs)
    return path


def as_rows(rows: Any) -> list[Mapping[str, Any]]:
    """``trials.csv`` rows as a list of mappings (a pandas DataFrame works too)."""
    if hasattr(rows, "to_dict"):
        rows = rows.to_dict("records")
    return list(rows)


def as_float(value: Any) -> float:
    """A cell as a float (None and "" are NaN)."""
    if value is None or value == "":
        return float("nan")
    return float(value)


def natural_key(text: str) -> tuple:
    """Sort key in which ``robot_2`` comes before ``robot_10``."""
    return tuple(int(s) if s.isdigit() else s for s in re.split(r"(\d+)", str(text)))
