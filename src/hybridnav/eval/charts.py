"""Charts drawn with matplotlib: curves and bars with axes, ticks and units.

A chart is read against its axes (where does the share cross 50 %, how many env steps until
SPL levels off), which a bitmap with a min and a max label cannot answer; top-down maps and
frame strips are pictures, not charts, and stay PIL (`hybridnav.eval.viz`).

Figures are made on matplotlib's Agg canvas directly, never through pyplot: no global
figure state, no display needed, safe in worker processes, and a user's own pyplot session
is left alone. Each chart comes back as a PIL image, so that the writers save it as they
save every picture (atomically, `hybridnav.eval.viz.save_png`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from PIL import Image

__all__ = ["COLOURS", "DPI", "figure", "rgb", "to_image"]

# matplotlib's tab10, as 0-255 RGB: the colour of run / switch i in every chart
COLOURS = ((31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14),
           (23, 190, 207), (140, 86, 75), (227, 119, 194))  # fmt: skip
DPI = 100


def rgb(colour: Sequence[int]) -> tuple[float, ...]:
    """A 0-255 RGB triple as matplotlib's 0-1 one."""
    return tuple(c / 255.0 for c in colour)


def figure(width_px: int, height_px: int, **subplots: Any) -> tuple[Any, Any]:
    """(figure, axes) of `width_px` × `height_px` pixels on an Agg canvas; `subplots` go to
    ``Figure.subplots`` (nrows, ncols, squeeze, gridspec_kw, ...)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots(**subplots)
    return fig, ax


def to_image(fig: Any) -> Image.Image:
    """The figure rendered as an RGB PIL image (its canvas closed with it)."""
    canvas = fig.canvas
    canvas.draw()
    img = Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    fig.clear()
    return img
