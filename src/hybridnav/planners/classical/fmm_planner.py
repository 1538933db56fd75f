"""The classical planner π^c: plan on the Egomap with the Fast Marching Method.

Obstacles are dilated by the agent's radius (a disc); unknown cells count as free, as in
the paper (which is what makes it backtrack when a guessed corridor turns out closed).
The distance field from the goal estimate is computed with scikit-fmm over the free cells,
and turned into the task's discrete actions by scoring short candidate sequences: turn k
times (either way, k = 0 .. `max_turns`), then one forward step, scored by the drop of the
field along the step less `turn_penalty` per turn; a step whose segment crosses an
inflated obstacle is rejected. The first action of the best sequence is taken. STOP once
the goal estimate is within `stop_radius`.

Speed, with the plans of a fresh full march every step ("none"), which would be slow on a
grown map:

* Window: the march covers only the ellipse of points whose distances to the goal and to
  the agent sum to at most a bound L a little beyond the agent's value v. Every path from
  the goal of length <= L to a point near the agent lies inside it, so the values read
  there are those of a march over the whole map (kept while v + the reads' reach + the
  distance walked since + `window_margin` <= L; else re-marched, and when no free cell near
  the agent connects to the goal, a labelling shows it without marching everything).
* Reuse ("exact"): the field is only recomputed when the goal moved to another cell or a
  newly inflated cell had a field value below what the candidates read (the agent's value
  plus a step). FMM is causal (a cell's value depends only on cells with smaller values)
  and new obstacles only block cells, so every value below the lowest newly blocked one is
  what a fresh march would give.
* Growth: when the Egomap grows, the dilated grids are padded (new cells are empty), and
  the field is kept if its window lay inside the old map.
* Reuse ("path", the default): walking along a corridor keeps revealing walls beside the
  agent whose values are below its own, so "exact" still recomputes on many of the
  steps. "path" also keeps the field while no newly blocked cell lies on or next to the
  descent path from the agent or from the best step's end: the chosen step's value is
  then unchanged up to the stencil's effect of neighbouring cells, and the other
  candidates' can only grow. Plans may differ from "exact" in rare near-ties.

"exact" gave the actions of "none" on every val episode compared (tests and
`benchmarks/classical.py --compare`); the discrete march is not strictly causal across the
ellipse's rim, which `window_margin` keeps away from the cells read.

The pose is integrated from the odometry that arrives with each observation, i.e. of the
action really executed, whoever chose it; `observe` only says which action that was (for
collision marking). So the map stays right when the hybrid agent executes the other
planner's actions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import skfmm
from scipy import ndimage

from hybridnav.planners.base import Observation
from hybridnav.planners.classical.egomap import Egomap, EgomapConfig
from hybridnav.sim.agent import Action
from hybridnav.sim.episodes import Episode
from hybridnav.sim.render import CameraSpec

if TYPE_CHECKING:
    from hybridnav.sim.env import PointNavEnv

__all__ = ["CLASSICAL_SENSORS", "ClassicalConfig", "ClassicalPlanner", "disc_offsets"]

CLASSICAL_SENSORS = ("depth_metres", "pointgoal_with_gps_compass", "odometry")

REUSE_MODES = ("none", "exact", "path")
COLLISION_MARKS = ("unexplained", "all", "none")
_GOAL_CIRCLE = 2.0  # cells: radius of the field's zero level set around the goal
_NEIGHBOURS = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)])


# With dead-reckoning odometry (the command, exact), a forward step whose depth images moved
# this much less than the step was short: the pose is put where the images say. Whether it
# was a collision is then `collision_slack`'s call, as for any other odometry.
_DEPTH_SLACK = 0.05

@dataclass(frozen=True)
class ClassicalConfig:
    """Planner settings (metres, degrees for turn_angle).

    forward_step / turn_angle / success_radius: the task's (the env's). stop_radius: STOP
    when the goal estimate is this close (a margin inside the success radius).
    turn_penalty: metres of field drop one turn is worth (ties go to fewer turns).
    collision_slack: a forward step that moved less than `forward_step - collision_slack`
    collided. The default (0.2: under 5 cm) holds under actuation noise: LoCoBot's base
    moves 0.30 ± 0.09 m for a 0.25 m command, and at a slack of 0.05 many free steps were
    taken for collisions and walled off, which left the planner turning on the spot (what
    the default gained under actuation noise: docs/experiments.md). A blocked step that
    still moved more is caught by the next one, which moves ~0.
    collision_marks: which blocked forward steps get a bar of obstacle cells ahead:
    "unexplained" (default) only those with no mapped obstacle within `explain_reach`
    metres of the agent's centre, i.e. where the map does not already hold what was hit,
    and those right after another blocked step;
    "all" every one (the earlier default); "none" never. Under LoCoBot actuation noise a
    step drifts 0.15 m sideways (σ) and brushes walls the map already has; a bar marked
    ahead of the body then often lands in free space, a doorway say, and walls it off:
    the planner detours. Without actuation noise collisions come from what the camera
    cannot show (glass, low furniture), which the map does not explain, and are marked.
    stuck_collisions: after this many collisions in a row, turn away for
    `recover_turns` turns. thrash_tolerance: keep turning the same way unless reversing
    is better by more than this. plan_margin: the field is marched on obstacles dilated
    this much more than the steps are checked against, so that it does not lead into
    passages too narrow for a 0.25 m step at 10° headings (the agent would then go back and
    forth at their mouth). reuse: when the field is recomputed: "none" every step (over
    the band around the goal, no window: the reference the others are checked against);
    "exact" only when a newly blocked cell could change a value the candidates read (plans
    identical to "none"); "path" (default) also reuses it while no newly blocked cell lies
    on or next to the descent path from the agent or from the best step's end.
    window_margin: metres kept between the cells read and the rim of the march's window
    (the goal-agent ellipse); None marches the whole band around the goal instead.
    collision_from_depth: also detect blocked forward steps from the depth images (the
    median drop of depth between two frames is the distance moved), for odometry that
    reports the command ("dead_reckoning") and so cannot show a collision; the pose then
    advances by what the depth says. Off by default (with true odometry it adds nothing).
    """

    egomap: EgomapConfig = field(default_factory=EgomapConfig)
    agent_radius: float = 0.18
    forward_step: float = 0.25
    turn_angle: float = 10.0
    success_radius: float = 0.2
    stop_radius: float = 0.15
    max_turns: int = 18
    turn_penalty: float = 0.005
    collision_slack: float = 0.2
    collision_marks: str = "unexplained"
    explain_reach: float = 0.28
    stuck_collisions: int = 3
    recover_turns: int = 3
    thrash_tolerance: float = 0.03
    band_margin: float = 2.0
    reuse: str = "path"
    plan_margin: float = 0.05
    window_margin: float | None = 0.5
    collision_from_depth: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.egomap, EgomapConfig):
            raise ValueError(f"ClassicalConfig.egomap must be an EgomapConfig, got {self.egomap!r}")
        for name in ("agent_radius", "turn_penalty", "collision_slack", "thrash_tolerance",
                     "plan_margin", "explain_reach"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"ClassicalConfig.{name} must be a number >= 0, got {v!r}")
        for name in ("forward_step", "turn_angle", "success_radius", "stop_radius",
                     "band_margin"):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"ClassicalConfig.{name} must be a positive number, got {v!r}")
        if self.collision_slack >= self.forward_step:
            raise ValueError(
                f"ClassicalConfig.collision_slack ({self.collision_slack}) must be below "
                f"forward_step ({self.forward_step}), or no blocked step would count as a "
                "collision"
            )
        if self.stop_radius > self.success_radius:
            raise ValueError(
                f"ClassicalConfig.stop_radius ({self.stop_radius}) must not exceed the "
                f"success_radius ({self.success_radius})"
            )
        w = self.window_margin
        if w is not None and not (isinstance(w, int | float) and math.isfinite(w) and w >= 0):
            raise ValueError(
                f"ClassicalConfig.window_margin must be None or a number >= 0, got {w!r}"
            )
        if self.collision_marks not in COLLISION_MARKS:
            raise ValueError(f"ClassicalConfig.collision_marks must be one of {COLLISION_MARKS}, "
                             f"got {self.collision_marks!r}")  # fmt: skip
        if self.reuse not in REUSE_MODES:
            raise ValueError(
                f"ClassicalConfig.reuse must be one of {REUSE_MODES}, got {self.reuse!r}"
            )
        for name in ("max_turns", "stuck_collisions", "recover_turns"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ClassicalConfig.{name} must be an integer >= 1, got {v!r}")


def disc_offsets(radius_cells: float) -> np.ndarray:
    """(k, 2) (dr, dc) of the cells whose centre lies within `radius_cells` of a cell's."""
    r = int(math.floor(radius_cells))
    dr, dc = np.mgrid[-r : r + 1, -r : r + 1]
    keep = dr**2 + dc**2 <= radius_cells**2 + 1e-9
    return np.stack([dr[keep], dc[keep]], axis=-1)


def _disc_structure(radius_cells: float) -> np.ndarray:
    off = disc_offsets(radius_cells)
    r = int(math.floor(radius_cells))
    s = np.zeros((2 * r + 1, 2 * r + 1), bool)
    s[off[:, 0] + r, off[:, 1] + r] = True
    return s


class ClassicalPlanner:
    """Map-and-plan PointGoal planner (the Planner protocol).

    ``act(obs)`` needs ``depth_metres``, ``pointgoal_with_gps_compass`` and ``odometry``;
    it updates the map with the observation (`update`) and returns the action (`plan`).
    A caller that only wants the map kept current (the hybrid, while the other planner
    drives) may call `update(obs)` instead of `act`; either way, once per observation.
    `egomap` holds the map and pose estimate (start frame), `goal` the goal estimate (x, z);
    `stats` counts, since construction, fields marched ("fmm"), reused exactly ("reused")
    or on a clear path ("path_reused"), and fallbacks to thinner dilations ("fallback").
    """

    def __init__(self, camera: CameraSpec, config: ClassicalConfig | None = None) -> None:
        config = ClassicalConfig() if config is None else config
        if not isinstance(camera, CameraSpec):
            raise ValueError(f"camera must be a CameraSpec, got {type(camera).__name__}")
        if not isinstance(config, ClassicalConfig):
            raise ValueError(f"config must be a ClassicalConfig, got {type(config).__name__}")
        self.camera = camera
        self.config = config
        self.egomap = Egomap(camera, config.egomap)
        cell = config.egomap.cell
        self._radius_cells = config.agent_radius / cell
        self._disc = disc_offsets(self._radius_cells)
        self._structure = _disc_structure(self._radius_cells)
        plan_cells = (config.agent_radius + config.plan_margin) / cell
        self._plan_disc = disc_offsets(plan_cells)
        self._plan_structure = _disc_structure(plan_cells)
        self._reach = disc_offsets(config.explain_reach / cell)
        # Where the agent stands in the field's dilation, its value is the lowest one this
        # close (the candidates' step ends lie within it).
        self._near_cells = int(math.ceil(max(plan_cells, config.forward_step / cell))) + 1
        ks = range(-config.max_turns, config.max_turns + 1)
        self._ks = np.array(sorted(ks, key=lambda k: (abs(k), -k)))
        n = max(2, int(math.ceil(config.forward_step / (cell / 2.0))))
        self._ts = np.linspace(config.forward_step / n, config.forward_step, n)
        self.stats = {"fmm": 0, "reused": 0, "path_reused": 0, "fallback": 0}
        self.reset()

    @classmethod
    def for_env(cls, env: PointNavEnv, **overrides: object) -> ClassicalPlanner:
        """The planner for `env`'s camera, action amounts, success radius and depth range
        (what the evaluation runner builds); `overrides`: other ClassicalConfig fields."""
        cfg = env.config
        config = ClassicalConfig(
            **{
                "egomap": EgomapConfig(max_depth=cfg.max_depth),
                "forward_step": cfg.forward_step,
                "turn_angle": cfg.turn_angle,
                "success_radius": cfg.success_radius,
                "stop_radius": min(0.15, 0.75 * cfg.success_radius),
                **overrides,
            }
        )
        return cls(env.camera, config)

    # -- protocol -----------------------------------------------------------------------------
    def reset(self, episode: Episode | None = None) -> None:
        """Forget the map (the episode itself is not looked at)."""
        self.egomap.reset()
        self.inflated = np.zeros(self.egomap.shape, bool)
        self.planned = np.zeros(self.egomap.shape, bool)
        self._dirty_near = np.zeros(self.egomap.shape, bool)
        self._map_version = self.egomap.version
        self._map_origin = self.egomap.origin.copy()
        self.goal: np.ndarray | None = None
        self._field: np.ndarray | None = None
        self._field_goal: tuple[int, int] | None = None
        self._field_clipped = True
        self._focus: tuple[float, float, float] | None = None
        self._valid_below = 0.0
        self._dirty: list[np.ndarray] = []
        self._succ: dict[int, int] = {}
        self._path_scores: np.ndarray | None = None
        self._last_value = math.inf
        self._started = False
        self._executed: int | None = None
        self._last_turn = 0
        self._turns = 0  # turns in a row
        self._collisions = 0
        self._recovering = 0
        self.collided = False
        self._prev_depth: np.ndarray | None = None

    def observe(self, executed_action: int) -> None:
        """The action really executed after the last observation (for collision marking;
        the pose itself comes from the next observation's odometry)."""
        self._executed = int(executed_action)
        if self._executed in (int(Action.TURN_LEFT), int(Action.TURN_RIGHT)):
            self._last_turn = 1 if self._executed == int(Action.TURN_LEFT) else -1
            self._turns += 1
        else:
            self._last_turn = 0
            self._turns = 0

    def act(self, obs: Observation) -> int:
        self.update(obs)
        return self.plan()

    # -- map ----------------------------------------------------------------------------------
    def update(self, obs: Observation) -> None:
        """Move the pose by the observation's odometry (the step really made), mark a
        collision if that was a blocked forward step, splat the depth, update the goal."""
        for key in ("depth_metres", "pointgoal_with_gps_compass", "odometry"):
            if key not in obs:
                raise ValueError(
                    f"ClassicalPlanner needs the {key!r} observation; add it to the env's "
                    "EnvConfig.sensors (depth_metres, pointgoal_with_gps_compass, odometry)"
                )
        cfg = self.config
        em = self.egomap
        self.collided = False
        depth = obs["depth_metres"]
        if self._started:
            odo = np.asarray(obs["odometry"], dtype=float).reshape(3)
            moved = math.hypot(odo[0], odo[1])
            if (
                cfg.collision_from_depth
                and self._executed == int(Action.MOVE_FORWARD)
                and moved >= cfg.forward_step - _DEPTH_SLACK
            ):
                seen = self._depth_advance(depth)
                if seen is not None and seen < cfg.forward_step - _DEPTH_SLACK:
                    # The odometry is the command (dead reckoning), the depth says blocked:
                    # trust the depth, and put the pose where the images say it is.
                    k = max(seen, 0.0) / moved
                    odo = np.array([odo[0] * k, odo[1] * k, odo[2]])
                    moved = max(seen, 0.0)
            em.move(odo)
            if self._executed == int(Action.MOVE_FORWARD):
                if moved < cfg.forward_step - cfg.collision_slack:
                    self.collided = True
                    self._collisions += 1
                    if self._marks_collision():
                        flat = em.mark_collision()
                        self._follow_growth()
                        self._inflate(flat)
                else:
                    self._collisions = 0
        self._started = True
        self._executed = None
        rho, phi = (float(v) for v in np.asarray(obs["pointgoal_with_gps_compass"]).reshape(2))
        if not (math.isfinite(rho) and math.isfinite(phi)):
            raise ValueError(f"pointgoal_with_gps_compass must be finite, got {(rho, phi)}")
        g = em.pose.agent_to_world(np.array([-rho * math.sin(phi), 0.0, -rho * math.cos(phi)]))
        self.goal = np.array([g[0], g[2]])
        em.ensure_contains(self.goal[None])
        self._follow_growth()
        flat = em.integrate(depth)
        self._follow_growth()
        self._inflate(flat)
        if cfg.collision_from_depth:
            self._prev_depth = self._central(depth).copy()

    def _marks_collision(self) -> bool:
        """Whether this blocked step gets a collision bar (`ClassicalConfig.collision_marks`):
        under "unexplained", only when no mapped obstacle lies within `explain_reach` of
        the agent's centre (the body's radius plus a few cells: what it touched), or when
        the step before was blocked too (pushing again where it stood: the map's wall is
        nearer than the dilation says, as at a corner it brushes)."""
        mode = self.config.collision_marks
        if mode != "unexplained" or self._collisions >= 2:
            return mode != "none"
        em = self.egomap
        p = em.pose.position
        r, c = (int(v) for v in em.world_to_cell(np.array([p[0], p[2]])))
        rr, cc = r + self._reach[:, 0], c + self._reach[:, 1]
        nz, nx = em.shape
        ok = (rr >= 0) & (rr < nz) & (cc >= 0) & (cc < nx)
        return not bool(em.obstacles[rr[ok], cc[ok]].any())

    def _central(self, depth: np.ndarray) -> np.ndarray:
        """The middle half of the depth image (both ways), where a forward step moves the
        pixels least."""
        d = np.asarray(depth)
        d = d[..., 0] if d.ndim == 3 else d
        h, w = d.shape
        return d[h // 4 : h - h // 4, w // 4 : w - w // 4]

    def _depth_advance(self, depth: np.ndarray) -> float | None:
        """How far the camera moved forward between the last two depth images: a forward
        translation by s lowers every static point's depth along the optical axis by s, so
        the median drop over pixels valid in both estimates s (None: too few such
        pixels, e.g. facing open space)."""
        prev = self._prev_depth
        if prev is None:
            return None
        now = self._central(depth)
        top = min(self.config.egomap.max_depth, self.config.egomap.max_range)
        ok = (prev > 0) & (prev < top) & (now > 0) & (now < top)
        if ok.sum() < 0.1 * ok.size:
            return None
        return float(np.median(prev[ok] - now[ok]))

    def _follow_growth(self) -> None:
        """Pad the planner's grids as the Egomap grew (new cells are empty, so the dilations
        of the grown map are the old ones padded). The field stays valid when its window lay
        inside the old map: the map's edge, which the march treats as a wall, did not touch
        it; otherwise it is recomputed."""
        em = self.egomap
        if em.version == self._map_version:
            return
        (oz, ox), (nz, nx) = self.inflated.shape, em.shape
        top = int(round((self._map_origin[1] - em.origin[1]) / em.cell))
        left = int(round((self._map_origin[0] - em.origin[0]) / em.cell))
        widths = ((top, nz - oz - top), (left, nx - ox - left))
        self.inflated = np.pad(self.inflated, widths)
        self.planned = np.pad(self.planned, widths)
        self._dirty_near = np.pad(self._dirty_near, widths)
        self._dirty = [(d // ox + top) * nx + d % ox + left for d in self._dirty]
        self._succ = {}
        if self._field is not None and not self._field_clipped:
            self._field = np.pad(self._field, widths, constant_values=np.inf)
            self._field_goal = (self._field_goal[0] + top, self._field_goal[1] + left)
        else:
            self._field = None
        self._map_version = em.version
        self._map_origin = em.origin.copy()

    def _inflate(self, flat: np.ndarray) -> None:
        """Stamp the agent disc around new obstacle cells (and the wider one of the field's
        map); lowers the bound below which the field is exact to the lowest newly blocked
        value."""
        if flat.size == 0:
            return
        self._stamp(self.inflated, flat, self._disc)
        fresh = self._stamp(self.planned, flat, self._plan_disc)
        if fresh.size and self._field is not None:
            vals = self._field.ravel()[fresh]
            self._valid_below = min(self._valid_below, float(vals.min()))
            if self.config.reuse == "path":
                dirty = fresh[vals < np.inf]
                self._dirty.append(dirty)
                self._stamp(self._dirty_near, dirty, _NEIGHBOURS)

    @staticmethod
    def _stamp(grid: np.ndarray, flat: np.ndarray, disc: np.ndarray) -> np.ndarray:
        """Set `disc` around the cells `flat` in `grid`; returns the cells newly set."""
        nz, nx = grid.shape
        r = flat // nx
        c = flat % nx
        rr = (r[:, None] + disc[None, :, 0]).ravel()
        cc = (c[:, None] + disc[None, :, 1]).ravel()
        ok = (rr >= 0) & (rr < nz) & (cc >= 0) & (cc < nx)
        idx = rr[ok] * nx + cc[ok]
        g = grid.ravel()
        fresh = idx[~g[idx]]
        g[fresh] = True
        return fresh

    # -- planning -----------------------------------------------------------------------------
    def distance_to_goal(self) -> float:
        """Straight-line metres from the pose estimate to the goal estimate."""
        p = self.egomap.pose.position
        return math.hypot(self.goal[0] - p[0], self.goal[1] - p[2])

    def plan(self) -> int:
        """The action for the current map, pose and goal estimate."""
        if self.goal is None:
            raise RuntimeError("ClassicalPlanner.plan before any observation: call act(obs)")
        cfg = self.config
        d = self.distance_to_goal()
        if d <= cfg.stop_radius:
            return int(Action.STOP)
        if self._collisions >= cfg.stuck_collisions and self._recovering == 0:
            self._recovering = cfg.recover_turns
            self._collisions = 0
        f = self._field_for(self.planned, cached=True)
        scores = self._path_scores
        if scores is None:
            scores = self._scores(f, self.inflated)
        if not np.isfinite(scores).any():
            self.stats["fallback"] += 1
            scores = self._fallback_scores()
        if self._recovering > 0:
            self._recovering -= 1
            scores = scores.copy()
            scores[self._ks == 0] = -np.inf  # do not walk straight back into it
            if not np.isfinite(scores).any():
                return self._turn(self._last_turn or 1)
        if not np.isfinite(scores).any():
            return self._turn(self._last_turn or 1)
        best = int(np.argmax(scores))  # ties: the earliest, i.e. fewest turns, then left
        k = int(self._ks[best])
        if d <= cfg.success_radius - 0.01:
            ends = self._ends(k)
            if math.hypot(self.goal[0] - ends[0], self.goal[1] - ends[1]) >= d:
                return int(Action.STOP)  # inside the radius and the best plan gets no closer
        if k == 0:
            return int(Action.MOVE_FORWARD)
        direction = 1 if k > 0 else -1
        if self._last_turn and direction != self._last_turn and self._turns < 36:
            # Reversing the turn just made: only if clearly better than going straight on
            # or than carrying on the same way (and never for more than a full circle).
            if scores[0] >= scores[best] - cfg.thrash_tolerance:
                return int(Action.MOVE_FORWARD)
            same = self._ks * self._last_turn > 0
            alt = float(np.max(np.where(same, scores, -np.inf)))
            if alt >= scores[best] - cfg.thrash_tolerance:
                direction = self._last_turn
        return self._turn(direction)

    @staticmethod
    def _turn(direction: int) -> int:
        return int(Action.TURN_LEFT if direction > 0 else Action.TURN_RIGHT)

    def _ends(self, k: int) -> tuple[float, float]:
        pose = self.egomap.pose
        h = pose.yaw + k * math.radians(self.config.turn_angle)
        s = self.config.forward_step
        return pose.position[0] - s * math.sin(h), pose.position[2] - s * math.cos(h)

    def _field_for(self, blocked: np.ndarray, cached: bool) -> np.ndarray:
        """The FMM field (metres, inf where unreachable or not marched) over the unblocked
        cells; with `cached`, the planner's own field, reused while it is exact where it is
        read."""
        em = self.egomap
        gr, gc = (int(v) for v in em.world_to_cell(self.goal))
        p = em.pose.position
        here = math.hypot(self.goal[0] - p[0], self.goal[1] - p[2])
        ar, ac = (int(v) for v in em.world_to_cell(np.array([p[0], p[2]])))
        need = self.config.forward_step + 0.1  # candidates read values up to about v + this
        same_goal = self._field is not None and self._field_goal == (gr, gc)
        mode = self.config.reuse
        self._path_scores = None
        if cached and same_goal and mode != "none":
            v = self._value_near(self._field, ar, ac)
            if self._valid_below == math.inf:  # a full march, exact everywhere (even where
                self.stats["reused"] += 1  # it says the agent cannot reach the goal)
                return self._field
            if math.isfinite(v) and self._window_holds(v, need):
                if v + need < self._valid_below:
                    self.stats["reused"] += 1
                    return self._field
                if mode == "path" and self._path_clear():
                    self.stats["path_reused"] += 1
                    return self._field
        self.stats["fmm"] += 1
        cell = em.cell
        # March only a band somewhat beyond the agent's (last known) value: FMM is causal,
        # so the values inside are those of a full march. Outside "none", only over the
        # ellipse of the paths from the goal to the agent no longer than the band.
        guess = self._last_value if same_goal and math.isfinite(self._last_value) else here
        narrow = max(guess, here) + max(self.config.band_margin, 0.2 * here)
        margin = self.config.window_margin
        focus = (p[0], p[2]) if mode != "none" and margin is not None else None
        if focus is not None:  # the same slack beyond the reads as after a miss (below)
            narrow += 2.0 * need + margin
        f, clipped = self._march(blocked, narrow, focus)
        v = self._value_near(f, ar, ac)
        band = narrow - 2.0 * cell
        fits = focus is None or v + 2.0 * need + margin <= narrow
        if math.isfinite(v) and not fits:  # the path got longer: an ellipse that holds it
            narrow = v + 2.0 * need + margin + self.config.band_margin
            f, clipped = self._march(blocked, narrow, focus)
            v = self._value_near(f, ar, ac)
            band = narrow - 2.0 * cell
            fits = v + 2.0 * need + margin <= narrow
        if not (math.isfinite(v) and v + need < band and fits):
            if focus is None or self._connected(blocked, ar, ac):
                f, clipped = self._march(blocked, 0.0)  # beyond the band: march everything
                v = self._value_near(f, ar, ac)
                band, focus = math.inf, None
            # else: no free cell near the agent connects to the goal, so a full march reads
            # inf there as this one does (the fallback takes over)
        if cached:
            self._field = f
            self._field_goal = (gr, gc)
            self._field_clipped = clipped
            self._focus = None if focus is None else (focus[0], focus[1], narrow)
            self._valid_below = band
            self._last_value = v
            self._dirty = []
            self._dirty_near[:] = False
            self._succ = {}
        return f

    def _connected(self, blocked: np.ndarray, ar: int, ac: int) -> bool:
        """Whether a free cell near the agent (where `_value_near` and the candidates read)
        lies in a 4-connected component of free cells that reaches the goal (the march's
        stencil is 4-connected). Conservative: True when unsure. Labelling is far cheaper
        than a full march on the same map."""
        em = self.egomap
        nz, nx = blocked.shape
        gr, gc = (int(v) for v in em.world_to_cell(self.goal))
        k, g = self._near_cells, int(math.ceil(self.config.stop_radius / em.cell)) + 2
        if max(abs(ar - gr), abs(ac - gc)) <= k + g:
            return True
        free = ~blocked
        win = (slice(max(gr - g, 0), max(gr + g + 1, 0)), slice(max(gc - g, 0), max(gc + g + 1, 0)))
        free[win] |= ~em.obstacles[win]  # the goal's neighbourhood, as in the march
        labels, _n = ndimage.label(free)
        at_goal = np.unique(labels[win])
        near = labels[max(ar - k, 0) : max(ar + k + 1, 0), max(ac - k, 0) : max(ac + k + 1, 0)]
        return bool(np.isin(near, at_goal[at_goal > 0]).any())

    def _window_holds(self, v: float, need: float) -> bool:
        """Whether the cells the candidates read (values up to v + need, within `need` of
        the agent) lie inside the ellipse the cached field was marched on, with the margin:
        a path from the goal to such a cell is no longer than the ellipse's sum of focal
        distances, so it lies inside, and the march saw all of it."""
        if self._focus is None:
            return True
        fx, fz, total = self._focus
        p = self.egomap.pose.position
        moved = math.hypot(p[0] - fx, p[2] - fz)
        return v + 2.0 * need + moved + float(self.config.window_margin) <= total

    def _value_near(self, f: np.ndarray, r: int, c: int) -> float:
        """The field at the agent's cell, or where the agent stands inside the dilation
        (walls closer than the map resolves), the lowest value around it."""
        nz, nx = f.shape
        v = float(f[r, c]) if 0 <= r < nz and 0 <= c < nx else math.inf
        if math.isfinite(v):
            return v
        k = self._near_cells
        win = f[max(r - k, 0) : max(r + k + 1, 0), max(c - k, 0) : max(c + k + 1, 0)]
        return float(win.min()) if win.size else math.inf

    def _path_clear(self) -> bool:
        """Whether no cell blocked since the field was computed lies on or next to the
        descent paths (on that field) from the agent and from the best step's end. Keeps
        the candidates' scores for `plan`, which would compute the same."""
        if not any(d.size for d in self._dirty):
            return True
        em = self.egomap
        scores = self._scores(self._field, self.inflated)
        if not np.isfinite(scores).any():
            return False
        k = int(self._ks[int(np.argmax(scores))])
        p = em.pose.position
        limit = 4 * sum(self._field.shape)
        near = self._dirty_near.ravel()
        for x, z in ((p[0], p[2]), self._ends(k)):
            r, c = (int(v) for v in em.world_to_cell(np.array([x, z])))
            path = self._descent(r, c, limit)
            if path and near[np.array(path, np.int64)].any():
                return False
        self._path_scores = scores
        return True

    def _descent(self, r: int, c: int, limit: int) -> list[int]:
        """The cells (flat) of the descent path on the cached field from (r, c): each step
        to the lowest of the 8 neighbours while it is lower, at most `limit` cells. Each
        cell's successor is looked up once per field (paths from nearby starts merge)."""
        f = self._field
        nz, nx = f.shape
        if not (0 <= r < nz and 0 <= c < nx):
            return []
        succ = self._succ
        cur = r * nx + c
        path = [cur]
        for _ in range(limit - 1):
            nxt = succ.get(cur)
            if nxt is None:
                rr, cc = divmod(cur, nx)
                r0, c0 = max(rr - 1, 0), max(cc - 1, 0)
                win = f[r0 : rr + 2, c0 : cc + 2]
                i = int(np.argmin(win))
                nxt = -1
                if win.flat[i] < f[rr, cc]:
                    nxt = (r0 + i // win.shape[1]) * nx + c0 + i % win.shape[1]
                succ[cur] = nxt
            if nxt < 0:
                break
            path.append(nxt)
            cur = nxt
        return path

    def _march(
        self, blocked: np.ndarray, narrow: float, focus: tuple[float, float] | None = None
    ) -> tuple[np.ndarray, bool]:
        """FMM from the goal over the free cells, and whether its window met the map's edge.

        With `narrow` > 0 only over the cells within that distance (on the square around
        the goal that holds them: no cell outside it is reachable within the band, so this
        is exact); with a `focus` (the agent), only over the ellipse of points whose
        distances to the goal and to the focus sum to at most `narrow`: every path from the
        goal of length <= narrow to a point near the focus lies inside it."""
        em = self.egomap
        nz, nx = blocked.shape
        cell = em.cell
        out = np.full(blocked.shape, np.inf, np.float32)
        gx, gz = float(self.goal[0]), float(self.goal[1])
        gr, gc = (int(v) for v in em.world_to_cell(self.goal))
        if narrow > 0:
            k = int(math.ceil(narrow / cell)) + 2
            box = [gr - k, gr + k + 1, gc - k, gc + k + 1]
            if focus is not None:
                fx, fz = focus
                half = math.hypot(fx - gx, fz - gz) / 2.0
                a = narrow / 2.0
                b = math.sqrt(max(a * a - half * half, 0.0))
                ux, uz = ((fx - gx) / (2 * half), (fz - gz) / (2 * half)) if half > 0 else (1, 0)
                ex = math.sqrt((a * ux) ** 2 + (b * uz) ** 2)
                ez = math.sqrt((a * uz) ** 2 + (b * ux) ** 2)
                cx, cz = (gx + fx) / 2.0, (gz + fz) / 2.0
                lo = em.world_to_cell(np.array([cx - ex, cz - ez]))
                hi = em.world_to_cell(np.array([cx + ex, cz + ez]))
                box = [max(box[0], int(lo[0]) - 2), min(box[1], int(hi[0]) + 3),
                       max(box[2], int(lo[1]) - 2), min(box[3], int(hi[1]) + 3)]  # fmt: skip
        else:
            box, focus = [0, nz, 0, nx], None
        # Whether the map's edge bounded the window (a grown map could then open a path).
        clipped = narrow <= 0 or box[0] < 0 or box[2] < 0 or box[1] > nz or box[3] > nx
        r0, r1 = max(box[0], 0), min(box[1], nz)
        c0, c1 = max(box[2], 0), min(box[3], nx)
        if r0 >= r1 or c0 >= c1:
            return out, clipped
        xs = em.origin[0] + (np.arange(c0, c1) + 0.5) * cell
        zs = em.origin[1] + (np.arange(r0, r1) + 0.5) * cell
        euclid = np.sqrt((zs[:, None] - gz) ** 2 + (xs[None, :] - gx) ** 2)
        radius = _GOAL_CIRCLE * cell
        # The goal is navigable: its neighbourhood is walkable whatever the dilation claims
        # (not where an obstacle or a collision was seen, though).
        near_goal = (euclid <= self.config.stop_radius) & ~em.obstacles[r0:r1, c0:c1]
        free = ~blocked[r0:r1, c0:c1]
        if focus is not None:
            to_focus = np.sqrt((zs[:, None] - focus[1]) ** 2 + (xs[None, :] - focus[0]) ** 2)
            free &= euclid + to_focus <= narrow
        free |= near_goal
        phi = np.ma.MaskedArray(euclid - radius, mask=~free)
        try:
            d = skfmm.distance(phi, dx=cell, order=2, narrow=narrow)
            sub = np.ma.filled(d, np.inf).astype(np.float32) + np.float32(radius)
        except ValueError:
            sub = np.full(free.shape, np.inf, np.float32)
        sub[~free] = np.inf
        near = euclid <= radius
        sub[near] = euclid[near]
        out[r0:r1, c0:c1] = sub
        return out, clipped

    def _scores(self, f: np.ndarray, blocked: np.ndarray) -> np.ndarray:
        """Score per candidate k (-inf: rejected): field drop less the turn penalty."""
        cfg = self.config
        em = self.egomap
        pose = em.pose
        h = pose.yaw + self._ks * math.radians(cfg.turn_angle)
        fx, fz = -np.sin(h), -np.cos(h)
        px, pz = pose.position[0], pose.position[2]
        sx = px + fx[:, None] * self._ts[None, :]
        sz = pz + fz[:, None] * self._ts[None, :]
        rc = em.world_to_cell(np.stack([sx, sz], axis=-1))
        nz, nx = blocked.shape
        r = np.clip(rc[..., 0], 0, nz - 1)
        c = np.clip(rc[..., 1], 0, nx - 1)
        ar, ac = (int(v) for v in em.world_to_cell(np.array([px, pz])))
        if blocked[min(max(ar, 0), nz - 1), min(max(ac, 0), nx - 1)]:
            # The agent stands in the dilation (it may come closer to walls than the map's
            # cells resolve): let a step leave it, as long as it ends outside.
            hit = blocked[r, c][:, self._ts >= self.config.agent_radius / 2.0].any(axis=1)
        else:
            hit = blocked[r, c].any(axis=1)
        ex, ez = sx[:, -1], sz[:, -1]
        value = self._interp(f, ex, ez)
        # The field's value here is the same for every candidate: ranking by the drop is
        # ranking by -value (and works when the agent's own cell is blocked).
        scores = -value - cfg.turn_penalty * np.abs(self._ks)
        # Steps ending by the goal only need to miss real obstacles (as in the field).
        near_goal = np.hypot(ex - self.goal[0], ez - self.goal[1]) <= cfg.stop_radius
        if near_goal.any():
            raw = em.obstacles[r, c].any(axis=1)
            hit = np.where(near_goal, raw, hit)
        scores[hit] = -np.inf
        scores[~np.isfinite(value)] = -np.inf
        return scores

    def _interp(self, f: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of `f` between cell centres over the finite neighbours."""
        em = self.egomap
        u = (x - em.origin[0]) / em.cell - 0.5
        v = (z - em.origin[1]) / em.cell - 0.5
        c0 = np.floor(u).astype(np.int64)
        r0 = np.floor(v).astype(np.int64)
        fu, fv = u - c0, v - r0
        nz, nx = f.shape
        num = np.zeros_like(u)
        den = np.zeros_like(u)
        for dr, dc, w in ((0, 0, (1 - fu) * (1 - fv)), (0, 1, fu * (1 - fv)),
                          (1, 0, (1 - fu) * fv), (1, 1, fu * fv)):  # fmt: skip
            rr = np.clip(r0 + dr, 0, nz - 1)
            cc = np.clip(c0 + dc, 0, nx - 1)
            val = f[rr, cc]
            ok = np.isfinite(val) & (w > 0)
            num += np.where(ok, w * np.where(ok, val, 0.0), 0.0)
            den += np.where(ok, w, 0.0)
        out = np.full_like(u, np.inf)
        good = den > 1e-6
        out[good] = num[good] / den[good]
        return out

    def _fallback_scores(self) -> np.ndarray:
        """When the inflated map allows no step (the agent boxed in by its own dilation, or
        the goal walled off by marks): plan on thinner dilations, then on the raw map, then
        on the raw map cleared around the agent (collision marks that box it in)."""
        em = self.egomap
        for radius in (self.config.agent_radius / 2.0, 0.0, -1.0):
            if radius > 0:
                blocked = ndimage.binary_dilation(
                    em.obstacles, structure=_disc_structure(radius / em.cell)
                )
            elif radius == 0:
                blocked = em.obstacles
            else:
                blocked = em.obstacles.copy()
                ar, ac = (int(v) for v in em.world_to_cell(em.pose.xyz[[0, 2]]))
                k = int(math.ceil((self.config.agent_radius + self.config.forward_step) / em.cell))
                blocked[max(ar - k, 0) : ar + k + 1, max(ac - k, 0) : ac + k + 1] = False
            scores = self._scores(self._field_for(blocked, cached=False), blocked)
            if np.isfinite(scores).any():
                return scores
        return np.full(self._ks.shape, -np.inf)
