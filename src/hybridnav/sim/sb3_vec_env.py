"""`VectorEnv` as a Stable-Baselines3 `VecEnv`: `SB3VecEnv` (the optional ``[sb3]`` extra).

Why an adapter and not SB3's own SubprocVecEnv over `gymnasium.make`: ours spawns workers
that each host several envs and hold a GL context, passes images through shared memory, and
names the env and scene of a failure. SB3 sees the same batch through its own interface:
`terminal_observation` and `TimeLimit.truncated` in the infos of an episode's last step.

`action_masks()` is what sb3-contrib's MaskablePPO asks for: it masks STOP where the goal
sensor reads the goal farther than `stop_within`, as `PolicyConfig.stop_within` does for our
own π^n, so an SB3 policy is trained under the same rule (0 turns the mask off).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

try:
    from stable_baselines3.common.vec_env import VecEnv
except ImportError as exc:  # the optional extra
    raise ImportError("hybridnav.sim.sb3_vec_env needs Stable-Baselines3: pip install "
                      "'hybridnav[sb3]' (stable-baselines3, sb3-contrib)") from exc  # fmt: skip

from hybridnav.sim.agent import Action
from hybridnav.sim.vector import VectorEnv

__all__ = ["SB3VecEnv"]

GOAL_KEY = "pointgoal_with_gps_compass"


class SB3VecEnv(VecEnv):
    """`envs` (a `VectorEnv`, or what `VectorEnv` takes, with `vector_kwargs`) as an SB3
    `VecEnv`; closing it closes `envs`."""

    def __init__(self, envs: VectorEnv | Any, stop_within: float = 0.2,
                 **vector_kwargs: Any) -> None:  # fmt: skip
        if not (isinstance(stop_within, int | float) and stop_within >= 0):
            raise ValueError(f"stop_within must be a distance in metres >= 0 (0: no mask), got "
                             f"{stop_within!r}")  # fmt: skip
        self.venv = envs if isinstance(envs, VectorEnv) else VectorEnv(envs, **vector_kwargs)
        space = self.venv.single_observation_space
        if stop_within and not (isinstance(space, gym.spaces.Dict) and GOAL_KEY in space.spaces):
            raise ValueError(f"action_masks() reads the goal sensor: add {GOAL_KEY!r} to the "
                             "env's sensors, or give stop_within=0")  # fmt: skip
        self.stop_within = float(stop_within)
        self._obs: Any = None
        super().__init__(self.venv.num_envs, space, self.venv.single_action_space)

    # -- VecEnv -----------------------------------------------------------------------------
    def reset(self) -> Any:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = None if not any(self._options) else list(self._options)
        obs, infos = self.venv.reset(seed=seeds, options=options)
        self.reset_infos = list(infos)
        self._reset_seeds()
        self._reset_options()
        self._obs = obs
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async([int(a) for a in np.asarray(actions).reshape(self.num_envs)])

    def step_wait(self) -> tuple[Any, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rewards, terminated, truncated, rows = self.venv.step_wait()
        infos = []
        for i, row in enumerate(rows):
            info = dict(row)
            if terminated[i] or truncated[i]:
                info["terminal_observation"] = info.pop("final_observation", None)
                info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos.append(info)
        self._obs = obs
        return obs, rewards.astype(np.float32), terminated | truncated, infos

    def close(self) -> None:
        self.venv.close()

    def action_masks(self) -> np.ndarray:
        """(num_envs, 4) bool: every action allowed, but STOP only where the goal sensor
        reads the goal within `stop_within` metres (of the latest observations)."""
        if self._obs is None:
            raise RuntimeError("action_masks() before reset()")
        masks = np.ones((self.num_envs, len(Action)), bool)
        if self.stop_within:
            masks[:, int(Action.STOP)] = self._obs[GOAL_KEY][:, 0] <= self.stop_within
        return masks

    def has_attr(self, attr_name: str) -> bool:
        return attr_name == "action_masks" or super().has_attr(attr_name)

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        values = self.venv.get_attr(attr_name)
        return [values[i] for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        raise NotImplementedError("the envs live in worker processes: configure them when "
                                  "they are made (EnvConfig) instead of setting attributes")

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None,
                   **method_kwargs: Any) -> list[Any]:  # fmt: skip
        if method_name == "action_masks":  # the adapter's, from the batch it holds
            masks = self.action_masks()
            return [masks[i] for i in self._get_indices(indices)]
        values = self.venv.call(method_name, *method_args, **method_kwargs)
        return [values[i] for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> list[bool]:
        # The envs live in the workers, out of reach of isinstance; SB3 asks only about its
        # Monitor, whose episode statistics the envs' own infos already carry.
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return list(self.venv.call("render"))
