"""The trained agent on a real robot: plain arrays in, the next action out.

In simulation the planners read a PointNavEnv's observation dict. A robot has its own
camera, its own odometry and a goal in its own frame, so this module is the narrow seam
between them, with no simulator behind it::

    agent = RobotAgent.load()              # the shipped hybrid (weights/*.pt)
    agent.reset()
    pose0 = robot.pose()                   # (x, y, theta) in the odometry frame (ROS: x
    goal = (pose0[0] + 3.0, pose0[1])      # forward, y left, theta counter-clockwise)
    prev = pose0
    while True:
        rgb, depth = robot.images()        # uint8 (H, W, 3); float metres (H, W), 0 = none
        pose = robot.pose()
        step = agent.act(
            rgb=fit_to_camera(rgb, 87.0, agent.camera),
            depth=fit_to_camera(depth, 87.0, agent.camera),
            goal=pointgoal_from_pose(goal, pose),
            odometry=odometry_between(prev, pose),
        )
        if step.action == STOP:
            break
        robot.execute(step.action)         # 0.25 m forward or a 10° turn
        prev = pose

Each `act` assumes the robot carried out the returned action; where a safety layer did
something else, say so with `executed(action)` before the next `act`: both planners must
be told what was really done (the map's pose, π^n's previous action). The networks were
trained on one camera (`agent.camera`: its size and horizontal field of view), so a robot's
images are cropped to that field of view and resized (`fit_to_camera`); a camera narrower
than the trained one cannot be widened, and is an error. The classical planner alone
(`RobotAgent.classical(camera)`) has no weights and takes any pinhole camera as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from PIL import Image

from hybridnav.planners.base import Planner
from hybridnav.planners.classical import ClassicalPlanner
from hybridnav.planners.hybrid import NEURAL, HybridAgent, LearnedSwitch, check_pairing
from hybridnav.planners.neural import NeuralPlanner, load_weights
from hybridnav.planners.neural.weights import WeightsInfo, weights_info
from hybridnav.shipped import shipped_path
from hybridnav.sim.agent import Action
from hybridnav.sim.env import EnvConfig, _normalise_depth
from hybridnav.sim.render import CameraSpec

__all__ = [
    "STOP",
    "RobotAgent",
    "shipped_path",
    "RobotStep",
    "fit_to_camera",
    "odometry_between",
    "pointgoal_from_pose",
    "trained_camera_spec",
    "weights_camera",
]

STOP = int(Action.STOP)
MAX_MEDIAN_DEPTH = 20.0  # metres: a median past this is millimetres read as metres
DEFAULT_NEURAL = "weights/neural_cpu.pt"
DEFAULT_SWITCH = "weights/hybrid_cpu.pt"
_NAMES = {int(a): a.name for a in Action}


@dataclass(frozen=True)
class RobotStep:
    """One decision. `planner`: whose action it is ("classical" or "neural"); for the hybrid
    also both proposals and the switch's probability of trusting π^n (what to log to see
    *why* it handed over)."""

    action: int
    name: str
    planner: str
    classical_action: int | None = None
    neural_action: int | None = None
    p_neural: float | None = None


class RobotAgent:
    """A Planner (classical, neural or hybrid) fed from a robot's sensors.

    Build it with `load` (weights) or `classical` (no weights); `reset()` at the start of
    each goal, then `act(rgb=, depth=, goal=, odometry=)` once per step."""

    def __init__(self, planner: Planner, camera: CameraSpec, task: EnvConfig, kind: str,
                 needs_rgb: bool) -> None:  # fmt: skip
        self.planner, self.camera, self.task, self.kind = planner, camera, task, kind
        self.needs_rgb = needs_rgb
        self._pending: int | None = None
        self._done = False
        self._steps = 0

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def load(
        cls,
        neural_weights: str | Path = DEFAULT_NEURAL,
        switch_weights: str | Path | None = DEFAULT_SWITCH,
        *,
        seed: int = 0,
        deterministic_switch: bool = False,
    ) -> RobotAgent:
        """The hybrid agent (π^c, π^n from `neural_weights`, π^h from `switch_weights`), or
        π^n alone with ``switch_weights=None``. Movement amounts, depth range, success
        radius and step limit come from π^n's training run."""
        neural_weights = shipped_path(neural_weights)
        switch_weights = None if switch_weights is None else shipped_path(switch_weights)
        for p in (neural_weights, switch_weights):
            if p is not None and not Path(p).is_file():
                raise FileNotFoundError(f"weights file {p} not found (the shipped ones are "
                                        f"{DEFAULT_NEURAL} and {DEFAULT_SWITCH})")  # fmt: skip
        _, info = load_weights(neural_weights)
        check_role(neural_weights, info, 4, "π^n (--weights / neural_weights)")
        task = EnvConfig.from_dict({k: v for k, v in info.get("env", {}).items()
                                    if k in ("min_depth", "max_depth", "max_steps",
                                             "success_radius", "forward_step",
                                             "turn_angle")})  # fmt: skip
        camera = trained_camera_spec(info, neural_weights)
        sim = _Task(task, camera)
        neural = NeuralPlanner.for_env(sim, neural_weights, seed=seed)
        needs_rgb = neural.model.config.rgb
        if switch_weights is None:
            return cls(neural, camera, task, "neural", needs_rgb)
        model, sinfo = load_weights(switch_weights)
        check_role(switch_weights, sinfo, 2, "a switch π^h (--switch-weights / switch_weights)")
        if model.config.egomap:
            raise ValueError(f"the switch {switch_weights} reads Egomap*, a map built from the "
                             "simulator's own geometry that no robot has; use a switch trained "
                             "on RGB-D (the shipped weights/hybrid_cpu.pt)")  # fmt: skip
        if trained_camera_spec(sinfo, switch_weights) != camera:
            raise ValueError(f"{switch_weights} was trained on another camera than "
                             f"{neural_weights}; train the switch beside this π^n")
        check_pairing(switch_weights, sinfo, neural_weights)
        switch = LearnedSwitch(model, deterministic=deterministic_switch, seed=seed, info=sinfo)
        switch.planner.max_steps = task.max_steps
        agent = HybridAgent(ClassicalPlanner.for_env(sim), neural, switch)
        return cls(agent, camera, task, "hybrid", needs_rgb or model.config.rgb)

    @classmethod
    def classical(cls, camera: CameraSpec, *, forward_step: float = 0.25,
                  turn_angle: float = 10.0, max_depth: float = 10.0,
                  success_radius: float = 0.2, max_steps: int = 500) -> RobotAgent:  # fmt: skip
        """The classical planner for the robot's own `camera` (no weights, no cropping):
        depth, goal and odometry only."""
        if not isinstance(camera, CameraSpec):
            raise ValueError(f"camera must be a CameraSpec (size and HFOV of the robot's depth "
                             f"camera), got {type(camera).__name__}")  # fmt: skip
        task = EnvConfig(forward_step=forward_step, turn_angle=turn_angle, max_depth=max_depth,
                         success_radius=success_radius, max_steps=max_steps)  # fmt: skip
        return cls(ClassicalPlanner.for_env(_Task(task, camera)), camera, task, "classical",
                   needs_rgb=False)  # fmt: skip

    # -- per goal and per step ----------------------------------------------------------------
    def reset(self, name: str = "") -> None:
        """A new goal: forget the map and the recurrent states. `name` keys π^n's and π^h's
        sampling streams (the evaluation uses the episode id), so a run is repeatable."""
        self.planner.reset(SimpleNamespace(episode_id=name))
        self._pending, self._done, self._steps = None, False, 0

    def executed(self, action: int) -> None:
        """The action the robot really carried out after the last `act`, where it was not the
        one returned. A robot that did not move at all (a safety stop) passes the action it
        was told: the odometry then shows no motion, as after a blocked step in training."""
        a = _action(action, "executed action")
        if self._pending is None:
            raise RuntimeError("executed() is for the action after an act(); call act() first")
        self.planner.observe(a)
        self._pending = None

    def act(self, *, depth: np.ndarray, goal: Any, odometry: Any = None,
            rgb: np.ndarray | None = None) -> RobotStep:  # fmt: skip
        """The next action from this step's images (already at `camera`'s size), the goal
        as (distance m, angle rad, + to the left) in the robot's frame, and the pose change
        since the previous step as (dx right, dz backwards, dyaw left) in the previous
        frame (`odometry_between`; ignored on the first step)."""
        if self._done:
            raise RuntimeError("the agent called STOP; reset() before the next goal")
        if self._steps >= self.task.max_steps:
            raise RuntimeError(f"the step limit ({self.task.max_steps}) the agent was trained "
                               "with is reached; reset() for a new goal")  # fmt: skip
        if self._pending is not None:  # the robot did what it was told
            self.planner.observe(self._pending)
            self._pending = None
        # the first step has no previous pose: the planners were trained with zeros there
        obs = self._observation(rgb, depth, goal, None if self._steps == 0 else odometry)
        a = int(self.planner.act(obs))
        self._pending = a
        self._steps += 1
        self._done = a == STOP
        return self._describe(a)

    # -- internals ----------------------------------------------------------------------------
    def _observation(self, rgb, depth, goal, odometry) -> dict[str, np.ndarray]:
        h, w = self.camera.height, self.camera.width
        d = np.asarray(depth)
        if d.ndim == 3 and d.shape[2] == 1:
            d = d[..., 0]
        if d.shape != (h, w) or not np.issubdtype(d.dtype, np.number):
            raise ValueError(f"depth must be a ({h}, {w}) array of metres (the agent's camera), "
                             f"got {d.dtype} {d.shape}; fit_to_camera(depth, hfov_deg, "
                             "agent.camera) crops and resizes a robot's image")  # fmt: skip
        if not np.issubdtype(d.dtype, np.floating):
            raise ValueError(f"depth is {d.dtype}, integers: a sensor's millimetres? give "
                             "metres as floats (depth / 1000.0 for a RealSense's 16-bit "
                             "depth)")  # fmt: skip
        d = d.astype(np.float32, copy=True)
        valid = d[np.isfinite(d) & (d > 0)]
        if valid.size and float(np.median(valid)) > MAX_MEDIAN_DEPTH:
            raise ValueError(f"depth's median is {float(np.median(valid)):.1f} m, past any room: "
                             "millimetres given as metres? divide by 1000")  # fmt: skip
        if not np.isfinite(d).all():
            raise ValueError("depth has NaN or infinite pixels; give 0 where the sensor has no "
                             "reading (np.nan_to_num(depth, nan=0.0, posinf=0.0)), as the "
                             "training sensor does")  # fmt: skip
        if (d < 0).any():
            raise ValueError(f"depth has negative values (min {float(d.min()):.3f}); depth is "
                             "metres along the optical axis, 0 where there is no reading")
        cfg = self.task
        obs = {
            "depth_metres": d[..., None],
            "depth": _normalise_depth(d, cfg.min_depth, cfg.max_depth)[..., None],
            "pointgoal_with_gps_compass": _vector(goal, 2, "goal"),
            "odometry": (np.zeros(3, np.float32) if odometry is None
                         else _vector(odometry, 3, "odometry")),  # fmt: skip
        }
        if obs["pointgoal_with_gps_compass"][0] < 0:
            raise ValueError("goal distance (rho) must be >= 0; the angle carries the "
                             "direction (pointgoal_from_pose)")  # fmt: skip
        if self.needs_rgb:
            if rgb is None:
                raise ValueError(f"this {self.kind} agent reads RGB: pass rgb=")
            c = np.asarray(rgb)
            if c.shape != (h, w, 3) or c.dtype != np.uint8:
                raise ValueError(f"rgb must be a ({h}, {w}, 3) uint8 array, got {c.dtype} "
                                 f"{c.shape}; fit_to_camera(rgb, hfov_deg, agent.camera)")
            obs["rgb"] = np.ascontiguousarray(c)
        return obs

    def _describe(self, a: int) -> RobotStep:
        if self.kind != "hybrid":
            return RobotStep(a, _NAMES[a], self.kind)
        a_c, a_n, d = self.planner.last_proposals
        probs = self.planner.switch.planner.last_probs
        p = None if probs is None else float(np.asarray(probs).reshape(-1)[NEURAL])
        return RobotStep(a, _NAMES[a], "neural" if d == NEURAL else "classical", a_c, a_n, p)


def check_role(path: str | Path, info: dict, actions: int, role: str) -> None:
    """A switch (2 outputs) where π^n (4 actions) belongs, or the other way round, fails
    only at the first step otherwise: refuse it at load time, naming what the file is."""
    n = int(info.get("num_actions", 4))
    if n != actions:
        kind = "a switch π^h (2 outputs)" if n == 2 else f"a planner π^n ({n} actions)"
        raise ValueError(f"{path} is {kind}, not {role}; the hybrid takes π^n as --weights "
                         "and the switch as --switch-weights")  # fmt: skip


@dataclass(frozen=True)
class _Task:
    """What the planners' `for_env` constructors read from an env (its config and camera),
    without a simulator."""

    config: EnvConfig
    camera: CameraSpec


def weights_camera(path: str | Path) -> CameraSpec:
    """The camera the weights at `path` were trained with: a preset's or a robot's own
    (``env.camera`` as a mapping in the training config), mount height included."""
    return weights_info(path).camera


def trained_camera_spec(info: dict, path: str | Path) -> CameraSpec:
    """`weights_camera` from a weights file's already loaded `info` (`path` names it in
    errors)."""
    return WeightsInfo.from_info(info, path).camera


def _action(a: Any, what: str) -> int:
    if isinstance(a, bool) or not isinstance(a, int | np.integer) or int(a) not in _NAMES:
        raise ValueError(f"{what} must be an action id 0..3 (STOP, MOVE_FORWARD, TURN_LEFT, "
                         f"TURN_RIGHT), got {a!r}")  # fmt: skip
    return int(a)


def _vector(v: Any, n: int, what: str) -> np.ndarray:
    try:
        x = np.asarray(v, dtype=np.float32).reshape(-1)
    except (TypeError, ValueError):
        x = np.zeros(0)
    if x.shape != (n,) or not np.isfinite(x).all():
        raise ValueError(f"{what} must be {n} finite numbers, got {v!r}")
    return x


# -- frames: a robot's odometry and goal in the agent's conventions ------------------------------
def pointgoal_from_pose(goal_xy: Any, pose: Any) -> np.ndarray:
    """The goal sensor (rho m, phi rad, + to the left) from a goal (x, y) and the robot's
    pose (x, y, theta) in one odometry frame, ROS's convention (x forward at theta 0,
    y to the left, theta counter-clockwise): Habitat's `pointgoal_with_gps_compass`."""
    gx, gy = _vector(goal_xy, 2, "goal_xy").astype(float)
    x, y, th = _vector(pose, 3, "pose").astype(float)
    dx, dy = gx - x, gy - y
    ahead = dx * math.cos(th) + dy * math.sin(th)
    left = -dx * math.sin(th) + dy * math.cos(th)
    return np.array([math.hypot(ahead, left), math.atan2(left, ahead)], np.float32)


def odometry_between(prev_pose: Any, pose: Any) -> np.ndarray:
    """The odometry sensor (dx right, dz backwards, dyaw + left; metres, radians) of the
    move from `prev_pose` to `pose`, both (x, y, theta) in one ROS-convention frame: the
    pose change in the previous pose's frame, as the classical map and π^n read it."""
    x0, y0, t0 = _vector(prev_pose, 3, "prev_pose").astype(float)
    x1, y1, t1 = _vector(pose, 3, "pose").astype(float)
    dx, dy = x1 - x0, y1 - y0
    ahead = dx * math.cos(t0) + dy * math.sin(t0)
    left = -dx * math.sin(t0) + dy * math.cos(t0)
    dyaw = math.atan2(math.sin(t1 - t0), math.cos(t1 - t0))
    return np.array([-left, -ahead, dyaw], np.float32)


def fit_to_camera(image: np.ndarray, hfov_deg: float, camera: CameraSpec) -> np.ndarray:
    """A robot camera's image (hfov_deg wide, square pixels, principal point at the centre)
    as `camera` would see it: the centre cropped to `camera`'s horizontal and vertical
    fields of view, then resized to its size. RGB (uint8, H x W x 3) is area-averaged;
    depth (H x W metres) takes the nearest pixel, so no depth is invented where a near and a
    far surface meet."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    rgb = img.ndim == 3
    if not (img.ndim == 2 or (rgb and img.shape[2] == 3 and img.dtype == np.uint8)):
        raise ValueError(f"fit_to_camera takes depth (H, W) or rgb (H, W, 3) uint8, got "
                         f"{img.dtype} {img.shape}")  # fmt: skip
    if not (0.0 < float(hfov_deg) < 180.0):
        raise ValueError(f"hfov_deg must be in (0, 180), got {hfov_deg!r}")
    h, w = img.shape[:2]
    # half-widths of the image planes at unit focal distance
    src_x = math.tan(math.radians(hfov_deg) / 2)
    src_y = src_x * h / w
    dst_x = math.tan(math.radians(camera.hfov_deg) / 2)
    dst_y = dst_x * camera.height / camera.width
    if dst_x > src_x * (1 + 1e-6) or dst_y > src_y * (1 + 1e-6):
        src_v, dst_v = math.degrees(2 * math.atan(src_y)), math.degrees(camera.vfov)
        raise ValueError(
            f"the image ({w}x{h}, HFOV {hfov_deg}°, VFOV {src_v:.1f}°) is narrower than the "
            f"agent's camera ({camera.width}x{camera.height}, HFOV {camera.hfov_deg}°, VFOV "
            f"{dst_v:.1f}°): a field of view cannot be widened. Use a wider camera, or train "
            "π^n on this one (a CameraSpec in env.camera)"
        )
    cw, ch = w * dst_x / src_x, h * dst_y / src_y
    box = ((w - cw) / 2, (h - ch) / 2, (w + cw) / 2, (h + ch) / 2)
    size = (camera.width, camera.height)
    if rgb:
        return np.asarray(Image.fromarray(img).resize(size, Image.Resampling.BOX, box=box))
    out = Image.fromarray(img.astype(np.float32)).resize(size, Image.Resampling.NEAREST, box=box)
    return np.asarray(out, dtype=np.float32)
