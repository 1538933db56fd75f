"""World 2: the failure modes real robots meet, each shown on real renders of small scenes.

For every mode the test shows what the sensor reports and what the classical planner's
Egomap makes of it, against what the agent's body is held to (the navigability grid):
the two disagree, which is what makes the mode a failure mode. The generator tests check
that world 2 is seeded, records every site, and leaves world 1 as it was."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hybridnav.geometry import Pose2D, yaw_to_quat
from hybridnav.planners.classical import Egomap
from hybridnav.scenes import furniture as F
from hybridnav.scenes import hazards as H
from hybridnav.scenes.failure_modes import MODES, count_by_mode, modes_near_path, sites_of
from hybridnav.scenes.furniture import BoxOp, Piece, emit, make_style, move_piece
from hybridnav.scenes.navmesh import AgentSpec, agent_for, build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.procedural import GeneratorConfig, generate_scene, world_config
from hybridnav.scenes.scene import Material, SceneMeta, SemanticClass
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import Episode

C = SemanticClass
ROBOT = AgentSpec(max_step=world_config(2).agent_max_step)  # world 2's robot
LOOK_X = -math.pi / 2  # a start yaw that looks along +x


def _room(*pieces: Piece, size=(6.0, 3.0), name="room"):
    b = box_room(size)
    for p in pieces:
        emit(b, p)
    scene = b.build(SceneMeta(name))
    scene.meta.extra["agent"] = {"radius": 0.18, "height": 0.88, "max_step": ROBOT.max_step}
    return scene


def _sense(scene, start, yaw=LOOK_X, camera="locobot", **env_kw):
    """(depth in metres (H, W), Egomap after that one frame, start pose, env)."""
    goal = (start[0], 0.0, start[2] + 0.5)
    ep = Episode("0", f"{scene.meta.name}.glb", start, tuple(yaw_to_quat(yaw)), goal, 1.0, 0.2)
    env = PointNavEnv(EnvConfig(camera=camera, sensors=("depth_metres",), **env_kw),
                      episodes=[ep], scenes=[scene])  # fmt: skip
    obs, _ = env.reset(seed=0)
    depth = obs["depth_metres"][..., 0].copy()
    em = Egomap(env.camera)
    em.integrate(obs["depth_metres"])
    env.close()
    return depth, em, Pose2D(start, yaw)


def _map_points(em: Egomap, pose: Pose2D, which: str = "obstacles") -> np.ndarray:
    """World (x, z) of the Egomap's obstacle (or explored) cells."""
    rows, cols = np.nonzero(getattr(em, which))
    xz = em.cell_to_world(rows, cols)
    world = pose.agent_to_world(np.stack([xz[:, 0], 0 * xz[:, 0], xz[:, 1]], axis=-1))
    return world[:, [0, 2]]


def _in(points: np.ndarray, rect, pad: float = 0.0) -> np.ndarray:
    x0, z0, x1, z1 = rect
    return ((points[:, 0] >= x0 - pad) & (points[:, 0] <= x1 + pad)
            & (points[:, 1] >= z0 - pad) & (points[:, 1] <= z1 + pad))  # fmt: skip


def _blocked(scene, rect) -> bool:
    """Whether the agent's body may not stand at the middle of `rect`."""
    grid = build_navgrid(scene)
    x, z = 0.5 * (rect[0] + rect[2]), 0.5 * (rect[1] + rect[3])
    return not grid.is_navigable(np.array([x, 0.0, z]))


def _centre_column(depth: np.ndarray) -> np.ndarray:
    return depth[:, depth.shape[1] // 2]


STYLE = make_style(np.random.default_rng(0))


# -- the generator ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def world2_scenes():
    return [generate_scene("val", i, 0) for i in range(6)]


def test_world2_is_seeded_and_records_every_site(world2_scenes):
    again = generate_scene("val", 2, 0)
    a = world2_scenes[2]
    assert np.array_equal(a.vertices, again.vertices)
    assert np.array_equal(a.face_material, again.face_material)
    assert a.meta.extra["failure_modes"] == again.meta.extra["failure_modes"]
    other = generate_scene("val", 2, 1)
    assert other.meta.extra["failure_modes"] != a.meta.extra["failure_modes"]
    total = {m: 0 for m in MODES}
    for s in world2_scenes:
        assert s.meta.name.startswith("w2_val_0_")
        assert s.meta.extra["world"] == 2 and s.meta.extra["generator"] == "hybridnav.procedural/2"
        assert agent_for(s).max_step == pytest.approx(0.02)
        for mode, n in count_by_mode(sites_of(s)).items():
            total[mode] += n
        lo, hi = s.bounds
        for site in sites_of(s):  # every site lies in the flat
            x0, z0, x1, z1 = site.rect
            assert lo[0] - 0.2 <= x0 <= x1 <= hi[0] + 0.2 and lo[2] - 0.2 <= z0 <= z1 <= hi[2] + 0.2
    missing = [m for m in MODES if total[m] == 0]
    assert not missing, f"no site of {missing} in six val scenes"
    classes = set().union(*(np.unique(s.face_class).tolist() for s in world2_scenes))
    assert {C.MIRROR, C.RAILING, C.ARTIFACT, C.LOW_OBSTACLE, C.POLE} <= classes


def test_world2_sites_match_the_materials_in_the_mesh(world2_scenes):
    for s in world2_scenes:
        modes = {site.mode for site in sites_of(s)}
        mats = set(np.unique(s.face_material).tolist())
        assert (Material.MIRROR in mats) == ("mirror" in modes), s.meta.name
        assert (Material.GLOSSY in mats) == ("glossy_floor" in modes), s.meta.name
        if Material.HIDDEN in mats or Material.PHANTOM in mats:
            assert "scan_artifact" in modes


def test_world2_is_tighter_than_world1():
    tight2 = [generate_scene("val", i, 0).meta.extra["nav"]["tight_fraction"] for i in range(4)]
    grid1 = [build_navgrid(generate_scene("val", i, 0, world_config(1))) for i in range(4)]
    from hybridnav.scenes.procedural import _tight_fraction

    tight1 = [_tight_fraction(g) for g in grid1]
    assert np.median(tight2) > np.median(tight1) + 0.1
    doors = [d["width"] for i in range(4) for d in generate_scene("val", i, 0).meta.extra["doors"]]
    assert min(doors) >= 0.7 - 1e-9 and max(doors) <= 0.9 + 1e-9


def test_world1_keeps_its_names_knobs_and_robot():
    s = generate_scene("val", 0, 0, world_config(1))
    assert s.meta.name == "val_0_000"
    assert "failure_modes" not in s.meta.extra and "agent" not in s.meta.extra
    assert agent_for(s) == AgentSpec()
    assert s.meta.extra["generator"] == "hybridnav.procedural/1"
    assert not np.isin(s.face_material, [Material.MIRROR, Material.GLOSSY, Material.HIDDEN,
                                         Material.PHANTOM]).any()  # fmt: skip


def test_generator_config_rejects_impossible_knobs():
    with pytest.raises(ValueError, match="world"):
        GeneratorConfig(world=3)
    with pytest.raises(ValueError, match="archetype"):
        GeneratorConfig(archetype="castle")
    with pytest.raises(ValueError, match="mirrors_per_room"):
        GeneratorConfig(mirrors_per_room=-1)
    with pytest.raises(ValueError, match="agent_max_step"):
        GeneratorConfig(agent_max_step=1.0)
    with pytest.raises(ValueError, match="unknown world"):
        world_config(7)


def test_each_archetype_builds():
    for name in ("apartment", "house", "office", "studio"):
        s = generate_scene("custom", 0, 0, GeneratorConfig(archetype=name))
        assert s.meta.extra["archetype"] == name
        types = {r["type"] for r in s.meta.extra["rooms"]}
        if name == "office":
            assert "office" in types and "living" not in types
        if name == "house":
            assert "corridor" in types


def test_modes_near_path_finds_the_sites_along_a_path(world2_scenes):
    s = world2_scenes[0]
    sites = sites_of(s)
    site = sites[0]
    x = 0.5 * (site.rect[0] + site.rect[2])
    z = 0.5 * (site.rect[1] + site.rect[3])
    near = modes_near_path(sites, np.array([[x + 0.5, z]]))
    assert site.mode in near
    assert modes_near_path(sites, np.array([[-50.0, -50.0]])) == []


# -- low obstacles ---------------------------------------------------------------------------


def test_low_obstacle_is_sensed_but_not_mapped_and_blocks_the_body():
    """A 3.5-5 cm cable bundle across the way, 1.5 m ahead: the depth image shows it, the
    Egomap's band (from 10 cm) drops it, and the robot (12 mm step) cannot drive over it."""
    cable = move_piece(H.cable_bundle(np.random.default_rng(3), STYLE), 0, 2.5, 1.5)
    scene = _room(cable)
    empty = _room()
    depth, em, pose = _sense(scene, (1.0, 0.0, 1.5), camera="sim-eval")
    depth0, _, _ = _sense(empty, (1.0, 0.0, 1.5), camera="sim-eval")
    assert (np.abs(depth - depth0) > 0.05).sum() >= 10  # the camera sees the cable
    obstacles = _map_points(em, pose)
    assert not _in(obstacles, cable.rect, pad=0.05).any()  # the map does not
    assert _blocked(scene, cable.rect) and not _blocked(empty, cable.rect)
    # the same cable is walkable for world 1's robot (10 cm step): the mode is the base's
    assert build_navgrid(scene, AgentSpec()).is_navigable(np.array([2.5, 0.0, 1.5]))


def test_threshold_closes_a_doorway_for_the_robot_only():
    door = {"axis": "x", "center": [3.0, 1.5], "span": [1.1, 1.9], "width": 0.8, "height": 2.0}
    sill = H._threshold(np.random.default_rng(0), door, 0.1)
    assert H.LOW_MIN <= sill.height <= H.LOW_MAX
    scene = _room(sill)
    assert _blocked(scene, sill.rect)
    depth, em, pose = _sense(scene, (1.5, 0.0, 1.5), camera="sim-eval")
    assert not _in(_map_points(em, pose), sill.rect).any()


# -- overhangs ------------------------------------------------------------------------------


def test_overhang_is_unseen_up_close_and_mapped_from_afar():
    """A floating shelf at 0.3 m on the far wall: from 0.45 m away it is below the
    camera's view and the map stays empty there; from 3 m it is seen and mapped."""
    rng = np.random.default_rng(1)
    shelf = H.floating_shelf(rng, STYLE)
    while not 0.25 <= shelf.ops[0].lo[1] <= 0.45:
        shelf = H.floating_shelf(rng, STYLE)
    # against the wall at x = 6 (side 3 of the room's inner rect), facing -x
    placed = H._at_wall(shelf, (0.0, 0.0, 6.0, 3.0), 3, 1.5)
    scene = _room(placed)
    assert _blocked(scene, placed.rect)
    board = (placed.rect[0], placed.rect[1], placed.rect[2] - 0.1, placed.rect[3])  # no wall
    near_x = placed.rect[0] - 0.2 - 0.25  # the body's front 0.25 m from the board
    _, em_near, pose_near = _sense(scene, (near_x, 0.0, 1.5))
    assert not _in(_map_points(em_near, pose_near), board).any()
    _, em_far, pose_far = _sense(scene, (placed.rect[0] - 3.0, 0.0, 1.5))
    assert _in(_map_points(em_far, pose_far), board, pad=0.05).sum() >= 3


# -- thin structures ------------------------------------------------------------------------


def test_thin_railing_fades_from_the_map_with_range_under_depth_noise():
    rng = np.random.default_rng(5)
    rail = H.railing(rng, STYLE)
    # the balusters only: the handrail at ~1 m is above the band
    rail = Piece("railing", [op for op in rail.ops if not isinstance(op, BoxOp)])
    posts = [(op.cx, op.cz) for op in rail.ops]

    def mapped_share(dist: float) -> float:
        placed = move_piece(rail, 0, 1.0 + dist, 1.5)
        scene = _room(placed, size=(8.0, 3.0))
        _, em, pose = _sense(scene, (1.0, 0.0, 1.5), depth_noise="redwood+")
        pts = _map_points(em, pose)
        hit = 0
        for cx, cz in posts:
            hit += bool(
                (np.hypot(pts[:, 0] - (cx + 1.0 + dist), pts[:, 1] - (cz + 1.5)) < 0.06).any()
            )
        return hit / len(posts)

    near, far = mapped_share(1.2), mapped_share(5.0)
    assert near >= 0.4
    assert far <= near - 0.15, (near, far)


# -- glass and IR-absorbing surfaces -------------------------------------------------------


def test_glass_door_is_seen_through_and_blocks_the_body():
    door = {"axis": "z", "center": [3.0, 2.0], "span": [2.6, 3.4], "width": 0.8, "height": 2.0}
    leaf = H.glass_door_leaf(door, -1.0, True, 2.0)  # from z = 2.0 towards z = 1.2 at x = 2.6
    scene = _room(leaf)
    depth, em, pose = _sense(scene, (1.0, 0.0, 1.6), camera="sim-eval")
    assert _centre_column(depth)[100:156].min() > 4.0  # the far wall, 5 m away, not 1.6 m
    assert not _in(_map_points(em, pose), leaf.rect, pad=0.03).any()
    assert _blocked(scene, leaf.rect)


def test_dark_sofa_drops_out_of_depth_and_thins_the_map():
    sofa = move_piece(F.sofa(np.random.default_rng(2), STYLE, 1.8)[0], 3, 6.0, 1.5)
    dark = Piece("sofa", [replace(op, material=Material.DARK) for op in sofa.ops])
    matte = Piece("sofa", [replace(op, material=Material.MATTE) for op in sofa.ops])
    marks = {}
    for name, p in (("dark", dark), ("matte", matte)):
        depth, em, pose = _sense(_room(p), (2.5, 0.0, 1.5), camera="sim-eval", dark_dropout=0.9)
        rows = slice(140, 200)  # the sofa's front, below the horizon
        marks[name] = (_in(_map_points(em, pose), p.rect, pad=0.05).sum(),
                       float((depth[rows, 100:156] == 0).mean()))  # fmt: skip
    assert marks["dark"][1] > 0.4 and marks["matte"][1] == 0.0
    assert marks["dark"][0] < 0.75 * marks["matte"][0]


# -- scan artifacts -------------------------------------------------------------------------


def test_floating_fragment_is_mapped_but_not_solid():
    frag = H.fragment(np.random.default_rng(4), STYLE)
    frag = Piece(
        "fragment",
        [
            replace(op, lo=(op.lo[0], 0.4, op.lo[2]), hi=(op.hi[0], 0.7, op.hi[2]))
            for op in frag.ops
        ],
    )
    placed = move_piece(frag, 0, 2.5, 1.5)
    scene = _room(placed)
    depth, em, pose = _sense(scene, (1.0, 0.0, 1.5), camera="sim-eval")
    assert _centre_column(depth)[128:170].min() < 2.0  # seen, 1.5 m ahead
    assert _in(_map_points(em, pose), placed.rect, pad=0.05).sum() >= 2  # mapped
    assert not _blocked(scene, placed.rect)  # but the body walks through it


def test_hidden_legs_are_not_seen_but_block_the_body():
    table = F.table(np.random.default_rng(0), STYLE, 0.8, 0.6)
    table = Piece(
        "table",
        [
            replace(op, lo=(op.lo[0], 0.9, op.lo[2]), hi=(op.hi[0], 0.95, op.hi[2]))
            if not H._is_leg(op)
            else op
            for op in table.ops
        ],
    )  # top lifted
    lost = H._with_material(table, H._is_leg, Material.HIDDEN)
    for p, seen in ((table, True), (lost, False)):
        placed = move_piece(p, 0, 3.0, 1.5)
        scene = _room(placed)
        _, em, pose = _sense(scene, (1.2, 0.0, 1.5), camera="sim-eval")
        legs = [op for op in placed.ops if H._is_leg(op)]
        hits = sum(_in(_map_points(em, pose), (op.lo[0], op.lo[2], op.hi[0], op.hi[2]),
                       pad=0.04).any() for op in legs)  # fmt: skip
        assert (hits >= 2) == seen
        x0, z0 = legs[0].lo[0], legs[0].lo[2]
        assert _blocked(scene, (x0, z0, x0 + 0.03, z0 + 0.03))


def test_wall_hole_is_seen_through_but_solid():
    """A scan's hole in the wall ahead (HIDDEN): depth runs on into the room beyond, the
    map has no wall there, and the body still meets it."""
    scene = _holed_room()
    depth, em, pose = _sense(scene, (1.0, 0.0, 1.5), camera="sim-eval")
    assert _centre_column(depth)[110:150].min() > 2.5  # past the wall 2 m ahead
    assert not _in(_map_points(em, pose), (2.95, 1.3, 3.1, 1.7)).any()
    assert _blocked(scene, (2.9, 1.45, 3.0, 1.55))


def _holed_room():
    from hybridnav.scenes.primitives import MeshBuilder

    b = MeshBuilder()
    b.add_box((0, -0.05, 0), (6.0, 0.0, 3.0), C.FLOOR)
    wc = (180, 180, 190)
    b.add_box((-0.1, 0, -0.1), (0, 2.5, 3.1), C.WALL, color=wc)
    b.add_box((6.0, 0, -0.1), (6.1, 2.5, 3.1), C.WALL, color=wc)
    b.add_box((0, 0, -0.1), (6.0, 2.5, 0), C.WALL, color=wc)
    b.add_box((0, 0, 3.0), (6.0, 2.5, 3.1), C.WALL, color=wc)
    b.add_box((3.0, 0, 0), (3.1, 2.5, 1.2), C.WALL, color=wc)  # the holed wall at x = 3
    b.add_box((3.0, 0, 1.8), (3.1, 2.5, 3.0), C.WALL, color=wc)
    b.add_box((3.0, 1.4, 1.2), (3.1, 2.5, 1.8), C.WALL, color=wc)
    b.add_box((3.0, 0.0, 1.2), (3.1, 1.4, 1.8), C.WALL, Material.HIDDEN, (0, 0, 0))
    scene = b.build(SceneMeta("holed"))
    scene.meta.extra["agent"] = {"radius": 0.18, "height": 0.88, "max_step": ROBOT.max_step}
    return scene


# -- tight passages -------------------------------------------------------------------------


def test_a_tight_door_leaves_the_planner_a_slit_where_the_body_fits():
    """Doorways of 0.70 against 1.0 m: the body fits through both (navigable), but in the
    classical planner's map, dilated by its radius and plan margin, the 0.70 m door leaves
    a gap of a few cells that one noisy jamb return closes."""
    from scipy import ndimage

    gaps = {}
    for width in (0.7, 1.0):
        b = box_room((6.0, 3.0))
        a, c = 1.5 - width / 2, 1.5 + width / 2
        b.add_box((3.0, 0.0, 0.0), (3.1, 2.5, a), C.WALL)
        b.add_box((3.0, 0.0, c), (3.1, 2.5, 3.0), C.WALL)
        scene = b.build(SceneMeta(f"door{width}"))
        scene.meta.extra["agent"] = {"radius": 0.18, "height": 0.88, "max_step": 0.02}
        assert not _blocked(scene, (3.0, 1.45, 3.1, 1.55))
        _, em, pose = _sense(scene, (1.2, 0.0, 1.5), camera="sim-eval")
        r = (0.18 + 0.05) / em.cell
        disc = np.hypot(*np.mgrid[-4:5, -4:5]) <= r
        dil = ndimage.binary_dilation(em.obstacles, structure=disc)
        # the door's line in the map (the wall's centre, x = 3.05): its free run
        line = [pose.world_to_agent(np.array([3.05, 0.0, z])) for z in np.arange(0.6, 2.4, 0.01)]
        cells = {tuple(em.world_to_cell(np.array([p[0], p[2]]))) for p in line}
        gaps[width] = sum(not dil[c] for c in cells) * em.cell
    assert 0 < gaps[0.7] <= 0.3 and gaps[1.0] >= gaps[0.7] + 0.25, gaps


# -- mirrors and polished floors --------------------------------------------------------------


def test_mirror_shows_free_space_behind_its_wall_in_the_map():
    """A full-length mirror on the wall 2.5 m ahead: the depth camera reports the optical
    path, so the Egomap holds explored floor and obstacles behind the wall, and no wall
    where the mirror hangs; the body meets the wall."""
    inner = (0.0, 0.0, 4.0, 3.0)
    mirror = H.mirror_piece(np.random.default_rng(0), inner, 3, 1.5, 0.8, 0.05, 1.9)
    box = Piece("clutter", [BoxOp((0.6, 0.0, 2.2), (1.0, 0.6, 2.6), C.CLUTTER, Material.MATTE,
                                  (200, 40, 40))])  # behind the agent, seen in the mirror
    scene = _room(mirror, box, size=(4.0, 3.0))
    depth, em, pose = _sense(scene, (1.5, 0.0, 1.5), camera="sim-eval")
    assert _centre_column(depth)[100:156].min() > 3.0  # the mirror is 2.5 m ahead
    explored = _map_points(em, pose, "explored")
    assert (explored[:, 0] > 4.3).sum() >= 20  # free space behind the wall at x = 4
    assert not _in(_map_points(em, pose), (3.9, 1.2, 4.1, 1.8)).any()  # no wall there
    assert _blocked(scene, (3.95, 1.45, 4.0, 1.55))


def test_polished_floor_loses_its_far_returns_and_the_map_its_far_floor():
    """A polished floor returns no IR at grazing incidence: far floor pixels drop out, so
    the Egomap gets no floor points there (its explored layer still has the ceiling above;
    unknown is free to the planner, so this fools π^n's eyes more than the classical map)."""
    from hybridnav.planners.classical import backproject_depth

    far_floor = {}
    for mat in (Material.MATTE, Material.GLOSSY):
        b = box_room((8.0, 3.0))
        b.add_box((0.0, -0.06, 0.0), (8.0, 0.0005, 3.0), C.FLOOR, mat, (180, 170, 160))
        scene = b.build(SceneMeta(f"floor{int(mat)}"))
        depth, em, _ = _sense(scene, (0.6, 0.0, 1.5), camera="sim-eval")
        pts, _ = backproject_depth(depth, em.camera)
        far_floor[mat] = int(((np.abs(pts[:, 1]) < 0.05) & (pts[:, 2] < -3.5)).sum())
        assert (depth[230:, 100:156] > 0).all()  # floor 1 m ahead (~50 degrees): kept
    assert far_floor[Material.MATTE] >= 500
    assert far_floor[Material.GLOSSY] < 0.35 * far_floor[Material.MATTE], far_floor


def test_a_bad_agent_record_or_world_is_a_clear_error():
    scene = _room()
    scene.meta.extra["agent"] = {"radius": "wide", "max_step": 0.02}
    with pytest.raises(ValueError, match="not an agent spec"):
        agent_for(scene)
    scene.meta.extra["agent"] = {"radius": 0.18, "height": 0.88, "max_step": 2.0}
    with pytest.raises(ValueError, match="max_step"):
        agent_for(scene)
    from hybridnav.rl.config import TrainConfig
    from hybridnav.sim.episodes import ensure_split

    with pytest.raises(ValueError, match="world"):
        TrainConfig(world=3)
    with pytest.raises(ValueError, match="unknown world"):
        ensure_split("val", world=5)


def test_the_top_down_map_outlines_each_site_in_its_modes_colour(world2_scenes):
    from hybridnav.eval.viz import MODE_COLORS, topdown_map

    s = world2_scenes[0]
    grid = build_navgrid(s)
    sites = sites_of(s)
    plain = np.asarray(topdown_map(s, grid, scale=2, legend=False))
    marked = np.asarray(topdown_map(s, grid, scale=2, legend=False, sites=sites))
    assert plain.shape == marked.shape and (plain != marked).any(axis=-1).sum() > 100
    for mode in {site.mode for site in sites}:
        assert (marked == MODE_COLORS[mode]).all(axis=-1).any(), mode
