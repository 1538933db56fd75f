"""The Egomap's depth splat as two compiled loops (numba), for `Egomap.integrate`.

Why: the NumPy splat makes ~25 passes over the image's points (masks, products, the frame
change, cell indices, two scatters) and was a visible share of a step at stride 2 on the
160x120 camera (the memory ring of every training env) and more at stride 1 (the classical
planner; docs/benchmarks.md, "PPO training"). The
loops do the same float32 arithmetic term by term, with the constants rounded to float32
as NumPy rounds a Python float meeting a float32 array, and the cell indices in float64 as
NumPy computes them against the float64 origin: the maps and the new obstacle cells are the
same (tests/test_classical.py compares them over episodes of random depth and motion).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["project_points", "splat_points"]

_OPTS = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**_OPTS)
def project_points(
    d: np.ndarray, rx: np.ndarray, ry: np.ndarray, far: np.float32, lift: np.float32,
    px: np.float32, pz: np.float32, c: np.float32, s: np.float32,
    wx: np.ndarray, wz: np.ndarray, hh: np.ndarray,
) -> int:  # fmt: skip
    """The valid pixels (0 < d < far) of the (h, w) float32 depth `d` as map-frame points
    (wx, wz) and heights hh (the first n entries of each, n returned)."""
    n = 0
    for i in range(d.shape[0]):
        for j in range(d.shape[1]):
            v = d[i, j]
            if v > 0 and v < far:
                lx = v * rx[i, j]
                lz = -v
                hh[n] = v * ry[i, j] + lift
                wx[n] = px + c * lx + s * lz
                wz[n] = pz - s * lx + c * lz
                n += 1
    return n


@njit(**_OPTS)
def splat_points(
    wx: np.ndarray, wz: np.ndarray, hh: np.ndarray, n: int, ox: float, oz: float,
    inv: float, nx: int, lo: np.float32, hi: np.float32,
    explored: np.ndarray, obstacles: np.ndarray, new: np.ndarray,
) -> int:  # fmt: skip
    """Mark the n points' cells explored, those in the band (lo, hi) obstacles (flat bool
    maps of width nx); the first m entries of `new` (m returned) are the cells that became
    obstacles."""
    m = 0
    for k in range(n):
        col = np.int64((np.float64(wx[k]) - ox) * inv)
        row = np.int64((np.float64(wz[k]) - oz) * inv)
        f = row * nx + col
        explored[f] = True
        h = hh[k]
        if h > lo and h < hi and not obstacles[f]:
            obstacles[f] = True
            new[m] = f
            m += 1
    return m
