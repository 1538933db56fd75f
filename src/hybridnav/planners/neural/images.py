"""`PolicyImages`: an env wrapper that hands the network its images already averaged to its
input size, so that a trainer's env worker processes do that work instead of the trainer.

Why: with the sim-eval camera the trainer averaged 8 frames of 256×256 RGB-D down to 64×64
on every step, in its one process, while the env workers waited for its actions, and the
full frames crossed from the workers through shared memory only to be averaged. Here each
worker averages its own frames (the same torch operation on a batch of one: the pool is per
image, so the bits are those of the trainer's batched pool) and sends 16× fewer values.
`prepare_observations` reads ``rgb_small`` / ``depth_small`` where they are present.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from hybridnav.planners.neural.policy import SMALL_KEYS, image_part

__all__ = ["PolicyImages"]


class PolicyImages(gym.Wrapper):
    """Replaces the env's `parts` ("rgb", "depth") by ``obs[SMALL_KEYS[part]]``: (c, h, w)
    float32 images area-averaged to `size` (h, w), rgb scaled to [0, 1], as the network reads
    them; the full-size sensors leave the observation."""

    def __init__(self, env: gym.Env, size: Sequence[int],
                 parts: Sequence[str] = ("rgb", "depth")) -> None:  # fmt: skip
        super().__init__(env)
        h, w = (int(v) for v in size)
        if h < 1 or w < 1:
            raise ValueError(f"PolicyImages size must be two sizes >= 1, got {tuple(size)}")
        space = dict(env.observation_space.spaces)
        unknown = [p for p in parts if p not in SMALL_KEYS]
        missing = [p for p in parts if p in SMALL_KEYS and p not in space]
        if unknown or missing:
            raise ValueError(f"PolicyImages averages the rgb and depth sensors; got {unknown} "
                             f"unknown and {missing} missing from the env")  # fmt: skip
        self.size, self.parts = (h, w), tuple(parts)
        for p in self.parts:
            channels = space[p].shape[-1] if len(space[p].shape) == 3 else 1
            space[SMALL_KEYS[p]] = spaces.Box(0.0, 1.0, (channels, h, w), np.float32)
            del space[p]
        self.observation_space = spaces.Dict(space)
        if multiprocessing.parent_process() is not None:
            # An env worker process: one thread, as the trainer's own collection runs (more
            # would fight the other workers for the cores).
            torch.set_num_threads(1)

    def _small(self, obs: dict[str, Any]) -> dict[str, Any]:
        out = dict(obs)
        for p in self.parts:
            x = image_part({p: np.asarray(obs[p])[None]}, p, self.size)
            out[SMALL_KEYS[p]] = x[0].numpy()
            del out[p]
        return out

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        return self._small(obs), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._small(obs), reward, terminated, truncated, info
