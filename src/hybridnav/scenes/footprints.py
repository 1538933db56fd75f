"""Triangles seen from above: clipped footprints and the grid cells they cover.

Top-down products (the navigable grid, maps, pictures) need what each triangle covers seen
from above. A vertical face has no area from above, so it is clipped to a height band and
kept as the segment it covers; every cell a footprint touches is found by an exact
separating-axis test, so the cost grows with the area a triangle covers and not with the
square of its longest edge (a 20 m wall of two triangles costs as many cells as it crosses).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

CHUNK = 1_000_000  # candidate (polygon, cell) pairs evaluated per numpy batch
# Candidate (polygon, cell) pairs one call may visit: far past any real scan at 5 cm (a
# 1,000 m² floor is 0.4 M cells); beyond it the mesh is almost surely in the wrong units.
MAX_CANDIDATES = 2_000_000_000
_VERTICAL_NY = 1e-6  # |unit normal y| below this: a vertical face, no height gradient


def clip_halfspace(
    poly: np.ndarray, count: np.ndarray, sign: float, level: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sutherland-Hodgman clip of convex polygons (N, K, 3) with `count` valid vertices each
    against sign * (y - level) >= 0, vectorised. Returns (N, K + 1, 3) polygons whose unused
    slots repeat the first vertex (so they add only zero-length edges)."""
    n, k, _ = poly.shape
    idx = np.arange(k)
    valid = idx[None, :] < count[:, None]
    nxt = np.where(idx[None, :] + 1 < count[:, None], idx[None, :] + 1, 0)
    f = sign * (poly[..., 1] - level)
    f_next = np.take_along_axis(f, nxt, axis=1)
    p_next = np.take_along_axis(poly, nxt[..., None], axis=1)
    inside, inside_next = f >= 0, f_next >= 0
    keep = valid & inside
    cross = valid & (inside != inside_next)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cross, f / (f - f_next), 0.0)
    hit = poly + t[..., None] * (p_next - poly)
    cand = np.stack([poly, hit], axis=2).reshape(n, 2 * k, 3)
    ok = np.stack([keep, cross], axis=2).reshape(n, 2 * k)
    order = np.argsort(~ok, axis=1, kind="stable")
    out = np.take_along_axis(cand, order[..., None], axis=1)[:, : k + 1]
    new_count = ok.sum(axis=1)
    slot = np.arange(k + 1)[None, :] < new_count[:, None]
    out = np.where(slot[..., None], out, out[:, :1])
    return out, new_count


def slab_footprints(
    tri: np.ndarray, y0: float, y1: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Top-down (x, z) footprints of triangles (N, 3, 3) clipped to y0 <= y <= y1, as convex
    polygons (M, 5, 2) (padded with their first vertex), their vertex counts (M,) and the
    index (M,) of the triangle each came from. Pieces that miss the slab are dropped."""
    ymin, ymax = tri[..., 1].min(axis=1), tri[..., 1].max(axis=1)
    src = np.flatnonzero((ymax >= y0) & (ymin <= y1))
    tri = tri[src]
    ymin, ymax = tri[..., 1].min(axis=1), tri[..., 1].max(axis=1)
    inside = (ymin >= y0) & (ymax <= y1)  # most faces of a scan: no clipping needed
    whole = tri[inside][:, [0, 1, 2, 0, 0]]
    cut = tri[~inside]
    count = np.full(len(cut), 3)
    poly, count = clip_halfspace(cut, count, 1.0, y0)
    poly, count = clip_halfspace(poly, count, -1.0, y1)
    keep = count > 0
    polys = np.concatenate([whole, poly[keep]])[..., [0, 2]]
    counts = np.concatenate([np.full(len(whole), 3), count[keep]])
    order = np.concatenate([src[inside], src[~inside][keep]])
    return polys, counts, order


def _candidate_boxes(
    polys: np.ndarray, origin: tuple[float, float], cell: float, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per polygon, the first row/col and the number of rows/cols of grid cells its
    bounding box overlaps, with the grid's floor() convention (a point on a cell line
    belongs to the cell after it), clipped to the grid."""
    nz, nx = shape
    lo, hi = polys.min(axis=1), polys.max(axis=1)
    ox, oz = origin
    c0 = np.clip(np.floor((lo[:, 0] - ox) / cell), 0, nx).astype(np.int64)
    c1 = np.clip(np.floor((hi[:, 0] - ox) / cell), -1, nx - 1).astype(np.int64)
    r0 = np.clip(np.floor((lo[:, 1] - oz) / cell), 0, nz).astype(np.int64)
    r1 = np.clip(np.floor((hi[:, 1] - oz) / cell), -1, nz - 1).astype(np.int64)
    return r0, c0, np.maximum(r1 - r0 + 1, 0), np.maximum(c1 - c0 + 1, 0)


def box_cells(
    r0: np.ndarray, c0: np.ndarray, h: np.ndarray, w: np.ndarray
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Yield (box index, row, col) for every cell of the boxes (first row/col r0/c0, h rows,
    w cols), in box order, about CHUNK cells a batch: bounded memory for any mesh."""
    n_cand = h * w
    live = np.flatnonzero(n_cand > 0)
    csum = np.cumsum(n_cand[live])
    start = 0
    while start < len(live):
        base = csum[start - 1] if start else 0
        stop = max(int(np.searchsorted(csum, base + CHUNK, side="right")), start + 1)
        ids = live[start:stop]
        start = stop
        per = n_cand[ids]
        rep = np.repeat(np.arange(len(ids)), per)
        k = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per)
        pid = ids[rep]
        yield pid, r0[pid] + k // w[pid], c0[pid] + k % w[pid]


def covered_cells(
    polys: np.ndarray,
    origin: tuple[float, float],
    cell: float,
    shape: tuple[int, int],
    max_candidates: int = MAX_CANDIDATES,
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Yield (polygon index (P,), row (P,), col (P,)) batches: every grid cell whose square
    meets a polygon of `polys` (M, K, 2), conservatively (touching counts), in polygon order.

    Degenerate polygons (a vertical face's segment, a point) are handled by the same test:
    the axes are the grid's and each edge's normal, and zero-length edges separate nothing.
    """
    if len(polys) == 0:
        return
    r0, c0, h, w = _candidate_boxes(polys, origin, cell, shape)
    n_cand = h * w
    total = int(n_cand.sum())
    if total > max_candidates:
        raise ValueError(
            f"the mesh's faces cover {total:,} grid cells of {cell} m seen from above (limit "
            f"{max_candidates:,}); is it in metres? Otherwise pass a coarser cell "
            "(`hybridnav scenes show --cell 0.1`)"
        )
    # Edge normals (unnormalised) and each polygon's extent along them.
    edge = np.roll(polys, -1, axis=1) - polys
    normal = np.stack([edge[..., 1], -edge[..., 0]], axis=-1)  # (M, K, 2)
    proj = np.einsum("mkd,mjd->mkj", normal, polys)  # (M, K edges, K vertices)
    pmin, pmax = proj.min(axis=2), proj.max(axis=2)
    reach = 0.5 * cell * np.abs(normal).sum(axis=-1)  # half the square's extent per axis
    tol = 1e-9 * (1.0 + np.abs(normal).sum(axis=-1))
    ox, oz = origin
    for pid, row, col in box_cells(r0, c0, h, w):
        cx = ox + (col + 0.5) * cell
        cz = oz + (row + 0.5) * cell
        centre = normal[pid, :, 0] * cx[:, None] + normal[pid, :, 1] * cz[:, None]
        meets = (centre + reach[pid] >= pmin[pid] - tol[pid]) & (
            centre - reach[pid] <= pmax[pid] + tol[pid]
        )
        keep = meets.all(axis=1)
        yield pid[keep], row[keep], col[keep]


def highest_surface(
    tri: np.ndarray,
    origin: tuple[float, float],
    cell: float,
    shape: tuple[int, int],
    y0: float,
    y1: float,
    max_candidates: int = MAX_CANDIDATES,
) -> tuple[np.ndarray, np.ndarray]:
    """The highest point of `tri` (N, 3, 3) within y0 <= y <= y1 over each grid cell, and
    the triangle it lies on: ((nz, nx) heights, -inf where nothing; (nz, nx) triangle index,
    -1 where nothing). Ties go to the later triangle.

    Within a cell a sloped triangle's height is its plane at the cell's uphill corner,
    clamped to the clipped triangle's height range; a vertical face counts its top.
    """
    nz, nx = shape
    top = np.full(nz * nx, -np.inf)
    owner = np.full(nz * nx, -1, np.int64)
    tri = np.asarray(tri, np.float64)
    if len(tri) == 0:
        return top.reshape(shape), owner.reshape(shape)
    polys, _, src = slab_footprints(tri, y0, y1)
    t = tri[src]
    lo = np.maximum(t[..., 1].min(axis=1), y0)
    hi = np.minimum(t[..., 1].max(axis=1), y1)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    norm = np.linalg.norm(n, axis=1)
    flat = np.abs(n[:, 1]) > _VERTICAL_NY * np.maximum(norm, 1e-300)
    ny = np.where(flat, n[:, 1], 1.0)
    gx = np.where(flat, -n[:, 0] / ny, 0.0)  # plane: y = y_a + gx (x - x_a) + gz (z - z_a)
    gz = np.where(flat, -n[:, 2] / ny, 0.0)
    ox, oz = origin
    for pid, row, col in covered_cells(polys, origin, cell, shape, max_candidates):
        cx = ox + (col + 0.5) * cell
        cz = oz + (row + 0.5) * cell
        a = t[pid, 0]
        y = a[:, 1] + gx[pid] * (cx - a[:, 0]) + gz[pid] * (cz - a[:, 2])
        y = y + 0.5 * cell * (np.abs(gx[pid]) + np.abs(gz[pid]))
        y = np.where(flat[pid], np.clip(y, lo[pid], hi[pid]), hi[pid])
        cells = row * nx + col
        face = src[pid]
        # Per cell, the highest of this batch (ties: the later face), then against the rest.
        order = np.lexsort((face, y, cells))
        cells, y, face = cells[order], y[order], face[order]
        last = np.r_[cells[1:] != cells[:-1], True]
        cells, y, face = cells[last], y[last], face[last]
        win = (y > top[cells]) | ((y == top[cells]) & (face > owner[cells]))
        top[cells[win]] = y[win]
        owner[cells[win]] = face[win]
    return top.reshape(shape), owner.reshape(shape)
