"""The agent node's settings, apart from the node so that the CLI can show their defaults
without ROS installed."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

TOPICS = ("rgb", "depth", "camera_info", "odom", "goal", "cmd_vel", "action", "diagnostics")


@dataclass(frozen=True)
class AgentParams:
    """Topic names (defaults: a RealSense on ROS 2, as a LoCoBot's), the motion mode and
    the safety limits."""

    rgb: str = "/camera/color/image_raw"
    depth: str = "/camera/aligned_depth_to_color/image_raw"
    camera_info: str = "/camera/color/camera_info"
    odom: str = "/odom"
    goal: str = "/goal_pose"
    cmd_vel: str = "/cmd_vel"
    action: str = "/hybridnav/action"
    diagnostics: str = "/hybridnav/diagnostics"
    bumper: str = ""  # a std_msgs/Bool topic; empty: none
    mode: str = "cmd_vel"  # or "action": the raw action id on `action`
    max_age: float = 1.0  # seconds an input may be old when the agent acts or moves
    hfov_deg: float | None = None  # the camera's; None: from CameraInfo (or the trained one)
    name: str = ""  # keys π^n's and π^h's sampling (the evaluation uses the episode id)
    record: str = ""  # a new folder: a rosbag2 of the inputs and decisions; empty: none
    linear_speed: float = 0.2  # m/s
    angular_speed: float = 0.5  # rad/s
    move_timeout: float = 5.0  # seconds one discrete motion may take
    # How near the commanded 0.25 m and 10 degrees a motion ends: in tight rooms a degree
    # a turn adds up to paths the planners did not choose.
    distance_tolerance: float = 0.005  # m
    angle_tolerance: float = math.radians(0.5)

    def __post_init__(self) -> None:
        if self.mode not in ("cmd_vel", "action"):
            raise ValueError(f"mode {self.mode!r}: cmd_vel (twists) or action (raw action ids)")
        for k in ("max_age", "linear_speed", "angular_speed", "move_timeout"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and v > 0 and math.isfinite(v)):
                raise ValueError(f"{k} must be a positive number, got {v!r}")


def topic_defaults() -> dict[str, str]:
    """Each topic setting and its default (a RealSense on ROS 2; docs/robot.md maps robots)."""
    return {f.name: f.default for f in fields(AgentParams) if f.name in TOPICS}
