"""The trained agent as a ROS 2 node: camera, depth, odometry and a goal in, motion out.

Each decision steps `RobotAgent.act` on one matching set of colour, depth and odometry
(the newest set whose three stamps agree), with the goal from /goal_pose in the odometry
frame.
It publishes a diagnostics message per step (JSON: which planner, p(π^n), both proposals)
and the motion: the discrete action on a topic for robots with their own executor
(`mode="action"`, and `hybridnav ros sim`), or `/cmd_vel` twists (`mode="cmd_vel"`).

Safety: the node stops (zero velocity) and says why when an input is stale (older than
`max_age` seconds), depth has no valid pixel, the goal's frame is not the odometry's, a
bumper fires, or it shuts down. A message it cannot read is logged, skipped and counted
(`malformed`), never a traceback.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Bool, Int8, String

from hybridnav.robot import STOP, RobotAgent, fit_to_camera, odometry_between, pointgoal_from_pose
from hybridnav.ros import convert as C
from hybridnav.ros.params import AgentParams

_GAIN = 6.0  # 1/s: speed per metre (radian) still to go, so a motion ends without overshoot


@dataclass
class _Motion:
    action: int
    start: np.ndarray  # (x, y, theta) when it began
    t0: float


@dataclass
class _Inputs:
    """The newest messages of each input with their arrival times, by stamp."""

    by_stamp: dict[str, dict[float, Any]] = field(
        default_factory=lambda: {"rgb": {}, "depth": {}, "odom": {}}
    )
    arrived: dict[str, float] = field(default_factory=dict)

    def put(self, kind: str, stamp: float, value: Any) -> None:
        d = self.by_stamp[kind]
        d[stamp] = value
        for old in sorted(d)[:-8]:  # a few stamps are enough to match three streams
            del d[old]
        self.arrived[kind] = time.monotonic()


class AgentNode(Node):
    """`agent` driven by ROS 2 topics. `counters` holds the malformed messages per topic,
    the decisions made and the stops (by reason), for tests and the final log line."""

    def __init__(
        self, agent: RobotAgent, params: AgentParams | None = None, **node_kw: Any
    ) -> None:
        super().__init__("hybridnav_agent", **node_kw)
        params = params or AgentParams()
        self.agent, self.p = agent, params
        self.inputs = _Inputs()
        self.goal: tuple[np.ndarray, str] | None = None
        self.odom_frame: str | None = None
        self.hfov: float | None = params.hfov_deg
        self.counters: dict[str, Any] = {"malformed": {}, "decisions": 0, "stops": {}}
        self.done = False
        self.stopped_for: str | None = None
        self._last_stamp = -math.inf
        self._prev_pose: np.ndarray | None = None
        self._motion: _Motion | None = None
        self._waiting_after = -math.inf  # act on inputs that arrived after this (cmd_vel)
        self._last_pose: np.ndarray | None = None
        self._bumped = False
        # Sensor QoS (best effort, volatile) hears every publisher, reliable or not, as a
        # camera driver's; the goal is reliable as RViz and Nav2 send it.
        q = qos_profile_sensor_data
        self.create_subscription(Image, params.rgb, lambda m: self._read("rgb", m), q)
        self.create_subscription(Image, params.depth, lambda m: self._read("depth", m), q)
        self.create_subscription(Odometry, params.odom, lambda m: self._read("odom", m), q)
        self.create_subscription(PoseStamped, params.goal, lambda m: self._read("goal", m), 10)
        self.create_subscription(
            CameraInfo, params.camera_info, lambda m: self._read("camera_info", m), q
        )
        if params.bumper:
            self.create_subscription(Bool, params.bumper, lambda m: self._read("bumper", m), q)
        self.recorder = None
        if params.record:
            from hybridnav.ros.bag import Recorder

            kinds = ("rgb", "depth", "odom", "goal", "camera_info")
            inputs = {k: getattr(params, k) for k in kinds}
            about = {"params": dataclasses.asdict(params), "kind": agent.kind,
                     "camera": dataclasses.asdict(agent.camera)}  # fmt: skip
            self.recorder = Recorder(params.record, inputs, about=about)
        self._cmd = self.create_publisher(Twist, params.cmd_vel, 10)
        self._act = self.create_publisher(Int8, params.action, 10)
        self._diag = self.create_publisher(String, params.diagnostics, 50)
        self.create_timer(0.02, self._tick)

    # -- inputs ---------------------------------------------------------------------------
    def destroy_node(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        super().destroy_node()

    def _read(self, kind: str, msg: Any) -> None:
        if self.recorder is not None and kind != "bumper":
            self.recorder.write(kind, msg, time.time_ns())
        try:
            if kind in ("rgb", "depth", "odom"):
                stamp = C.stamp_seconds(msg.header.stamp)
                if kind == "rgb":
                    value: Any = C.colour_image(msg)
                elif kind == "depth":
                    value = C.depth_image(msg)
                else:
                    value = C.odometry_pose(msg)
                    self.odom_frame = str(msg.header.frame_id)
                    self._last_pose = value
                self.inputs.put(kind, stamp, value)
            elif kind == "goal":
                xy = C.goal_point(msg)
                if self.goal is None or not np.allclose(self.goal[0], xy):
                    self.agent.reset(self.p.name)
                    self.done, self.stopped_for, self._prev_pose = False, None, None
                    self._last_stamp = -math.inf
                    self.get_logger().info(f"new goal {xy.tolist()} in {msg.header.frame_id!r}")
                self.goal = (xy, str(msg.header.frame_id))
            elif kind == "camera_info":
                if self.p.hfov_deg is None:
                    self.hfov = C.hfov_of(msg)
            elif kind == "bumper" and bool(msg.data):
                self._bumped = True
        except C.MalformedMessage as e:
            n = self.counters["malformed"].get(kind, 0) + 1
            self.counters["malformed"][kind] = n
            if n <= 3 or n % 100 == 0:
                self.get_logger().warning(f"skipped a malformed {kind} message ({n} so far): {e}")

    # -- the loop ---------------------------------------------------------------------------
    def stop(self, why: str) -> None:
        """Zero velocity, and say why once per reason."""
        self._cmd.publish(Twist())
        self._motion = None
        if self.stopped_for != why:
            self.stopped_for = why
            reason = why.split(":")[0]
            self.counters["stops"][reason] = self.counters["stops"].get(reason, 0) + 1
            self.get_logger().warning(f"stopped: {why}")
            self._diag.publish(String(data=json.dumps({"stopped": why})))

    def _stale(self, kinds: tuple[str, ...], since: float = -math.inf) -> str | None:
        """Why an input is too old, counting from `since` at the latest (a motion's start:
        the time the decision took is not the sensor's fault)."""
        now = time.monotonic()
        for k in kinds:
            t = self.inputs.arrived.get(k)
            if t is not None and now - max(t, since) > self.p.max_age:
                return f"stale input: {k} is {now - t:.2f} s old (limit {self.p.max_age:g} s)"
        return None

    def _tick(self) -> None:
        if self.done or self.goal is None:
            return
        if self._bumped:
            self._bumped = False
            self.stop("bumper pressed")
            return
        if self._motion is not None:
            self._drive()
            return
        picked = self._pick()
        if picked is None:
            why = self._stale(("rgb", "depth", "odom"))
            if why and self.p.mode == "cmd_vel":
                self.stop(why)
            return
        stamp, rgb, depth, pose = picked
        why = self._stale(("rgb", "depth", "odom"))
        if why:
            self.stop(why)
            return
        goal_xy, goal_frame = self.goal
        if goal_frame != self.odom_frame:
            self.stop(
                f"goal frame {goal_frame!r} unknown: give the goal in the odometry frame "
                f"{self.odom_frame!r} (no TF lookup here)"
            )
            return
        if not (depth > 0).any():
            self.stop("depth has no valid pixel (all zeros or NaN)")
            return
        self.stopped_for = None
        self._decide(stamp, rgb, depth, pose, goal_xy)

    def _pick(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray] | None:
        """The newest set whose three stamps agree, not acted on yet, and (after a motion)
        all of it arrived once the robot stopped."""
        b = self.inputs.by_stamp
        fresh = [
            s for s in set(b["rgb"]) & set(b["depth"]) & set(b["odom"]) if s > self._last_stamp
        ]
        if not fresh or any(self.inputs.arrived[k] < self._waiting_after for k in b):
            return None
        s = max(fresh)
        return s, b["rgb"][s], b["depth"][s], b["odom"][s]

    def _fit(self, image: np.ndarray) -> np.ndarray:
        cam = self.agent.camera
        if image.shape[:2] == (cam.height, cam.width) and (
            self.hfov is None or abs(self.hfov - cam.hfov_deg) < 0.5
        ):
            return image
        if self.hfov is None:
            raise C.MalformedMessage(
                f"a {image.shape[1]}x{image.shape[0]} image and no "
                "CameraInfo or --hfov to fit it to the trained camera"
            )
        return fit_to_camera(image, self.hfov, cam)

    def _decide(
        self,
        stamp: float,
        rgb: np.ndarray,
        depth: np.ndarray,
        pose: np.ndarray,
        goal_xy: np.ndarray,
    ) -> None:
        try:
            rgb_in, depth_in = self._fit(rgb), self._fit(depth)
        except (C.MalformedMessage, ValueError) as e:
            self.stop(f"camera: {e}")
            return
        prev = pose if self._prev_pose is None else self._prev_pose
        step = self.agent.act(
            rgb=rgb_in if self.agent.needs_rgb else None,
            depth=depth_in,
            goal=pointgoal_from_pose(goal_xy, pose),
            odometry=odometry_between(prev, pose),
        )
        self._prev_pose, self._last_stamp = pose, stamp
        self.counters["decisions"] += 1
        decision = String(data=json.dumps({
            "step": self.counters["decisions"], "stamp": stamp, "action": step.action,
            "name": step.name, "planner": step.planner, "p_neural": step.p_neural,
            "classical_action": step.classical_action, "neural_action": step.neural_action,
        }))  # fmt: skip
        self._diag.publish(decision)
        if self.recorder is not None:
            self.recorder.write("decision", decision, time.time_ns())
        # Always on the action topic: a robot's own executor (mode action) moves by it, and
        # with twists it still says when the agent called STOP and how many steps it took.
        self._act.publish(Int8(data=int(step.action)))
        if step.action == STOP:
            self._cmd.publish(Twist())
            self.done = True
            self.get_logger().info(f"STOP after {self.counters['decisions']} decisions")
            return
        if self.p.mode == "cmd_vel":
            self._motion = _Motion(int(step.action), pose.copy(), time.monotonic())

    def _drive(self) -> None:
        """One control tick of the current discrete motion, closed-loop on odometry."""
        m = self._motion
        why = self._stale(("odom",), since=m.t0)
        if why:
            self.stop(why)
            return
        pose = self._last_pose
        task = self.agent.task
        twist = Twist()
        if m.action == 1:  # forward
            left = task.forward_step - math.hypot(*(pose[:2] - m.start[:2]))
            finished = left <= self.p.distance_tolerance
            twist.linear.x = min(self.p.linear_speed, max(0.02, _GAIN * left))
        else:
            target = math.radians(task.turn_angle) * (1 if m.action == 2 else -1)
            turned = math.atan2(math.sin(pose[2] - m.start[2]), math.cos(pose[2] - m.start[2]))
            left = target - turned
            finished = abs(left) <= self.p.angle_tolerance
            twist.angular.z = math.copysign(
                min(self.p.angular_speed, max(0.05, _GAIN * abs(left))), left
            )
        if finished or time.monotonic() - m.t0 > self.p.move_timeout:
            self._cmd.publish(Twist())
            self._motion = None
            self._waiting_after = time.monotonic()  # act on what is seen after stopping
            return
        self._cmd.publish(twist)


def replay(path: str | Path, agent: RobotAgent) -> dict[str, Any]:
    """Feed a recording's inputs, in the order they arrived, to a node around `agent` (with
    the recording's settings) and compare its decisions with the recorded ones: how many
    agree, and the first steps where they do not."""
    import rclpy

    from hybridnav.ros.bag import about, read

    records, info = read(path), about(path)
    params = AgentParams(**{**info["params"], "record": "", "max_age": 1e9})
    recorded = [json.loads(m.data) for k, _, m in records if k == "decision"]
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = AgentNode(agent, params, context=ctx)
    new: list[dict] = []

    def keep(msg: String) -> None:
        d = json.loads(msg.data)
        if "step" in d:
            new.append(d)

    node._diag.publish = keep
    try:
        for kind, _, msg in records:
            if kind != "decision":
                node._read(kind, msg)
                node._motion = None  # no odometry follows a motion in a replay: act at once
                node._waiting_after = -math.inf
                node._tick()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    keys = ("action", "planner", "classical_action", "neural_action")
    differ = [i for i, (a, b) in enumerate(zip(recorded, new, strict=False))
              if any(a.get(k) != b.get(k) for k in keys)]  # fmt: skip
    return {"recorded": len(recorded), "replayed": len(new),
            "same": min(len(recorded), len(new)) - len(differ),
            "first_differences": [{"step": i + 1, "recorded": recorded[i], "replayed": new[i]}
                                  for i in differ[:5]]}  # fmt: skip
