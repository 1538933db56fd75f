"""PointNavEnv: Gymnasium API, reward and metrics, sensors, noise, seeding, bad input."""

from __future__ import annotations

import math
import pickle
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from hybridnav.geometry import quat_to_yaw, wrap_angle, yaw_to_quat
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.procedural import generate_scene
from hybridnav.scenes.scene import Material, SceneMeta, SemanticClass
from hybridnav.sim.agent import Action
from hybridnav.sim.env import SENSORS, EnvConfig, PointNavEnv
from hybridnav.sim.episodes import Episode, sample_episodes
from hybridnav.sim.render import CameraSpec, Renderer

FWD, LEFT, RIGHT, STOP = Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT, Action.STOP
EAST = -math.pi / 2  # yaw whose forward is +x
NO_IMAGES = ("pointgoal_with_gps_compass",)


@pytest.fixture(scope="module")
def room():
    """6 x 3 m empty room: navigable x in [0.18, 5.82], z in [0.18, 2.82]."""
    scene = box_room((6.0, 3.0)).build(SceneMeta("room6x3"))
    return scene, build_navgrid(scene)


@pytest.fixture(scope="module")
def divided():
    """4 x 3 m room cut in two by a full-height wall at z in [1.4, 1.6]."""
    b = box_room((4.0, 3.0))
    b.add_box((0.0, 0.0, 1.4), (4.0, 2.5, 1.6), SemanticClass.WALL)
    scene = b.build(SceneMeta("divided"))
    return scene, build_navgrid(scene)


@pytest.fixture(scope="module")
def apartment():
    scene = generate_scene("val", 0)
    grid = build_navgrid(scene)
    return scene, grid, sample_episodes(scene, grid, 4, np.random.default_rng(0))


def episode(scene, grid, start, goal, yaw=EAST, eid="e0") -> Episode:
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    return Episode(
        episode_id=eid,
        scene_id=f"{scene.meta.name}.glb",
        start_position=tuple(start),
        start_rotation=tuple(yaw_to_quat(yaw)),
        goal_position=tuple(goal),
        geodesic_distance=grid.geodesic_distance(start, goal),
        euclidean_distance=float(np.linalg.norm(goal - start)),
    )


def room_env(room, start, goal, yaw=EAST, **cfg):
    scene, grid = room
    ep = episode(scene, grid, start, goal, yaw)
    cfg.setdefault("sensors", NO_IMAGES)
    env = PointNavEnv(EnvConfig(**cfg), episodes=[ep], scenes=[scene])
    obs, info = env.reset(seed=0)
    return env, obs, info


# -- Gymnasium API ------------------------------------------------------------------------------


@pytest.mark.parametrize("sensors", [EnvConfig().sensors, SENSORS])
def test_passes_gymnasium_env_checker(apartment, sensors):
    scene, _, eps = apartment
    env = PointNavEnv(
        EnvConfig(sensors=sensors, depth_noise="redwood+", actuation_noise="locobot"),
        episodes=eps,
        scenes=[scene],
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert set(obs) == set(sensors)
    assert obs in env.observation_space
    env.close()


def test_default_observations_are_habitats(apartment):
    scene, _, eps = apartment
    env = PointNavEnv(EnvConfig(camera="sim-eval"), episodes=eps, scenes=[scene])
    obs, info = env.reset(seed=0)
    assert list(obs) == ["rgb", "depth", "pointgoal_with_gps_compass"]
    assert obs["rgb"].shape == (256, 256, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (256, 256, 1) and obs["depth"].dtype == np.float32
    assert obs["pointgoal_with_gps_compass"].dtype == np.float32
    assert info["episode_id"] == eps[0].episode_id and info["scene_id"] == eps[0].scene_id
    assert info["distance_to_goal"] == pytest.approx(eps[0].geodesic_distance, rel=0.02)
    env.close()


# -- reward and metrics ----------------------------------------------------------------------------


def test_forward_step_reward_is_minus_geodesic_change_plus_slack(room):
    scene, grid = room
    start, goal = (1.0, 0.0, 1.5), (5.0, 0.0, 1.5)
    env, _, info0 = room_env(room, start, goal)
    d0 = grid.geodesic_distance(start, goal)
    assert info0["distance_to_goal"] == pytest.approx(d0)
    _, reward, terminated, truncated, info = env.step(FWD)
    p1 = env.agent.pose.xyz
    assert p1[0] == pytest.approx(1.25) and p1[2] == pytest.approx(1.5)
    d1 = grid.geodesic_distance(p1, goal)
    assert reward == pytest.approx(-(d1 - d0) - 0.01, abs=1e-9)
    assert reward == pytest.approx(0.24, abs=0.005)  # 0.25 m of progress, open floor
    assert not terminated and not truncated
    assert info["path_length"] == pytest.approx(0.25) and info["collisions"] == 0
    assert info["steps"] == 1 and not info["success"] and info["spl"] == 0.0


def test_successful_stop_pays_success_reward_and_spl(room):
    start, goal = (1.0, 0.0, 1.5), (2.0, 0.0, 1.5)
    env, _, _ = room_env(room, start, goal)
    for _ in range(4):
        env.step(FWD)
    d = env.distance_to_goal
    assert d < 0.2
    _, reward, terminated, truncated, info = env.step(STOP)
    assert reward == pytest.approx(2.5 - 0.01, abs=1e-12)  # STOP does not move: no progress
    assert terminated and not truncated
    assert info["success"] and info["path_length"] == pytest.approx(1.0)
    # l >= the straight 1 m and p = 1 m walked: SPL = l / max(p, l) = 1.
    assert info["spl"] == pytest.approx(1.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(FWD)


def test_spl_is_shortest_over_walked_when_detouring(room):
    _, grid = room
    start, goal = (1.0, 0.0, 1.5), (2.0, 0.0, 1.5)
    env, _, _ = room_env(room, start, goal, yaw=0.0)  # facing -z
    env.step(FWD)  # 0.25 m sideways
    for _ in range(9):
        env.step(RIGHT)  # now facing +x
    for _ in range(4):
        env.step(FWD)
    for _ in range(9):
        env.step(RIGHT)  # facing +z
    env.step(FWD)
    _, _, _, _, info = env.step(STOP)
    assert info["success"]
    l0 = grid.geodesic_distance(start, goal)
    assert info["path_length"] == pytest.approx(1.5)
    assert info["spl"] == pytest.approx(l0 / 1.5)


def test_stop_far_from_goal_fails(room):
    env, _, _ = room_env(room, (1.0, 0.0, 1.5), (5.0, 0.0, 1.5))
    _, reward, terminated, truncated, info = env.step(STOP)
    assert terminated and not truncated
    assert not info["success"] and info["spl"] == 0.0
    assert reward == pytest.approx(-0.01, abs=1e-12)
    assert info["distance_to_goal"] == pytest.approx(4.0, rel=0.01)


def test_truncated_after_max_steps(room):
    env, _, _ = room_env(room, (1.0, 0.0, 1.5), (5.0, 0.0, 1.5), max_steps=3)
    flags = []
    for _ in range(3):
        _, reward, terminated, truncated, info = env.step(LEFT)
        assert reward == pytest.approx(-0.01, abs=1e-12)  # turning makes no progress
        flags.append((terminated, truncated))
    assert flags == [(False, False), (False, False), (False, True)]
    assert info["steps"] == 3 and not info["success"]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(LEFT)


def test_configured_reward_constants_and_success_radius(room):
    env, _, _ = room_env(
        room, (1.0, 0.0, 1.5), (1.5, 0.0, 1.5),
        success_reward=10.0, slack_reward=-0.5, success_radius=0.6,
    )  # fmt: skip
    _, reward, _, _, info = env.step(STOP)
    assert info["success"] and reward == pytest.approx(10.0 - 0.5)


def test_blocked_step_counts_a_collision_and_stops_at_the_wall(room):
    env, _, _ = room_env(room, (5.7, 0.0, 1.5), (1.0, 0.0, 1.5), sensors=("odometry",))
    obs, _, _, _, info = env.step(FWD)
    x = env.agent.pose.position[0]
    assert info["collided"] and info["collisions"] == 1
    _, grid = room
    assert x == pytest.approx(6.0 - 0.18, abs=grid.cell)  # a radius off the wall, on the grid
    assert grid.is_navigable((x, 0.0, 1.5)) and not grid.is_navigable((x + 0.01, 0.0, 1.5))
    assert info["path_length"] == pytest.approx(x - 5.7)
    assert obs["odometry"] == pytest.approx([0.0, -(x - 5.7), 0.0], abs=1e-5)
    _, _, _, _, info = env.step(FWD)
    assert info["collisions"] == 2 and info["path_length"] == pytest.approx(x - 5.7)


def test_dead_reckoning_odometry_reports_the_commanded_motion(room):
    env, _, _ = room_env(
        room, (5.7, 0.0, 1.5), (1.0, 0.0, 1.5), sensors=("odometry",), odometry="dead_reckoning"
    )
    obs, _, _, _, info = env.step(FWD)
    assert info["collided"]
    assert obs["odometry"] == pytest.approx([0.0, -0.25, 0.0])  # blind to the wall
    obs, *_ = env.step(LEFT)
    assert obs["odometry"] == pytest.approx([0.0, 0.0, math.radians(10)])


# -- sensors --------------------------------------------------------------------------------------


def test_pointgoal_matches_geometry(room):
    start, goal, yaw = (1.0, 0.0, 1.5), (4.0, 0.0, 2.5), 0.3
    env, obs, _ = room_env(
        room, start, goal, yaw=yaw, sensors=("pointgoal_with_gps_compass", "pose")
    )
    v = np.subtract(goal, start)[[0, 2]]
    forward = np.array([-math.sin(yaw), -math.cos(yaw)])
    left = np.array([-math.cos(yaw), math.sin(yaw)])
    rho, phi = math.hypot(*v), math.atan2(v @ left, v @ forward)
    assert phi < 0  # the goal lies to the right of this heading
    assert obs["pointgoal_with_gps_compass"] == pytest.approx([rho, phi], abs=1e-5)
    assert obs["pose"] == pytest.approx([1.0, 1.5, yaw], abs=1e-6)
    obs, *_ = env.step(LEFT)  # turning left moves the goal further right
    assert obs["pointgoal_with_gps_compass"] == pytest.approx(
        [rho, phi - math.radians(10)], abs=1e-5
    )


def _first_pose_seeing_far(apartment, beyond):
    """An episode (start turned to a heading) whose view holds depth beyond `beyond` m."""
    scene, grid, eps = apartment
    cam = CameraSpec.preset("locobot")
    with Renderer(cam) as r:
        r.set_scene(scene)
        for ep in eps:
            p = np.asarray(ep.start_position)
            for k in range(12):
                yaw = k * math.pi / 6
                f = r.render(p + [0, cam.sensor_height, 0], yaw, outputs=("depth",))
                if (f.depth > beyond).mean() > 0.05 and (f.depth < beyond).mean() > 0.2:
                    return episode(scene, grid, p, ep.goal_position, yaw, ep.episode_id)
    raise AssertionError("no view of the test scene sees that far")  # pragma: no cover


def test_depth_is_normalised_over_min_max_and_zero_stays_zero(apartment):
    scene = apartment[0]
    ep = _first_pose_seeing_far(apartment, 3.0)
    cfg = EnvConfig(
        sensors=("depth", "depth_metres"), min_depth=0.5, max_depth=3.0, dark_dropout=0.0
    )
    env = PointNavEnv(cfg, episodes=[ep], scenes=[scene])
    obs, _ = env.reset(seed=0)
    metres, depth = obs["depth_metres"][..., 0], obs["depth"][..., 0]
    # Ground truth from an independent render; glass shows what lies behind it.
    cam = env.camera
    with Renderer(cam) as r:
        r.set_scene(scene)
        eye = np.asarray(ep.start_position) + [0, cam.sensor_height, 0]
        f = r.render(eye, env.agent.pose.yaw, outputs=("depth", "depth_opaque", "material"))
    truth = np.where(f.material == Material.GLASS, f.depth_opaque, f.depth)
    np.testing.assert_array_equal(metres, truth)
    np.testing.assert_allclose(depth, (np.clip(truth, 0.5, 3.0) - 0.5) / 2.5, atol=1e-6)
    assert depth.min() >= 0.0 and depth.max() <= 1.0
    assert (depth[truth > 3.0] == 1.0).all() and (truth > 3.0).any()
    assert (depth[truth == 0.0] == 0.0).all()
    env.close()


def test_redwood_noise_changes_depth_and_plus_truncates(apartment):
    scene = apartment[0]
    ep = _first_pose_seeing_far(apartment, 3.0)

    def depth(noise):
        cfg = EnvConfig(sensors=("depth",), max_depth=3.0, depth_noise=noise, dark_dropout=0.0)
        env = PointNavEnv(cfg, episodes=[ep], scenes=[scene])
        d = env.reset(seed=0)[0]["depth"][..., 0]
        env.close()
        return d

    clean, redwood, plus = depth("none"), depth("redwood"), depth("redwood+")
    assert (redwood != clean).mean() > 0.3
    far = clean == 1.0  # beyond T = max_depth
    assert far.mean() > 0.05
    assert (redwood[far] == 0.0).mean() > 0.9  # Redwood zeroes what lies beyond T
    assert (plus[far] == 1.0).mean() > 0.9  # Redwood+ truncates it to T
    assert np.median(np.abs(plus - clean)[~far & (clean > 0)]) < 0.02  # noise, not garbage


def test_same_seed_same_observations_other_seed_other_noise(apartment):
    scene, _, eps = apartment
    cfg = EnvConfig(
        sensors=("rgb", "depth", "pointgoal_with_gps_compass", "odometry"),
        depth_noise="redwood+",
        actuation_noise="locobot",
    )

    def run(seed):
        env = PointNavEnv(cfg, episodes=eps, scenes=[scene], shuffle=True)
        out = [env.reset(seed=seed)[0]]
        for a in (FWD, LEFT, FWD, RIGHT, FWD):
            out.append(env.step(a)[0])
        env.close()
        return out

    a, b, c = run(7), run(7), run(8)
    for oa, ob in zip(a, b, strict=True):
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
    assert any(not np.array_equal(oa["depth"], oc["depth"]) for oa, oc in zip(a, c, strict=True))


def test_cull_back_faces_reaches_the_renderer_and_keeps_the_episode(apartment):
    scene, _, eps = apartment
    runs = {}
    for cull in (False, True):
        env = PointNavEnv(EnvConfig(cull_back_faces=cull), episodes=eps, scenes=[scene])
        out = [env.reset(seed=1)[0]]
        out += [env.step(a)[0] for a in (FWD, LEFT, FWD, FWD)]
        assert env._renderer.culls_back_faces is cull
        runs[cull] = out
        env.close()
    for a, b in zip(runs[False], runs[True], strict=True):
        goal = "pointgoal_with_gps_compass"
        np.testing.assert_array_equal(a[goal], b[goal])
        assert np.mean(a["depth"] == b["depth"]) > 0.999


def test_sensors_do_not_change_the_dynamics(apartment):
    """Sensor noise and actuation noise draw from separate streams: same seed, same path."""
    scene, _, eps = apartment
    actions = [FWD, FWD, LEFT, FWD, RIGHT, RIGHT, FWD, FWD]
    runs = []
    for sensors in (NO_IMAGES, SENSORS):
        cfg = EnvConfig(sensors=sensors, actuation_noise="locobot", depth_noise="redwood")
        env = PointNavEnv(cfg, episodes=eps, scenes=[scene])
        env.reset(seed=3)
        infos = [env.step(a)[-1] for a in actions]
        runs.append((env.agent.pose, [i["distance_to_goal"] for i in infos]))
        env.close()
    assert runs[0] == runs[1]
    noiseless_yaw = quat_to_yaw(eps[0].start_rotation) - math.radians(10)  # L, R, R
    assert abs(wrap_angle(runs[0][0].yaw - noiseless_yaw)) > 0.01  # the noise did act


def test_normalised_depth_is_the_depth_in_metres_normalised(apartment):
    """The default dict's depth comes straight out of the noise model (normalised there);
    with depth_metres on as well it is normalised afterwards: the same bits, step by step,
    in scenes with glass and dark surfaces, and the sensor dict keeps the config's order."""
    scene, _, eps = apartment
    assert np.any(scene.face_material == Material.GLASS)
    assert np.any(scene.face_material == Material.DARK)
    lo, hi = 0.3, 6.0
    common = dict(depth_noise="redwood+", min_depth=lo, max_depth=hi, glass_dropout=0.2)
    fused = PointNavEnv(EnvConfig(**common), episodes=eps, scenes=[scene])
    sensors = ("pointgoal_with_gps_compass", "depth", "rgb", "depth_metres")
    both = PointNavEnv(EnvConfig(sensors=sensors, **common), episodes=eps, scenes=[scene])
    pairs = [(fused.reset(seed=5)[0], both.reset(seed=5)[0])]
    for a in (FWD, LEFT, LEFT, FWD, RIGHT, FWD, FWD, LEFT):
        pairs.append((fused.step(a)[0], both.step(a)[0]))
    fused.close()
    both.close()
    for f, b in pairs:
        assert list(f) == list(EnvConfig().sensors) and list(b) == list(sensors)
        metres = b["depth_metres"][..., 0]
        want = np.minimum((np.clip(metres, np.float32(lo), np.float32(hi)) - np.float32(lo))
                          * np.float32(1.0 / (hi - lo)), np.float32(1.0))  # fmt: skip
        assert f["depth"].tobytes() == b["depth"].tobytes() == want[..., None].tobytes()
        assert metres.max() <= hi  # Redwood+ truncates at T = max_depth
        np.testing.assert_array_equal(f["rgb"], b["rgb"])
        np.testing.assert_array_equal(f["pointgoal_with_gps_compass"],
                                      b["pointgoal_with_gps_compass"])  # fmt: skip
    assert np.mean([(b["depth_metres"] == 0).mean() for _, b in pairs]) > 0.001


# -- episode sources and seeding -------------------------------------------------------------------


def test_episode_list_in_order_restarts_on_seed_and_shuffles(apartment):
    scene, _, eps = apartment
    env = PointNavEnv(EnvConfig(sensors=NO_IMAGES), episodes=eps, scenes=[scene])
    ids = [env.reset(seed=0)[1]["episode_id"]] + [env.reset()[1]["episode_id"] for _ in range(4)]
    assert ids == [e.episode_id for e in eps] + [eps[0].episode_id]
    assert env.episodes == tuple(eps)
    assert env.reset(seed=0)[1]["episode_id"] == eps[0].episode_id
    shuffled = PointNavEnv(EnvConfig(sensors=NO_IMAGES), episodes=eps, scenes=[scene], shuffle=True)
    orders = set()
    for seed in range(6):
        order = [shuffled.reset(seed=seed)[1]["episode_id"]]
        order += [shuffled.reset()[1]["episode_id"] for _ in range(len(eps) - 1)]
        assert sorted(order) == sorted(e.episode_id for e in eps)  # each once per pass
        orders.add(tuple(order))
    assert len(orders) > 1
    _, info = env.reset(options={"episode": eps[2]})
    assert info["episode_id"] == eps[2].episode_id


def test_episodes_sampled_on_the_fly_over_scenes(apartment, room):
    scene = apartment[0]
    env = PointNavEnv(EnvConfig(sensors=NO_IMAGES), scenes=[scene, room[0]])
    first = [env.reset(seed=3)[1] for _ in range(1)] + [env.reset()[1] for _ in range(7)]
    again = [env.reset(seed=3)[1]] + [env.reset()[1] for _ in range(7)]
    assert [i["distance_to_goal"] for i in first] == [i["distance_to_goal"] for i in again]
    assert {i["scene_id"] for i in first} == {f"{scene.meta.name}.glb", "room6x3.glb"}
    assert all(1.0 <= i["geodesic_distance"] <= 30.0 for i in first)
    assert len({i["episode_id"] for i in first}) == len(first)


def test_scene_ids_resolve_from_a_scenes_root(tmp_path, room):
    from hybridnav.scenes.loaders import save_scene

    scene, grid = room
    (tmp_path / "sub").mkdir()
    save_scene(scene, tmp_path / "sub" / "room6x3.glb")
    ep = episode(scene, grid, (1.0, 0.0, 1.5), (5.0, 0.0, 1.5))
    ep.scene_id = "gibson/room6x3.glb"  # Habitat-style id, found by file name
    env = PointNavEnv(EnvConfig(sensors=NO_IMAGES), episodes=[ep], scenes_root=tmp_path)
    _, info = env.reset(seed=0)
    assert info["distance_to_goal"] == pytest.approx(4.0, rel=0.01)
    sampler = PointNavEnv(EnvConfig(sensors=NO_IMAGES), scenes_root=tmp_path)  # on the fly
    _, info = sampler.reset(seed=0)
    assert info["scene_id"] == "sub/room6x3.glb" and info["geodesic_distance"] >= 1.0


def test_rgb_array_render_mode(apartment):
    scene, _, eps = apartment
    env = PointNavEnv(
        EnvConfig(sensors=("depth",)), episodes=eps, scenes=[scene], render_mode="rgb_array"
    )
    assert env.render() is None  # nothing to show before reset
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8 and img.std() > 5
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        PointNavEnv(EnvConfig(), episodes=eps, scenes=[scene], render_mode="human")


def test_pickles_without_gl_state(apartment):
    scene, _, eps = apartment
    env = PointNavEnv(EnvConfig(), episodes=eps, scenes=[scene])
    o1, _ = env.reset(seed=2)
    clone = pickle.loads(pickle.dumps(env))
    o2, _ = clone.reset(seed=2)
    np.testing.assert_array_equal(o1["depth"], o2["depth"])
    env.close()
    clone.close()


# -- bad input ------------------------------------------------------------------------------


def test_start_off_the_navigable_area_names_episode_and_scene(room):
    scene, grid = room
    ep = episode(scene, grid, (1.0, 0.0, 1.5), (5.0, 0.0, 1.5))
    ep.start_position = (0.05, 0.0, 1.5)  # inside the agent's radius of the wall
    ep.episode_id = "bad-start"
    env = PointNavEnv(EnvConfig(sensors=NO_IMAGES), episodes=[ep], scenes=[scene])
    with pytest.raises(ValueError, match=r"episode 'bad-start' of scene 'room6x3.glb'.*navigable"):
        env.reset(seed=0)
    ep.start_position = (1.0, 2.0, 1.5)
    with pytest.raises(ValueError, match="from the floor"):
        env.reset(seed=0)


def test_unreachable_goal_is_an_error(divided):
    scene, grid = divided
    ep = episode(scene, grid, (2.0, 0.0, 0.7), (2.0, 0.0, 2.3), eid="split")
    assert math.isinf(ep.geodesic_distance)
    env = PointNavEnv(EnvConfig(sensors=NO_IMAGES), episodes=[ep], scenes=[scene])
    with pytest.raises(ValueError, match=r"episode 'split'.*cannot be reached"):
        env.reset(seed=0)


def test_unknown_scene_id_fails_at_construction(room):
    scene, grid = room
    ep = episode(scene, grid, (1.0, 0.0, 1.5), (5.0, 0.0, 1.5))
    ep.scene_id = "nowhere.glb"
    with pytest.raises(FileNotFoundError, match="nowhere.glb"):
        PointNavEnv(EnvConfig(), episodes=[ep], scenes=[scene])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"depth_noise": "gaussian"}, "depth_noise.*redwood"),
        ({"actuation_noise": "roomba"}, "actuation_noise.*locobot"),
        ({"camera": "kinect"}, "preset"),
        ({"sensors": ("rgb", "lidar")}, "sensors"),
        ({"min_depth": 5.0, "max_depth": 2.0}, "min_depth < max_depth"),
        ({"max_steps": 0}, "max_steps"),
        ({"dark_dropout": 1.5}, "dark_dropout"),
        ({"odometry": "gps"}, "odometry"),
        ({"turn_angle": 0}, "turn_angle"),
        ({"success_radius": -1.0}, "success_radius"),
        ({"cull_back_faces": "yes"}, "cull_back_faces must be true or false"),
    ],
)
def test_bad_config_is_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EnvConfig(**kwargs)


def test_bad_calls_are_clear_errors(room):
    scene, grid = room
    with pytest.raises(ValueError, match="episodes .*, or scenes or a scenes_root"):
        PointNavEnv(EnvConfig())
    with pytest.raises(ValueError, match="unknown env config keys"):
        EnvConfig.from_dict({"max_steps": 10, "maxsteps": 3})
    env = PointNavEnv(EnvConfig(sensors=NO_IMAGES), scenes=[scene])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(FWD)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown action 7"):
        env.step(7)
    with pytest.raises(ValueError, match="integer id"):
        env.step(1.0)
    with pytest.raises(ValueError, match="reset options"):
        env.reset(options={"episode_index": 3})
    with pytest.raises(ValueError, match="Episode"):
        env.reset(options={"episode": {"episode_id": "1"}})
