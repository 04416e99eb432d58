"""Object state ``s = (x, y, theta, h, w, d)`` (paper Sec. III-F), angle wrapping, frame helpers.

Frames (see docs/design.md): the shelf frame S has its origin on the cell floor at the middle of the
front edge, ``x`` into the shelf, ``y`` to the robot's left, ``z`` up. The world frame of the
simulation *is* S (the room floor is at ``z = -floor_height``), so no transform is needed between them.

``theta`` is the yaw of the box's first principal axis, wrapped to (-pi/2, pi/2] because a box is
symmetric under a half turn; ``d`` is the extent along that axis, ``w`` along the second axis and
``h`` the height above the floor.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

STATE_FIELDS: tuple[str, ...] = ("x", "y", "theta", "h", "w", "d")
THETA_INDEX = 2


def wrap_half_turn(angle: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to (-pi/2, pi/2]: the yaw of a box axis, or a difference of two such yaws."""
    a = np.asarray(angle, dtype=float)
    w = np.mod(a + np.pi / 2, np.pi) - np.pi / 2
    return np.where(w <= -np.pi / 2 + 1e-12, w + np.pi, w)


@dataclass(frozen=True)
class ObjectState:
    """Bounding-box state of an object on the shelf floor, SI units, shelf frame."""

    x: float
    y: float
    theta: float
    h: float
    w: float
    d: float

    def as_array(self) -> NDArray[np.float64]:
        return np.array([self.x, self.y, self.theta, self.h, self.w, self.d], dtype=float)

    @classmethod
    def from_array(cls, a: ArrayLike) -> ObjectState:
        v = np.asarray(a, dtype=float).reshape(6)
        return cls(
            float(v[0]),
            float(v[1]),
            float(wrap_half_turn(v[2])),
            float(v[3]),
            float(v[4]),
            float(v[5]),
        )

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def state_difference(after: ArrayLike, before: ArrayLike) -> NDArray[np.float64]:
    """``s' - s`` with the theta component wrapped, for arrays of shape (..., 6)."""
    e = np.asarray(after, dtype=float) - np.asarray(before, dtype=float)
    e[..., THETA_INDEX] = wrap_half_turn(e[..., THETA_INDEX])
    return e


def apply_difference(state: ArrayLike, e: ArrayLike) -> NDArray[np.float64]:
    """``s + e`` with theta wrapped: the predicted state from a predicted effect."""
    s = np.asarray(state, dtype=float) + np.asarray(e, dtype=float)
    s[..., THETA_INDEX] = wrap_half_turn(s[..., THETA_INDEX])
    return s


@dataclass(frozen=True)
class ActionFrame:
    """The box frame the actions are defined in (paper Sec. III-E).

    The box axes are turned by a multiple of 90 degrees so that the frame's ``x`` axis is the one
    closest to the shelf's ``+x`` (into the shelf): then the *front* surface is at local
    ``x = -depth_x/2``, the *right* surface (robot's right) at local ``y = -width_y/2``, as the
    paper assigns surfaces by the leftmost/rightmost edges. ``yaw`` is in (-pi/4, pi/4].
    """

    x: float
    y: float
    yaw: float
    ext_x: float
    """Extent along the frame's x axis (front to back)."""
    ext_y: float
    """Extent along the frame's y axis (right to left)."""
    h: float

    @classmethod
    def from_state(cls, s: ObjectState) -> ActionFrame:
        yaw = float(wrap_half_turn(s.theta))
        ext_x, ext_y = s.d, s.w
        if yaw > np.pi / 4:
            yaw -= np.pi / 2
            ext_x, ext_y = ext_y, ext_x
        elif yaw <= -np.pi / 4:
            yaw += np.pi / 2
            ext_x, ext_y = ext_y, ext_x
        return cls(s.x, s.y, yaw, ext_x, ext_y, s.h)

    def to_shelf(self, local: ArrayLike) -> NDArray[np.float64]:
        """Points (..., 3) from this frame (z from the floor) to the shelf frame."""
        p = np.asarray(local, dtype=float)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = np.empty_like(p)
        out[..., 0] = self.x + c * p[..., 0] - s * p[..., 1]
        out[..., 1] = self.y + s * p[..., 0] + c * p[..., 1]
        out[..., 2] = p[..., 2]
        return out
