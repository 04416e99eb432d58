"""The Franka Panda of ``pybullet_data`` as a :class:`~toolgrasp_cli.world.robot.spec.RobotSpec`:
its URDF and collision meshes, the hand's boxes measured from the meshes, and IK seeds found at
its base placement. Kept selectable beside the PR2 (``[robot] model = "panda"``)."""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import pybullet as pb
import pybullet_data
from numpy.typing import NDArray

from toolgrasp_cli.geometry import Pose, rot_z
from toolgrasp_cli.world.robot.spec import HandBoxes, HandPart, RobotSpec

_PANDA_TCP_FROM_HAND = 0.105
"""Offset (m) of the TCP from the ``panda_hand`` link frame along its ``z`` (URDF grasptarget)."""
_PANDA_FINGER_FROM_HAND = 0.0584
"""Offset (m) of the finger joints from the ``panda_hand`` frame along ``z`` (URDF)."""
_PANDA_FLANGE = 0.107
"""Offset (m) of the hand (link 8) from link 7 along ``z`` (URDF ``panda_joint8``)."""


def _panda_mesh_path(name: str) -> str:
    return os.path.join(
        pybullet_data.getDataPath(), "franka_panda", "meshes", "collision", f"{name}.obj"
    )


@functools.cache
def panda_mesh_vertices(name: str) -> NDArray[np.float64]:
    """Vertices of one Panda collision mesh (``hand``, ``finger``, ``link7``, ...)."""
    with open(_panda_mesh_path(name)) as f:
        rows = [line.split()[1:4] for line in f if line.startswith("v ")]
    return np.asarray(rows, dtype=float)


def _aabb(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (lo + hi) / 2, (hi - lo) / 2


def _panda_hand_boxes(opening: float) -> HandBoxes:
    """The bounding boxes of the Panda hand's collision meshes in the TCP frame.

    ``palm``, ``finger_left`` (+y), ``finger_right`` (-y) at the opening (0..0.08 m) and
    ``flange`` (link 7, rigid with the hand); a conservative approximation of the hulls. The
    forearm (links 5-6) turns with joint 7 relative to the hand and is left to the arm check.
    """
    q = float(np.clip(opening, 0.0, 0.08)) / 2
    out: HandBoxes = []
    palm = panda_mesh_vertices("hand") - np.array([0.0, 0.0, _PANDA_TCP_FROM_HAND])
    out.append(("palm", *_aabb(palm)))
    finger = panda_mesh_vertices("finger") + np.array(
        [0.0, q, _PANDA_FINGER_FROM_HAND - _PANDA_TCP_FROM_HAND]
    )
    out.append(("finger_left", *_aabb(finger)))
    right = finger * [-1.0, -1.0, 1.0]  # the right finger is the left one turned by pi about z
    out.append(("finger_right", *_aabb(right)))
    # link7 frame -> hand frame: the hand is link8 (link7 + 0.107 z) turned by -pi/4 about z.
    link7 = (panda_mesh_vertices("link7") - [0.0, 0.0, _PANDA_FLANGE]) @ rot_z(-math.pi / 4)
    out.append(("flange", *_aabb(link7 - [0.0, 0.0, _PANDA_TCP_FROM_HAND])))
    return out


def panda() -> RobotSpec:
    """The Franka Panda of ``pybullet_data`` (7 DOF, 8 cm parallel gripper, 20.4 cm wide hand)."""
    hand_z = -_PANDA_TCP_FROM_HAND
    finger_z = _PANDA_FINGER_FROM_HAND - _PANDA_TCP_FROM_HAND

    def mesh(name: str) -> dict[str, Any]:
        return {"shapeType": pb.GEOM_MESH, "fileName": _panda_mesh_path(name)}

    def fixed(p: tuple[float, float, float], R: NDArray[np.float64]) -> Callable[[float], Pose]:
        pose = Pose.from_matrix(p, R)
        return lambda _opening: pose

    def finger(sign: float) -> Callable[[float], Pose]:
        R = np.eye(3) if sign > 0 else rot_z(math.pi)
        return lambda o: Pose.from_matrix(
            (0.0, sign * float(np.clip(o, 0.0, 0.08)) / 2, finger_z), R
        )

    hand = ("panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_link7")
    pairs = (
        *(
            (a, b)
            for a in hand
            for b in ("panda_link0", "panda_link1", "panda_link2", "panda_link3")
        ),
        ("panda_link6", "panda_link0"),
        ("panda_link6", "panda_link1"),
        ("panda_link6", "panda_link2"),
        ("panda_link5", "panda_link0"),
        ("panda_link5", "panda_link1"),
        ("panda_link5", "panda_hand"),
        ("panda_link5", "panda_leftfinger"),
        ("panda_link5", "panda_rightfinger"),
    )
    return RobotSpec(
        name="panda",
        urdf=os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf"),
        tcp_link="panda_grasptarget",
        arm_joints=tuple(f"panda_joint{k}" for k in range(1, 8)),
        finger_joints=("panda_finger_joint1", "panda_finger_joint2"),
        max_opening=0.08,
        locked={},
        hand_links=frozenset(hand),
        self_pairs=pairs,
        # IK solutions found with this model at the Panda's base placement.
        home=(0.0, -1.5, 0.0, -2.95, 0.0, 2.2, 0.785398),
        ready_grasp=(0.451, -0.525, -0.445, -2.529, -2.967, 2.649, 0.458),
        ready_tool_edge=(0.0, -0.616, 0.0, -2.551, 0.0, 2.982, 0.785),
        ready_tool_flat=(0.293, -1.02, -0.331, -2.792, -0.756, 2.793, -0.251),
        hand_boxes=_panda_hand_boxes,
        free_hand=(
            HandPart("panda_hand", mesh("hand"), fixed((0.0, 0.0, hand_z), np.eye(3))),
            HandPart("panda_leftfinger", mesh("finger"), finger(+1.0)),
            HandPart("panda_rightfinger", mesh("finger"), finger(-1.0)),
            HandPart(
                "panda_link7",
                mesh("link7"),
                fixed((0.0, 0.0, hand_z - _PANDA_FLANGE), rot_z(math.pi / 4)),
            ),
        ),
        pad_length=0.024,  # finger.obj: the pad part is 24 mm long and 17.6 mm wide
        pad_half_width=0.0088,
        # Link 6 seen from the TCP: z -0.294..-0.161 lies within 4.4 cm of the joint-7 axis at
        # every joint-7 angle (its 13.6 cm side lobe turns with joint 7 and is left to the arm).
        forearm_core=((-0.294, -0.160), 0.045),
        wrist_radius=0.045,
    )
