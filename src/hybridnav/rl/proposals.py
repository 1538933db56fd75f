"""The classical planner inside each training env: its proposal a^c_t in every info.

π^h learns from rollouts in which the classical planner runs beside the neural one. The
classical planner is NumPy work on full-resolution depth and odometry, so it runs where the
env runs (in the worker processes, in parallel), not in the trainer: after every reset and
step the wrapper gives it the observation and puts its action in
``info["classical_action"]``; the action the env is then stepped with — whichever planner
proposed it — is what the planner is told it executed (`observe`).

With `scores`, it also puts the oracle switch's score of every action for the new state in
``info["action_scores"]`` (`hybridnav.planners.hybrid.proposal_scores`; lower is better): the
labels of the switch's imitation warm start, computed here because the true pose and
geodesic field live in the worker.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from hybridnav.planners.classical import ClassicalPlanner
from hybridnav.planners.hybrid import proposal_scores
from hybridnav.planners.oracle import OracleController

__all__ = ["ClassicalProposals"]


class ClassicalProposals(gym.Wrapper):
    """Adds ``info["classical_action"]`` (-1 on the step that ends an episode) and, with
    `scores`, ``info["action_scores"]`` (4 floats; all inf on that step)."""

    def __init__(self, env: gym.Env, enabled: bool = True, scores: bool = False) -> None:
        super().__init__(env)
        self.planner = ClassicalPlanner.for_env(env.unwrapped)
        self.enabled = bool(enabled)
        self.scores = bool(scores)
        self._controller = None
        if self.scores:
            cfg = env.unwrapped.config
            self._controller = OracleController(cfg.agent_config,
                                                success_radius=cfg.success_radius)  # fmt: skip

    def set_scores(self, enabled: bool) -> bool:
        """Off: no more scores (the switch's warm start is over); proposals go on."""
        self.scores = bool(enabled) and self._controller is not None
        return self.scores

    def _scored(self, info: dict[str, Any], done: bool) -> dict[str, Any]:
        if self.scores:
            info["action_scores"] = (np.full(4, np.inf) if done else
                                     proposal_scores(self._controller, self.env.unwrapped))
        return info

    def set_teacher(self, enabled: bool) -> bool:
        """Off: no planning, -1 proposals (the classical teacher after the warm start)."""
        self.enabled = bool(enabled)
        return self.enabled

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.planner.reset(self.env.unwrapped.episode)
        info = dict(info)
        info["classical_action"] = int(self.planner.act(obs)) if self.enabled else -1
        return obs, self._scored(info, False)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self.enabled:
            self.planner.observe(int(action))
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        done = terminated or truncated or not self.enabled
        info["classical_action"] = -1 if done else int(self.planner.act(obs))
        return obs, reward, terminated, truncated, self._scored(info, terminated or truncated)
