"""The held tool's fixed grasp and TCP poses from axes (robot-independent geometry).

Tool grasp (paper Sec. III-E: always the same grasp): approach ``z`` along the tool's ``+x_T``
(towards the tip), TCP on the tool's axis ``GRIP_FROM_END`` (22 mm) from its rear end, fingers
closing across the 30 mm width (``y = y_T``, ``robot.tool_grip = "width"``) or across the 5 mm
thickness (``y = z_T``, ``"thickness"``). ``ArmModel.tool_in_hand`` is this fixed transform (T in
the TCP frame); ``hand = tool_pose * inverse(tool_in_hand)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from toolgrasp_cli.geometry import Pose, ToolPose

GRIP_FROM_END = 0.022
"""Distance (m) of the TCP from the tool's rear end along its axis (the handle centre)."""


def tool_in_hand_pose(length: float, grip: str = "width") -> Pose:
    """The tool frame T in the TCP frame for the fixed handle grasp (module docstring).

    The approach axis runs along ``+x_T`` and the TCP sits ``GRIP_FROM_END`` from the rear end.
    ``grip="width"``: the fingers close across the 30 mm width (``y_tcp = y_T``), so the 20 cm wide
    hand lies in the tool's plane. ``grip="thickness"``: across the 5 mm thickness (``y_tcp =
    z_T``), the hand standing across the tool's plane.
    """
    x_t = np.array([1.0, 0.0, 0.0])
    if grip == "thickness":
        y_tcp, z_tcp = np.array([0.0, 0.0, 1.0]), x_t
    elif grip == "width":
        y_tcp, z_tcp = np.array([0.0, 1.0, 0.0]), x_t
    else:
        raise ValueError(f"grip must be 'thickness' or 'width', not {grip!r}")
    R_tool_tcp = np.column_stack([np.cross(y_tcp, z_tcp), y_tcp, z_tcp])
    tcp_in_tool = Pose.from_matrix([-(length - GRIP_FROM_END), 0.0, 0.0], R_tool_tcp)
    return tcp_in_tool.inverse()


def hand_from_axes(position: ArrayLike, approach: ArrayLike, closing: ArrayLike) -> Pose:
    """A TCP pose from its position, approach direction (z) and closing direction (y)."""
    z = np.asarray(approach, dtype=float)
    z = z / np.linalg.norm(z)
    y = np.asarray(closing, dtype=float)
    y = y - z * float(y @ z)
    y = y / np.linalg.norm(y)
    x = np.cross(y, z)
    return Pose.from_matrix(position, np.column_stack([x, y, z]))


def lerp_tool(a: ToolPose, b: ToolPose, t: float) -> ToolPose:
    """Tool pose a fraction ``t`` along a gantry move (every joint linear: x, y, z, yaw, pitch, roll)."""
    v = [float(x + (y - x) * t) for x, y in zip(a.as_list(), b.as_list(), strict=True)]
    return ToolPose(x=v[0], y=v[1], z=v[2], yaw=v[3], pitch=v[4], roll=v[5])
