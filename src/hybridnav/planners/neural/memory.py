"""The memory ring: how near the robot's own map says an obstacle is, in each direction
around it, as a short vector beside the image (not in the paper; `PolicyConfig.memory_ring`).

Why: a learner trained for a CPU budget walks into what it passed a moment ago. Many of
the collisions of the runs of issue 5 came with nothing within 0.5 m in the frame the
step was decided on (`hybridnav analyze RUN --collisions`): the wall was beside the
body, out of the 56-79° view. A GRU could remember it, but learning that memory takes far
more experience than 2 cores give. The ring hands the memory over: an `Egomap` (the
classical planner's map, from the same depth image and odometry the robot has, nothing
privileged) is kept for the episode, and each step reads the nearest obstacle cell along
`sectors` directions (sector 0 straight ahead, then counter-clockwise), as a fraction of
`radius` (1: nothing mapped that near). A forward step that moved clearly less than
commanded marks the cells just ahead, as the classical planner does.

The same `MemoryRing` runs in the trainer's envs (`MemoryRingSensor`, a wrapper that adds
``obs["memory_ring"]``) and inside `NeuralPlanner` at evaluation, so a network sees the same
numbers in both.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hybridnav.planners.classical.egomap import Egomap, EgomapConfig
from hybridnav.planners.neural.policy import MEMORY_KEY
from hybridnav.sim.agent import Action
from hybridnav.sim.render import CameraSpec

__all__ = ["MEMORY_KEY", "MemoryRing", "MemoryRingSensor"]

_RAYS_PER_SECTOR = 4
_KERNEL: object = None  # ring_kernel.ring_reading once imported; False without numba


def _kernel():
    """The compiled reading, imported on first use (numba is slow to import)."""
    global _KERNEL
    if _KERNEL is None:
        try:
            from hybridnav.planners.neural.ring_kernel import ring_reading
        except Exception:  # pragma: no cover - numba is a dependency
            ring_reading = False
        _KERNEL = ring_reading
    return _KERNEL or None


class MemoryRing:
    """The ring of one episode. `update(depth, odometry)` once per observation (depth
    normalised to [0, 1] over [min_depth, max_depth], as the policy reads it; odometry
    None on the episode's first one), `observe(action)` with the action executed after it.

    radius: metres the ring looks (also bounds the map's range); cell: the map's cells;
    forward_step / collision_slack: a MOVE_FORWARD that moved less than
    ``forward_step - collision_slack`` marks a collision."""

    def __init__(
        self,
        camera: CameraSpec,
        sectors: int = 16,
        radius: float = 1.5,
        min_depth: float = 0.0,
        max_depth: float = 10.0,
        cell: float = 0.05,
        forward_step: float = 0.25,
        collision_slack: float = 0.2,
    ) -> None:
        if isinstance(sectors, bool) or not isinstance(sectors, int) or sectors < 1:
            raise ValueError(f"memory ring sectors must be an integer >= 1, got {sectors!r}")
        if not (math.isfinite(radius) and radius > cell > 0):
            raise ValueError(f"memory ring radius must exceed its cell ({cell} m), got {radius}")
        self.sectors = sectors
        self.radius = float(radius)
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)
        self.forward_step, self.collision_slack = float(forward_step), float(collision_slack)
        self.map = Egomap(
            camera,
            EgomapConfig(cell=cell, max_depth=max_depth, max_range=radius + 1.0, pixel_stride=2,
                         initial_size=2.0 * radius + 4.0),
        )  # fmt: skip
        # Sample points along rays_per_sector rays per sector, every half cell from the body
        # out: the first obstacle hit along any of a sector's rays is its reading.
        n_rays = sectors * _RAYS_PER_SECTOR
        angles = (np.arange(n_rays) + 0.5 - _RAYS_PER_SECTOR / 2) * (2 * math.pi / n_rays)
        self._radii = np.arange(cell / 2, radius + 1e-9, cell / 2)
        # yaw convention: angle a to the left of ahead; ahead is -z, right is +x
        self._lx = -np.sin(angles)[:, None] * self._radii[None, :]
        self._lz = -np.cos(angles)[:, None] * self._radii[None, :]
        self.reset()

    def reset(self) -> None:
        self.map.reset()
        self._executed: int | None = None
        self.last = np.ones(self.sectors, np.float32)

    def observe(self, executed_action: int) -> None:
        self._executed = int(executed_action)

    def update(self, depth: np.ndarray, odometry: np.ndarray | None) -> np.ndarray:
        """Move by `odometry`, mark a blocked forward step, splat `depth`; the new ring."""
        d = np.asarray(depth, dtype=np.float32)
        if not np.isfinite(d).all():
            raise ValueError("the memory ring got NaN or inf depth; check the depth sensor")
        metres = d * np.float32(self.max_depth - self.min_depth) + np.float32(self.min_depth)
        # the normalised image cannot tell "at max_depth" from "beyond it": nothing seen
        metres[d >= 1.0] = self.max_depth
        if odometry is not None:
            odo = np.asarray(odometry, dtype=float).reshape(3)
            self.map.move(odo)
            moved = math.hypot(odo[0], odo[1])
            if (
                self._executed == int(Action.MOVE_FORWARD)
                and moved < self.forward_step - self.collision_slack
            ):
                self.map.mark_collision()
        self._executed = None
        self.map.integrate(metres)
        self.last = self.read()
        return self.last

    def read(self) -> np.ndarray:
        """(sectors,) float32: the nearest mapped obstacle per sector / radius, 1 if none
        (the compiled loop of `ring_kernel` where numba is there: the same bits)."""
        kernel = _kernel()
        if kernel is not None:
            em, pose = self.map, self.map.pose
            return kernel(em.obstacles, float(em.origin[0]), float(em.origin[1]), em.cell,
                          float(pose.position[0]), float(pose.position[2]),
                          math.cos(pose.yaw), math.sin(pose.yaw), self._lx, self._lz,
                          self._radii, self.radius, self.sectors)  # fmt: skip
        return self.read_numpy()

    def read_numpy(self) -> np.ndarray:
        """`read` in NumPy: the reference the compiled loop is tested against."""
        em = self.map
        wx, wz = em.agent_to_map(self._lx, self._lz)
        rc = em.world_to_cell(np.stack([wx, wz], axis=-1))
        r, c = rc[..., 0], rc[..., 1]
        h, w = em.shape
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        hit = np.zeros(r.shape, bool)
        hit[inside] = em.obstacles[r[inside], c[inside]]
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
        dist = np.where(first >= 0, self._radii[np.maximum(first, 0)], self.radius)
        per_sector = dist.reshape(self.sectors, _RAYS_PER_SECTOR).min(axis=1)
        return (per_sector / self.radius).astype(np.float32)


class MemoryRingSensor(gym.Wrapper):
    """Adds ``obs["memory_ring"]`` to a PointNavEnv's Dict observation (its ``depth`` and
    ``odometry`` sensors must be on), for training a policy that reads it."""

    def __init__(self, env: gym.Env, sectors: int = 16, radius: float = 1.5) -> None:
        super().__init__(env)
        base = env.unwrapped
        space = dict(env.observation_space.spaces)
        missing = [k for k in ("depth", "odometry") if k not in space]
        if missing:
            raise ValueError(f"the memory ring needs the env sensors {missing}; add them to "
                             "EnvConfig.sensors")  # fmt: skip
        cfg = base.config
        self.ring = MemoryRing(
            base.camera, sectors, radius, cfg.min_depth, cfg.max_depth,
            forward_step=cfg.forward_step,
        )  # fmt: skip
        space[MEMORY_KEY] = spaces.Box(0.0, 1.0, (sectors,), np.float32)
        self.observation_space = spaces.Dict(space)

    def _with_ring(self, obs: dict[str, Any], first: bool) -> dict[str, Any]:
        out = dict(obs)
        out[MEMORY_KEY] = self.ring.update(obs["depth"], None if first else obs["odometry"])
        return out

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.ring.reset()
        return self._with_ring(obs, True), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        self.ring.observe(int(action))
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._with_ring(obs, False), reward, terminated, truncated, info
