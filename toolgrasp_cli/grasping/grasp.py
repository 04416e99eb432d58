"""What a grasp is: its families and their TCP frames, one :class:`Grasp`, and the evaluator's
:class:`GraspResult` (``g(s)`` is its count).

Frames: poses are in the shelf frame S (``x`` into the shelf from the front edge, ``y`` to the
robot's left, ``z`` up from the cell floor). TCP frame of the hand: ``z`` = approach, ``y`` =
closing direction, ``x = y x z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.geometry import Pose
from toolgrasp_cli.world.robot import ObjectBox

FAMILIES: tuple[str, ...] = ("front", "side", "overhead", "edge")
"""Grasp families, in the order of preference used to break ties."""


def tcp_frame(family: str, yaw: float) -> NDArray[np.float64]:
    """TCP rotation (columns x, y = closing, z = approach) of a family at an azimuth ``yaw``.

    front/side: approach ``(cos, sin, 0)``, fingers close horizontally, ``x`` points down.
    overhead: approach down, fingers close along ``(cos, sin, 0)``.
    edge: approach ``(cos, sin, 0)``, fingers close vertically (``y`` up).
    """
    return np.array(tcp_rows(family, yaw))


def tcp_rows(family: str, yaw: float) -> tuple[tuple[float, float, float], ...]:
    """:func:`tcp_frame` as the rows of Python floats a :class:`Pose` holds (the reach stage
    builds thousands of poses from their keys, and a 3 x 3 array each cost more than its
    arithmetic)."""
    c, s = math.cos(yaw), math.sin(yaw)
    if family in ("front", "side"):
        return ((0.0, -s, c), (0.0, c, s), (-1.0, 0.0, 0.0))
    if family == "overhead":
        return ((-s, c, 0.0), (c, s, 0.0), (0.0, 0.0, -1.0))
    if family == "edge":
        return ((-s, 0.0, c), (c, 0.0, s), (0.0, 1.0, 0.0))
    raise ValueError(f"unknown grasp family {family!r}")


@dataclass(frozen=True)
class Grasp:
    """One grasp: the TCP pose (shelf frame), its family and what lies between the fingers."""

    pose: Pose
    family: str
    width: float
    """Extent (m) of the cloud slice between the pads, across the fingers."""
    n_points: int
    """Cloud points between the fingertip pads."""
    pregrasp: Pose | None = None
    """Where the straight approach to ``pose`` starts (backed off along the approach)."""
    score: float = 0.0
    """Heuristic quality (higher is better): support, centring, family preference."""
    ray: int = -1
    """The candidate ray the grasp lies on (grasps on one ray differ only in depth)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (for the MCAP trial record)."""
        out: dict[str, Any] = {
            "position": [float(v) for v in self.pose.position],
            "quat": [float(v) for v in self.pose.quat],
            "family": self.family,
            "width": float(self.width),
            "n_points": int(self.n_points),
            "score": float(self.score),
        }
        if self.pregrasp is not None:
            out["pregrasp_position"] = [float(v) for v in self.pregrasp.position]
        return out


@dataclass(frozen=True)
class GraspResult:
    """The grasps that survived every stage (best first), and the counts after each stage."""

    grasps: tuple[Grasp, ...]
    reason: str
    """Why there is no grasp ("" when there is one)."""
    n_candidates: int
    """Candidate poses examined (rays x depth steps)."""
    n_cloud_ok: int
    """Poses that pass the cloud check (no point in the hand, enough points between the pads)."""
    n_collision_free: int
    """Of those, the deepest ``keep_depths`` per ray that are free of the shelf and obstacles."""
    object_box: ObjectBox | None = None
    """The bounding box the candidates were built in (None when the cloud was unusable)."""
    obstacles: tuple[ObjectBox, ...] = ()
    family_counts: dict[str, int] = field(default_factory=dict)

    @property
    def count(self) -> int:
        """``g(s)``: the number of grasps (paper Sec. III-G)."""
        return len(self.grasps)

    @property
    def graspable(self) -> bool:
        """Whether any grasp survived (``g(s) > 0``)."""
        return len(self.grasps) > 0
