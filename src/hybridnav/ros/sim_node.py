"""Our simulator as a ROS 2 robot: one episode's camera, depth, odometry and goal on topics.

`hybridnav ros sim` publishes what a robot would (colour, depth with the chosen noise and
CameraInfo from our renderer, odometry, the goal on /goal_pose) and executes discrete
actions from a topic, one per observation, with the evaluation's seeds: an agent node
driving it takes the actions the in-process evaluation of the same episode takes. When the
episode ends it publishes the outcome (success, SPL, steps) as JSON. This is how the whole
loop is tested without a robot, and how a user checks their topic wiring first.

Every message of one step carries the same stamp, the step's simulated time, so that the
agent acts once per step on a matching set. Topics are reliable and keep their last
message for late joiners (transient local), so start order does not matter.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Int8, String

from hybridnav.ros import convert as C
from hybridnav.sim.env import PointNavEnv
from hybridnav.sim.episodes import Episode, episode_seed

STEP_SECONDS = 0.1  # simulated time between two steps' stamps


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
    ) -> None:
        super().__init__("hybridnav_sim")
        self.env, self.episode, self.topics = env, episode, topics
        self.depth_encoding = depth_encoding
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
        # Sensor subscribers are best effort: a lost frame is sent again until acted on.
        self.create_timer(0.5, lambda: None if self.done else self._publish())
        self.obs, self.info = env.reset(
            seed=episode_seed(seed, episode.episode_id), options={"episode": episode}
        )
        self.steps, self.actions, self.done = 0, [], False
        self.outcome: dict[str, Any] | None = None
        g = env.goal
        self._goal = np.array([-g[2], -g[0]])  # the goal in the odometry frame
        self._publish()

    def _publish(self) -> None:
        t = C.stamp_of(self.steps * STEP_SECONDS)
        tp = self.topics
        pose = self.env.agent.pose
        self._pub["goal"].publish(C.goal_message(self._goal, t, tp.odom_frame))
        self._pub["odom"].publish(
            C.odometry_message(
                C.scene_to_odom(pose.position, pose.yaw), t, tp.odom_frame, tp.base_frame
            )
        )
        self._pub["info"].publish(C.camera_info(self.env.camera, t, tp.camera_frame))
        self._pub["rgb"].publish(C.image_message(self.obs["rgb"], "rgb8", t, tp.camera_frame))
        self._pub["depth"].publish(
            C.image_message(self.obs["depth_metres"], self.depth_encoding, t, tp.camera_frame)
        )

    def _on_action(self, msg: Int8) -> None:
        a = int(msg.data)
        if self.done:
            self.get_logger().warning(f"action {a} after the episode ended: ignored")
            return
        if a not in (0, 1, 2, 3):
            self.get_logger().warning(f"action {a} is not 0..3 (STOP, FORWARD, LEFT, RIGHT)")
            return
        self.obs, _r, term, trunc, self.info = self.env.step(a)
        self.steps += 1
        self.actions.append(a)
        if term or trunc:
            self.done = True
            i = self.info
            self.outcome = {
                "episode_id": self.episode.episode_id,
                "success": bool(i["success"]),
                "spl": float(i["spl"]),
                "steps": int(i["steps"]),
                "distance_to_goal": float(i["distance_to_goal"]),
                "actions": "".join(map(str, self.actions)),
            }
            self._pub["outcome"].publish(String(data=json.dumps(self.outcome)))
            self.get_logger().info(
                f"episode {self.episode.episode_id} ended: {json.dumps(self.outcome)}"
            )
        self._publish()


def run_sim(
    env: PointNavEnv,
    episode: Episode,
    seed: int = 0,
    topics: SimTopics = SimTopics(),
    linger: float = 2.0,
    timeout: float | None = None,
) -> dict[str, Any] | None:
    """Spin a SimRobot until its episode ends (and `linger` seconds more, so the outcome
    reaches its subscribers) or `timeout` seconds pass; returns the outcome or None."""
    import time

    rclpy.init()
    node = SimRobot(env, episode, seed, topics)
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
