"""Top-down products cost what a mesh covers from above, not its longest edge squared."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from hybridnav.eval.viz import topdown_classes
from hybridnav.scenes.footprints import covered_cells, highest_surface, slab_footprints
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.procedural import generate_scene, world_config
from hybridnav.scenes.scene import SemanticClass


def _cells(polys, origin, cell, shape):
    out = set()
    for _, r, c in covered_cells(np.asarray(polys, float), origin, cell, shape):
        out |= set(zip(r.tolist(), c.tolist(), strict=True))
    return out


def _dense_cells(poly, origin, cell, step=5e-5):
    """The cells a convex polygon touches, found another way: those its edges cross
    (densely sampled) and those whose centre lies inside it."""
    poly = np.asarray(poly, float)
    pts = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        t = np.linspace(0, 1, int(np.linalg.norm(b - a) / step) + 2)[:, None]
        pts.append(a + t * (b - a))
    lo, hi = np.floor(poly.min(axis=0) / cell), np.ceil(poly.max(axis=0) / cell)
    gx, gz = np.meshgrid(np.arange(lo[0], hi[0]) + 0.5, np.arange(lo[1], hi[1]) + 0.5)
    g = np.stack([gx.ravel(), gz.ravel()], axis=1) * cell + np.array(origin)
    e = np.roll(poly, -1, axis=0) - poly
    side = e[None, :, 0] * (g[:, None, 1] - poly[None, :, 1]) - e[None, :, 1] * (
        g[:, None, 0] - poly[None, :, 0]
    )
    pts.append(g[(side >= 0).all(axis=1) | (side <= 0).all(axis=1)])
    p = np.concatenate(pts)
    rc = np.unique(np.floor((p[:, [1, 0]] - np.array(origin)[[1, 0]]) / cell).astype(int), axis=0)
    return set(map(tuple, rc.tolist()))


def test_covered_cells_are_the_cells_a_footprint_touches():
    origin, cell, shape = (0.0, 0.0), 0.1, (40, 40)
    rng = np.random.default_rng(3)
    for _ in range(20):
        tri = rng.uniform(0.2, 2.0, size=(3, 2))
        assert _cells([tri], origin, cell, shape) == _dense_cells(tri, origin, cell)
    # A vertical face seen from above is a segment: the cells it crosses, none beside.
    seg = np.array([[0.13, 0.21], [3.47, 1.09], [0.13, 0.21]])
    got = _cells([seg], origin, cell, shape)
    assert got == _dense_cells(seg[:2], origin, cell)
    assert len(got) == 34 + 9 - 1  # columns 1..34 plus one extra cell per row crossing
    # An axis-aligned rectangle covers exactly its cells; a point its one cell.
    rect = np.array([[0.12, 0.12], [0.38, 0.12], [0.38, 0.27], [0.12, 0.27], [0.12, 0.12]])
    assert _cells([rect], origin, cell, shape) == {(r, c) for r in (1, 2) for c in (1, 2, 3)}
    assert _cells([[[0.55, 0.95]] * 3], origin, cell, shape) == {(9, 5)}
    # Outside the grid: clipped, not wrapped.
    assert _cells([[[-5.0, -5.0], [-4.0, -5.0], [-4.0, -4.0]]], origin, cell, shape) == set()


def test_long_triangles_cost_their_area():
    """A 60 x 60 m floor of two triangles and a 20 m wall of two: the old sampling made
    tens of millions of points of them; the footprint touches only the cells it covers."""
    floor = np.array([[[-30, 0, -30], [30, 0, 30], [30, 0, -30]],
                      [[-30, 0, -30], [-30, 0, 30], [30, 0, 30]]], float)  # fmt: skip
    wall = np.array([[[-10, 0, 0.37], [10, 0, 0.37], [10, 2.5, 0.37]],
                     [[-10, 0, 0.37], [10, 2.5, 0.37], [-10, 2.5, 0.37]]], float)  # fmt: skip
    cell, origin = 0.05, (-30.0, -30.0)
    shape = (1200, 1200)
    top, owner = highest_surface(np.concatenate([floor, wall]), origin, cell, shape, -0.2, 2.2)
    assert (owner >= 0).all()  # the floor covers every cell
    wall_cells = np.argwhere(owner >= 2)
    assert set(wall_cells[:, 0]) == {int((0.37 + 30) / cell)}  # one row, where z = 0.37
    assert wall_cells[:, 1].min() == 400 and wall_cells[:, 1].max() == 800  # x -10 .. 10
    np.testing.assert_allclose(top[owner >= 2], 2.2)  # the wall's top, clipped to the band
    np.testing.assert_allclose(top[owner < 2], 0.0)
    with pytest.raises(ValueError, match=r"--cell"):
        highest_surface(floor, origin, cell, shape, -0.2, 2.2, max_candidates=10_000)


def test_sloped_face_height_is_its_highest_point_in_the_cell():
    ramp = np.array([[[0, 0, 0], [1, 0.5, 0], [1, 0.5, 1]], [[0, 0, 0], [1, 0.5, 1], [0, 0, 1]]],
                    float)  # fmt: skip
    top, owner = highest_surface(ramp, (0.0, 0.0), 0.1, (10, 10), -1.0, 0.3)
    # y = 0.5 x: the cell [0.2, 0.3) peaks at 0.15, [0.5, 0.6) at the band's top; past
    # x = 0.6 the ramp is above the band and not there.
    np.testing.assert_allclose(top[:, 2], 0.15)
    np.testing.assert_allclose(top[:, 5], 0.3)
    assert (owner[:, :6] >= 0).all() and (owner[:, 7:] == -1).all()


def test_slab_footprints_name_their_source_triangles():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 0, 1]],  # on the floor: outside (0.5, 1)
                    [[0, 0, 0], [1, 0, 0], [1, 2, 0]],  # a wall, clipped to the band
                    [[0, 0.6, 0], [1, 0.6, 0], [0, 0.6, 1]]], float)  # fmt: skip
    polys, counts, src = slab_footprints(tri, 0.5, 1.0)
    assert sorted(src.tolist()) == [1, 2]
    assert counts[src.tolist().index(1)] == 4  # a band across a triangle: a quadrilateral


def _sampled_classes(scene, grid, clearance=2.2):
    """The earlier top-down map: the highest of dense points sampled on every triangle."""
    keep = np.flatnonzero(scene.face_class != SemanticClass.CEILING)
    tri = scene.vertices[scene.faces[keep]].astype(float)
    n = np.maximum(1, np.ceil(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(1)
                              / (grid.cell * 0.5))).astype(int)  # fmt: skip
    pts, face = [], []
    for k in np.unique(n):
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        m = (i + j) <= k
        a, b = (i[m] / k)[None, :, None], (j[m] / k)[None, :, None]
        t = tri[n == k]
        o = t[:, None, 0]
        p = o + a * (t[:, None, 1] - o) + b * (t[:, None, 2] - o)
        pts.append(p.reshape(-1, 3))
        face.append(np.repeat(keep[n == k], m.sum()))
    pts, face = np.concatenate(pts), np.concatenate(face)
    y = pts[:, 1] - grid.floor_y
    ok = (y > -0.2) & (y < clearance)
    rc, face, y = grid.world_to_cell(pts[ok]), face[ok], y[ok]
    nz, nx = grid.navigable.shape
    flat = rc[:, 0] * nx + rc[:, 1]
    top = np.full(nz * nx, -np.inf)
    np.maximum.at(top, flat, y)
    out = np.zeros(nz * nx, np.uint8)
    hi = y >= top[flat]
    out[flat[hi]] = scene.face_class[face[hi]]
    return out.reshape(nz, nx)


def test_topdown_classes_agree_with_dense_sampling_but_at_boundaries_and_ties():
    scene = generate_scene("val", 2, config=world_config(2))
    grid = build_navgrid(scene)
    old, new = _sampled_classes(scene, grid), topdown_classes(scene, grid)
    near = np.ones((3, 3), bool)
    assert ((old > 0) <= (new > 0)).all()  # conservative: nothing the samples hit is lost
    grown = (new > 0) & (old == 0)
    assert (grown <= ndimage.binary_dilation(old > 0, near)).all()  # only at the edge
    differ = (old != new) & (old > 0)
    # Where the classes differ, the old class shows next door (a boundary), or the two
    # surfaces tie within the samples' spacing (a wall and a door frame's lintel, both at
    # the band's top): which one the old samples caught there was chance.
    keep = np.flatnonzero(scene.face_class != SemanticClass.CEILING)
    tri = scene.vertices[scene.faces[keep]]
    cls = scene.face_class[keep]
    band = (grid.origin, grid.cell, grid.navigable.shape, grid.floor_y - 0.2, grid.floor_y + 2.2)
    height = {c: highest_surface(tri[cls == c], *band)[0] for c in np.unique(cls)}
    for r, c in np.argwhere(differ):
        a, b = int(old[r, c]), int(new[r, c])
        at_edge = (old[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2] == b).any()
        assert at_edge or abs(height[b][r, c] - height[a][r, c]) <= grid.cell / 2, (r, c, a, b)
    assert differ.sum() < 0.02 * (old > 0).sum()
