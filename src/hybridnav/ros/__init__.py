"""ROS 2 on the robot seam: the trained agent as a node, and our simulator as a robot.

`hybridnav.robot` takes plain arrays and returns an action; this package wires it to the
topics a ROS 2 robot speaks (`agent_node`) and makes the simulator speak them too
(`sim_node`), so the whole loop runs, and is tested, with no robot. It needs the optional
extra: ``pip install -e '.[ros]'`` (rclpy and the message packages, as wheels).
"""

from __future__ import annotations

INSTALL = "pip install -e '.[ros]'"


def require_ros() -> None:
    """Raise a clear error when ROS 2's Python client library is not installed."""
    try:
        import rclpy  # noqa: F401
        from nav_msgs.msg import Odometry  # noqa: F401
        from sensor_msgs.msg import Image  # noqa: F401
    except ImportError as e:
        raise RuntimeError(
            f"hybridnav's ROS 2 nodes need rclpy and the message packages ({e.name} is "
            f"missing): {INSTALL}"
        ) from None
