"""The robot seam: plain arrays in, the evaluated agent's actions out; frames and cameras."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from apartment_task import write_apartment_task
from hybridnav.planners.classical import ClassicalPlanner
from hybridnav.planners.hybrid import NEURAL, load_hybrid
from hybridnav.planners.neural import ActorCritic, save_weights
from hybridnav.planners.neural.policy import PolicyConfig
from hybridnav.robot import (
    STOP,
    RobotAgent,
    fit_to_camera,
    odometry_between,
    pointgoal_from_pose,
)
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import read_dataset
from hybridnav.sim.render import CameraSpec, Renderer

REPO = Path(__file__).resolve().parents[1]
TINY = PolicyConfig(rgb=True, input_size=(16, 16), base_width=4, blocks=(1, 1, 1, 1),
                    compressed_size=64, visual_size=32, hidden_size=32, embed_size=8,
                    head_hidden=32, memory_ring=8, odometry=True,
                    stop_within=0.2)  # fmt: skip
CAMERA = {"width": 160, "height": 120, "hfov_deg": 56.0}
SENSORS = ("rgb", "depth", "pointgoal_with_gps_compass", "depth_metres", "odometry")


@pytest.fixture(scope="module")
def task(tmp_path_factory):
    return write_apartment_task(tmp_path_factory.mktemp("robot"), n=3, seed=5)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """(π^n, π^h) tiny and untrained: their decisions are arbitrary but repeatable, so the
    switch hands over often and both planners' actions get executed."""
    root = tmp_path_factory.mktemp("robot_w")
    torch.manual_seed(3)
    neural = save_weights(ActorCritic(TINY, (120, 160)), root / "n.pt", camera=CAMERA,
                          env={"max_depth": 10.0})  # fmt: skip
    sw_cfg = PolicyConfig(**{**TINY.to_dict(), "memory_ring": 0, "odometry": False,
                             "proposals": True, "clock": True, "stop_within": 0.0})  # fmt: skip
    switch = save_weights(ActorCritic(sw_cfg, (120, 160), num_actions=2), root / "s.pt",
                          camera=CAMERA, env={"max_depth": 10.0})  # fmt: skip
    return neural, switch


def _env(task, **kw):
    dataset, scenes = task
    return PointNavEnv(EnvConfig(sensors=SENSORS, depth_noise="redwood+", **kw),
                       episodes=read_dataset(dataset), scenes_root=scenes)  # fmt: skip


def _ros(pose):
    """The agent's pose in a ROS-convention frame (x forward at yaw 0, y left): x = -z,
    y = -x of the world (y up, -z forward), theta = yaw."""
    return np.array([-pose.position[2], -pose.position[0], pose.yaw])


def test_robot_agent_takes_the_evaluated_hybrids_actions(task, weights):
    """Fed the env's images, goal and odometry as plain arrays, the robot agent decides
    exactly as the hybrid the evaluation builds, step for step, with both planners driving."""
    env = _env(task)
    neural, switch = weights
    robot = RobotAgent.load(neural, switch, seed=4)
    assert robot.kind == "hybrid" and robot.camera == CameraSpec(**CAMERA)
    sim = load_hybrid(env, neural, "learned", switch, seed=4)
    steps, used = 0, set()
    for ep in env.episodes[:2]:
        obs, _ = env.reset(options={"episode": ep})
        sim.reset(env.episode)
        robot.reset(ep.episode_id)
        for t in range(60):
            a = sim.act(obs)
            got = robot.act(rgb=obs["rgb"], depth=obs["depth_metres"],
                            goal=obs["pointgoal_with_gps_compass"],
                            odometry=obs["odometry"] if t else [9.0, 9.0, 9.0])  # fmt: skip
            a_c, a_n, d = sim.last_proposals
            assert (got.action, got.classical_action, got.neural_action) == (a, a_c, a_n)
            assert got.planner == ("neural" if d == NEURAL else "classical")
            assert 0.0 <= got.p_neural <= 1.0
            used.add(got.planner)
            steps += 1
            obs, _, term, trunc, _ = env.step(a)
            sim.observe(a)
            if term or trunc:
                break
    env.close()
    assert steps >= 60 and used == {"classical", "neural"}


def test_a_safety_override_reaches_both_planners(task, weights):
    """`executed(a)` replaces the returned action: the next decision is the one the
    evaluated hybrid makes after that action (its map and π^n's previous action follow it)."""
    env = _env(task)
    neural, switch = weights
    robot, sim = RobotAgent.load(neural, switch), load_hybrid(env, neural, "learned", switch)
    obs, _ = env.reset(options={"episode": env.episodes[0]})
    sim.reset(env.episode)
    robot.reset(env.episode.episode_id)
    for t in range(12):
        a = sim.act(obs)
        assert robot.act(rgb=obs["rgb"], depth=obs["depth_metres"],
                         goal=obs["pointgoal_with_gps_compass"],
                         odometry=obs["odometry"]).action == a  # fmt: skip
        done = 2 if t % 3 == 1 else a  # the robot turned left instead, every third step
        robot.executed(done)
        obs, *_ = env.step(done)
        sim.observe(done)
    env.close()
    with pytest.raises(RuntimeError, match="act"):
        robot.executed(1)  # each act's action is told once


def test_classical_robot_agent_is_the_classical_planner_on_the_robots_camera(task):
    camera = CameraSpec(width=160, height=120, hfov_deg=56.0)
    env = _env(task)
    robot, sim = RobotAgent.classical(camera), ClassicalPlanner.for_env(env)
    obs, _ = env.reset(options={"episode": env.episodes[1]})
    sim.reset(env.episode)
    robot.reset()
    for _ in range(500):
        a = sim.act(obs)
        step = robot.act(depth=obs["depth_metres"], goal=obs["pointgoal_with_gps_compass"],
                         odometry=obs["odometry"])  # fmt: skip
        assert (step.action, step.planner) == (a, "classical")
        obs, _, term, trunc, info = env.step(a)
        sim.observe(a)
        if term or trunc:
            break
    env.close()
    assert step.action == STOP and info["success"]
    with pytest.raises(RuntimeError, match="reset"):
        robot.act(depth=obs["depth_metres"], goal=obs["pointgoal_with_gps_compass"])


def test_pose_helpers_give_the_envs_goal_and_odometry_sensors(task):
    """A robot's (x, y, theta) poses in a ROS frame give the goal and odometry sensors the
    planners were trained on: checked against the env's own, under actuation noise."""
    env = _env(task, actuation_noise="locobot")
    obs, _ = env.reset(options={"episode": env.episodes[2]})
    g = env.goal
    goal_ros = (-g[2], -g[0])
    prev = _ros(env.agent.pose)
    rng = np.random.default_rng(0)
    moved = 0.0
    for _ in range(40):
        pose = _ros(env.agent.pose)
        np.testing.assert_allclose(pointgoal_from_pose(goal_ros, pose),
                                   obs["pointgoal_with_gps_compass"], atol=2e-5)  # fmt: skip
        obs, *_ = env.step(int(rng.choice([1, 2, 3])))
        pose = _ros(env.agent.pose)
        odo = odometry_between(prev, pose)
        np.testing.assert_allclose(odo, obs["odometry"], atol=2e-5)
        moved += float(np.abs(odo).sum())
        prev = pose
    env.close()
    assert moved > 1.0


def _rendered(camera: CameraSpec, eye, yaw):
    from hybridnav.scenes.procedural import generate_scene

    with Renderer(camera, threads=0) as r:
        r.set_scene(generate_scene("val", 1))
        f = r.render(eye, yaw, outputs=("rgb", "depth"))
        return f.rgb.copy(), f.depth.copy()


def test_fit_to_camera_makes_a_wide_camera_see_what_the_trained_one_sees(task):
    """A 90°, 4:3 image of 320x240 cropped and resized to the 56° LoCoBot camera matches a
    render with that camera from the same pose, depth pixel for pixel almost everywhere."""
    env = _env(task)
    env.reset(options={"episode": env.episodes[0]})
    pose = env.agent.pose
    env.close()
    target = CameraSpec.preset("locobot")
    eye = pose.xyz + np.array([0.0, target.sensor_height, 0.0])
    wide = CameraSpec(width=320, height=240, hfov_deg=90.0)
    rgb_w, depth_w = _rendered(wide, eye, pose.yaw)
    rgb_t, depth_t = _rendered(target, eye, pose.yaw)
    depth = fit_to_camera(depth_w, 90.0, target)
    rgb = fit_to_camera(rgb_w, 90.0, target)
    assert depth.shape == (120, 160) and depth.dtype == np.float32
    assert rgb.shape == (120, 160, 3) and rgb.dtype == np.uint8
    hit = depth_t > 0
    rel = np.abs(depth[hit] - depth_t[hit]) / depth_t[hit]
    assert np.median(rel) < 0.01 and np.mean(rel < 0.05) > 0.9
    assert set(np.unique(depth)) <= set(np.unique(depth_w))  # nearest: no invented depth
    err = np.abs(rgb.astype(int) - rgb_t.astype(int)).mean()
    shifted = np.abs(rgb[:, 8:].astype(int) - rgb_t[:, :-8].astype(int)).mean()
    assert err < 0.6 * shifted  # aligned with the target view, not merely similar
    with pytest.raises(ValueError, match="cannot be widened"):
        fit_to_camera(depth_t, 56.0, CameraSpec.preset("sim-eval"))
    with pytest.raises(ValueError, match="fit_to_camera takes"):
        fit_to_camera(rgb_w.astype(np.float32), 90.0, target)


def test_bad_robot_input_is_named(task, weights, tmp_path):
    neural, switch = weights
    robot = RobotAgent.load(neural, switch)
    robot.reset()
    good = {"rgb": np.zeros((120, 160, 3), np.uint8), "depth": np.full((120, 160), 2.0),
            "goal": (3.0, 0.2)}  # fmt: skip
    bad = [
        ({"depth": np.full((120, 160), np.nan)}, "NaN"),
        ({"depth": np.full((120, 160), -1.0)}, "negative"),
        ({"depth": np.ones((240, 320))}, r"fit_to_camera"),
        ({"rgb": np.zeros((120, 160, 3), np.float32)}, "uint8"),
        ({"rgb": None}, "reads RGB"),
        ({"goal": (1.0,)}, "goal must be 2"),
        ({"goal": (-1.0, 0.0)}, "rho"),
    ]
    for change, match in bad:
        with pytest.raises(ValueError, match=match):
            robot.act(**{**good, **change})
    with pytest.raises(ValueError, match="odometry must be 3"):
        robot.act(**good)  # the first step ignores odometry; the second reads it
        robot.act(**good, odometry=(0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match="action id"):
        robot.executed(7)
    with pytest.raises(FileNotFoundError, match="not found"):
        RobotAgent.load(tmp_path / "none.pt")
    em = PolicyConfig(**{**TINY.to_dict(), "egomap": True, "memory_ring": 0, "odometry": False,
                         "stop_within": 0.0})
    em_path = save_weights(ActorCritic(em, (120, 160), num_actions=2), tmp_path / "em.pt",
                           camera=CAMERA, env={"max_depth": 10.0})  # fmt: skip
    with pytest.raises(ValueError, match="Egomap"):
        RobotAgent.load(neural, em_path)
    other = save_weights(ActorCritic(PolicyConfig(**{**TINY.to_dict(), "stop_within": 0.0}),
                                     (256, 256), num_actions=2), tmp_path / "cam.pt",
                         camera={"width": 256, "height": 256, "hfov_deg": 79.0},
                         env={"max_depth": 10.0})  # fmt: skip
    with pytest.raises(ValueError, match="another camera"):
        RobotAgent.load(neural, other)


def test_shipped_hybrid_loads_for_a_robot_and_decides():
    robot = RobotAgent.load(REPO / "weights/neural_cpu.pt", REPO / "weights/hybrid_cpu.pt")
    assert (robot.camera.width, robot.camera.height, robot.camera.hfov_deg) == (256, 256, 79.0)
    robot.reset()
    rng = np.random.default_rng(0)
    for _ in range(3):
        step = robot.act(rgb=rng.integers(0, 255, (256, 256, 3), dtype=np.uint8),
                         depth=np.full((256, 256), 3.0, np.float32), goal=(4.0, 0.5),
                         odometry=(0.0, 0.0, 0.0))  # fmt: skip
        assert step.action in (0, 1, 2, 3) and step.planner in ("classical", "neural")
        assert step.name in ("STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT")


def test_shipped_defaults_load_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a robot's launch folder, not the checkout
    assert RobotAgent.load().kind == "hybrid"
    with pytest.raises(FileNotFoundError, match="not found"):
        RobotAgent.load("elsewhere/neural.pt")
