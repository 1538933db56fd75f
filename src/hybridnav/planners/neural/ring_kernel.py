"""The memory ring's reading as one compiled loop (numba), for `MemoryRing.read`.

Why: the NumPy reading transforms all 64 rays x 60 sample points to map cells, looks every
one of them up and reduces, ~15 array calls for 16 numbers; it was a sizeable share of a
training env step. The loop walks each ray out from the body and stops at its first
obstacle. The float64 arithmetic is NumPy's, term by term and in the same order, so the
readings are the same bits (tests/test_memory_ring.py compares them on random maps and poses).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["ring_reading"]


@njit(cache=True, nogil=True, error_model="numpy")
def ring_reading(
    obstacles: np.ndarray, origin_x: float, origin_z: float, cell: float,
    px: float, pz: float, c: float, s: float,
    lx: np.ndarray, lz: np.ndarray, radii: np.ndarray, radius: float, sectors: int,
) -> np.ndarray:  # fmt: skip
    """(sectors,) float32: per sector, the nearest obstacle along any of its rays (the rows
    of `lx`, `lz`: agent-frame sample points at `radii`) / radius, 1 where none."""
    n_rays, n_pts = lx.shape
    per = n_rays // sectors
    h, w = obstacles.shape
    out = np.empty(sectors, np.float32)
    for k in range(sectors):
        best = radius
        for q in range(k * per, (k + 1) * per):
            d = radius
            for j in range(n_pts):
                x, z = lx[q, j], lz[q, j]
                wx = px + c * x + s * z
                wz = pz - s * x + c * z
                col = math.floor((wx - origin_x) / cell)
                row = math.floor((wz - origin_z) / cell)
                if 0 <= row < h and 0 <= col < w and obstacles[int(row), int(col)]:
                    d = radii[j]
                    break
            if d < best:
                best = d
        out[k] = np.float32(best / radius)
    return out
