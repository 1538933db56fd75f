"""The oracle: the simulator, geodesics and metrics agree (Success, SPL) on real scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridnav.geometry import Pose2D, yaw_to_quat
from hybridnav.planners.base import Planner, run_episode
from hybridnav.planners.oracle import OracleController, OraclePlanner
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.procedural import generate_scene
from hybridnav.scenes.scene import SceneMeta, SemanticClass
from hybridnav.sim.agent import Action, AgentConfig
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import Episode, sample_episodes

NO_IMAGES = ("pointgoal_with_gps_compass",)


@pytest.fixture(scope="module")
def val_scenes():
    """Two val apartments with 10 sampled episodes each (Habitat's sampling rules)."""
    out = []
    for i in range(2):
        scene = generate_scene("val", i)
        grid = build_navgrid(scene)
        out.append((scene, sample_episodes(scene, grid, 10, np.random.default_rng(100 + i))))
    return out


def test_oracle_reaches_success_and_spl_on_val_scenes(val_scenes):
    infos = []
    for scene, eps in val_scenes:
        env = PointNavEnv(EnvConfig(sensors=NO_IMAGES), episodes=eps, scenes=[scene])
        oracle = OraclePlanner(env)
        assert isinstance(oracle, Planner)
        env.reset(seed=0)
        infos += [run_episode(env, oracle, episode=ep) for ep in eps]
    success = np.mean([i["success"] for i in infos])
    spl = np.mean([i["spl"] for i in infos])
    assert success >= 0.95, [i for i in infos if not i["success"]]
    assert spl >= 0.90
    for i in infos:
        # SPL is consistent with the walked path and the start's geodesic distance.
        expect = i["geodesic_distance"] / max(i["path_length"], i["geodesic_distance"])
        assert i["spl"] == pytest.approx(expect if i["success"] else 0.0)
        assert i["steps"] < 500 and i["distance_to_goal"] <= 0.2 or not i["success"]
    assert np.mean([i["collisions"] for i in infos]) <= 0.5


def test_oracle_in_the_full_rendering_env_matches_the_blind_run(val_scenes):
    scene, eps = val_scenes[0]
    cfg = EnvConfig(depth_noise="redwood+")  # rgb, depth, pointgoal: sensors do not steer it
    blind = PointNavEnv(EnvConfig(sensors=NO_IMAGES), episodes=eps, scenes=[scene])
    full = PointNavEnv(cfg, episodes=eps, scenes=[scene])
    for ep in eps[:2]:
        a = run_episode(blind, OraclePlanner(blind), episode=ep, seed=0)
        b = run_episode(full, OraclePlanner(full), episode=ep, seed=0)
        assert b["success"]
        assert b == a
    full.close()


def test_oracle_copes_with_actuation_noise(val_scenes):
    scene, eps = val_scenes[1]
    env = PointNavEnv(
        EnvConfig(sensors=NO_IMAGES, actuation_noise="locobot"), episodes=eps, scenes=[scene]
    )
    oracle = OraclePlanner(env)
    env.reset(seed=1)
    infos = [run_episode(env, oracle, episode=ep) for ep in eps[:4]]
    assert np.mean([i["success"] for i in infos]) >= 0.75


# -- the decision rule on a known room --------------------------------------------------------


@pytest.fixture(scope="module")
def room_grid():
    return build_navgrid(box_room((6.0, 3.0)).build(SceneMeta("room")))


@pytest.mark.parametrize(
    ("yaw_deg", "expected"),
    [
        (-90.0, Action.MOVE_FORWARD),  # facing +x, the goal straight ahead
        (-60.0, Action.TURN_RIGHT),  # goal 30° to the right
        (-130.0, Action.TURN_LEFT),  # goal 40° to the left
        (90.0, Action.TURN_LEFT),  # goal behind: either turn; ties go left
    ],
)
def test_controller_turns_towards_the_goal(room_grid, yaw_deg, expected):
    oracle = OracleController()
    pose = Pose2D((1.0, room_grid.floor_y, 1.5), math.radians(yaw_deg))
    assert oracle.next_action(room_grid, pose, (5.0, 0.0, 1.5)) is expected


def test_controller_stops_inside_the_radius_and_not_before(room_grid):
    oracle = OracleController(success_radius=0.2, stop_margin=0.02)
    goal = (3.0, 0.0, 1.5)
    near = Pose2D((3.15, 0.0, 1.5), 0.0)
    assert oracle.next_action(room_grid, near, goal) is Action.STOP
    edge = Pose2D((3.19, 0.0, 1.5), -math.pi / 2)  # 0.19 m: inside, but can get closer
    assert oracle.next_action(room_grid, edge, goal) is not Action.STOP
    far = Pose2D((3.5, 0.0, 1.5), math.pi / 2)  # facing the goal (-x) from 0.5 m
    assert oracle.next_action(room_grid, far, goal) is Action.MOVE_FORWARD


def test_controller_turns_away_from_a_wall_instead_of_bumping(room_grid):
    # Facing the +x wall from 0.1 m off it, the goal behind a slight angle: never FORWARD.
    oracle = OracleController()
    pose = Pose2D((5.75, 0.0, 1.5), -math.pi / 2)
    assert oracle.next_action(room_grid, pose, (1.0, 0.0, 1.0)) in (
        Action.TURN_LEFT,
        Action.TURN_RIGHT,
    )


def test_oracle_walks_around_a_wall():
    """A wall with a gap at one end: the oracle finds the gap and the path is near-geodesic."""
    b = box_room((4.0, 4.0))
    b.add_box((0.0, 0.0, 1.9), (3.0, 2.5, 2.1), SemanticClass.WALL)  # gap at x in [3, 4]
    scene = b.build(SceneMeta("wall_gap"))
    grid = build_navgrid(scene)
    start, goal = (1.0, 0.0, 1.0), (1.0, 0.0, 3.0)
    geo = grid.geodesic_distance(start, goal)
    assert geo > 4.0  # the straight line is blocked
    ep = Episode("gap", "wall_gap.glb", start, tuple(yaw_to_quat(0.0)), goal, geo, 2.0)
    env = PointNavEnv(EnvConfig(sensors=NO_IMAGES), episodes=[ep], scenes=[scene])
    info = run_episode(env, OraclePlanner(env), seed=0)
    assert info["success"] and info["spl"] >= 0.9 and info["collisions"] == 0


def test_bad_controller_settings():
    with pytest.raises(ValueError, match="stop_margin"):
        OracleController(success_radius=0.2, stop_margin=0.3)
    with pytest.raises(ValueError, match="AgentConfig"):
        OracleController(agent={"forward_step": 0.25})
    with pytest.raises(ValueError, match="clearance"):
        OracleController(clearance=-0.1)
    with pytest.raises(ValueError, match="success_radius"):
        OracleController(AgentConfig(), success_radius=0.0)


def test_clearance_keeps_the_oracle_off_the_walls(room_grid):
    scene = box_room((6.0, 3.0)).build(SceneMeta("room"))
    start, goal = (0.5, 0.0, 0.25), (5.0, 0.0, 0.25)  # along the z = 0 wall, 7 cm off its edge
    ep = Episode("wall", "room.glb", start, tuple(yaw_to_quat(-math.pi / 2)), goal, 4.5, 4.5)
    env = PointNavEnv(EnvConfig(sensors=("pose",)), episodes=[ep], scenes=[scene])
    runs = {}
    for clearance in (0.0, 0.3):
        planner = OraclePlanner(env, clearance=clearance)
        obs, _ = env.reset(seed=0)
        planner.reset(env.episode)
        zs, done = [], False
        while not done:
            a = planner.act(obs)
            obs, _, terminated, truncated, info = env.step(a)
            zs.append(float(obs["pose"][1]))
            done = terminated or truncated
        runs[clearance] = (max(zs), info)
    assert runs[0.0][0] == pytest.approx(0.25, abs=1e-4)  # the straight line, hugging the wall
    assert runs[0.3][0] > 0.4  # keeps its distance
    assert runs[0.0][1]["success"] and runs[0.3][1]["success"]
