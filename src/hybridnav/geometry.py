"""Poses, quaternions and frames, in Habitat's conventions.

World and agent frames: x right, y up, -z forward. A heading (yaw) is a rotation
about +y; yaw 0 looks along -z, positive yaw turns to the left (counter-clockwise
seen from above). Quaternions are stored as [x, y, z, w], as Habitat's datasets do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

UP = np.array([0.0, 1.0, 0.0])
FORWARD = np.array([0.0, 0.0, -1.0])


def wrap_angle(angle: float) -> float:
    """Angle in (-pi, pi], so that differences of headings compare sensibly."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def yaw_to_quat(yaw: float) -> np.ndarray:
    """Quaternion [x, y, z, w] of a rotation by `yaw` radians about +y."""
    return np.array([0.0, math.sin(yaw / 2.0), 0.0, math.cos(yaw / 2.0)])


def quat_to_yaw(q: np.ndarray | list[float]) -> float:
    """Heading of a quaternion [x, y, z, w], projecting out any tilt.

    Computed from where the quaternion sends the forward axis, so that datasets
    with slightly non-planar rotations still give the heading the agent sees.
    """
    f = quat_rotate(np.asarray(q, dtype=float), FORWARD)
    return math.atan2(-f[0], -f[2])


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vector(s) v (..., 3) by the unit quaternion q = [x, y, z, w]."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {q.tolist()} is not a rotation (norm {n})")
    x, y, z, w = q / n
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def yaw_matrix(yaw: float) -> np.ndarray:
    """3x3 rotation about +y by `yaw` (agent frame -> world frame)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class Pose2D:
    """Where an agent stands: floor position (world, metres) and heading (radians)."""

    position: tuple[float, float, float]
    yaw: float

    @property
    def xyz(self) -> np.ndarray:
        return np.asarray(self.position, dtype=float)

    def forward(self) -> np.ndarray:
        """Unit vector the agent faces, in the world frame."""
        return yaw_matrix(self.yaw) @ FORWARD

    def world_to_agent(self, points: np.ndarray) -> np.ndarray:
        """Express world points (..., 3) in the agent frame (x right, y up, -z forward)."""
        return (np.asarray(points, dtype=float) - self.xyz) @ yaw_matrix(self.yaw)

    def agent_to_world(self, points: np.ndarray) -> np.ndarray:
        """Express agent-frame points (..., 3) in the world frame."""
        return np.asarray(points, dtype=float) @ yaw_matrix(self.yaw).T + self.xyz


def pointgoal_polar(pose: Pose2D, goal: np.ndarray) -> tuple[float, float]:
    """Habitat's `pointgoal_with_gps_compass`: (rho, phi), phi positive to the left."""
    local = pose.world_to_agent(np.asarray(goal, dtype=float))
    rho = math.hypot(local[0], local[2])
    phi = math.atan2(-local[0], -local[2])
    return rho, phi


def look_at_view(eye: np.ndarray, yaw: float, pitch: float = 0.0) -> np.ndarray:
    """4x4 world->camera matrix (OpenGL: camera looks along -z) for a yawed, pitched eye."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    # camera->world rotation: yaw about y, then pitch about the camera's x.
    r_yaw = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    r_pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    r = r_yaw @ r_pitch
    view = np.eye(4)
    view[:3, :3] = r.T
    view[:3, 3] = -r.T @ np.asarray(eye, dtype=float)
    return view
