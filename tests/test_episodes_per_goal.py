"""Training episodes sampled on the fly with several episodes per goal (one geodesic field)."""

from __future__ import annotations

import numpy as np
import pytest

from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.procedural import generate_scene
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import sample_episodes, validate_episode


@pytest.fixture(scope="module")
def apartment():
    scene = generate_scene("val", 1)
    return scene, build_navgrid(scene)


def test_per_target_one_is_habitats_sampling_and_more_shares_goals(apartment):
    scene, grid = apartment
    a = sample_episodes(scene, grid, 6, np.random.default_rng(3))
    b = sample_episodes(scene, grid, 6, np.random.default_rng(3), per_target=1)
    assert a == b
    assert len({ep.goal_position for ep in a}) == 6  # Habitat: one episode per goal
    c = sample_episodes(scene, grid, 8, np.random.default_rng(3), per_target=4)
    assert len(c) == 8 and len({ep.goal_position for ep in c}) == 2
    assert len({ep.start_position for ep in c}) == 8
    for ep in c:  # every one still passes Habitat's rules and its stored geodesic is right
        validate_episode(ep, grid)
        assert 1.0 <= ep.geodesic_distance <= 30.0
    with pytest.raises(ValueError, match="per_target"):
        sample_episodes(scene, grid, 2, np.random.default_rng(0), per_target=0)


def test_env_episodes_per_goal_is_seeded_and_shares_goals(apartment):
    scene, _ = apartment
    cfg = EnvConfig(sensors=("pointgoal_with_gps_compass",), episodes_per_goal=3)

    def run(seed):
        env = PointNavEnv(cfg, scenes=[scene])
        eps = []
        env.reset(seed=seed)
        eps.append(env.episode)
        for _ in range(5):
            env.reset()
            eps.append(env.episode)
        return eps

    first, again = run(5), run(5)
    assert first == again
    assert len({ep.goal_position for ep in first}) == 2
    assert first[0].goal_position == first[2].goal_position != first[3].goal_position
    with pytest.raises(ValueError, match="episodes_per_goal"):
        EnvConfig(episodes_per_goal=0)
