"""ROS 2 messages to the arrays `hybridnav.robot` takes, and back.

Frames: a robot's odometry frame is ROS's (REP 103: x forward, y left, theta counter-
clockwise). Our simulator's scene frame is Habitat's (x right, y up, -z forward), and a
simulated robot's odometry frame is that frame rotated: x_odom = -z, y_odom = -x, theta =
the scene yaw (the convention of `hybridnav.scenes.occupancy_map`).

Every reader raises `MalformedMessage` with the reason; the nodes log it, skip the message
and count it, and never let it end the node.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Quaternion
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, Image

from hybridnav.sim.render import CameraSpec

_COLOUR = {
    "rgb8": (3, [0, 1, 2]),
    "bgr8": (3, [2, 1, 0]),
    "rgba8": (4, [0, 1, 2]),
    "bgra8": (4, [2, 1, 0]),
    "mono8": (1, [0, 0, 0]),
}


class MalformedMessage(ValueError):
    """A message that cannot be used as it is; the text says why."""


def stamp_seconds(stamp: Time) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def stamp_of(seconds: float) -> Time:
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _rows(msg: Image, channels: int, itemsize: int) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise MalformedMessage(f"image of {w}x{h} pixels")
    if step < w * channels * itemsize:
        raise MalformedMessage(f"row step {step} < {w} pixels x {channels * itemsize} bytes")
    data = np.frombuffer(bytes(msg.data), np.uint8)
    if data.size != h * step:
        raise MalformedMessage(f"{data.size} bytes of data for {h} rows of {step}")
    return data.reshape(h, step)[:, : w * channels * itemsize]


def colour_image(msg: Image) -> np.ndarray:
    """RGB uint8 (H, W, 3) from an rgb8 / bgr8 / rgba8 / bgra8 / mono8 image."""
    enc = str(msg.encoding).lower()
    if enc not in _COLOUR:
        raise MalformedMessage(
            f"colour encoding {msg.encoding!r}; give one of {', '.join(_COLOUR)}"
        )
    ch, order = _COLOUR[enc]
    rows = _rows(msg, ch, 1).reshape(int(msg.height), int(msg.width), ch)
    return np.ascontiguousarray(rows[:, :, order])


def depth_image(msg: Image) -> np.ndarray:
    """Metres, float32 (H, W), 0 where the sensor has no reading, from 16UC1 millimetres
    (a RealSense's aligned depth) or 32FC1 metres. NaN and inf become 0 (no reading)."""
    enc = str(msg.encoding).upper()
    if enc in ("16UC1", "MONO16"):
        raw = _rows(msg, 1, 2).copy().view(">u2" if msg.is_bigendian else "<u2")
        d = raw.astype(np.float32) / 1000.0
    elif enc == "32FC1":
        d = _rows(msg, 1, 4).copy().view(">f4" if msg.is_bigendian else "<f4").astype(np.float32)
        d = np.where(np.isfinite(d), d, 0.0).astype(np.float32)
    else:
        raise MalformedMessage(f"depth encoding {msg.encoding!r}; give 16UC1 (mm) or 32FC1 (m)")
    return d.reshape(int(msg.height), int(msg.width))


def image_message(array: np.ndarray, encoding: str, stamp: Time, frame: str) -> Image:
    """An Image of `array`: rgb8 (H, W, 3) uint8, 32FC1 float metres or 16UC1 millimetres."""
    a = np.ascontiguousarray(array)
    if encoding == "rgb8":
        a = a.astype(np.uint8)
        ch = 3
    elif encoding == "32FC1":
        a, ch = a.astype("<f4"), 1
    elif encoding == "16UC1":
        a, ch = np.clip(np.rint(a * 1000.0), 0, 65535).astype("<u2"), 1
    else:
        raise ValueError(f"encoding {encoding!r}")
    msg = Image()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    msg.height, msg.width = int(a.shape[0]), int(a.shape[1])
    msg.encoding, msg.is_bigendian = encoding, 0
    msg.step = int(a.shape[1] * ch * a.dtype.itemsize)
    msg.data = a.tobytes()
    return msg


def camera_info(camera: CameraSpec, stamp: Time, frame: str) -> CameraInfo:
    """A pinhole CameraInfo for `camera` (square pixels, principal point at the centre)."""
    w, h = camera.width, camera.height
    f = 0.5 * w / math.tan(math.radians(camera.hfov_deg) / 2.0)
    msg = CameraInfo()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    msg.width, msg.height, msg.distortion_model = w, h, "plumb_bob"
    msg.d = [0.0] * 5
    msg.k = [f, 0.0, w / 2.0, 0.0, f, h / 2.0, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [f, 0.0, w / 2.0, 0.0, 0.0, f, h / 2.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def hfov_of(info: CameraInfo) -> float:
    """Horizontal field of view in degrees from a CameraInfo's K (fx) and width."""
    fx, w = float(info.k[0]), int(info.width)
    if not (fx > 0 and w > 0 and math.isfinite(fx)):
        raise MalformedMessage(f"CameraInfo with fx {fx} and width {w}")
    return math.degrees(2.0 * math.atan(w / (2.0 * fx)))


def _yaw(q: Quaternion) -> float:
    n = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if not (n > 1e-9 and math.isfinite(n)):
        raise MalformedMessage(f"orientation quaternion of norm {n}")
    x, y, z, w = q.x / n, q.y / n, q.z / n, q.w / n
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _quat(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def odometry_pose(msg: Odometry) -> np.ndarray:
    """(x, y, theta) of the robot in the odometry frame."""
    p = msg.pose.pose
    out = np.array([p.position.x, p.position.y, _yaw(p.orientation)], np.float64)
    if not np.isfinite(out).all():
        raise MalformedMessage(f"odometry pose {out.tolist()}")
    return out


def goal_point(msg: PoseStamped) -> np.ndarray:
    """(x, y) of a goal pose (its frame is the caller's to check)."""
    out = np.array([msg.pose.position.x, msg.pose.position.y], np.float64)
    if not np.isfinite(out).all():
        raise MalformedMessage(f"goal position {out.tolist()}")
    return out


def odometry_message(pose: np.ndarray, stamp: Time, frame: str, child: str) -> Odometry:
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, frame, child
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(pose[0]), float(pose[1])
    msg.pose.pose.orientation = _quat(float(pose[2]))
    return msg


def goal_message(xy: np.ndarray, stamp: Time, frame: str) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    msg.pose.position.x, msg.pose.position.y = float(xy[0]), float(xy[1])
    msg.pose.orientation.w = 1.0
    return msg


def scene_to_odom(position: np.ndarray, yaw: float) -> np.ndarray:
    """A scene pose (x, y, z position, yaw) as (x, y, theta) in the simulated robot's
    odometry frame."""
    return np.array([-float(position[2]), -float(position[0]), float(yaw)], np.float64)
