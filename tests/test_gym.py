"""The env as Gymnasium users expect it: gymnasium.make, check_env, the step limit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import hybridnav  # noqa: F401  (registers hybridnav/PointNav-v0)


def test_gymnasium_make_gives_a_checked_env_with_the_step_limit():
    env = gym.make("hybridnav/PointNav-v0", split="val", world=2, camera="locobot",
                   render_mode="rgb_array")  # fmt: skip
    assert env.spec.max_episode_steps == 500 and env.spec.id == "hybridnav/PointNav-v0"
    check_env(env.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert env.render().shape == (120, 160, 3)
    _, reward, term, trunc, info = env.step(1)
    assert np.isfinite(reward) and not term and "spl" in info
    env.close()
    again = gym.make("hybridnav:hybridnav/PointNav-v0", split="val", world=2)
    assert again.unwrapped.camera.width == 160  # EnvConfig's default camera, locobot
    again.close()
