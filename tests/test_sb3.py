"""The vectorised env trains an SB3 policy: MaskablePPO over `SB3VecEnv`, with STOP masked
as our own π^n masks it (`stop_within`). Skipped where the optional [sb3] extra is absent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")
sb3_contrib = pytest.importorskip("sb3_contrib")

from hybridnav.sim.env import make_env  # noqa: E402
from hybridnav.sim.render import CameraSpec  # noqa: E402
from hybridnav.sim.sb3_vec_env import GOAL_KEY, SB3VecEnv  # noqa: E402

CAMERA = CameraSpec(width=48, height=36, hfov_deg=56.0)  # NatureCNN needs 36 px


def _envs(stop_within: float, n: int = 2) -> SB3VecEnv:
    return SB3VecEnv((make_env, [dict(split="val", world=2, camera=CAMERA)] * n),
                     stop_within=stop_within, num_workers=0)  # fmt: skip


@pytest.mark.slow
def test_maskable_ppo_trains_2048_steps_and_never_stops_where_stop_is_masked():
    env = _envs(0.2)
    env.seed(0)
    model = sb3_contrib.MaskablePPO("MultiInputPolicy", env, n_steps=256, batch_size=128,
                                    n_epochs=2, seed=0, device="cpu")  # fmt: skip
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(2048)
    assert model.num_timesteps == 2048
    changed = [not torch.equal(b, p) for b, p in zip(before, model.policy.parameters(),
                                                       strict=True)]  # fmt: skip
    assert sum(changed) > len(changed) // 2  # the updates reached the network
    buf = model.rollout_buffer  # the last rollout, as the policy saw it
    masks = buf.action_masks.reshape(-1, 4).astype(bool)
    near = buf.observations[GOAL_KEY].reshape(-1, 2)[:, 0] <= 0.2
    np.testing.assert_array_equal(masks[:, 0], near)  # the mask mirrors stop_within
    assert masks[:, 1:].all()
    actions = buf.actions.reshape(-1).astype(int)
    assert not ((actions == 0) & ~masks[:, 0]).any()
    assert len(np.unique(actions)) >= 3  # a policy that explores, not a constant
    env.close()


def test_terminal_observation_and_time_limit_reach_sb3_and_the_mask_can_be_turned_off():
    env = _envs(0.0)
    env.seed(3)
    obs = env.reset()
    assert env.action_masks().all()  # stop_within=0: no mask
    goal = obs[GOAL_KEY][0].copy()
    obs, rewards, dones, infos = env.step(np.array([0, 1]))  # env 0 stops: an episode ends
    assert list(dones) == [True, False] and rewards.dtype == np.float32
    np.testing.assert_array_equal(infos[0]["terminal_observation"][GOAL_KEY], goal)
    assert infos[0]["TimeLimit.truncated"] is False and "terminal_observation" not in infos[1]
    assert env.has_attr("action_masks")
    assert [m.shape for m in env.env_method("action_masks", indices=[1])] == [(4,)]
    env.close()
    with pytest.raises(ValueError, match="reads the goal sensor"):
        SB3VecEnv((make_env, [dict(split="val", world=2, camera=CAMERA, sensors=("rgb",))]),
                  num_workers=0)  # fmt: skip
