"""Our simulator as a ROS 2 robot: one episode's camera, depth, odometry and goal on topics.

`hybridnav ros sim` publishes what a robot would (colour, depth with the chosen noise and
CameraInfo from our renderer, odometry, the goal on /goal_pose) and moves as told:

* `mode="action"`: one discrete action from /hybridnav/action per observation, with the
  evaluation's seeds, so that an agent node driving it takes the actions the in-process
  evaluation of the same episode takes;
* `mode="cmd_vel"`: /cmd_vel twists integrated at `rate` Hz through the agent's collision
  model (`PointNavEnv.drive`), publishing a new observation every tick; the agent's STOP on
  /hybridnav/action ends the episode, as its decisions there count towards the step limit.

When the episode ends it publishes the outcome (success, SPL, steps) as JSON. This is how
the whole loop is tested without a robot, and how a user checks their topic wiring first.
Every message of one observation carries the same stamp (simulated time), so the agent
acts on a matching set. Topics are reliable and keep their last message for late joiners
(transient local), so start order does not matter.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Int8, String

from hybridnav.ros import convert as C
from hybridnav.sim.env import PointNavEnv
from hybridnav.sim.episodes import Episode, episode_seed

STEP_SECONDS = 0.1  # simulated time between two steps' stamps (action mode)
MAX_LINEAR, MAX_ANGULAR = 0.5, 2.0  # m/s, rad/s: what the simulated base can do
TWIST_TIMEOUT = 0.5  # seconds after which an old twist no longer drives the base


def latched(depth: int = 1) -> QoSProfile:
    """Reliable, keeping the last `depth` messages for subscribers that join late."""
    return QoSProfile(
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


@dataclass(frozen=True)
class SimTopics:
    rgb: str = "/camera/color/image_raw"
    depth: str = "/camera/aligned_depth_to_color/image_raw"
    camera_info: str = "/camera/color/camera_info"
    odom: str = "/odom"
    goal: str = "/goal_pose"
    action: str = "/hybridnav/action"
    cmd_vel: str = "/cmd_vel"
    outcome: str = "/hybridnav/outcome"
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    camera_frame: str = "camera_color_optical_frame"


class SimRobot(Node):
    """One episode of `env` as a robot. `seed` is the evaluation's run seed: the episode's
    noise is `episode_seed(seed, episode_id)`, as in `evaluate`."""

    def __init__(
        self,
        env: PointNavEnv,
        episode: Episode,
        seed: int = 0,
        topics: SimTopics = SimTopics(),
        depth_encoding: str = "32FC1",
        mode: str = "action",
        rate: float = 20.0,
    ) -> None:
        super().__init__("hybridnav_sim")
        if mode not in ("action", "cmd_vel"):
            raise ValueError(f"mode {mode!r}: action (discrete actions) or cmd_vel (twists)")
        if not (rate > 0 and math.isfinite(rate)):
            raise ValueError(f"rate must be a positive number of Hz, got {rate}")
        self.env, self.episode, self.topics, self.mode = env, episode, topics, mode
        self.depth_encoding, self.dt = depth_encoding, 1.0 / rate
        q = latched()
        self._pub = {
            "rgb": self.create_publisher(Image, topics.rgb, q),
            "depth": self.create_publisher(Image, topics.depth, q),
            "info": self.create_publisher(CameraInfo, topics.camera_info, q),
            "odom": self.create_publisher(Odometry, topics.odom, q),
            "goal": self.create_publisher(PoseStamped, topics.goal, q),
            "outcome": self.create_publisher(String, topics.outcome, q),
        }
        self.create_subscription(Int8, topics.action, self._on_action, 10)
        self.obs, self.info = env.reset(
            seed=episode_seed(seed, episode.episode_id), options={"episode": episode}
        )
        self.steps, self.actions, self.done = 0, [], False
        self.sim_time, self._ticks = 0.0, 0
        self.outcome: dict[str, Any] | None = None
        self._goal = C.scene_to_odom(env.goal, 0.0)[:2]  # the goal in the odometry frame
        self._twist, self._twist_at = Twist(), -math.inf
        if mode == "cmd_vel":
            self.create_subscription(Twist, topics.cmd_vel, self._on_twist, 10)
            self.create_timer(self.dt, self._integrate)
        else:  # sensor subscribers are best effort: a lost frame is sent again until acted on
            self.create_timer(0.5, lambda: None if self.done else self._publish())
        self._publish()

    def _publish(self) -> None:
        t = C.stamp_of(self.sim_time)
        tp = self.topics
        pose = self.env.agent.pose
        self._pub["goal"].publish(C.goal_message(self._goal, t, tp.odom_frame))
        odom = C.odometry_message(C.scene_to_odom(pose.position, pose.yaw), t, tp.odom_frame,
                                  tp.base_frame)  # fmt: skip
        self._pub["odom"].publish(odom)
        self._pub["info"].publish(C.camera_info(self.env.camera, t, tp.camera_frame))
        self._pub["rgb"].publish(C.image_message(self.obs["rgb"], "rgb8", t, tp.camera_frame))
        depth = C.image_message(self.obs["depth_metres"], self.depth_encoding, t, tp.camera_frame)
        self._pub["depth"].publish(depth)

    def _on_twist(self, msg: Twist) -> None:
        self._twist, self._twist_at = msg, time.monotonic()

    def _integrate(self) -> None:
        """One control tick: the newest twist (zero once it is old) through the body."""
        if self.done:
            return
        tw = self._twist if time.monotonic() - self._twist_at < TWIST_TIMEOUT else Twist()
        v = float(np.clip(tw.linear.x, -MAX_LINEAR, MAX_LINEAR))
        w = float(np.clip(tw.angular.z, -MAX_ANGULAR, MAX_ANGULAR))
        if math.isfinite(v) and math.isfinite(w):
            self.obs, self.info = self.env.drive(v * self.dt, w * self.dt)
        self._ticks += 1
        self.sim_time = self._ticks * self.dt  # counted, not summed: stamps never drift
        self._publish()

    def _on_action(self, msg: Int8) -> None:
        a = int(msg.data)
        if self.done:
            self.get_logger().warning(f"action {a} after the episode ended: ignored")
            return
        if a not in (0, 1, 2, 3):
            self.get_logger().warning(f"action {a} is not 0..3 (STOP, FORWARD, LEFT, RIGHT)")
            return
        self.actions.append(a)
        if self.mode == "action" or a == 0:
            self.obs, _r, term, trunc, self.info = self.env.step(a)
            self.steps += 1
        else:  # the twists do the moving; the decision counts towards the step limit
            self.steps += 1
            term, trunc = False, self.steps >= self.env.config.max_steps
        if self.mode == "action":
            self.sim_time = self.steps * STEP_SECONDS
        if term or trunc:
            self._end()
        self._publish()

    def _end(self) -> None:
        self.done = True
        i = self.info
        self.outcome = {
            "episode_id": self.episode.episode_id, "mode": self.mode,
            "success": bool(i["success"]), "spl": float(i["spl"]),
            "steps": self.steps, "distance_to_goal": float(i["distance_to_goal"]),
            "path_length": float(i["path_length"]), "collisions": int(i["collisions"]),
            "actions": "".join(map(str, self.actions)),
        }  # fmt: skip
        self._pub["outcome"].publish(String(data=json.dumps(self.outcome)))
        self.get_logger().info(f"episode {self.episode.episode_id} ended: "
                               f"{json.dumps(self.outcome)}")  # fmt: skip


def run_sim(
    env: PointNavEnv,
    episode: Episode,
    seed: int = 0,
    topics: SimTopics = SimTopics(),
    mode: str = "action",
    linger: float = 2.0,
    timeout: float | None = None,
) -> dict[str, Any] | None:
    """Spin a SimRobot until its episode ends (and `linger` seconds more, so the outcome
    reaches its subscribers) or `timeout` seconds pass; returns the outcome or None."""
    rclpy.init()
    node = SimRobot(env, episode, seed, topics, mode=mode)
    t0, ended = time.monotonic(), None
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
            now = time.monotonic()
            if node.done and ended is None:
                ended = now
            if ended is not None and now - ended > linger:
                break
            if timeout is not None and now - t0 > timeout:
                node.get_logger().error(f"no end after {timeout} s (steps {node.steps})")
                break
    except KeyboardInterrupt:
        pass
    finally:
        out = node.outcome
        node.destroy_node()
        rclpy.try_shutdown()
    return out
