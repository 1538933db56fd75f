"""Frames and goal vectors follow Habitat's conventions (x right, y up, -z forward)."""

import math

import numpy as np
import pytest

from hybridnav.geometry import (
    Pose2D,
    look_at_view,
    pointgoal_polar,
    quat_rotate,
    quat_to_yaw,
    wrap_angle,
    yaw_to_quat,
)


def test_yaw_zero_faces_minus_z_and_positive_yaw_turns_left():
    assert np.allclose(Pose2D((0, 0, 0), 0.0).forward(), [0, 0, -1])
    # Turning left (counter-clockwise seen from above) from -z faces -x.
    assert np.allclose(Pose2D((0, 0, 0), math.pi / 2).forward(), [-1, 0, 0])


@pytest.mark.parametrize("yaw", [-3.0, -1.0, 0.0, 0.4, 2.9])
def test_quaternion_round_trip(yaw):
    q = yaw_to_quat(yaw)
    assert math.isclose(quat_to_yaw(q), yaw, abs_tol=1e-9)
    assert np.allclose(quat_rotate(q, [0, 0, -1]), Pose2D((0, 0, 0), yaw).forward())


def test_pointgoal_phi_positive_to_the_left():
    pose = Pose2D((1.0, 0.0, 2.0), 0.0)
    rho, phi = pointgoal_polar(pose, np.array([0.0, 0.0, 2.0]))  # 1 m to the agent's left
    assert math.isclose(rho, 1.0) and math.isclose(phi, math.pi / 2)
    rho, phi = pointgoal_polar(pose, np.array([1.0, 0.0, -1.0]))  # 3 m straight ahead
    assert math.isclose(rho, 3.0) and abs(phi) < 1e-12


def test_agent_world_round_trip():
    pose = Pose2D((0.3, 0.0, -1.2), 0.7)
    pts = np.random.default_rng(0).normal(size=(5, 3))
    assert np.allclose(pose.agent_to_world(pose.world_to_agent(pts)), pts)


def test_view_matrix_puts_forward_points_on_minus_z():
    eye = np.array([1.0, 0.88, 1.0])
    yaw = 0.6
    ahead = eye + 2.0 * Pose2D(tuple(eye), yaw).forward()
    cam = look_at_view(eye, yaw) @ np.r_[ahead, 1.0]
    assert np.allclose(cam[:3], [0, 0, -2.0])


def test_wrap_angle_and_bad_quaternion():
    assert math.isclose(wrap_angle(3 * math.pi / 2), -math.pi / 2)
    assert math.isclose(wrap_angle(-math.pi), math.pi)
    with pytest.raises(ValueError, match="not a rotation"):
        quat_rotate(np.zeros(4), np.array([1.0, 0, 0]))
