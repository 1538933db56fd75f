"""Egomap*: a noiseless egocentric occupancy map from the simulator's own navigability grid.

Privileged input for the switch's ablation (the paper's Table III: RGB-D, RGB-D + Egomap*,
Egomap* only). It shows what a perfect map-builder would know around the agent — every
wall and piece of furniture, seen or not — so the ablation separates "the switch needs a
map" from "the switch needs a good map".

Layout: a `size`×`size` image of `cell`-metre cells, the agent at the bottom centre facing
up (what lies ahead is at the top, as in the first-person view); 1 where the agent cannot
stand (obstacles inflated by its radius, or outside the scene), 0 where it can.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hybridnav.geometry import Pose2D
from hybridnav.scenes.navmesh import NavGrid

__all__ = ["EGOMAP_KEY", "PrivilegedEgomap", "egomap_star"]

EGOMAP_KEY = "egomap_star"


def _offsets(size: int, cell: float) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    ahead = (size - i - 0.5) * cell  # metres in front of the agent
    right = (j - size / 2 + 0.5) * cell  # metres to its right
    return ahead, right


def egomap_star(grid: NavGrid, pose: Pose2D, size: int = 64, cell: float = 0.1) -> np.ndarray:
    """(size, size, 1) float32: 1 = blocked, 0 = navigable, in the agent's frame."""
    ahead, right = _offsets(size, cell)
    s, c = math.sin(pose.yaw), math.cos(pose.yaw)
    # yaw 0 faces -z; forward = (-sin, -cos), right = (cos, -sin) in (x, z)
    x = pose.position[0] - s * ahead + c * right
    z = pose.position[2] - c * ahead - s * right
    rc = grid.world_to_cell(np.stack([x, z], axis=-1))
    h, w = grid.shape
    inside = (rc[..., 0] >= 0) & (rc[..., 0] < h) & (rc[..., 1] >= 0) & (rc[..., 1] < w)
    free = np.zeros((size, size), bool)
    free[inside] = grid.navigable[rc[inside][:, 0], rc[inside][:, 1]]
    return (~free).astype(np.float32)[..., None]


class PrivilegedEgomap(gym.ObservationWrapper):
    """Adds ``obs["egomap_star"]`` to a PointNavEnv's Dict observation."""

    def __init__(self, env: gym.Env, size: int = 64, cell: float = 0.1) -> None:
        super().__init__(env)
        if size < 4 or not cell > 0:
            raise ValueError(f"Egomap* needs size >= 4 cells and cell > 0 m, got {size}, {cell}")
        self.size, self.cell = int(size), float(cell)
        space = dict(env.observation_space.spaces)
        space[EGOMAP_KEY] = spaces.Box(0.0, 1.0, (self.size, self.size, 1), np.float32)
        self.observation_space = spaces.Dict(space)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        base = self.env.unwrapped
        out = dict(observation)
        out[EGOMAP_KEY] = egomap_star(base.grid, base.agent.pose, self.size, self.cell)
        return out
