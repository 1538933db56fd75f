"""The oracle as a teacher: an env wrapper that labels every state with the oracle's action.

DAgger (Ross et al. 2011) needs the expert's action in the states the *learner* visits, so
the label is computed in the env (where the true pose and geodesic field live, in the worker
process) after every reset and step, and travels in ``info["teacher_action"]``. Labelling
costs one oracle look-ahead per step; `set_teacher(False)` turns it off after the warm start.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from hybridnav.planners.oracle import OracleController

__all__ = ["TeacherInfo"]


class TeacherInfo(gym.Wrapper):
    """Adds ``info["teacher_action"]`` (the oracle's action for the new state; -1 when off)."""

    def __init__(self, env: gym.Env, enabled: bool = True) -> None:
        super().__init__(env)
        base = env.unwrapped
        cfg = base.config
        self.controller = OracleController(cfg.agent_config, success_radius=cfg.success_radius)
        self.enabled = bool(enabled)

    def set_teacher(self, enabled: bool) -> bool:
        self.enabled = bool(enabled)
        return self.enabled

    def _label(self, info: dict[str, Any], last_action: int | None) -> dict[str, Any]:
        if not self.enabled:
            info["teacher_action"] = -1
            return info
        base = self.env.unwrapped
        if last_action is None or last_action != getattr(self, "_last_label", None):
            # The anti-dithering memory is about the oracle's own last turn; when the learner
            # did something else, that memory no longer describes the path walked.
            self.controller.reset()
        label = int(self.controller.next_action(base.grid, base.agent.pose, base.goal))
        self._last_label = label
        info["teacher_action"] = label
        return info

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.controller.reset()
        return obs, self._label(dict(info), None)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        if terminated or truncated:
            info["teacher_action"] = -1  # no state to label; the auto-reset labels the next
            return obs, reward, terminated, truncated, info
        return obs, reward, terminated, truncated, self._label(info, int(action))
