"""`PolicyImages`: an env wrapper that hands the network its images already averaged to its
input size, so that a trainer's env worker processes do that work instead of the trainer.

Why: with the sim-eval camera the trainer averaged 8 frames of 256×256 RGB-D down to 64×64
on every step, in its one process, while the env workers waited for its actions, and the
full frames crossed from the workers through shared memory only to be averaged. Here each
worker averages its own frames (the same torch operation on a batch of one: the pool is per
image, so the bits are those of the trainer's batched pool) and sends 16× fewer values.
`prepare_observations` reads ``rgb_small`` / ``depth_small`` where they are present.
Where the input size divides the frame's (an average pool) the compiled loops of
`hybridnav.sim.kernels` do it with the same bits and without the torch path's layout copies
(a fraction of the torch path's share of a training env's step).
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

_KERNELS: object = None  # hybridnav.sim.kernels once imported; False without numba


def _area_mean(frame: np.ndarray, part: str, size: tuple[int, int]) -> np.ndarray | None:
    """(c, h, w) float32: `image_part`'s average of one frame by the compiled loops, or None
    where they do not apply (a size that does not divide the frame's, a dtype the policy
    path would convert first, no numba), and `image_part` does it."""
    global _KERNELS
    if _KERNELS is None:
        from hybridnav.sim.noise import _import_kernels

        _KERNELS = _import_kernels() or False
    if not _KERNELS:
        return None
    (h, w), (th, tw) = frame.shape[:2], size
    if h % th or w % tw:
        return None
    k = _KERNELS
    if part == "rgb" and frame.ndim == 3 and frame.dtype == np.uint8:
        out = np.empty((frame.shape[2], th, tw), np.float32)
        k.area_mean_rgb(frame, h // th, w // tw, k.RGB_SCALE, out)
        return out
    if part == "depth" and frame.dtype == np.float32 and frame.ndim in (2, 3):
        if frame.ndim == 3:
            if frame.shape[2] != 1:
                return None
            frame = frame[..., 0]
        out = np.empty((1, th, tw), np.float32)
        k.area_mean_depth(frame, h // th, w // tw, out)
        return out
    return None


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
            frame = np.asarray(obs[p])
            x = _area_mean(frame, p, self.size)
            if x is None:
                x = image_part({p: frame[None]}, p, self.size)[0].numpy()
            out[SMALL_KEYS[p]] = x
            del out[p]
        return out

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        return self._small(obs), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._small(obs), reward, terminated, truncated, info
