"""The classical planner: back-projection, the Egomap's integration, FMM planning, on real
renders of small scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridnav.geometry import Pose2D, yaw_to_quat
from hybridnav.planners.base import Planner, run_episode
from hybridnav.planners.classical import (
    CLASSICAL_SENSORS,
    ClassicalConfig,
    ClassicalPlanner,
    Egomap,
    EgomapConfig,
    backproject_depth,
)
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.procedural import generate_scene, world_config
from hybridnav.scenes.scene import Material, SceneMeta, SemanticClass
from hybridnav.sim.agent import Action
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import Episode, sample_episodes
from hybridnav.sim.render import CameraSpec

CAM = CameraSpec.preset("locobot")
F, L, R = int(Action.MOVE_FORWARD), int(Action.TURN_LEFT), int(Action.TURN_RIGHT)


@pytest.fixture(scope="module")
def table_room():
    """A 4 x 3 m room with a table (top 0.7-0.75 m, four thin legs) in the middle."""
    b = box_room((4.0, 3.0))
    b.add_box((1.6, 0.70, 1.1), (2.4, 0.75, 1.9), SemanticClass.TABLE)
    for x in (1.6, 2.35):
        for z in (1.1, 1.85):
            b.add_box((x, 0.0, z), (x + 0.05, 0.70, z + 0.05), SemanticClass.TABLE)
    return b.build(SceneMeta("table_room"))


def _episode(name, start, yaw, goal, scene):
    grid = build_navgrid(scene)
    geo = grid.geodesic_distance(start, goal)
    return Episode(name, f"{scene.meta.name}.glb", start, tuple(yaw_to_quat(yaw)), goal, geo, 0.2)


def _env(scene, episodes, sensors=CLASSICAL_SENSORS, **kw):
    return PointNavEnv(EnvConfig(sensors=sensors, **kw), episodes=episodes, scenes=[scene])


# -- back-projection and the height band --------------------------------------------------------


def test_backprojection_of_one_pixel_by_hand():
    depth = np.zeros((CAM.height, CAM.width, 1), np.float32)
    u, v, d = 30, 100, 2.0
    depth[v, u, 0] = d
    depth[5, 5, 0] = 10.0  # at the sensor's maximum: nothing seen
    pts, valid = backproject_depth(depth, CAM, max_depth=10.0)
    assert valid.sum() == 1 and pts.shape == (1, 3)
    f = (160 / 2) / math.tan(math.radians(56.0) / 2)  # locobot: 160 px, HFOV 56°
    x = d * (u + 0.5 - 80.0) / f  # left of centre: negative
    y = 0.88 - d * (v + 0.5 - 60.0) / f  # below the centre row: lower than the camera
    assert pts[0] == pytest.approx([x, y, -d], abs=1e-5)
    assert x < 0 and y < 0.88


def test_height_band_floor_and_ceiling_are_free_mid_height_is_an_obstacle():
    em = Egomap(CAM)
    fx, fy, cx, cy = CAM.intrinsics()
    depth = np.zeros((CAM.height, CAM.width), np.float32)
    # Three pixels in one column, depths chosen to hit heights 0 (floor), 0.5 and 2.5 m.
    col = 80
    for v, height in ((110, 0.0), (90, 0.5), (10, 2.5)):
        slope = (v + 0.5 - cy) / fy  # metres down per metre ahead
        depth[v, col] = (0.88 - height) / slope
    em.integrate(depth)
    pts, _ = backproject_depth(depth, CAM)
    heights = sorted(np.round(pts[:, 1], 4))
    assert heights == pytest.approx([0.0, 0.5, 2.5], abs=1e-4)
    cells = em.world_to_cell(pts[:, [0, 2]])
    is_obst = em.obstacles[cells[:, 0], cells[:, 1]]
    by_height = dict(zip(np.round(pts[:, 1], 1), is_obst, strict=True))
    assert by_height == {0.0: False, 0.5: True, 2.5: False}
    assert em.explored[cells[:, 0], cells[:, 1]].all()  # all three count as explored
    assert em.obstacles.sum() == 1


def test_table_top_is_an_obstacle_and_the_floor_is_not(table_room):
    ep = _episode("t", (0.3, 0.0, 1.5), -math.pi / 2, (3.5, 0.0, 1.5), table_room)
    env = _env(table_room, [ep], camera="sim-eval")  # sees the floor from 1.07 m on
    obs, _ = env.reset(seed=0)  # looking along +x at the table
    em = Egomap(env.camera)
    em.integrate(obs["depth_metres"])
    # The map is in the start frame: world points go through the start pose.
    start = Pose2D((0.3, 0.0, 1.5), -math.pi / 2)

    def at(wx, wz):
        local = start.world_to_agent(np.array([wx, 0.0, wz]))
        return tuple(em.world_to_cell(np.array([local[0], local[2]])))

    rows, cols = np.nonzero(em.obstacles)
    xz = em.cell_to_world(rows, cols)
    world = start.agent_to_world(np.stack([xz[:, 0], 0 * xz[:, 0], xz[:, 1]], axis=-1))
    inner = (np.abs(world[:, 0] - 2.0) < 0.3) & (np.abs(world[:, 2] - 1.5) < 0.3)
    assert inner.sum() >= 10  # the top, seen from above at a grazing angle (in stripes)
    wall = (np.abs(world[:, 0] - 4.0) < 0.06) & (np.abs(world[:, 2] - 1.5) < 0.3)
    assert wall.sum() >= 5  # the far wall, above the table
    ahead = np.abs(world[:, 2] - 1.5) < 0.5
    assert np.all(world[ahead, 0] > 1.55)  # nothing between the agent and the table
    assert not em.obstacles[at(1.45, 1.5)]  # floor between agent and table
    assert em.explored[at(1.45, 1.5)]
    env.close()


# -- integration over time ------------------------------------------------------------------------


def _wall_distance(wx, wz, size=(4.0, 3.0)):
    """Distance from world points to the nearest wall face of box_room(size)."""
    return np.minimum.reduce([wx, size[0] - wx, wz, size[1] - wz])


def test_walls_stay_where_they_are_after_turns_and_moves():
    scene = box_room((4.0, 3.0)).build(SceneMeta("plain_room"))
    start = Pose2D((2.0, 0.0, 1.5), 0.3)
    ep = _episode("w", start.position, start.yaw, (0.5, 0.0, 0.5), scene)
    env = _env(scene, [ep])
    obs, _ = env.reset(seed=0)
    em = Egomap(env.camera)
    em.integrate(obs["depth_metres"])
    for a in [L] * 9 + [F, F] + [R] * 14 + [F] + [L] * 20:
        obs, *_ = env.step(a)
        em.move(obs["odometry"])
        em.integrate(obs["depth_metres"])
    true = env.agent.pose
    est = start.agent_to_world(np.array([em.pose.position[0], 0.0, em.pose.position[2]]))
    assert est[[0, 2]] == pytest.approx(true.xyz[[0, 2]], abs=1e-4)
    rows, cols = np.nonzero(em.obstacles)
    xz = em.cell_to_world(rows, cols)
    world = start.agent_to_world(np.stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]], axis=-1))
    dist = _wall_distance(world[:, 0], world[:, 2])
    assert len(rows) > 200  # most of the room's 280-cell perimeter
    # Every obstacle cell lies on a wall: within a cell's diagonal of a wall face, or
    # behind it (the wall's thickness, seen edge-on at the corners).
    assert np.all(dist <= em.cell * 1.5)
    env.close()


def test_egocentric_view_has_the_wall_ahead_at_the_top():
    scene = box_room((4.0, 3.0)).build(SceneMeta("plain_room"))
    ep = _episode("e", (2.0, 0.0, 1.02), 0.0, (2.0, 0.0, 2.0), scene)  # facing the z = 0 wall
    env = _env(scene, [ep])
    obs, _ = env.reset(seed=0)
    em = Egomap(env.camera)
    em.integrate(obs["depth_metres"])
    ego = em.egocentric((80, 80))  # 4 m window, agent at the centre
    assert ego.shape == (2, 80, 80) and ego.dtype == np.float32
    rows = np.nonzero(ego[0].any(axis=1))[0]
    # The wall is 1.02 m ahead: in the 21st row above the centre row (40).
    assert rows.min() == rows.max() == 19
    assert ego[0, 40:].sum() == 0  # nothing behind
    env.close()


def test_collision_marks_the_cells_ahead_and_only_after_a_blocked_forward_step():
    scene = box_room((4.0, 3.0)).build(SceneMeta("plain_room"))
    ep = _episode("c", (2.0, 0.0, 0.6), 0.0, (2.0, 0.0, 2.5), scene)  # 0.42 m from a wall
    env = _env(scene, [ep])
    marked = {}
    for mode in ("all", "unexplained"):
        obs, _ = env.reset(seed=0)
        pl = ClassicalPlanner(env.camera, ClassicalConfig(collision_marks=mode))
        pl.reset()
        pl.update(obs)
        flags, marked[mode] = [], 0
        # moves 0.25; is blocked after 0.15 (a short step: actuation noise makes those too,
        # so not yet a collision); is blocked at once (a collision); turns 90°; moves freely
        for a in [F, F, F] + [L] * 9 + [F]:
            obs, _r, _t, _tr, info = env.step(a)
            pl.observe(a)
            before = pl.egomap.obstacles.sum()
            pl.update(obs)
            flags.append((pl.collided, info["collided"]))
            if pl.collided:
                marked[mode] += int(pl.egomap.obstacles.sum() > before)
        assert flags == [(False, False), (False, True), (True, True)] + [(False, False)] * 10
    # every collision marked; or only where the map does not hold what was hit: this wall
    # was in view all along, so the collision is explained and nothing is added
    assert marked == {"all": 1, "unexplained": 0}
    # The same blocked step, not reported as forward (observe not called): no marking.
    env.reset(seed=0)
    pl2 = ClassicalPlanner(env.camera)
    obs, *_ = env.step(F)
    pl2.update(obs)
    obs, *_ = env.step(F)
    pl2.update(obs)
    assert not pl2.collided
    env.close()


def test_a_collision_with_glass_the_map_lacks_is_marked():
    """A glass pane across the room: depth sees the wall behind it, so the map holds no
    obstacle where the body hits the pane; the collision is unexplained and marked, under
    the default as under "all", and "none" marks nothing."""
    b = box_room((4.0, 3.0))
    b.add_box((0.0, 0.0, 0.40), (4.0, 2.5, 0.45), SemanticClass.GLASS_PARTITION,
              Material.GLASS)  # fmt: skip
    scene = b.build(SceneMeta("glass_room"))
    ep = _episode("g", (2.0, 0.0, 1.1), 0.0, (2.0, 0.0, 2.5), scene)
    env = _env(scene, [ep])
    marked = {}
    for mode in ("unexplained", "all", "none"):
        obs, _ = env.reset(seed=0)
        pl = ClassicalPlanner(env.camera, ClassicalConfig(collision_marks=mode))
        pl.reset()
        pl.update(obs)
        ahead = pl.egomap.obstacles.copy()
        collided = 0
        for _ in range(5):
            obs, _r, _t, _tr, info = env.step(F)
            pl.observe(F)
            pl.update(obs)
            collided += pl.collided
        assert collided >= 1
        marked[mode] = int((pl.egomap.obstacles & ~ahead).sum())
    assert marked["unexplained"] > 0 and marked["all"] > 0 and marked["none"] == 0
    env.close()
    with pytest.raises(ValueError, match="collision_marks"):
        ClassicalConfig(collision_marks="some")


def test_actuation_noise_is_not_taken_for_collisions():
    """LoCoBot's base moves 0.30 +- 0.09 m for a 0.25 m command: a short free step is noise,
    not a wall. Walling those off left the planner turning on the spot; at the old slack
    (0.05 m) about one free step in eight counted as a collision."""
    scene = box_room((12.0, 12.0)).build(SceneMeta("plain_room"))
    ep = _episode("n", (0.8, 0.0, 6.0), -math.pi / 2, (11.2, 0.0, 6.0), scene)
    counts = {}
    for slack in (0.05, None):
        env = _env(scene, [ep], actuation_noise="locobot")
        obs, _ = env.reset(seed=3)
        cfg = ClassicalConfig() if slack is None else ClassicalConfig(collision_slack=slack)
        pl = ClassicalPlanner(env.camera, cfg)
        pl.reset()
        pl.update(obs)
        false_hits = free = 0
        for _ in range(60):
            obs, _r, term, trunc, info = env.step(F)
            pl.observe(F)
            pl.update(obs)
            if not info["collided"]:
                free += 1
                false_hits += pl.collided
            if term or trunc:
                break
        counts[slack] = (false_hits, free)
        env.close()
    assert counts[None][1] >= 20  # enough free steps to tell
    assert counts[None][0] == 0
    assert counts[0.05][0] >= 1  # the old threshold did misfire on this very path
    with pytest.raises(ValueError, match="collision_slack"):
        ClassicalConfig(collision_slack=0.25)


def test_collisions_seen_in_depth_when_odometry_is_the_command():
    """Dead-reckoning odometry reports a blocked step as made; the depth images do not
    change, which `collision_from_depth` notices (and keeps the pose where it is)."""
    scene = box_room((4.0, 3.0)).build(SceneMeta("plain_room"))
    ep = _episode("c", (2.0, 0.0, 0.6), 0.0, (2.0, 0.0, 2.5), scene)  # 0.42 m from a wall
    env = _env(scene, [ep], odometry="dead_reckoning")
    flags = {}
    for on in (False, True):
        obs, _ = env.reset(seed=0)
        pl = ClassicalPlanner(env.camera, ClassicalConfig(collision_from_depth=on))
        pl.reset()
        pl.update(obs)
        got = []
        for a in [F, F, F] + [L] * 9 + [F]:  # 0.25, blocked after 0.15, blocked, turns, free
            obs, _r, _t, _tr, info = env.step(a)
            pl.observe(a)
            pl.update(obs)
            got.append((pl.collided, info["collided"]))
        flags[on] = got
        true_local = env.agent.pose.xyz - np.asarray(ep.start_position)
        est = pl.egomap.pose.position
        err = math.hypot(est[0] - true_local[0], est[2] - true_local[2])
        assert (err < 0.02) if on else (err > 0.08)  # start yaw 0: start frame = world axes
    assert flags[True] == [(False, False), (False, True), (True, True)] + [(False, False)] * 10
    assert [f[0] for f in flags[False]] == [False] * 13  # the odometry alone cannot tell
    env.close()


def test_map_with_foreign_actions_matches_the_map_from_true_poses(table_room):
    """The hybrid's case: the planner proposes, something else drives. Its map must be the
    one built from where the agent really went (the privileged pose sensor)."""
    ep = _episode("f", (0.6, 0.0, 0.6), math.pi, (3.4, 0.0, 2.4), table_room)
    env = _env(table_room, [ep], sensors=CLASSICAL_SENSORS + ("pose",))
    actions = [F] * 3 + [L] * 5 + [F] * 6 + [R] * 12 + [F] * 4 + [L] * 3 + [F] * 5
    obs, _ = env.reset(seed=0)
    pl = ClassicalPlanner(env.camera)
    pl.reset(env.episode)
    mapper = ClassicalPlanner(env.camera)  # only keeps the map (the hybrid's other mode)
    mapper.reset(env.episode)
    proposals = []
    ref = Egomap(env.camera)
    x0, z0, yaw0 = (float(v) for v in obs["pose"])
    start = Pose2D((x0, 0.0, z0), yaw0)
    collisions = 0
    for a in actions:
        proposals.append(pl.act(obs))
        mapper.update(obs)
        true = Pose2D((float(obs["pose"][0]), 0.0, float(obs["pose"][1])), float(obs["pose"][2]))
        local = start.world_to_agent(true.xyz)
        ref.pose = Pose2D((local[0], 0.0, local[2]), true.yaw - start.yaw)
        ref.integrate(obs["depth_metres"])
        obs, _r, _t, _tr, info = env.step(a)
        pl.observe(a)
        mapper.observe(a)
        collisions += info["collided"]
    pl.update(obs)
    mapper.update(obs)
    true = Pose2D((float(obs["pose"][0]), 0.0, float(obs["pose"][1])), float(obs["pose"][2]))
    local = start.world_to_agent(true.xyz)
    ref.pose = Pose2D((local[0], 0.0, local[2]), true.yaw - start.yaw)
    ref.integrate(obs["depth_metres"])
    assert proposals != actions  # the actions really were foreign
    # Proposing or only mapping leaves the same state, and the same next plan.
    assert np.array_equal(pl.egomap.obstacles, mapper.egomap.obstacles)
    assert np.array_equal(pl.inflated, mapper.inflated)
    assert pl.plan() == mapper.plan()
    assert pl.egomap.pose.position[0] == pytest.approx(ref.pose.position[0], abs=1e-4)
    assert pl.egomap.pose.position[2] == pytest.approx(ref.pose.position[2], abs=1e-4)
    a, b = _aligned(pl.egomap, ref)
    # Same cells up to the few that float rounding of the pose puts across a border,
    # plus the collision bars (the reference does not mark collisions).
    seen = np.logical_or(a, b).sum()
    assert np.logical_xor(a, b).sum() <= 0.01 * seen + 12 * collisions
    assert seen > 200
    env.close()


def _aligned(m1: Egomap, m2: Egomap) -> tuple[np.ndarray, np.ndarray]:
    """Both maps' obstacle layers on one common grid (their origins differ by whole cells)."""
    lo = np.minimum(m1.origin, m2.origin)
    shape = np.ceil((np.maximum(m1.origin + np.array(m1.shape[::-1]) * m1.cell,
                                m2.origin + np.array(m2.shape[::-1]) * m2.cell) - lo)
                    / m1.cell).astype(int)  # fmt: skip
    out = []
    for m in (m1, m2):
        grid = np.zeros((shape[1], shape[0]), bool)
        c0, r0 = np.round((m.origin - lo) / m.cell).astype(int)
        grid[r0 : r0 + m.shape[0], c0 : c0 + m.shape[1]] = m.obstacles
        out.append(grid)
    return out[0], out[1]


# -- planning --------------------------------------------------------------------------------


def test_stop_at_the_goal_and_not_before():
    scene = box_room((4.0, 3.0)).build(SceneMeta("plain_room"))
    near = _episode("n", (2.0, 0.0, 1.5), 0.0, (2.1, 0.0, 1.5), scene)
    far = _episode("f", (1.0, 0.0, 1.5), 0.0, (3.0, 0.0, 1.5), scene)
    env = _env(scene, [near, far])
    pl = ClassicalPlanner.for_env(env)
    assert isinstance(pl, Planner)
    obs, _ = env.reset(seed=0, options={"episode": near})
    pl.reset(env.episode)
    assert pl.act(obs) == int(Action.STOP)
    obs, _ = env.reset(options={"episode": far})
    pl.reset(env.episode)
    assert pl.act(obs) == R  # the goal is 2 m to the right: turn towards it
    env.close()


def test_plans_around_a_wall_through_its_gap():
    b = box_room((4.0, 4.0))
    b.add_box((0.0, 0.0, 1.9), (3.0, 2.5, 2.1), SemanticClass.WALL)  # gap at x in [3, 4]
    scene = b.build(SceneMeta("wall_gap"))
    ep = _episode("g", (1.0, 0.0, 1.0), math.pi, (1.0, 0.0, 3.0), scene)  # facing the wall
    env = _env(scene, [ep])
    info = run_episode(env, ClassicalPlanner.for_env(env), seed=0)
    assert info["success"], info
    assert info["spl"] >= 0.8
    env.close()


def test_reaches_goals_around_a_table(table_room):
    grid = build_navgrid(table_room)
    eps = sample_episodes(table_room, grid, 4, np.random.default_rng(3))
    env = _env(table_room, eps)
    pl = ClassicalPlanner.for_env(env)
    env.reset(seed=0)
    infos = [run_episode(env, pl, episode=ep) for ep in eps]
    assert sum(i["success"] for i in infos) >= 3, infos
    env.close()


def test_field_reuse_changes_no_plan(table_room):
    ep = _episode("r", (0.5, 0.0, 0.5), 0.0, (3.5, 0.0, 2.5), table_room)
    runs = []
    for reuse in ("exact", "none"):
        env = _env(table_room, [ep])
        pl = ClassicalPlanner.for_env(env, reuse=reuse)
        obs, _ = env.reset(seed=0)
        pl.reset(env.episode)
        actions, done = [], False
        while not done:
            a = pl.act(obs)
            actions.append(a)
            obs, _r, term, trunc, info = env.step(a)
            pl.observe(a)
            done = term or trunc
        runs.append((actions, pl.stats))
        env.close()
    (a1, s1), (a2, s2) = runs
    assert a1 == a2
    assert s1["reused"] > 0 and s2["reused"] == 0


def test_success_on_procedural_val_scenes():
    """On world 1's flats, which hold nothing that fools its map, it arrives."""
    infos = []
    for i in range(2):
        scene = generate_scene("val", i, config=world_config(1))
        grid = build_navgrid(scene)
        eps = sample_episodes(scene, grid, 2, np.random.default_rng(100 + i))
        env = _env(scene, eps)
        pl = ClassicalPlanner.for_env(env)
        env.reset(seed=0)
        infos += [run_episode(env, pl, episode=ep) for ep in eps]
        env.close()
    assert np.mean([i["success"] for i in infos]) >= 0.8, infos


# -- bad input -------------------------------------------------------------------------------


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="pixel_stride"):
        EgomapConfig(pixel_stride=0)
    with pytest.raises(ValueError, match="obstacle_min < obstacle_max"):
        EgomapConfig(obstacle_min=0.5, obstacle_max=0.2)
    with pytest.raises(ValueError, match="stop_radius"):
        ClassicalConfig(stop_radius=0.3, success_radius=0.2)
    with pytest.raises(ValueError, match="reuse"):
        ClassicalConfig(reuse="sometimes")
    with pytest.raises(ValueError, match="CameraSpec"):
        ClassicalPlanner("locobot")  # type: ignore[arg-type]
    pl = ClassicalPlanner(CAM)
    with pytest.raises(ValueError, match="odometry"):
        pl.act({"depth_metres": np.zeros((120, 160, 1), np.float32),
                "pointgoal_with_gps_compass": np.array([1.0, 0.0])})  # fmt: skip
    with pytest.raises(ValueError, match="camera is 120x160"):
        Egomap(CAM).integrate(np.zeros((256, 256), np.float32))


def test_path_reuse_recomputes_less_and_still_arrives(table_room):
    ep = _episode("p", (0.5, 0.0, 0.5), 0.0, (3.5, 0.0, 2.5), table_room)
    out = {}
    for reuse in ("exact", "path"):
        env = _env(table_room, [ep])
        pl = ClassicalPlanner.for_env(env, reuse=reuse)
        info = run_episode(env, pl, seed=0)
        out[reuse] = (info, dict(pl.stats))
        env.close()
    assert out["path"][0]["success"] and out["exact"][0]["success"]
    assert out["path"][1]["fmm"] <= out["exact"][1]["fmm"]
    assert out["path"][0]["spl"] >= out["exact"][0]["spl"] - 0.05


def _actions(env, planner, episode):
    obs, _ = env.reset(seed=0, options={"episode": episode})
    planner.reset(env.episode)
    actions, done = [], False
    while not done:
        a = planner.act(obs)
        actions.append(a)
        obs, _r, term, trunc, info = env.step(a)
        planner.observe(a)
        done = term or trunc
    return actions, info


@pytest.fixture(scope="module")
def val_scene_episodes():
    scene = generate_scene("val", 1)
    grid = build_navgrid(scene)
    eps = sample_episodes(scene, grid, 8, np.random.default_rng(7))
    eps = sorted(eps, key=lambda e: -e.geodesic_distance)[:1]  # a long one: the map grows
    return scene, eps


def test_fast_field_gives_the_plans_of_a_fresh_march_every_step(val_scene_episodes):
    """The bounded window (the goal-agent ellipse), reuse while no read value can change,
    and padding on map growth: the same actions as marching afresh at every step."""
    scene, eps = val_scene_episodes
    env = _env(scene, eps)
    fresh = ClassicalPlanner.for_env(env, reuse="none")
    fast = ClassicalPlanner.for_env(env, reuse="exact")
    for ep in eps:
        a_fresh, _ = _actions(env, fresh, ep)
        a_fast, info = _actions(env, fast, ep)
        assert a_fast == a_fresh, ep.episode_id
    assert fast.stats["fmm"] < 0.7 * fresh.stats["fmm"], (fast.stats, fresh.stats)
    assert fast.egomap.version > 0  # the map grew during the episodes
    env.close()


def test_grids_padded_on_growth_equal_dilations_from_scratch(val_scene_episodes):
    from scipy import ndimage

    from hybridnav.planners.classical.fmm_planner import _disc_structure

    scene, eps = val_scene_episodes
    env = _env(scene, eps)
    pl = ClassicalPlanner.for_env(env)
    _actions(env, pl, eps[0])
    em = pl.egomap
    assert em.version > 0
    for grid, radius in ((pl.inflated, pl.config.agent_radius),
                         (pl.planned, pl.config.agent_radius + pl.config.plan_margin)):  # fmt: skip
        ref = ndimage.binary_dilation(em.obstacles, structure=_disc_structure(radius / em.cell))
        assert grid.shape == em.shape and np.array_equal(grid, ref)
    env.close()


def test_compiled_splat_builds_the_numpy_maps(val_scene_episodes):
    """`Egomap.integrate` (the compiled loops) against its NumPy reference: the same
    obstacle and explored maps, origins and new-obstacle cells, step after step of a real
    episode (stride 1 and 2, with growth) and on random depth with NaN, 0, far values and
    poses given as NumPy floats (those take the NumPy path, whose sums are float64)."""
    from hybridnav.planners.classical import egomap_kernel as kernel

    scene, episodes = val_scene_episodes
    env = _env(scene, episodes[:1])
    rng = np.random.default_rng(4)
    for stride in (1, 2):
        cfg = EgomapConfig(pixel_stride=stride, initial_size=2.0)  # grows as it goes
        a, b = Egomap(env.camera, cfg), Egomap(env.camera, cfg)
        obs, _ = env.reset(seed=stride)
        frames = [obs["depth_metres"]]
        for t in range(60):
            obs, _, term, trunc, _ = env.step(int(rng.choice([F, F, L, R])))
            frames.append(obs["depth_metres"])
            for em in (a, b):
                em.move(obs["odometry"])
            if t % 7 == 0:
                noise = rng.random(frames[-1].shape, dtype=np.float32) * np.float32(8.0)
                noise[rng.random(noise.shape) < 0.1] = np.nan
                noise[rng.random(noise.shape) < 0.1] = 0.0
                frames[-1] = noise
            d = frames[-1][..., 0][::stride, ::stride]
            want = b._project_numpy(d)  # the points themselves, bit for bit
            n = kernel.project_points(
                d, a._rx, a._ry, np.float32(min(cfg.max_depth, cfg.max_range)),
                np.float32(env.camera.sensor_height), np.float32(a.pose.position[0]),
                np.float32(a.pose.position[2]), np.float32(math.cos(a.pose.yaw)),
                np.float32(math.sin(a.pose.yaw)), *a._buffers(d.size))  # fmt: skip
            for got, ref in zip(a._buffers(d.size)[:, :n], want, strict=True):
                assert got.dtype == ref.dtype and got.tobytes() == ref.tobytes()
            new_a = a.integrate(frames[-1])
            new_b = b._integrate_numpy(d)
            np.testing.assert_array_equal(new_a, new_b)
            assert np.array_equal(a.obstacles, b.obstacles)
            assert np.array_equal(a.explored, b.explored)
            assert np.array_equal(a.origin, b.origin) and a.version == b.version
            if term or trunc:
                break
        assert a.version > 0 and a.obstacles.sum() > 50
    # a pose of NumPy floats (strong float64) keeps the NumPy path's float64 sums
    em = Egomap(env.camera)
    em.pose = Pose2D((np.float64(0.1234567), 0.0, np.float64(-0.31)), 0.2)
    ref = Egomap(env.camera)
    ref.pose = em.pose
    np.testing.assert_array_equal(em.integrate(frames[0]),
                                  ref._integrate_numpy(frames[0][..., 0]))  # fmt: skip
    env.close()
