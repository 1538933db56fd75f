"""Agent kinematics: four discrete actions, collisions against the navigable grid, odometry.

The agent is a point on the floor with a heading (`Pose2D`); its body (a cylinder) is already
accounted for by the `NavGrid`, whose navigable area is where the body's centre may be. That
area is the union of the navigable cells' squares, exactly what `NavGrid.is_navigable` tests,
so the agent and every geodesic/episode query agree on where it may stand.

A motion is traced as a segment from the current position to the target, cell by cell
(a grid traversal visiting every cell the segment passes through), so no step can tunnel
through a thin obstacle however long it is, and the contact point is exact rather than
sampled:

* sliding off (default, Habitat's PointNav setting): the agent stops at the last navigable
  point of the segment (1 µm inside it) and never moves sideways;
* sliding on: from the contact point the remaining motion keeps only its component along the
  cell boundary it hit (the grid's obstacle edges are axis-aligned, so this is the motion
  projected onto the obstacle's local edge) and is traced again without sliding. This is a
  simple approximation of Habitat's navmesh sliding: along an oblique wall, which the grid
  sees as a staircase, the agent slides one stair at a time.

Either way the step reports `collided=True`. Actuation noise (`hybridnav.sim.actuation`) makes
the motion itself noisy; collisions apply to the noisy motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from hybridnav.geometry import Pose2D, wrap_angle
from hybridnav.scenes.navmesh import NavGrid
from hybridnav.sim.actuation import ActuationNoise, Motion

__all__ = [
    "ODOMETRY_MODES",
    "Action",
    "Agent",
    "AgentConfig",
    "Odometry",
    "PoseDelta",
    "StepResult",
    "commanded_motion",
    "compose",
    "pose_delta",
    "try_step",
]

_BACKOFF = 1e-6  # metres: a blocked step ends this far before the first non-navigable cell
_MAX_TURN_DEG = 180.0


class Action(IntEnum):
    """Discrete actions; ids as in current Habitat PointNav (DESIGN.md)."""

    STOP = 0
    MOVE_FORWARD = 1
    TURN_LEFT = 2
    TURN_RIGHT = 3


def _is_number(v: object) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


@dataclass(frozen=True)
class AgentConfig:
    """Action amounts (degrees here, as in every config; radians via `turn_radians`)."""

    forward_step: float = 0.25  # metres per MOVE_FORWARD
    turn_angle: float = 10.0  # degrees per TURN_LEFT / TURN_RIGHT
    sliding: bool = False  # slide along obstacles instead of stopping at them

    def __post_init__(self) -> None:
        f = self.forward_step
        if not (_is_number(f) and math.isfinite(f) and f > 0):
            raise ValueError(
                f"AgentConfig.forward_step must be a positive number of metres, got {f!r}"
            )
        a = self.turn_angle
        if not (_is_number(a) and math.isfinite(a) and 0 < a <= _MAX_TURN_DEG):
            raise ValueError(
                f"AgentConfig.turn_angle must be a number of degrees in (0, {_MAX_TURN_DEG:g}], "
                f"got {a!r} (degrees in configs, e.g. 10 for the paper's 10° turns)"
            )
        if not isinstance(self.sliding, bool | np.bool_):
            raise ValueError(f"AgentConfig.sliding must be true or false, got {self.sliding!r}")

    @property
    def turn_radians(self) -> float:
        return math.radians(self.turn_angle)


@dataclass(frozen=True)
class StepResult:
    """What one action did: the new pose, whether an obstacle stopped or deflected the motion,
    and the straight-line floor distance between the old and new positions (Habitat's path
    length increment)."""

    pose: Pose2D
    collided: bool
    moved_distance: float


def _action(action: int | Action) -> Action:
    try:
        if isinstance(action, bool | float | np.floating):
            raise ValueError
        return Action(int(action))
    except (TypeError, ValueError):
        raise ValueError(
            f"unknown action {action!r}; actions are "
            + ", ".join(f"{a.name}={int(a)}" for a in Action)
        ) from None


def commanded_motion(action: int | Action, config: AgentConfig = AgentConfig()) -> Motion:
    """The noiseless motion an action asks for, in the agent's frame."""
    a = _action(action)
    if a is Action.MOVE_FORWARD:
        return Motion(config.forward_step, 0.0, 0.0)
    if a is Action.TURN_LEFT:
        return Motion(0.0, 0.0, config.turn_radians)
    if a is Action.TURN_RIGHT:
        return Motion(0.0, 0.0, -config.turn_radians)
    return Motion(0.0, 0.0, 0.0)


# -- collisions ---------------------------------------------------------------------------------


def _navigable_xz(grid: NavGrid, x: float, z: float) -> bool:
    col = math.floor((x - grid.origin[0]) / grid.cell)
    row = math.floor((z - grid.origin[1]) / grid.cell)
    nz, nx = grid.shape
    return 0 <= row < nz and 0 <= col < nx and bool(grid.navigable[row, col])


def _first_blocked(
    grid: NavGrid, x0: float, z0: float, dx: float, dz: float
) -> tuple[float, int] | None:
    """Where the segment (x0, z0) + t (dx, dz), t in [0, 1], first enters a cell that is not
    navigable (or leaves the grid): (t, axis of the boundary crossed, 0 = x, 1 = z), or None.
    Visits every cell the segment passes through (Amanatides-Woo traversal); at an exact
    corner the x-neighbour is visited first, which errs on the side of blocking."""
    cell, (ox, oz) = grid.cell, grid.origin
    nz, nx = grid.shape
    nav = grid.navigable
    col = math.floor((x0 - ox) / cell)
    row = math.floor((z0 - oz) / cell)
    step_c = 1 if dx > 0 else -1
    step_r = 1 if dz > 0 else -1

    def t_next(index: int, step: int, origin: float, p0: float, d: float) -> float:
        if d == 0.0:
            return math.inf
        edge = origin + (index + (1 if step > 0 else 0)) * cell
        return max((edge - p0) / d, 0.0)

    t_x = t_next(col, step_c, ox, x0, dx)
    t_z = t_next(row, step_r, oz, z0, dz)
    while True:
        if t_x <= t_z:
            t, axis = t_x, 0
            col += step_c
            t_x = t_next(col, step_c, ox, x0, dx)
        else:
            t, axis = t_z, 1
            row += step_r
            t_z = t_next(row, step_r, oz, z0, dz)
        if t > 1.0:
            return None
        if not (0 <= row < nz and 0 <= col < nx and nav[row, col]):
            return t, axis


def _trace(
    grid: NavGrid, x0: float, z0: float, dx: float, dz: float
) -> tuple[float, float, float, int] | None:
    """Contact of the segment with the non-navigable area: (x, z, t, axis) of the last
    navigable point before it, or None when the whole segment is navigable."""
    hit = _first_blocked(grid, x0, z0, dx, dz)
    if hit is None:
        return None
    t, axis = hit
    length = math.hypot(dx, dz)
    for backoff in (_BACKOFF, 1e3 * _BACKOFF):
        s = max(t * length - backoff, 0.0) / length
        x, z = x0 + s * dx, z0 + s * dz
        if _navigable_xz(grid, x, z):
            return x, z, s, axis
    return x0, z0, 0.0, axis


def try_step(
    grid: NavGrid,
    start: np.ndarray | tuple | list,
    target: np.ndarray | tuple | list,
    sliding: bool = False,
) -> tuple[np.ndarray, bool]:
    """Move from `start` towards `target` (x, y, z points, y ignored) over the navigable area.

    Returns the (x, floor_y, z) end point and whether an obstacle got in the way. Without
    sliding the end lies on the segment, at its last navigable point; with sliding the rest of
    the motion continues along the obstacle edge it met (see the module docstring).
    """
    sx, sz = float(start[0]), float(start[-1])
    tx, tz = float(target[0]), float(target[-1])
    if not all(math.isfinite(v) for v in (sx, sz, tx, tz)):
        raise ValueError(f"try_step needs finite points, got start={start}, target={target}")
    if not _navigable_xz(grid, sx, sz):
        raise ValueError(
            f"start ({sx:.3f}, {sz:.3f}) is not navigable in scene {grid.scene_name!r}; "
            "put the agent on the navigable area first (NavGrid.snap)"
        )
    dx, dz = tx - sx, tz - sz
    collided = False
    if dx != 0.0 or dz != 0.0:
        hit = _trace(grid, sx, sz, dx, dz)
        if hit is None:
            sx, sz = tx, tz
        else:
            collided = True
            cx, cz, s, axis = hit
            rx, rz = (1.0 - s) * dx, (1.0 - s) * dz
            sx, sz = cx, cz
            if sliding:
                if axis == 0:
                    rx = 0.0  # blocked across an x boundary: keep the z component
                else:
                    rz = 0.0
                if rx != 0.0 or rz != 0.0:
                    slide = _trace(grid, cx, cz, rx, rz)
                    sx, sz = (cx + rx, cz + rz) if slide is None else slide[:2]
    return np.array([sx, grid.floor_y, sz]), collided


# -- the agent ----------------------------------------------------------------------------------


class Agent:
    """An agent on a NavGrid: `reset(pose)`, then `step(action, rng)` per action.

    With `noise` (an `ActuationNoise`), forward steps and turns are perturbed as LoCoBot's
    base is; `step` then needs a seeded generator, from which it draws exactly three uniforms
    per moving action (so a seed fixes the trajectory).
    """

    def __init__(
        self,
        grid: NavGrid,
        config: AgentConfig = AgentConfig(),
        noise: ActuationNoise | None = None,
        pose: Pose2D | None = None,
    ) -> None:
        if not isinstance(config, AgentConfig):
            raise ValueError(f"config must be an AgentConfig, got {type(config).__name__}")
        if noise is not None and not isinstance(noise, ActuationNoise):
            raise ValueError(f"noise must be an ActuationNoise or None, got {type(noise).__name__}")
        self.grid = grid
        self.config = config
        self.noise = noise
        self._pose: Pose2D | None = None
        if pose is not None:
            self.reset(pose)

    @property
    def pose(self) -> Pose2D:
        if self._pose is None:
            raise ValueError("the agent has no pose yet; call Agent.reset(pose) first")
        return self._pose

    def reset(self, pose: Pose2D) -> Pose2D:
        """Place the agent (on the grid's floor height); ValueError if off the navigable area."""
        x, z, yaw = float(pose.position[0]), float(pose.position[2]), float(pose.yaw)
        if not (math.isfinite(x) and math.isfinite(z) and math.isfinite(yaw)):
            raise ValueError(f"agent pose must be finite, got {pose}")
        if not _navigable_xz(self.grid, x, z):
            raise ValueError(
                f"start position ({x:.3f}, {z:.3f}) is not on the navigable area of scene "
                f"{self.grid.scene_name!r}; move it with NavGrid.snap(point) or draw it with "
                "NavGrid.sample_navigable()"
            )
        self._pose = Pose2D((x, self.grid.floor_y, z), wrap_angle(yaw))
        return self._pose

    def motion(self, action: int | Action, rng: np.random.Generator | None = None) -> Motion:
        """The motion `action` really asks of the body: commanded, or noisy with `noise`."""
        a = _action(action)
        cmd = commanded_motion(a, self.config)
        if self.noise is None or a is Action.STOP:
            return cmd
        if not isinstance(rng, np.random.Generator):
            raise ValueError(
                "actuation noise is on: pass a seeded numpy Generator as rng "
                "(np.random.default_rng(seed)) so that the trajectory is reproducible"
            )
        if a is Action.MOVE_FORWARD:
            return self.noise.forward(cmd.forward, rng)
        return self.noise.turn(cmd.yaw, rng)

    def step(self, action: int | Action, rng: np.random.Generator | None = None) -> StepResult:
        """Execute one action; STOP leaves the pose unchanged."""
        return self.move(self.motion(action, rng))

    def move(self, m: Motion) -> StepResult:
        """Carry out motion `m` through the collision model: an action's (`step`), or a
        continuous controller's small increment (`PointNavEnv.drive`)."""
        pose = self.pose
        x, z = pose.position[0], pose.position[2]
        s, c = math.sin(pose.yaw), math.cos(pose.yaw)
        # forward is (-sin yaw, -cos yaw) and right is (cos yaw, -sin yaw) in (x, z)
        tx = x - s * m.forward + c * m.right
        tz = z - c * m.forward - s * m.right
        collided = False
        if tx != x or tz != z:
            end, collided = try_step(self.grid, (x, 0.0, z), (tx, 0.0, tz), self.config.sliding)
            x2, z2 = float(end[0]), float(end[2])
        else:
            x2, z2 = x, z
        self._pose = Pose2D((x2, self.grid.floor_y, z2), wrap_angle(pose.yaw + m.yaw))
        return StepResult(self._pose, collided, math.hypot(x2 - x, z2 - z))


# -- odometry -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseDelta:
    """A pose change in the previous pose's agent frame: dx to the right, dz backwards (so a
    forward step has dz < 0, as -z is forward), dyaw in radians (+ left)."""

    dx: float
    dz: float
    dyaw: float


def pose_delta(prev: Pose2D, new: Pose2D) -> PoseDelta:
    """How `new` lies relative to `prev`, in `prev`'s frame."""
    local = prev.world_to_agent(new.xyz)
    return PoseDelta(float(local[0]), float(local[2]), wrap_angle(new.yaw - prev.yaw))


def compose(pose: Pose2D, delta: PoseDelta) -> Pose2D:
    """The pose reached from `pose` by `delta` (the inverse of `pose_delta`)."""
    p = pose.agent_to_world(np.array([delta.dx, 0.0, delta.dz]))
    return Pose2D((float(p[0]), pose.position[1], float(p[2])), wrap_angle(pose.yaw + delta.dyaw))


ODOMETRY_MODES = ("true", "dead_reckoning")


class Odometry:
    """Pose estimate of a map-building planner, integrated one action at a time.

    "true": the pose change the agent really made (what a robot's localisation reports);
    "dead_reckoning": the commanded motion, assumed executed exactly (no wheel odometry, no
    collision sensing), which drifts under actuation noise and when steps are blocked.
    """

    def __init__(self, mode: str = "true", config: AgentConfig = AgentConfig()) -> None:
        if mode not in ODOMETRY_MODES:
            raise ValueError(f"unknown odometry mode {mode!r}; choose one of {ODOMETRY_MODES}")
        self.mode = mode
        self.config = config
        self.estimate = Pose2D((0.0, 0.0, 0.0), 0.0)

    def reset(self, pose: Pose2D | None = None) -> Pose2D:
        """Start integrating from `pose` (the episode's start pose), or from the origin."""
        self.estimate = Pose2D((0.0, 0.0, 0.0), 0.0) if pose is None else pose
        return self.estimate

    def update(self, action: int | Action, prev: Pose2D, new: Pose2D) -> PoseDelta:
        """The pose change reported for `action`, taken from `prev` to `new`; also advances
        `estimate` by it."""
        if self.mode == "true":
            delta = pose_delta(prev, new)
        else:
            m = commanded_motion(action, self.config)
            delta = PoseDelta(0.0, -m.forward, m.yaw)
        self.estimate = compose(self.estimate, delta)
        return delta
