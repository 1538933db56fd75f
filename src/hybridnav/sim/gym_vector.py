"""`VectorEnv` behind Gymnasium's `gymnasium.vector.VectorEnv` interface: `GymVectorEnv`.

Why a face and not a new base class: our trainer and runner read one info dict per env,
row by row, while Gymnasium's vector API gives one dict of arrays (with ``_key`` masks) for
the batch. The face converts at the boundary, so Gymnasium's wrappers
(`RecordEpisodeStatistics`, `NormalizeReward`, ...) and libraries written for it work
unchanged, and the trainer keeps its own layout.

Auto-reset is Gymnasium's same-step mode (``metadata["autoreset_mode"]``): when env i's
episode ends, ``obs[i]`` is the next episode's first observation and ``infos["final_obs"][i]``
/ ``infos["final_info"]`` hold the last one's. Our own ``"episode"`` statistics are left out
of the infos: `RecordEpisodeStatistics` adds that key and refuses to overwrite one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from hybridnav.sim.env import make_env
from hybridnav.sim.vector import VectorEnv

__all__ = ["GymVectorEnv", "make_vec"]


class GymVectorEnv(gym.vector.VectorEnv):
    """`envs` (a `VectorEnv`, or what `VectorEnv` takes: factories or a ``(factory,
    [kwargs, ...])`` pair, with `vector_kwargs` such as ``num_workers``) as a
    ``gymnasium.vector.VectorEnv``; closing it closes `envs`."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"]}

    def __init__(self, envs: VectorEnv | Any, render_mode: str | None = None,
                 **vector_kwargs: Any) -> None:  # fmt: skip
        if isinstance(envs, VectorEnv):
            if vector_kwargs:
                raise ValueError(f"{sorted(vector_kwargs)} configure a new VectorEnv; this one "
                                 "is built already")  # fmt: skip
            self.env = envs
        else:
            self.env = VectorEnv(envs, **vector_kwargs)
        self.num_envs = self.env.num_envs
        self.single_observation_space = self.env.single_observation_space
        self.single_action_space = self.env.single_action_space
        self.observation_space = self.env.observation_space
        self.action_space = self.env.action_space
        modes = set(self.env.get_attr("render_mode"))
        if render_mode is None and len(modes) == 1:
            render_mode = modes.pop()
        elif render_mode is not None and modes != {render_mode}:
            raise ValueError(f"render_mode {render_mode!r}, but the envs' is "
                             f"{sorted(map(str, modes))}: make them with that render_mode")
        self.render_mode = render_mode

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: Mapping[str, Any] | None = None,
    ) -> tuple[Any, dict[str, Any]]:
        """Reset every env: `seed` one run seed (each env's derived from it) or one per env;
        `options` for every env (e.g. ``{"episode": ep}`` is one env's; pass a list to the
        underlying `VectorEnv` for that)."""
        if seed is None or isinstance(seed, int | np.integer):
            super().reset(seed=None if seed is None else int(seed))
        obs, rows = self.env.reset(seed=seed, options=options)
        return obs, self._batch_infos(rows, None)

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, rewards, terminated, truncated, rows = self.env.step(np.asarray(actions))
        return obs, rewards, terminated, truncated, self._batch_infos(rows, terminated | truncated)

    def _batch_infos(self, rows: Sequence[dict[str, Any]], done: np.ndarray | None) -> dict:
        out: dict[str, Any] = {}
        for i, row in enumerate(rows):
            row = dict(row)
            final_obs = row.pop("final_observation", None)
            final_info = row.pop("final_info", None)
            row.pop("episode", None)
            if done is not None and done[i]:
                out = self._add_info(out, {"final_obs": final_obs,
                                           "final_info": final_info or {}}, i)  # fmt: skip
            out = self._add_info(out, row, i)
        return out

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Every env's RGB view (render_mode "rgb_array"), None otherwise."""
        if self.render_mode != "rgb_array":
            return None
        return tuple(self.env.call("render"))

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """``env.name(*args, **kwargs)`` (or the attribute) of every env."""
        return tuple(self.env.call(name, *args, **kwargs))

    def get_attr(self, name: str) -> tuple[Any, ...]:
        return tuple(self.env.get_attr(name))

    def close_extras(self, **kwargs: Any) -> None:
        self.env.close()


def make_vec(
    num_envs: int = 1,
    max_episode_steps: int | None = None,
    split: str = "val",
    world: int | None = None,
    data_dir: str | None = None,
    seed: int = 0,
    render_mode: str | None = None,
    num_workers: int | None = None,
    in_process: bool = False,
    **config: Any,
) -> GymVectorEnv:
    """The vector entry point of ``gymnasium.make_vec("hybridnav/PointNav-v0", num_envs=N,
    split="val", ...)``: N envs of a default split (EnvConfig fields as keywords), stepped
    in `num_workers` spawned processes (None: one per core) or `in_process`."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    if max_episode_steps is not None:
        config["max_steps"] = int(max_episode_steps)
    kwargs = dict(split=split, world=world, data_dir=data_dir, seed=seed,
                  render_mode=render_mode, **config)  # fmt: skip
    return GymVectorEnv((make_env, [kwargs] * num_envs), num_workers=num_workers,
                        in_process=in_process)  # fmt: skip
