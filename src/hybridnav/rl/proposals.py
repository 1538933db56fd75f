"""The classical planner inside each training env: its proposal a^c_t in every info.

π^h learns from rollouts in which the classical planner runs beside the neural one. The
classical planner is NumPy work on full-resolution depth and odometry, so it runs where the
env runs (in the worker processes, in parallel), not in the trainer: after every reset and
step the wrapper gives it the observation and puts its action in
``info["classical_action"]``; the action the env is then stepped with — whichever planner
proposed it — is what the planner is told it executed (`observe`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from hybridnav.planners.classical import ClassicalPlanner

__all__ = ["ClassicalProposals"]


class ClassicalProposals(gym.Wrapper):
    """Adds ``info["classical_action"]`` (-1 on the step that ends an episode)."""

    def __init__(self, env: gym.Env, enabled: bool = True) -> None:
        super().__init__(env)
        self.planner = ClassicalPlanner.for_env(env.unwrapped)
        self.enabled = bool(enabled)

    def set_teacher(self, enabled: bool) -> bool:
        """Off: no planning, -1 proposals (the classical teacher after the warm start)."""
        self.enabled = bool(enabled)
        return self.enabled

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.planner.reset(self.env.unwrapped.episode)
        info = dict(info)
        info["classical_action"] = int(self.planner.act(obs)) if self.enabled else -1
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self.enabled:
            self.planner.observe(int(action))
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        done = terminated or truncated or not self.enabled
        info["classical_action"] = -1 if done else int(self.planner.act(obs))
        return obs, reward, terminated, truncated, info
