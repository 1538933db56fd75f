"""The oracle: a shortest-path follower on the true geodesic field (privileged).

It reads the simulator's own state (the `NavGrid`, the agent's true pose and the goal),
so it measures what the task allows rather than what a sensor-driven planner manages: on
noiseless val episodes it should succeed almost always with SPL near 1. That makes it
the end-to-end check that the simulator, the geodesics and the metrics agree, and the
teacher for behaviour cloning.

Each step it looks one forward step ahead along every heading it can turn to (the
current one ± k turns). A look-ahead is traced with the agent's own collision trace
(`hybridnav.sim.agent.try_step`), so a move that would hit something is seen as
stopping at the contact point, and is penalised further so the oracle turns rather than
rubs along walls. The heading whose end point has the smallest geodesic distance to the
goal wins: MOVE_FORWARD if it is the current heading (or the current one is as good
within `tie_tolerance`), else a turn towards it. STOP once the distance is within the
success radius less `stop_margin`, or within the radius when no move gets closer.
Turns cost steps but no path length, so this maximises SPL at the price of a few steps.

Under actuation noise, the best heading can flip between two near-equal neighbours;
the oracle then never reverses its previous turn unless the reversal is clearly better,
which keeps it from dithering left-right. LoCoBot's noise drifts a step by ~15 cm
sideways (1σ), which no look-ahead can foresee; `clearance` (off by default, because it
lengthens noiseless paths) makes the oracle keep that much room to obstacles, which cuts
the collisions under noise at a small cost in SPL (noisy or noiseless).

Known limit: where the geodesic runs through a passage of the grid only one cell wide,
the agent would have to walk exactly along a grid axis, which its 10° headings almost
never allow; the oracle then pushes against the passage's mouth until max_steps (a few
of the default val episodes).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from hybridnav.geometry import Pose2D
from hybridnav.planners.base import Observation
from hybridnav.scenes.navmesh import NavGrid
from hybridnav.sim.agent import Action, AgentConfig, try_step
from hybridnav.sim.episodes import Episode

if TYPE_CHECKING:
    from hybridnav.sim.env import PointNavEnv

__all__ = ["OracleController", "OraclePlanner"]


class OracleController:
    """The oracle's decision rule, on a grid and a pose: `next_action(grid, pose, goal)`.

    Stateful only in the last turn direction (the anti-dithering guard); `reset` clears it.
    """

    def __init__(
        self,
        agent: AgentConfig | None = None,
        success_radius: float = 0.2,
        stop_margin: float = 0.02,
        collision_penalty: float = 0.1,
        tie_tolerance: float = 1e-3,
        clearance: float = 0.0,
        clearance_weight: float = 1.0,
    ) -> None:
        agent = AgentConfig() if agent is None else agent
        if not isinstance(agent, AgentConfig):
            raise ValueError(f"agent must be an AgentConfig, got {type(agent).__name__}")
        if not 0 < success_radius < math.inf:
            raise ValueError(f"success_radius must be a positive number, got {success_radius}")
        if not 0 <= stop_margin < success_radius:
            raise ValueError(
                f"stop_margin must be in [0, success_radius={success_radius}), got {stop_margin}"
            )
        for name, v in (
            ("collision_penalty", collision_penalty),
            ("tie_tolerance", tie_tolerance),
            ("clearance", clearance),
            ("clearance_weight", clearance_weight),
        ):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        self.agent = agent
        self.success_radius = float(success_radius)
        self.stop_margin = float(stop_margin)
        self.collision_penalty = float(collision_penalty)
        self.tie_tolerance = float(tie_tolerance)
        self.clearance = float(clearance)
        self.clearance_weight = float(clearance_weight)
        self._clear_of: NavGrid | None = None
        self._clear_map: np.ndarray | None = None
        # Candidate headings: k turns left (k > 0) or right (k < 0), covering the circle.
        k_max = int(math.ceil(180.0 / agent.turn_angle))
        ks = sorted(range(-k_max, k_max + 1), key=lambda k: (abs(k), -k))
        self._ks = [k for k in ks if abs(k * agent.turn_angle) <= 180.0 + 1e-9]
        self._last_turn = 0

    def reset(self) -> None:
        self._last_turn = 0

    def lookahead(
        self, grid: NavGrid, pose: Pose2D, goal: np.ndarray
    ) -> tuple[float, dict[int, tuple[float, bool, np.ndarray]]]:
        """(distance now, {k: (distance after a forward step at heading yaw + k turns,
        whether that step collides, where it ends)})."""
        x, z = pose.position[0], pose.position[2]
        here = np.array([x, grid.floor_y, z])
        d = grid.geodesic_distance(here, goal)
        step, turn = self.agent.forward_step, self.agent.turn_radians
        out: dict[int, tuple[float, bool, np.ndarray]] = {}
        for k in self._ks:
            h = pose.yaw + k * turn
            target = (x - step * math.sin(h), 0.0, z - step * math.cos(h))
            end, collided = try_step(grid, here, target, self.agent.sliding)
            moved = end[0] != x or end[2] != z
            out[k] = (grid.geodesic_distance(end, goal) if moved else d, collided, end)
        return d, out

    def _crowding(self, grid: NavGrid, point: np.ndarray) -> float:
        """Penalty for ending closer than `clearance` to the edge of the navigable area
        (0 when clearance is off): under actuation noise, room to drift saves collisions."""
        if self.clearance <= 0:
            return 0.0
        if self._clear_of is not grid:  # metres from each cell centre to the nearest blocked one
            self._clear_map = ndimage.distance_transform_edt(grid.navigable) * grid.cell
            self._clear_of = grid
        r, c = grid.world_to_cell(point)
        return self.clearance_weight * max(0.0, self.clearance - float(self._clear_map[r, c]))

    def next_action(self, grid: NavGrid, pose: Pose2D, goal: np.ndarray | tuple) -> Action:
        """The oracle's action at `pose` for `goal` on `grid`."""
        goal = np.asarray(goal, dtype=float)
        d, ahead = self.lookahead(grid, pose, goal)
        if d <= self.success_radius - self.stop_margin:
            return self._chose(Action.STOP)
        # Near the goal, room to drift matters less than getting there (goals may lie by a
        # wall): no crowding penalty within 2 clearances of the success radius.
        crowd = d > self.success_radius + 2.0 * self.clearance
        scores = {}
        for k, (v, collided, end) in ahead.items():
            scores[k] = v + (self.collision_penalty if collided else 0.0)
            if crowd:
                scores[k] += self._crowding(grid, end)
        best = min(self._ks, key=lambda k: scores[k])  # ties: fewest turns, then left
        if ahead[best][0] >= d - 1e-6 and d <= self.success_radius:
            return self._chose(Action.STOP)  # inside the radius and no move gets closer
        if best == 0 or scores[0] <= scores[best] + self.tie_tolerance:
            return self._chose(Action.MOVE_FORWARD)
        direction = 1 if best > 0 else -1
        if self._last_turn and direction != self._last_turn:
            # Reversing the last turn: only if clearly better than carrying on; else keep
            # turning the same way, towards the best heading on that side.
            same_side = [k for k in self._ks if k * self._last_turn > 0]
            alt = min(same_side, key=lambda k: scores[k]) if same_side else best
            if scores[alt] <= scores[best] + 0.02:
                direction = self._last_turn
        return self._chose(Action.TURN_LEFT if direction > 0 else Action.TURN_RIGHT)

    def _chose(self, action: Action) -> Action:
        if action is Action.TURN_LEFT:
            self._last_turn = 1
        elif action is Action.TURN_RIGHT:
            self._last_turn = -1
        else:
            self._last_turn = 0
        return action


class OraclePlanner:
    """The oracle as a `Planner` bound to a `PointNavEnv`, whose true state it reads.

    `act` ignores the observation: it uses ``env.grid``, ``env.agent.pose`` and
    ``env.goal`` of the episode the env is in (call ``env.reset`` before ``reset``).
    The success radius and action amounts are the env's.
    """

    def __init__(self, env: PointNavEnv, **controller: float) -> None:
        """`controller`: OracleController settings (stop_margin, clearance, ...)."""
        cfg = env.config
        self.env = env
        self.controller = OracleController(
            cfg.agent_config, success_radius=cfg.success_radius, **controller
        )

    def reset(self, episode: Episode | None = None) -> None:
        self.controller.reset()

    def act(self, obs: Observation) -> int:
        env = self.env
        if env.agent is None or env.goal is None:
            raise RuntimeError("OraclePlanner.act before env.reset(): the oracle has no state")
        return int(self.controller.next_action(env.grid, env.agent.pose, env.goal))

    def observe(self, executed_action: int) -> None:
        """Nothing to update: the oracle re-reads the true pose every step."""
