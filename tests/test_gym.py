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


def _small_camera():  # noqa: ANN202
    from hybridnav.sim.render import CameraSpec

    return CameraSpec(width=48, height=36, hfov_deg=56.0)


def test_make_vec_is_a_gymnasium_vector_env_that_record_episode_statistics_wraps():
    from gymnasium.vector import AutoresetMode
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    envs = gym.make_vec("hybridnav/PointNav-v0", num_envs=2, split="val", world=2,
                        camera=_small_camera(), num_workers=1)  # fmt: skip
    assert isinstance(envs, gym.vector.VectorEnv) and envs.spec.id == "hybridnav/PointNav-v0"
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    envs = RecordEpisodeStatistics(envs)
    obs, infos = envs.reset(seed=5)
    assert envs.observation_space.contains(obs) and infos["_spl"].all()
    first_goal = obs["pointgoal_with_gps_compass"][1].copy()
    # env 1 stops at once (an episode of one step, not a success), env 0 moves on
    obs, rewards, term, trunc, infos = envs.step(np.array([1, 0]))
    assert list(term) == [False, True] and not trunc.any()
    assert list(infos["_final_obs"]) == [False, True] and infos["final_obs"][0] is None
    last = infos["final_obs"][1]
    np.testing.assert_array_equal(last["pointgoal_with_gps_compass"], first_goal)  # STOP: no move
    assert list(infos["final_info"]["_success"]) == [False, True]
    assert not infos["final_info"]["success"][1]
    assert list(infos["episode"]["l"]) == [0, 1] and infos["episode"]["r"][1] == rewards[1]
    # the same seed gives the same first observations
    again, _ = envs.reset(seed=5)
    envs.close()
    fresh = gym.make_vec("hybridnav/PointNav-v0", num_envs=2, split="val", world=2,
                         camera=_small_camera(), vectorization_mode="vector_entry_point",
                         in_process=True)  # fmt: skip
    obs2, _ = fresh.reset(seed=5)
    fresh.close()
    np.testing.assert_array_equal(again["rgb"], obs2["rgb"])
