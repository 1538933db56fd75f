"""Deterministic dense point samples on triangles.

Top-down products (maps, pictures) cannot rasterise vertical faces — a wall or a
table leg has zero area seen from above — so they sample points over every triangle
instead, on a barycentric grid fine enough that no grid cell is skipped.
"""

from __future__ import annotations

import numpy as np


def sample_triangles(
    triangles: np.ndarray, spacing: float, max_points: int = 40_000_000
) -> tuple[np.ndarray, np.ndarray]:
    """Points on each triangle of `triangles` (F, 3, 3), no two neighbours farther apart
    than `spacing` along an edge, vertices included. Returns (points (N, 3), face (N,)).

    The grid has n = ceil(longest edge / spacing) steps per edge: a triangle with n
    steps yields (n + 1)(n + 2) / 2 points.
    """
    tri = np.asarray(triangles, dtype=np.float64)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3):
        raise ValueError(f"triangles must be (F, 3, 3), got {tri.shape}")
    if spacing <= 0:
        raise ValueError(f"spacing must be positive, got {spacing}")
    edges = np.stack(
        [
            np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1),
            np.linalg.norm(tri[:, 2] - tri[:, 1], axis=1),
            np.linalg.norm(tri[:, 0] - tri[:, 2], axis=1),
        ],
        axis=1,
    )
    steps = np.maximum(1, np.ceil(edges.max(axis=1) / spacing)).astype(np.int64)
    total = int(((steps + 1) * (steps + 2) // 2).sum())
    if total > max_points:
        raise ValueError(
            f"sampling at {spacing} m would make {total} points (limit {max_points}); "
            "use a coarser spacing"
        )
    pts_out: list[np.ndarray] = []
    face_out: list[np.ndarray] = []
    # Triangles with the same step count share one barycentric pattern: batch them.
    for n in np.unique(steps):
        idx = np.flatnonzero(steps == n)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        a = (i[keep] / n)[None, :, None]
        b = (j[keep] / n)[None, :, None]
        t = tri[idx]
        o = t[:, None, 0]
        p = o + a * (t[:, None, 1] - o) + b * (t[:, None, 2] - o)
        pts_out.append(p.reshape(-1, 3))
        face_out.append(np.repeat(idx, keep.sum()))
    return np.concatenate(pts_out), np.concatenate(face_out)
