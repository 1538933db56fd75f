"""Agent kinematics, collisions, LoCoBot actuation noise and odometry on real NavGrids."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from hybridnav.geometry import Pose2D, wrap_angle
from hybridnav.scenes.navmesh import AgentSpec, NavGrid, build_navgrid
from hybridnav.scenes.primitives import MeshBuilder, box_room
from hybridnav.scenes.scene import SceneMeta, SemanticClass
from hybridnav.sim.actuation import ActuationNoise, actuation_noise
from hybridnav.sim.agent import (
    Action,
    Agent,
    AgentConfig,
    Odometry,
    commanded_motion,
    compose,
    pose_delta,
    try_step,
)

R = AgentSpec().radius  # 0.18
TEN = math.radians(10.0)

# LoCoBot, proportional controller, as published with habitat-sim
# (src_python/habitat_sim/agent/controls/pyrobot_noisy_controls.py): means and variances.
FWD_MEAN = {"along": 0.017, "across": 0.042, "yaw": 0.031}
FWD_VAR = {"along": 0.007, "across": 0.023, "yaw": 0.026}
TURN_YAW_MEAN, TURN_YAW_VAR = 0.043, 0.017


def grid_of(b: MeshBuilder, name: str = "t", **kw) -> NavGrid:
    return build_navgrid(b.build(SceneMeta(name)), **kw)


@pytest.fixture(scope="module")
def room() -> NavGrid:
    return grid_of(box_room((4.0, 3.0)), "room")


@pytest.fixture(scope="module")
def big_room() -> NavGrid:
    return grid_of(box_room((4.0, 4.0)), "big_room")


def pose(x: float, z: float, yaw_deg: float = 0.0) -> Pose2D:
    return Pose2D((x, 0.0, z), math.radians(yaw_deg))


def boundary_below(g: NavGrid, x: float, z: float) -> float:
    """z of the navigable area's edge on the -z side of (x, z): the low edge of the last
    navigable cell of the run of navigable cells containing (x, z)."""
    r, c = g.world_to_cell((x, 0.0, z))
    while r - 1 >= 0 and g.navigable[r - 1, c]:
        r -= 1
    return g.origin[1] + r * g.cell


# -- exact motion -------------------------------------------------------------------------------


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, -100.0, 175.0])
def test_forward_and_turns_are_exact(room: NavGrid, yaw_deg: float):
    agent = Agent(room, pose=pose(2.0, 1.5, yaw_deg))
    start = agent.pose
    res = agent.step(Action.MOVE_FORWARD)
    assert not res.collided and res.moved_distance == pytest.approx(0.25, abs=1e-12)
    np.testing.assert_allclose(res.pose.xyz - start.xyz, 0.25 * start.forward(), atol=1e-12)
    assert res.pose.yaw == start.yaw
    for action, sign in ((Action.TURN_LEFT, 1.0), (Action.TURN_RIGHT, -1.0)):
        before = agent.pose
        res = agent.step(action)
        assert res.pose.position == before.position
        assert not res.collided and res.moved_distance == 0.0
        assert wrap_angle(res.pose.yaw - before.yaw) == pytest.approx(sign * TEN, abs=1e-12)
    before = agent.pose
    res = agent.step(Action.STOP)
    assert res.pose == before and res.moved_distance == 0.0 and not res.collided
    # 36 left turns come back to the start heading; yaw is kept in (-pi, pi]
    for _ in range(36):
        yaw = agent.step(2).pose.yaw
        assert -math.pi < yaw <= math.pi
    assert wrap_angle(agent.pose.yaw - before.yaw) == pytest.approx(0.0, abs=1e-9)


def test_configurable_amounts(room: NavGrid):
    cfg = AgentConfig(forward_step=0.1, turn_angle=30.0)
    agent = Agent(room, cfg, pose=pose(2.0, 1.5, 90.0))
    res = agent.step(1)
    np.testing.assert_allclose(res.pose.xyz, [1.9, 0.0, 1.5], atol=1e-12)  # yaw 90: facing -x
    assert agent.step(3).pose.yaw == pytest.approx(math.radians(60.0), abs=1e-12)
    assert commanded_motion(Action.TURN_LEFT, cfg).yaw == pytest.approx(math.radians(30.0))


# -- walls ------------------------------------------------------------------------------------


def wall_room(wall_z: float) -> MeshBuilder:
    """box_room 4 x 3 with an extra full-width wall whose +z face is at z = wall_z."""
    b = box_room((4.0, 3.0))
    b.add_box((0.0, 0.0, wall_z - 0.1), (4.0, 2.5, wall_z), SemanticClass.WALL)
    return b


@pytest.mark.parametrize(
    ("wall_z", "cell"), [(0.6, 0.05), (0.613, 0.05), (0.637, 0.05), (0.6, 0.02), (0.627, 0.02)]
)
def test_forward_into_wall_stops_at_the_boundary(wall_z: float, cell: float):
    g = grid_of(wall_room(wall_z), cell=cell)
    x0 = 2.03
    agent = Agent(g, pose=pose(x0, 2.0, 0.0))  # facing -z, towards the wall
    results = [agent.step(Action.MOVE_FORWARD) for _ in range(10)]
    hit = next(i for i, r in enumerate(results) if r.collided)
    assert all(not r.collided for r in results[:hit])
    assert results[hit].moved_distance < 0.25
    z = agent.pose.position[2]
    # exactly at the grid's navigable edge (1 µm inside it) ...
    assert z == pytest.approx(boundary_below(g, x0, 2.0), abs=1e-5)
    assert g.is_navigable(agent.pose.position)
    # ... which is where the agent's edge meets the wall, to the grid's resolution
    assert abs(z - (wall_z + R)) <= cell / 2 + 1e-6
    # never sideways; further steps stay put and keep reporting the collision
    assert all(r.pose.position[0] == x0 for r in results)
    for r in results[hit + 1 :]:
        assert r.collided and r.moved_distance == pytest.approx(0.0, abs=1e-6)


def test_oblique_wall_no_sliding_stays_on_heading(room: NavGrid):
    start = pose(2.0, 0.3, 45.0)  # facing (-x, -z) diagonally into the z = 0 wall
    agent = Agent(room, pose=start)
    res = agent.step(Action.MOVE_FORWARD)
    d = res.pose.xyz - start.xyz
    f = start.forward()
    assert res.collided and 0.0 < res.moved_distance < 0.25
    assert abs(d[0] * f[2] - d[2] * f[0]) < 1e-12  # on the heading line: nothing sideways
    assert d @ f == pytest.approx(res.moved_distance, abs=1e-12)
    assert res.pose.position[2] == pytest.approx(boundary_below(room, 2.0, 0.3), abs=1e-5)


def test_oblique_wall_sliding_moves_along_it(room: NavGrid):
    start = pose(2.0, 0.3, 45.0)
    edge = boundary_below(room, 2.0, 0.3)
    stop = Agent(room, pose=start).step(1)
    agent = Agent(room, AgentConfig(sliding=True), pose=start)
    res = agent.step(Action.MOVE_FORWARD)
    assert res.collided
    assert res.pose.position[2] == pytest.approx(edge, abs=1e-5)  # against the wall
    # the along-wall (x) component of the commanded step is kept in full
    assert start.position[0] - res.pose.position[0] == pytest.approx(
        0.25 * math.sin(0.25 * math.pi), abs=1e-5
    )
    assert res.moved_distance > stop.moved_distance + 0.05
    res2 = agent.step(1)  # pressed against the wall: keeps sliding along it
    assert res2.collided and res2.pose.position[2] == pytest.approx(edge, abs=1e-5)
    assert res2.pose.position[0] < res.pose.position[0] - 0.17
    # head-on, nothing is left to slide with
    head_on = Agent(room, AgentConfig(sliding=True), pose=pose(2.0, 0.3, 0.0)).step(1)
    assert head_on.collided and head_on.pose.position[0] == 2.0


def test_no_tunnelling_through_a_thin_wall():
    # A 5 cm wall and a small agent: the non-navigable band (15 cm) is thinner than a step,
    # so only a check of the whole segment stops the agent.
    b = box_room((4.0, 3.0))
    b.add_box((0.0, 0.0, 1.50), (4.0, 2.5, 1.55), SemanticClass.WALL)
    g = grid_of(b, agent=AgentSpec(radius=0.05))
    assert g.n_islands == 2
    start = pose(2.0, 1.62, 0.0)
    assert g.is_navigable(start.position) and g.is_navigable((2.0, 0.0, 1.37))
    assert g.island_of(start.position) != g.island_of((2.0, 0.0, 1.37))
    res = Agent(g, pose=start).step(1)
    assert res.collided and res.pose.position[2] > 1.55
    # any heading, any start near the wall, long steps, sliding or not: never across
    rng = np.random.default_rng(3)
    for sliding in (False, True):
        cfg = AgentConfig(forward_step=0.4, sliding=sliding)
        for _ in range(300):
            p = g.sample_navigable(rng)
            if abs(p[2] - 1.525) > 0.5:
                continue
            agent = Agent(g, cfg, pose=Pose2D(tuple(p), rng.uniform(-math.pi, math.pi)))
            island = g.island_of(p)
            for _ in range(5):
                agent.step(1)
                assert g.island_of(agent.pose.position) == island


def test_random_walk_stays_navigable():
    b = box_room((4.0, 3.0))
    b.add_box((1.2, 0.0, 1.0), (2.0, 0.75, 1.6), SemanticClass.TABLE)
    b.add_cylinder((3.0, 2.2), 0.0, 1.0, 0.05, SemanticClass.PLANT)
    g = grid_of(b)
    rng = np.random.default_rng(7)
    for sliding in (False, True):
        agent = Agent(g, AgentConfig(sliding=sliding), ActuationNoise(), pose=pose(0.6, 0.6))
        collisions = 0
        for _ in range(1500):
            res = agent.step(int(rng.choice([1, 1, 2, 3])), rng)
            collisions += res.collided
            assert g.is_navigable(res.pose.position)
        assert collisions > 20  # the walk really met obstacles


# -- actuation noise ----------------------------------------------------------------------------


def truncated(mean: float, var: float, lower: float | None = None):
    sd = math.sqrt(var)
    a = -3.0 if lower is None else max(-3.0, (lower - mean) / sd)
    return stats.truncnorm(a, 3.0, loc=mean, scale=sd)


def test_forward_noise_statistics(big_room: NavGrid):
    start = pose(2.0, 2.0, 20.0)
    agent = Agent(big_room, noise=ActuationNoise("proportional"), pose=start)
    rng = np.random.default_rng(11)
    n = 4000
    samples = {"along": [], "across": [], "yaw": []}
    for _ in range(n):
        agent.reset(start)
        res = agent.step(Action.MOVE_FORWARD, rng)
        assert not res.collided
        d = pose_delta(start, res.pose)
        samples["along"].append(-d.dz - 0.25)
        samples["across"].append(d.dx)
        samples["yaw"].append(d.dyaw)
    for key, values in samples.items():
        v = np.asarray(values)
        sd = math.sqrt(FWD_VAR[key])
        ref = truncated(FWD_MEAN[key], FWD_VAR[key])
        assert abs(v.mean() - FWD_MEAN[key]) < 4 * ref.std() / math.sqrt(n), key
        assert v.std() == pytest.approx(ref.std(), rel=0.05), key
        z = (v - FWD_MEAN[key]) / sd
        assert np.all(np.abs(z) <= 3.0 + 1e-9), key  # truncated at 3 sigma ...
        assert np.abs(z).max() > 2.7, key  # ... and the tails do reach it
        # the shape is the truncated Gaussian, not e.g. a clipped one
        assert stats.kstest(v, ref.cdf).pvalue > 1e-3, key


def test_turn_noise_statistics(big_room: NavGrid):
    start = pose(2.0, 2.0, -30.0)
    agent = Agent(big_room, noise=ActuationNoise(), pose=start)
    rng = np.random.default_rng(5)
    n = 3000
    lower = -0.95 * TEN  # a turn is never undone by the noise
    ref = truncated(TURN_YAW_MEAN, TURN_YAW_VAR, lower)
    for action, sign in ((Action.TURN_LEFT, 1.0), (Action.TURN_RIGHT, -1.0)):
        noise, moved = [], []
        for _ in range(n):
            agent.reset(start)
            res = agent.step(action, rng)
            noise.append(sign * wrap_angle(res.pose.yaw - start.yaw) - TEN)
            moved.append(res.moved_distance)
        v = np.asarray(noise)
        assert abs(v.mean() - ref.mean()) < 4 * ref.std() / math.sqrt(n)
        assert v.std() == pytest.approx(ref.std(), rel=0.05)
        assert v.min() >= lower - 1e-9 and v.max() <= TURN_YAW_MEAN + 3 * math.sqrt(TURN_YAW_VAR)
        assert np.mean(v > 0) > 0.5  # both turn directions overshoot on average
        assert np.mean(moved) > 0.02  # a noisy turn also shifts the base a little


def test_multiplier_zero_is_noiseless_and_seeds_repeat(room: NavGrid):
    actions = np.random.default_rng(0).choice([1, 1, 2, 3, 0], size=200)
    start = pose(1.0, 1.0, 10.0)

    def run(noise: ActuationNoise | None, seed: int) -> list[Pose2D]:
        agent = Agent(room, noise=noise, pose=start)
        rng = np.random.default_rng(seed)
        return [agent.step(int(a), rng).pose for a in actions]

    clean = run(None, 0)
    assert run(ActuationNoise(multiplier=0.0), 1) == clean
    noisy = run(ActuationNoise(), 42)
    assert run(ActuationNoise(), 42) == noisy
    assert run(ActuationNoise(), 43) != noisy
    assert noisy != clean


def test_multiplier_scales_the_deviation(big_room: NavGrid):
    start = pose(2.0, 2.0, 0.0)
    deltas = {}
    for mult in (1.0, 0.5, 2.0):
        agent = Agent(big_room, noise=ActuationNoise(multiplier=mult), pose=start)
        res = agent.step(Action.MOVE_FORWARD, np.random.default_rng(9))  # the same draws
        assert not res.collided
        deltas[mult] = pose_delta(start, res.pose)
    for mult in (0.5, 2.0):
        assert deltas[mult].dx == pytest.approx(mult * deltas[1.0].dx, abs=1e-9)
        assert deltas[mult].dz + 0.25 == pytest.approx(mult * (deltas[1.0].dz + 0.25), abs=1e-9)
        assert deltas[mult].dyaw == pytest.approx(mult * deltas[1.0].dyaw, abs=1e-9)


def test_actuation_noise_names():
    assert actuation_noise("none") is None
    assert actuation_noise("LoCoBot").controller == "proportional"
    assert actuation_noise("locobot-ilqr", 0.5) == ActuationNoise("ilqr", 0.5)


# -- odometry -----------------------------------------------------------------------------------


def test_true_odometry_composes_back_to_the_pose(room: NavGrid):
    rng = np.random.default_rng(21)
    start = pose(1.0, 1.0, 40.0)
    agent = Agent(room, noise=ActuationNoise(), pose=start)
    odo = Odometry("true")
    odo.reset(start)
    for _ in range(300):
        prev = agent.pose
        action = int(rng.choice([1, 1, 2, 3]))
        res = agent.step(action, rng)
        delta = odo.update(action, prev, res.pose)
        assert compose(prev, delta).xyz == pytest.approx(res.pose.xyz, abs=1e-12)
    assert odo.estimate.xyz == pytest.approx(agent.pose.xyz, abs=1e-9)
    assert wrap_angle(odo.estimate.yaw - agent.pose.yaw) == pytest.approx(0.0, abs=1e-9)


def test_dead_reckoning_diverges_only_under_noise(big_room: NavGrid):
    # turns and short runs around the room's centre: no collisions, so only noise matters
    actions = [2] * 9 + [1] * 3 + [3] * 18 + [1] * 3 + [2] * 9 + [1] * 2
    for noise, diverges in ((None, False), (ActuationNoise(), True)):
        rng = np.random.default_rng(2)
        start = pose(2.0, 2.0, 0.0)
        agent = Agent(big_room, noise=noise, pose=start)
        odo = Odometry("dead_reckoning")
        odo.reset(start)
        for a in actions:
            prev = agent.pose
            res = agent.step(a, rng)
            odo.update(a, prev, res.pose)
        err = float(np.linalg.norm(odo.estimate.xyz - agent.pose.xyz))
        yaw_err = abs(wrap_angle(odo.estimate.yaw - agent.pose.yaw))
        if diverges:
            assert err > 0.1 or yaw_err > 0.1
        else:
            assert err < 1e-9 and yaw_err < 1e-9


# -- bad input ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"forward_step": 0.0}, "forward_step"),
        ({"forward_step": -0.25}, "forward_step"),
        ({"forward_step": float("nan")}, "forward_step"),
        ({"forward_step": "0.25"}, "forward_step"),
        ({"turn_angle": 0.0}, "turn_angle"),
        ({"turn_angle": 270.0}, "turn_angle"),
        ({"turn_angle": float("inf")}, "turn_angle"),
        ({"sliding": "yes"}, "sliding"),
    ],
)
def test_bad_config_names_the_field(kwargs: dict, field: str):
    with pytest.raises(ValueError, match=field):
        AgentConfig(**kwargs)


def test_bad_input_is_a_clear_error(room: NavGrid):
    with pytest.raises(ValueError, match="multiplier"):
        ActuationNoise(multiplier=-1.0)
    with pytest.raises(ValueError, match="controller"):
        ActuationNoise(controller="pid")
    with pytest.raises(ValueError, match="unknown actuation noise"):
        actuation_noise("gaussian")
    with pytest.raises(ValueError, match="odometry mode"):
        Odometry("gps")
    with pytest.raises(ValueError, match="navigable area"):
        Agent(room, pose=pose(0.05, 1.5))  # inside the wall margin
    with pytest.raises(ValueError, match="reset"):
        _ = Agent(room).pose
    agent = Agent(room, noise=ActuationNoise(), pose=pose(2.0, 1.5))
    with pytest.raises(ValueError, match="unknown action"):
        agent.step(7)
    with pytest.raises(ValueError, match="rng"):
        agent.step(Action.MOVE_FORWARD)
    with pytest.raises(ValueError, match="not navigable"):
        try_step(room, (0.05, 0.0, 1.5), (1.0, 0.0, 1.5))
