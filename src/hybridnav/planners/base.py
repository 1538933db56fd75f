"""The Planner protocol: what every decision-maker (oracle, classical, neural, hybrid) offers.

A planner is a plain object with three methods, called in this order per episode::

    obs, info = env.reset()
    planner.reset(env.episode)
    while not done:
        action = planner.act(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        planner.observe(action)

`observe` tells the planner which action was really executed. For a planner acting alone
that is its own choice; inside the hybrid agent it is the other planner's choice whenever
the switch picked that one, and each planner must update its state (a map's pose estimate,
a recurrent state's previous action) from what was really done, not from what it proposed.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from hybridnav.sim.episodes import Episode

if TYPE_CHECKING:
    from hybridnav.sim.env import PointNavEnv

__all__ = ["Observation", "Planner", "run_episode"]

Observation = Mapping[str, np.ndarray]


@runtime_checkable
class Planner(Protocol):
    """reset(episode) at the start of an episode, act(obs) -> action id (STOP=0,
    MOVE_FORWARD=1, TURN_LEFT=2, TURN_RIGHT=3), observe(executed_action) after each step."""

    def reset(self, episode: Episode | None = None) -> None:
        """Forget the previous episode. `episode` is the task being started (a planner that
        must not peek at it, i.e. any non-privileged one, ignores it)."""
        ...

    def act(self, obs: Observation) -> int:
        """The action to take given the current observation dict."""
        ...

    def observe(self, executed_action: int) -> None:
        """The action the environment really executed after the last `act`."""
        ...


def run_episode(
    env: PointNavEnv,
    planner: Planner,
    *,
    episode: Episode | None = None,
    seed: int | None = None,
) -> dict[str, Any]:
    """Run one episode of `env` with `planner` (the loop above); returns the final `info`
    (success, spl, distance_to_goal, path_length, collisions, steps, ...)."""
    options = None if episode is None else {"episode": episode}
    obs, info = env.reset(seed=seed, options=options)
    planner.reset(env.episode)
    done = False
    while not done:
        action = int(planner.act(obs))
        obs, _reward, terminated, truncated, info = env.step(action)
        planner.observe(action)
        done = terminated or truncated
    return info
