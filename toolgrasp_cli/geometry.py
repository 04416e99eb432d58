"""Rigid poses, boxes and the tool's frame: plain numpy, shared by physics, the arm model, grasping
and the dataset layer (which logs the shelf's boxes without depending on the world).

Tool frame ``T`` (docs/design.md): origin at the centre of the tool's tip end face; ``+x_T`` runs
along the tool from the handle to the tip (the body occupies ``x_T in [-length, 0]``); ``y_T``
across its 30 mm width; ``z_T`` across its 5 mm thickness. The silicone tip pad is the last
``tip_length`` of the tool. A tool pose is given as the tip position plus yaw (about shelf ``z``),
pitch (positive = tip down) and roll (about ``x_T``; 0 = lying flat, pi/2 = standing on edge):
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


def rot_x(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tool_rotations(
    yaw: NDArray[np.float64], pitch: NDArray[np.float64], roll: NDArray[np.float64]
) -> NDArray[np.float64]:
    """:meth:`ToolPose.rotation` (``Rz(yaw) @ Ry(pitch) @ Rx(roll)``) for arrays of angles
    (K,) -> (K, 3, 3), in one numpy pass (a tool sweep's intermediate poses)."""
    cz, sz, cy, sy, cx, sx = (
        np.cos(yaw),
        np.sin(yaw),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(roll),
        np.sin(roll),
    )
    return np.stack(
        [
            np.stack([cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx], axis=-1),
            np.stack([sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx], axis=-1),
            np.stack([-sy, cy * sx, cy * cx], axis=-1),
        ],
        axis=-2,
    )


def quat_from_matrix(R: ArrayLike) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w), PyBullet's order, from a rotation matrix."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return (float(x), float(y), float(z), float(w))


@dataclass(frozen=True)
class BoxGeom:
    """An axis-aligned box: centre and half extents (m) in the shelf frame."""

    name: str
    center: tuple[float, float, float]
    half: tuple[float, float, float]

    @property
    def lo(self) -> NDArray[np.float64]:
        return np.asarray(self.center) - np.asarray(self.half)

    @property
    def hi(self) -> NDArray[np.float64]:
        return np.asarray(self.center) + np.asarray(self.half)


@dataclass(frozen=True)
class Pose:
    """A rigid pose: position (m) and rotation matrix, in the shelf frame."""

    position: tuple[float, float, float]
    rotation: tuple[tuple[float, ...], ...]

    @classmethod
    def from_matrix(cls, position: ArrayLike, R: ArrayLike) -> Pose:
        # tolist() gives the same Python floats as float() of each entry, without a loop
        x, y, z = np.asarray(position, dtype=float).reshape(3).tolist()
        r0, r1, r2 = np.asarray(R, dtype=float).reshape(3, 3).tolist()
        return cls((x, y, z), (tuple(r0), tuple(r1), tuple(r2)))

    @property
    def p(self) -> NDArray[np.float64]:
        return np.asarray(self.position, dtype=float)

    @property
    def R(self) -> NDArray[np.float64]:
        return np.asarray(self.rotation, dtype=float)

    @property
    def quat(self) -> tuple[float, float, float, float]:
        return quat_from_matrix(self.R)

    def compose(self, other: Pose) -> Pose:
        """``self * other``: ``other`` expressed in ``self``'s frame, returned in the parent frame."""
        return Pose.from_matrix(self.p + self.R @ other.p, self.R @ other.R)

    def inverse(self) -> Pose:
        Rt = self.R.T
        return Pose.from_matrix(-Rt @ self.p, Rt)

    def transform(self, pts: ArrayLike) -> NDArray[np.float64]:
        """Points (N, 3) from this pose's frame to the parent frame."""
        return np.asarray(pts, dtype=float) @ self.R.T + self.p


@dataclass(frozen=True)
class ToolPose:
    """A pose of the tool: tip end-face centre (m, shelf frame) and yaw, pitch, roll (rad)."""

    x: float
    y: float
    z: float
    yaw: float
    pitch: float
    roll: float
    contact: bool = False
    """True for waypoints where the tool is meant to touch the object (paper Sec. III-E)."""
    press: bool = False
    """True while the tool presses down on the object (pulls): z is force-controlled."""

    @property
    def tip(self) -> NDArray[np.float64]:
        return np.array([self.x, self.y, self.z])

    def rotation(self) -> NDArray[np.float64]:
        return rot_z(self.yaw) @ rot_y(self.pitch) @ rot_x(self.roll)

    def pose(self) -> Pose:
        return Pose.from_matrix(self.tip, self.rotation())

    def as_list(self) -> list[float]:
        return [self.x, self.y, self.z, self.yaw, self.pitch, self.roll]
