"""The memory ring (`hybridnav.planners.neural.memory`): π^n's remembered obstacles around
its body, on a real room rendered with real depth, in the trainer's env wrapper and in the
evaluation's planner alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hybridnav.geometry import yaw_to_quat
from hybridnav.planners.neural import ActorCritic, NeuralPlanner, PolicyConfig
from hybridnav.planners.neural.memory import MemoryRing, MemoryRingSensor
from hybridnav.planners.neural.policy import MEMORY_KEY
from hybridnav.scenes.loaders import save_scene
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import SceneMeta
from hybridnav.sim.agent import Action
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import Episode

SENSORS = ("depth", "pointgoal_with_gps_compass", "odometry")
TINY = PolicyConfig(rgb=False, input_size=(16, 16), base_width=4, blocks=(1, 1, 1, 1),
                    compressed_size=64, visual_size=32, hidden_size=32, embed_size=8,
                    head_hidden=16, memory_ring=16)  # fmt: skip


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> tuple[list[Episode], str]:
    """A 4 x 3 m room; the agent starts 1 m from the wall z = 0, facing it (yaw 0: -z)."""
    root = tmp_path_factory.mktemp("ring")
    scene = box_room((4.0, 3.0)).build(SceneMeta("ring_room"))
    save_scene(scene, root / "room.glb")
    grid = build_navgrid(scene)
    start, goal = np.array([2.0, 0.0, 1.0]), np.array([3.2, 0.0, 2.4])
    ep = Episode("e0", "room.glb", tuple(start), tuple(yaw_to_quat(0.0)), tuple(goal),
                 grid.geodesic_distance(start, goal), 1.0)  # fmt: skip
    return [ep], str(root)


def _env(room, camera: str = "locobot") -> PointNavEnv:
    episodes, root = room
    return PointNavEnv(EnvConfig(camera=camera, sensors=SENSORS, render_threads=0),
                       episodes=episodes, scenes_root=root)  # fmt: skip


def test_the_ring_remembers_a_wall_that_turned_out_of_view(room) -> None:
    """Facing a wall 1 m ahead, sector 0 (ahead) reads 1 m; after turning 90° left the wall
    is beside the body, outside the 56° view, and sector 12 (right) still reads it, also
    after two steps along it; directions with nothing mapped within the radius read 1."""
    env = MemoryRingSensor(_env(room), sectors=16, radius=1.5)
    obs, _ = env.reset(seed=0)
    ring = obs[MEMORY_KEY]
    assert ring.shape == (16,) and ring.dtype == np.float32
    assert abs(ring[0] * 1.5 - 1.0) < 0.08
    assert ring[4] == 1.0 and ring[8] == 1.0  # left and behind: nothing seen yet
    for _ in range(9):
        obs, *_ = env.step(int(Action.TURN_LEFT))
    assert np.all(obs["depth"] > 0.15)  # nothing within 1.5 m is in the frame now
    assert abs(obs[MEMORY_KEY][12] * 1.5 - 1.0) < 0.08
    for _ in range(2):
        obs, *_ = env.step(int(Action.MOVE_FORWARD))
    ring = obs[MEMORY_KEY]
    assert abs(ring[12] * 1.5 - 1.0) < 0.08  # carried along by the odometry
    assert ring[4] == 1.0  # the wall z = 3 is 2 m to the left: beyond the radius
    env.close()


def test_the_planner_keeps_the_ring_the_trainer_sees(room) -> None:
    """Along the same executed actions, NeuralPlanner's own ring (evaluation) equals the
    training wrapper's, step by step, and the network's odds depend on it."""
    torch.manual_seed(0)
    model = ActorCritic(TINY, (120, 160))
    wrapped = MemoryRingSensor(_env(room), sectors=16)
    planner = NeuralPlanner(model)
    planner.attach_ring(wrapped.unwrapped.camera, 0.0, 10.0, 0.25)
    obs, _ = wrapped.reset(seed=0)
    planner.reset()
    actions = [2] * 9 + [1] * 3 + [3] * 4 + [1] * 6
    for a in actions:
        plain = {k: v for k, v in obs.items() if k != MEMORY_KEY}
        planner.act(plain)
        np.testing.assert_array_equal(planner.ring.last, obs[MEMORY_KEY])
        planner.observe(a)
        obs, *_ = wrapped.step(a)
    assert (obs[MEMORY_KEY] < 1).sum() >= 3  # it has mapped something on several sides
    batch = {k: np.asarray(v)[None] for k, v in obs.items()}
    tokens, masks = torch.zeros(1, 1, dtype=torch.long), torch.ones(1, 1)
    with torch.no_grad():
        a = model(*model.prepare(batch), tokens, masks, model.initial_hidden(1))[0]
        batch[MEMORY_KEY] = np.ones_like(batch[MEMORY_KEY])
        b = model(*model.prepare(batch), tokens, masks, model.initial_hidden(1))[0]
    assert not torch.allclose(a, b, atol=1e-6)
    wrapped.close()


def test_ring_errors_name_what_is_missing(room) -> None:
    model = ActorCritic(TINY, (120, 160))
    planner = NeuralPlanner(model)  # no ring attached
    env = _env(room)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="for_env"):
        planner.act(obs)
    with pytest.raises(KeyError, match="MemoryRingSensor"):
        model.prepare({k: np.asarray(v)[None] for k, v in obs.items()})
    with pytest.raises(ValueError, match="memory_ring must be an integer"):
        PolicyConfig(memory_ring=-2)
    with pytest.raises(ValueError, match="needs the depth input"):
        PolicyConfig(depth=False, egomap=True, memory_ring=8)
    ring = MemoryRing(env.camera, 8)
    bad = np.asarray(obs["depth"]).copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ring.update(bad, None)
    plain = PointNavEnv(EnvConfig(sensors=("depth", "pointgoal_with_gps_compass")),
                        episodes=room[0], scenes_root=room[1])  # fmt: skip
    with pytest.raises(ValueError, match="odometry"):
        MemoryRingSensor(plain)
    env.close()
    plain.close()


def test_the_compiled_reading_has_the_bits_of_the_numpy_one() -> None:
    """`MemoryRing.read` (the compiled loop) against `read_numpy` on random maps, random
    poses (inside, near the edge and off the map) and grown origins: the same float32 bits;
    and on a map with an obstacle straight ahead, sector 0 reads its distance."""
    from hybridnav.sim.agent import Pose2D
    from hybridnav.sim.render import CameraSpec

    rng = np.random.default_rng(11)
    ring = MemoryRing(CameraSpec(), sectors=16, radius=1.5)
    em = ring.map
    for trial in range(200):
        n_r, n_c = rng.integers(20, 160, 2)
        em.obstacles = rng.random((n_r, n_c)) < rng.choice([0.0, 0.01, 0.05, 0.3])
        em.origin = rng.uniform(-5, 1, 2)
        span = np.array([n_c, n_r]) * em.cell
        xz = em.origin + rng.uniform(-0.3, 1.3, 2) * span
        em.pose = Pose2D((float(xz[0]), 0.0, float(xz[1])), float(rng.uniform(-np.pi, np.pi)))
        got, want = ring.read(), ring.read_numpy()
        assert got.dtype == np.float32 and got.tobytes() == want.tobytes(), trial
    em.obstacles = np.zeros((100, 100), bool)
    em.origin = np.array([-2.5, -2.5])
    em.pose = Pose2D((0.0, 0.0, 0.0), 0.0)  # facing -z
    row, col = em.world_to_cell(np.array([0.0, -0.8]))
    em.obstacles[row, col] = True
    reading = ring.read()
    assert abs(reading[0] * 1.5 - 0.8) <= em.cell and np.all(reading[1:-1] == 1.0)
