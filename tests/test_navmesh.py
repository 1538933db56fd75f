"""Navigability and geodesics on small real meshes built with MeshBuilder / box_room."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from hybridnav.scenes.navmesh import AgentSpec, NavGrid, build_navgrid, detect_floor_y
from hybridnav.scenes.primitives import MeshBuilder, box_room
from hybridnav.scenes.scene import Scene, SceneMeta, SemanticClass

R = AgentSpec().radius  # 0.18


def grid_of(builder: MeshBuilder, name: str = "t", **kw) -> NavGrid:
    return build_navgrid(builder.build(SceneMeta(name)), **kw)


def nav(g: NavGrid, x: float, z: float) -> bool:
    return g.is_navigable((x, 0.0, z))


def add_table(b: MeshBuilder, lo: tuple[float, float], hi: tuple[float, float], top_y: float):
    """Four 2.5 cm legs (cylinders of radius 1.25 cm) 5 cm in from the corners, a 3 cm top."""
    (x0, z0), (x1, z1) = lo, hi
    b.add_box((x0, top_y - 0.03, z0), (x1, top_y, z1), SemanticClass.TABLE)
    for x in (x0 + 0.05, x1 - 0.05):
        for z in (z0 + 0.05, z1 - 0.05):
            b.add_cylinder((x, z), 0.0, top_y - 0.03, 0.0125, SemanticClass.TABLE)


# -- free space ------------------------------------------------------------------------------


def test_empty_room_area_and_walls():
    sx, sz = 4.0, 3.0
    g = grid_of(box_room((sx, sz)))
    assert g.floor_y == pytest.approx(0.0)
    # Eroded room: [R, sx - R] x [R, sz - R]. Cell-centre sampling may lose at most one cell
    # along each side, so the area is within one cell width times the half perimeter.
    area = g.navigable.sum() * g.cell**2
    exact = (sx - 2 * R) * (sz - 2 * R)
    assert abs(area - exact) <= g.cell * ((sx - 2 * R) + (sz - 2 * R))
    assert area < sx * sz * 0.85  # the walls' margin really is excluded
    rows, cols = np.nonzero(g.navigable)
    lo = g.cell_to_world(rows.min(), cols.min())
    hi = g.cell_to_world(rows.max(), cols.max())
    for got, want in ((lo[0], R), (lo[2], R), (hi[0], sx - R), (hi[2], sz - R)):
        assert abs(got - want) <= g.cell
    assert g.n_islands == 1
    assert g.island_area(g.largest_island()) == pytest.approx(area)
    for x, z in ((0.05, 1.5), (-0.05, 1.5), (2.0, 0.1), (sx - 0.1, 1.5), (2.0, sz + 0.05)):
        assert not nav(g, x, z), (x, z)
    assert g.obstacle[g.world_to_cell((-0.05, 1.5))[0], g.world_to_cell((-0.05, 1.5))[1]]
    assert nav(g, 2.0, 1.5) and nav(g, R + 0.03, R + 0.03)
    assert not g.is_navigable((100.0, 0.0, 100.0))  # outside the grid: False, not an error


def test_dilation_is_exact_around_a_thin_pole():
    b = box_room((3.0, 3.0))
    b.add_cylinder((1.5, 1.5), 0.0, 2.0, 0.0125, SemanticClass.CLUTTER, segments=16)
    g = grid_of(b)
    rows, cols = np.nonzero(g.floor)
    centres = g.cell_to_world(rows, cols)
    d = np.hypot(centres[:, 0] - 1.5, centres[:, 2] - 1.5)
    blocked = ~g.navigable[rows, cols]
    inner = R + 0.0125 * math.cos(math.pi / 16)  # the 16-gon's inscribed radius
    assert blocked[d < inner - 1e-6].all()
    far_from_walls = np.all((centres[:, [0, 2]] > R + 1e-6) & (centres[:, [0, 2]] < 3 - R), axis=1)
    assert not blocked[(d > R + 0.0125 + 1e-6) & far_from_walls].any()


# -- what blocks and what does not -----------------------------------------------------------


def test_thin_legged_table_blocks_under_and_around():
    b = box_room((4.0, 4.0))
    add_table(b, (1.5, 1.5), (2.5, 2.3), top_y=0.75)
    g = grid_of(b)
    assert not nav(g, 2.0, 1.9)  # under the top (top at 0.75 < agent height)
    assert not nav(g, 1.5 - 0.1, 1.9)  # beside it
    assert nav(g, 1.5 - 0.25, 1.9) and nav(g, 3.3, 3.3)  # clear of it


def test_thin_legs_alone_block_when_the_top_is_above_the_agent():
    b = box_room((4.0, 4.0))
    add_table(b, (1.5, 1.5), (2.5, 2.5), top_y=1.3)  # top above 0.88: only legs are in the band
    g = grid_of(b)
    leg = (1.55, 1.55)
    for dx, dz in ((0.1, 0.0), (0.0, 0.15), (-0.1, -0.1), (0.0, 0.0)):
        assert not nav(g, leg[0] + dx, leg[1] + dz), (dx, dz)
    assert nav(g, 2.0, 2.0)  # under the high top, between the legs
    assert nav(g, leg[0] + 0.25, leg[1])


def test_high_stool_blocks():
    b = box_room((4.0, 4.0))
    b.add_cylinder((2.0, 2.0), 0.0, 0.70, 0.015, SemanticClass.HIGH_STOOL)
    b.add_cylinder((2.0, 2.0), 0.70, 0.74, 0.175, SemanticClass.HIGH_STOOL, segments=16)
    g = grid_of(b)
    for d in (0.0, 0.15, 0.30):
        assert not nav(g, 2.0 + d, 2.0), d
    assert nav(g, 2.0 + 0.40, 2.0)


def test_shelf_above_agent_does_not_block_but_low_clutter_does():
    b = box_room((4.0, 4.0))
    b.add_box((0.5, 1.5, 0.5), (1.5, 1.52, 1.5), SemanticClass.SHELF)  # board at 1.5 m
    b.add_box((2.5, 0.0, 0.5), (3.5, 0.01, 3.5), SemanticClass.CARPET)  # 1 cm carpet
    b.add_box((0.8, 0.0, 2.8), (1.2, 0.20, 3.2), SemanticClass.CLUTTER)  # 20 cm box
    g = grid_of(b)
    assert g.floor_y == pytest.approx(0.0)
    assert nav(g, 1.0, 1.0) and nav(g, 0.6, 0.6)  # under the shelf
    assert nav(g, 3.0, 2.0) and nav(g, 2.6, 1.0)  # on the carpet
    r, c = g.world_to_cell((3.0, 2.0))
    assert g.floor[r, c] and not g.obstacle[r, c]
    assert not nav(g, 1.0, 3.0) and not nav(g, 1.0 + 0.2 + 0.15, 3.0)  # on / beside clutter
    assert nav(g, 1.0 + 0.2 + 0.25, 3.0)
    r, c = g.world_to_cell((1.0, 3.0))
    assert g.obstacle[r, c]


def test_floor_hole_is_not_navigable():
    b = MeshBuilder()  # floor with a 1 m square hole in the middle, no walls
    b.add_box((0, -0.05, 0), (4, 0, 1.5), SemanticClass.FLOOR)
    b.add_box((0, -0.05, 2.5), (4, 0, 4), SemanticClass.FLOOR)
    b.add_box((0, -0.05, 1.5), (1.5, 0, 2.5), SemanticClass.FLOOR)
    b.add_box((2.5, -0.05, 1.5), (4, 0, 2.5), SemanticClass.FLOOR)
    g = grid_of(b)
    assert not nav(g, 2.0, 2.0)
    assert not nav(g, 2.0, 1.5 - 0.1)  # footprint would hang over the hole
    assert nav(g, 2.0, 1.5 - 0.25) and nav(g, 0.5, 0.5)


def test_crack_between_floor_tiles_does_not_cut_the_room():
    b = MeshBuilder()  # two floor tiles with a 1 cm crack at z in [1.52, 1.53]
    b.add_box((0, -0.05, 0), (4, 0, 1.52), SemanticClass.FLOOR)
    b.add_box((0, -0.05, 1.53), (4, 0, 3), SemanticClass.FLOOR)
    g = grid_of(b)
    assert g.n_islands == 1 and nav(g, 2.0, 1.525) and nav(g, 2.0, 1.4)


# -- islands ---------------------------------------------------------------------------------


def split_room(door: float | None) -> NavGrid:
    """6 x 3 m room split at x = 3 by a 10 cm wall, with a door of width `door` centred at
    z = 1.5 (None: no door)."""
    b = box_room((6.0, 3.0))
    if door is None:
        b.add_box((2.95, 0, 0), (3.05, 2.5, 3.0), SemanticClass.WALL)
    else:
        b.add_box((2.95, 0, 0), (3.05, 2.5, 1.5 - door / 2), SemanticClass.WALL)
        b.add_box((2.95, 0, 1.5 + door / 2), (3.05, 2.5, 3.0), SemanticClass.WALL)
    return grid_of(b)


def test_wall_without_door_makes_two_islands():
    g = split_room(None)
    assert g.n_islands == 2
    a, b = (1.5, 0.0, 1.5), (4.5, 0.0, 1.5)
    assert g.island_of(a) != g.island_of(b) and g.island_of(a) > 0
    assert g.geodesic_distance(a, b) == math.inf
    assert np.isinf(g.distance_field(b)[g.world_to_cell(a)[0], g.world_to_cell(a)[1]])
    assert g.island_of((3.0, 0.0, 1.5)) == 0


def test_door_joins_rooms_and_narrow_door_blocks():
    g = split_room(0.9)
    assert g.n_islands == 1
    a, b = (1.5, 0.0, 0.5), (4.5, 0.0, 0.5)
    # The wall [2.95, 3.05] x [0, 1.05] ends at jamb corners c1 = (2.95, 1.05) and
    # c2 = (3.05, 1.05); the agent's centre keeps R from them, so the shortest path is:
    # tangent from a to the circle (c1, R), arc over the jamb up to c1 + (0, R), straight
    # 0.1 m along the wall's end, and the mirror image down to b (a and b are symmetric
    # about x = 3). Arc: from the tangent point's direction, acos(R / |a - c1|) in from
    # (a - c1)'s direction, round to straight up (+z, angle pi / 2).
    va = np.array([a[0] - 2.95, a[2] - 1.05])
    la = float(np.linalg.norm(va))
    start = math.atan2(va[1], va[0]) % (2 * math.pi) - math.acos(R / la)
    assert math.pi / 2 < start < math.pi  # tangent point on the jamb's rounded corner
    analytic = 2 * (math.sqrt(la**2 - R**2) + R * (start - math.pi / 2)) + 0.1
    assert g.geodesic_distance(a, b) == pytest.approx(analytic, rel=0.01)
    legs = 2 * math.hypot(1.5, 1.0)  # straight through the door's middle: 7 % longer
    assert legs > 1.05 * analytic
    narrow = split_room(2 * R - 0.02)  # 34 cm: narrower than the agent
    assert narrow.n_islands == 2
    assert narrow.geodesic_distance(a, b) == math.inf


# -- geodesics -------------------------------------------------------------------------------


def test_straight_line_in_empty_room():
    g = grid_of(box_room((5.0, 4.0)))
    rng = np.random.default_rng(0)
    for _ in range(5):
        a, b = g.sample_navigable(rng), g.sample_navigable(rng)
        if math.dist(a, b) < 1.0:
            continue
        assert g.geodesic_distance(a, b) == pytest.approx(math.dist(a, b), rel=0.01)
    goal = np.array([3.913, 0.0, 2.871])
    field = g.distance_field(goal)
    rows, cols = np.nonzero(g.navigable)
    e = np.linalg.norm(g.cell_to_world(rows, cols) - goal, axis=1)
    far = e > 1.0
    assert np.all(np.abs(field[rows, cols][far] - e[far]) <= 0.01 * e[far])
    # sub-cell accurate everywhere, near the goal too (FMM's error on diagonals is ~1-2 cm)
    assert np.all(np.abs(field[rows, cols] - e) < 0.025)
    assert np.isinf(field[~g.navigable]).all()
    # sub-cell goals: moving the goal 4 cm inside one cell changes the distance by 4 cm
    # (a field started from the cell centre, or reused from the cell's cache slot, would not)
    a, b1, b2 = (1.0, 0.0, 2.0), (3.905, 0.0, 2.0), (3.945, 0.0, 2.0)
    assert np.array_equal(g.world_to_cell(b1), g.world_to_cell(b2))
    shift = g.geodesic_distance(a, b2) - g.geodesic_distance(a, b1)
    assert shift == pytest.approx(0.04, abs=0.005)


def test_l_corridor_matches_analytic_length():
    # Room [0,4] x [0,4] with a solid block [0,3] x [1,4]: an L-shaped corridor 1 m wide,
    # legs along z in [0,1] and along x in [3,4], inner corner c = (3, 1).
    b = box_room((4.0, 4.0))
    b.add_box((0, 0, 1), (3, 2.5, 4), SemanticClass.WALL)
    g = grid_of(b)
    a = np.array([0.5, 0.5])
    goal = np.array([3.5, 3.5])
    c = np.array([3.0, 1.0])
    # The agent's centre must stay >= R from the block, so the navigable region is the
    # corridor eroded by R, and around the block's corner its boundary is an arc of radius R
    # centred on c. The shortest path is: tangent from a to that circle, the arc, tangent to
    # the goal. Tangent length from p: sqrt(|p - c|^2 - R^2). The path wraps the corner on
    # its free (lower-right) side, so the angle swept at c from (a - c) to (goal - c) is
    # measured counter-clockwise in (x, z); each tangent point is acos(R / |p - c|) in from
    # its point's direction, leaving the arc angle.
    va, vb = a - c, goal - c
    la, lb = np.linalg.norm(va), np.linalg.norm(vb)
    sweep = (math.atan2(vb[1], vb[0]) - math.atan2(va[1], va[0])) % (2 * math.pi)
    arc = sweep - math.acos(R / la) - math.acos(R / lb)
    assert 0 < arc < math.pi / 2  # both tangent points lie on the rounded corner
    analytic = math.sqrt(la**2 - R**2) + math.sqrt(lb**2 - R**2) + R * arc
    # tangent segments stay inside the eroded corridor: the lower one below z = 1 - R until
    # the corner, the upper one right of x = 3 + R
    ta = c + R * np.array([math.cos(math.atan2(va[1], va[0]) + math.acos(R / la)),
                           math.sin(math.atan2(va[1], va[0]) + math.acos(R / la))])  # fmt: skip
    assert ta[0] >= 3.0 - 1e-9 and ta[1] >= R
    got = g.geodesic_distance((a[0], 0.0, a[1]), (goal[0], 0.0, goal[1]))
    assert got == pytest.approx(analytic, rel=0.01)  # asked for 2 %; we measure 0.05 %
    # cutting the corner (straight to c and on) would be 4 % shorter: the test can tell
    assert abs(2 * la - analytic) > 0.03 * analytic
    assert not g.is_navigable((3.1, 0.0, 0.9))  # 0.14 m from the corner: inside the arc


def test_geodesic_is_symmetric_and_cached():
    g = split_room(0.9)
    a, b = (1.0, 0.0, 2.5), (5.2, 0.0, 0.4)
    assert g.geodesic_distance(a, b) == pytest.approx(g.geodesic_distance(b, a), rel=0.01)
    assert g.geodesic_distance(a, a) == 0.0
    near = (a[0] + 0.03, 0.0, a[2] + 0.04)
    assert g.geodesic_distance(near, a) == pytest.approx(0.05, abs=1e-6)
    f1 = g.distance_field(b)
    assert g.distance_field(b) is f1
    assert not f1.flags.writeable
    rng = np.random.default_rng(1)
    for _ in range(70):  # push b's field out of the 64-entry LRU
        g.distance_field(g.sample_navigable(rng))
    f2 = g.distance_field(b)
    assert f2 is not f1 and np.array_equal(f1, f2)
    clone = pickle.loads(pickle.dumps(g))  # worker processes get a grid without the caches
    assert len(pickle.dumps(g)) < 3 * g.navigable.size + 100_000
    assert clone.geodesic_distance(a, b) == g.geodesic_distance(a, b)


# -- errors ----------------------------------------------------------------------------------


def test_point_off_navigable_area_raises_naming_it():
    g = split_room(0.9)
    ok = (1.5, 0.0, 1.5)
    with pytest.raises(ValueError, match=r"\(3\.000, 0\.000, 0\.500\).*not on the navigable"):
        g.geodesic_distance(ok, (3.0, 0.0, 0.5))  # inside the dividing wall
    with pytest.raises(ValueError, match=r"start point a \(-5\.000"):
        g.geodesic_distance((-5.0, 0.0, 1.0), ok)
    with pytest.raises(ValueError, match="goal"):
        g.distance_field((3.0, 0.0, 0.5))
    # a point a couple of centimetres off the navigable edge is snapped, not rejected
    edge = (R - 0.02, 0.0, 1.5)
    assert not g.is_navigable(edge)
    assert g.geodesic_distance(edge, ok) == pytest.approx(1.5 - R, abs=0.08)
    with pytest.raises(ValueError, match="no navigable cell within"):
        g.snap((3.0, 0.0, 0.5), max_dist=0.1)
    s = g.snap((3.0, 0.0, 0.5), max_dist=0.5)
    assert g.is_navigable(s) and math.dist(s, (3.0, 0.0, 0.5)) <= 0.5


def test_no_floor_and_degenerate_meshes_raise():
    walls = MeshBuilder()  # box_room's walls without its floor and ceiling
    for lo, hi in (((-0.1, 0, -0.1), (0, 2.5, 3.1)), ((4, 0, -0.1), (4.1, 2.5, 3.1)),
                   ((0, 0, -0.1), (4, 2.5, 0)), ((0, 0, 3), (4, 2.5, 3.1))):  # fmt: skip
        walls.add_box(lo, hi, SemanticClass.WALL)
    with pytest.raises(ValueError, match="has no floor.*up axis"):
        build_navgrid(walls.build(SceneMeta("walls_only")))
    quads = MeshBuilder()  # only vertical faces
    quads.add_quad(np.array([[0, 0, 0], [4, 0, 0], [4, 2, 0], [0, 2, 0]]), SemanticClass.WALL)
    with pytest.raises(ValueError, match="'vertical' has no floor"):
        build_navgrid(quads.build(SceneMeta("vertical")))
    flat = Scene(
        vertices=np.zeros((3, 3)),
        faces=np.array([[0, 1, 2]]),
        face_class=np.zeros(1),
        face_material=np.zeros(1),
        vertex_colors=np.zeros((3, 3)),
        meta=SceneMeta("collapsed"),
    )
    with pytest.raises(ValueError, match="'collapsed' is degenerate"):
        build_navgrid(flat)
    with pytest.raises(ValueError, match="radius"):
        AgentSpec(radius=-1.0)


# -- floor detection, determinism, sampling --------------------------------------------------


def test_floor_detection_unlabelled_and_raised_level():
    s = box_room((4.0, 3.0)).build(SceneMeta("unlabelled"))
    s.face_class[:] = SemanticClass.UNKNOWN  # a scan: no labels; ceiling top ties the floor
    assert detect_floor_y(s) == pytest.approx(0.0)
    b = MeshBuilder()  # a mezzanine: small floor at 0, large one at 1.2 m
    b.add_box((0, -0.05, 0), (2, 0, 2), SemanticClass.UNKNOWN)
    b.add_box((0, 1.15, 3), (6, 1.2, 7), SemanticClass.UNKNOWN)
    g = build_navgrid(b.build(SceneMeta("mezz")))
    assert g.floor_y == pytest.approx(1.2)
    assert g.is_navigable((3.0, 1.2, 5.0)) and not g.is_navigable((1.0, 0.0, 1.0))
    low = build_navgrid(b.build(SceneMeta("mezz")), floor_y=0.0)
    assert low.is_navigable((1.0, 0.0, 1.0)) and not low.is_navigable((3.0, 1.2, 5.0))


def test_build_is_deterministic():
    def scene():
        b = box_room((5.0, 4.0))
        add_table(b, (1.0, 1.0), (2.0, 1.8), 0.75)
        return b.build(SceneMeta("det"))

    g1, g2 = build_navgrid(scene()), build_navgrid(scene())
    for name in ("navigable", "obstacle", "floor", "islands"):
        assert np.array_equal(getattr(g1, name), getattr(g2, name)), name
    goal = (4.0, 0.0, 3.0)
    assert np.array_equal(g1.distance_field(goal), g2.distance_field(goal))


def test_sampling_and_coordinates():
    g = split_room(None)
    rng = np.random.default_rng(7)
    pts = np.array([g.sample_navigable(rng, island=2) for _ in range(300)])
    assert all(g.island_of(p) == 2 for p in pts)
    assert np.allclose(pts[:, 1], g.floor_y)
    # uniform over the island: the mean lands near its centre (right room: x in [3.05, 6])
    assert abs(pts[:, 0].mean() - 4.525) < 0.15 and abs(pts[:, 2].mean() - 1.5) < 0.15
    again = np.random.default_rng(7)
    assert np.array_equal(pts[0], g.sample_navigable(again, island=2))
    rc = g.world_to_cell(pts)
    back = g.cell_to_world(rc[:, 0], rc[:, 1])
    assert np.all(np.abs(back - pts)[:, [0, 2]] <= g.cell / 2 + 1e-9)
    assert np.array_equal(g.world_to_cell(pts[:, [0, 2]]), rc)
    with pytest.raises(ValueError, match="island 9"):
        g.sample_navigable(rng, island=9)


def test_islands_use_the_same_4_connectivity_as_fmm():
    nav = np.zeros((12, 12), bool)
    nav[1:6, 1:6] = True
    nav[6:11, 6:11] = True  # touches the first block only at a corner
    g = NavGrid(0.05, (0.0, 0.0), 0.0, nav, ~nav, np.ones_like(nav))
    assert g.n_islands == 2
    a, b = g.cell_to_world(3, 3), g.cell_to_world(8, 8)
    assert g.geodesic_distance(a, b) == math.inf
    assert np.isinf(g.distance_field(b)[1:6, 1:6]).all()


def _grid_from_mask(nav: np.ndarray, cell: float = 0.05) -> NavGrid:
    return NavGrid(cell, (0.0, 0.0), 0.0, nav, ~nav, np.ones_like(nav))


def test_field_does_not_jump_a_narrow_gap_between_parts_of_one_island():
    # A U-shaped island whose two arms end two cells apart, diagonally: the agent must
    # walk round the U, and so must the field (the ring FMM marches on must not bridge).
    nav = np.zeros((40, 40), bool)
    nav[2:12, 2:38] = True  # top bar
    nav[2:38, 2:12] = True  # left arm
    nav[2:38, 28:38] = True  # right arm
    nav[26:38, 12:19] = True  # a bump off the left arm ...
    nav[21:25, 21:28] = True  # ... and one off the right arm, a diagonal gap apart
    nav[24, 19:21] = False
    g = _grid_from_mask(nav)
    a = g.cell_to_world(26, 18)
    b = g.cell_to_world(24, 21)
    straight = float(np.hypot(a[0] - b[0], a[2] - b[2]))
    assert straight < 0.2
    d = g.geodesic_distance(a, b)
    # round the U: at least down the left arm, across the top and down the right arm
    assert d > 2.0 * (24 - 12) * g.cell, d


def test_a_goal_in_plain_sight_nearby_is_at_its_straight_line_distance():
    """Within 0.5 m, in sight, the walk is the straight line (as on Habitat's navmesh), not
    FMM's value, which runs ~2 % long at 0.2 m: an agent that stops 0.19 m from the goal
    has succeeded. Round a corner, the field still counts the way round."""
    g = grid_of(box_room((5.0, 4.0)))
    rng = np.random.default_rng(2)
    goal = np.array([2.513, 0.0, 1.987])
    field = g.distance_field(goal)
    longer = 0
    for r in np.linspace(0.12, 0.49, 38):
        th = rng.uniform(0.0, 2.0 * math.pi)
        a = goal + r * np.array([math.cos(th), 0.0, math.sin(th)])
        straight = math.hypot(a[0] - goal[0], a[2] - goal[2])
        assert g.geodesic_distance(a, goal) == straight
        assert g._geodesic_arrays(a, goal) == straight
        longer += g._interpolate(field, a[[0, 2]]) > straight + 1e-3
    assert longer > 10  # what FMM alone said: the case this exists for
    # an L-shaped corridor: a point 0.42 m from the goal, but round the corner
    nav = np.zeros((30, 30), bool)
    nav[0:10, 0:30] = True
    nav[0:30, 20:30] = True
    lg = _grid_from_mask(nav)
    a, b = lg.cell_to_world(8, 15), lg.cell_to_world(14, 21)
    straight = float(np.hypot(a[0] - b[0], a[2] - b[2]))
    assert straight < 0.5
    assert lg.geodesic_distance(a, b) > straight + 0.015  # FMM: 0.446 against 0.424
    assert lg.geodesic_distance(a, b) == lg._geodesic_arrays(a, b)


def test_scalar_geodesic_fast_path_equals_the_general_path():
    """The per-step query (one point as floats into the goal's cached field) must give the
    very same number as the checked array path, near the goal, around the door, at the
    grid's edge, a fraction of a cell off the area (snapped) and across islands."""
    g = split_room(0.9)
    walls = split_room(None)
    rng = np.random.default_rng(5)
    for grid in (g, walls):
        goals = [grid.sample_navigable(rng) for _ in range(4)]
        for goal in goals:
            for i in range(400):
                a = grid.sample_navigable(rng)
                if i % 4 == 1:  # up to about a cell off: snapped, or off the area
                    a = a + np.array([rng.normal(0, grid.cell), 0.0, rng.normal(0, grid.cell)])
                elif i % 4 == 2:  # close to the goal (inside the start circle, or near it)
                    a = goal + np.array([rng.uniform(-0.1, 0.1), 0.0, rng.uniform(-0.1, 0.1)])
                elif i % 8 == 3:  # within the sight radius, in sight or behind the wall
                    a = goal + np.array([rng.uniform(-0.5, 0.5), 0.0, rng.uniform(-0.5, 0.5)])
                for pa, pb in ((a, goal), (tuple(a.tolist()), list(goal)), (a[[0, 2]], goal)):
                    try:
                        fast = grid.geodesic_distance(pa, pb)
                    except ValueError as e:
                        with pytest.raises(ValueError, match="start point a"):
                            grid._geodesic_arrays(pa, pb)
                        assert "start point a" in str(e)
                        continue
                    ref = grid._geodesic_arrays(pa, pb)
                    assert fast == ref or (math.isinf(fast) and math.isinf(ref)), (pa, pb)
    assert math.isinf(walls.geodesic_distance((1.0, 0.0, 1.0), (5.0, 0.0, 2.0)))
    # The remembered goal is per grid state, not shipped, and a new goal replaces it.
    goal = g.sample_navigable(rng)
    a = g.sample_navigable(rng)
    first = g.geodesic_distance(a, goal)
    clone = pickle.loads(pickle.dumps(g))
    assert clone._last_goal is None and clone.geodesic_distance(a, goal) == first
    other = g.sample_navigable(rng)
    assert g.geodesic_distance(a, other) == g._geodesic_arrays(a, other)
    with pytest.raises(ValueError, match="goal point b"):
        g.geodesic_distance(a, (-5.0, 0.0, -5.0))


def test_island_domain_is_made_once_and_fields_match_a_fresh_grid():
    """The goal-independent part of a field's march is kept per island; later fields on
    the island (after its arrays were used by a march) equal those of a grid that never
    cached anything, bit for bit."""
    from hybridnav.scenes.procedural import generate_scene

    scene = generate_scene("val", 3)
    grid = build_navgrid(scene)
    rng = np.random.default_rng(7)
    goals = [grid.sample_navigable(rng) for _ in range(4)]
    first = grid.distance_field(goals[0])
    label = int(grid.islands[grid._resolve(goals[0], "goal")[1]])
    assert list(grid._domains) == [label]
    domain = grid._domains[label]
    for g in goals[1:]:
        grid.distance_field(g)
    for g in goals:
        fresh = build_navgrid(scene)
        np.testing.assert_array_equal(grid.distance_field(g), fresh.distance_field(g))
        assert fresh._domains.keys() == {int(fresh.islands[fresh._resolve(g, "goal")[1]])}
    same_island = [g for g in goals if int(grid.islands[grid._resolve(g, "goal")[1]]) == label]
    assert len(same_island) >= 2 and grid._domains[label] is domain
    assert np.isfinite(first).any()
    assert pickle.loads(pickle.dumps(grid))._domains == {}  # workers get no caches
