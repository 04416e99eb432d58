"""Rigid poses and the tool frame (``geometry.py``) against values worked out by hand, and the
quaternions against PyBullet's own conversion."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from toolgrasp_cli.geometry import (
    Pose,
    ToolPose,
    quat_from_matrix,
    rot_x,
    rot_y,
    rot_z,
    tool_rotations,
)

X, Y, Z = np.eye(3)
H = math.sqrt(0.5)


def test_elementary_rotations_turn_the_axes_right_handed() -> None:
    """A quarter turn about each axis takes the next axis to the one after it (x->y about z,
    y->z about x, z->x about y); a positive pitch turns +x downwards, as the tool's tip goes."""
    assert np.allclose(rot_z(math.pi / 2) @ X, Y)
    assert np.allclose(rot_x(math.pi / 2) @ Y, Z)
    assert np.allclose(rot_y(math.pi / 2) @ Z, X)
    assert np.allclose(rot_y(math.pi / 6) @ X, [math.cos(math.pi / 6), 0.0, -0.5])
    assert np.allclose(rot_z(0.3) @ rot_z(-0.3), np.eye(3))
    for R in (rot_x(0.4), rot_y(-1.1), rot_z(2.5)):
        assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("R", "quat"),
    [
        (np.eye(3), (0.0, 0.0, 0.0, 1.0)),  # trace > 0
        (rot_z(math.pi / 2), (0.0, 0.0, H, H)),
        (rot_x(math.pi), (1.0, 0.0, 0.0, 0.0)),  # trace -1: the x, y and z branches
        (rot_y(math.pi), (0.0, 1.0, 0.0, 0.0)),
        (rot_z(math.pi), (0.0, 0.0, 1.0, 0.0)),
    ],
)
def test_quaternion_of_known_rotations(R: np.ndarray, quat: tuple[float, ...]) -> None:
    assert np.allclose(quat_from_matrix(R), quat)


def test_quaternions_agree_with_pybullet() -> None:
    """Random rotations (many near half turns, where the branches switch): the quaternion gives
    back the same matrix through PyBullet, and it is PyBullet's own quaternion up to sign."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        euler = rng.uniform(-math.pi, math.pi, 3)
        if rng.random() < 0.3:
            euler[rng.integers(3)] = math.pi - 1e-3
        R = rot_z(euler[2]) @ rot_y(euler[1]) @ rot_x(euler[0])
        q = np.array(quat_from_matrix(R))
        assert np.linalg.norm(q) == pytest.approx(1.0)
        assert np.allclose(np.reshape(pb.getMatrixFromQuaternion(q.tolist()), (3, 3)), R)
        ref = np.array(pb.getQuaternionFromEuler(euler.tolist()))
        assert np.allclose(q, ref, atol=1e-9) or np.allclose(q, -ref, atol=1e-9)


def test_pose_transform_compose_and_inverse() -> None:
    a = Pose.from_matrix([1.0, 2.0, 3.0], rot_z(math.pi / 2))
    assert np.allclose(a.transform([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), [[1, 3, 3], [1, 2, 3]])
    assert np.allclose(a.inverse().transform([[1.0, 3.0, 3.0]]), [[1, 0, 0]])
    assert np.allclose(a.inverse().p, [-2.0, 1.0, -3.0])  # -R^T p
    b = Pose.from_matrix([1.0, 0.0, 0.0], rot_x(math.pi / 2))
    ab = a.compose(b)
    assert np.allclose(ab.p, [1.0, 3.0, 3.0])
    assert np.allclose(ab.R, rot_z(math.pi / 2) @ rot_x(math.pi / 2))
    # b's y axis is its parent's z; through a, still z (a turns about z only)
    assert np.allclose(ab.R @ Y, Z)
    pts = np.array([[0.1, -0.2, 0.3], [1.0, 1.0, 1.0]])
    assert np.allclose(ab.transform(pts), a.transform(b.transform(pts)))
    ident = a.compose(a.inverse())
    assert np.allclose(ident.p, 0.0) and np.allclose(ident.R, np.eye(3))
    assert a.quat == pytest.approx((0.0, 0.0, H, H))
    assert isinstance(a.position, tuple) and hash(a) == hash(Pose.from_matrix(a.p, a.R))


def test_tool_pose_axes() -> None:
    """Yaw a quarter turn, pitch 30 deg: the tool points along +y, 30 deg down; its handle end
    lies ``length`` behind the tip, up and towards -y. Roll 90 deg stands it on edge: its width
    (y_T) vertical, its thickness (z_T) horizontal."""
    t = ToolPose(0.2, 0.1, 0.05, math.pi / 2, math.pi / 6, 0.0, contact=True)
    x_t = t.rotation() @ X
    assert np.allclose(x_t, [0.0, math.cos(math.pi / 6), -0.5])
    handle = t.pose().transform([[-0.16, 0.0, 0.0]])[0]
    assert np.allclose(handle, [0.2, 0.1 - 0.16 * math.cos(math.pi / 6), 0.05 + 0.16 * 0.5])
    assert np.allclose(t.tip, [0.2, 0.1, 0.05]) and t.contact and not t.press
    assert t.as_list() == [0.2, 0.1, 0.05, math.pi / 2, math.pi / 6, 0.0]
    edge = ToolPose(0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2).rotation()
    assert np.allclose(edge @ Y, Z) and np.allclose(edge @ Z, -Y) and np.allclose(edge @ X, X)
    t2 = ToolPose(0.0, 0.0, 0.0, 0.4, -0.2, 0.9)
    assert np.allclose(t2.rotation(), rot_z(0.4) @ rot_y(-0.2) @ rot_x(0.9))


def test_tool_rotations_in_one_pass_are_each_tool_poses_rotation() -> None:
    """The batched rotations of a tool sweep equal ``ToolPose.rotation`` pose by pose."""
    rng = np.random.default_rng(2)
    angles = rng.uniform(-math.pi, math.pi, size=(50, 3))
    got = tool_rotations(angles[:, 0], angles[:, 1], angles[:, 2])
    for (yaw, pitch, roll), R in zip(angles, got, strict=True):
        want = ToolPose(0.0, 0.0, 0.0, float(yaw), float(pitch), float(roll)).rotation()
        np.testing.assert_allclose(R, want, atol=1e-12)
