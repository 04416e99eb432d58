"""What the arm model needs to know about one robot: a :class:`RobotSpec` per ``[robot] model``
(the PR2's in :mod:`.pr2_spec`, the Panda's in :mod:`.panda_spec`; :mod:`.robots` picks one).

A spec names the URDF, the seven arm joints, the finger joints, the TCP link, the joints held at
a configured value (the PR2's torso), the links rigid with the hand, the link pairs checked for
self-collision, nominal joint configurations (home and IK seeds), and the hand as boxes in the TCP
frame for the grasp evaluator. :class:`~toolgrasp_cli.world.robot.model.ArmModel` and
:class:`~toolgrasp_cli.world.robot.physical.PhysicalArm` are written against a spec only, so both
robots run through the same code.

TCP frame (both robots): origin between the fingertip pads; ``z`` = approach, ``y`` = closing
direction (the left finger opens along ``+y``), ``x = y cross z``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.geometry import Pose

HandBoxes = list[tuple[str, NDArray[np.float64], NDArray[np.float64]]]
"""Boxes ``(name, centre, half extents)`` in the TCP frame; names ``palm``, ``finger_*``, others."""


@dataclass(frozen=True)
class HandPart:
    """One rigid part of the hand as a free collision body: placed at a TCP pose before any IK."""

    link: str
    """The URDF link it stands for (named in collision reasons)."""
    shape: Mapping[str, Any]
    """Keyword arguments of ``createCollisionShape``."""
    frame: Callable[[float], Pose]
    """The part's frame in the TCP frame at a finger opening (m)."""


@dataclass(frozen=True)
class RobotSpec:
    """One robot, as the arm model and the grasp evaluator use it (module docstring)."""

    name: str
    urdf: str
    """Absolute path of the URDF."""
    tcp_link: str
    arm_joints: tuple[str, ...]
    """The seven arm joints, root to tip (the IK and the planner's degrees of freedom)."""
    finger_joints: tuple[str, ...]
    """Prismatic finger joints; each moves half the opening."""
    max_opening: float
    """Largest opening (m) the fingers allow."""
    locked: Mapping[str, float]
    """Other movable joints held at a value (m or rad), e.g. the PR2's torso height."""
    hand_links: frozenset[str]
    """Links rigid with the TCP (and the fingers): the held tool may touch them."""
    self_pairs: tuple[tuple[str, str], ...]
    """Link pairs checked for self-collision (neighbours, which always touch, are left out)."""
    home: tuple[float, ...]
    """A collision-free configuration outside the cell: the start of every planned motion."""
    ready_grasp: tuple[float, ...]
    """IK seed for grasps: a front grasp in the cell."""
    ready_tool_edge: tuple[float, ...]
    """IK seed for a tool held on edge (pushes)."""
    ready_tool_flat: tuple[float, ...]
    """IK seed for a tool held flat (pulls)."""
    hand_boxes: Callable[[float], HandBoxes]
    """The hand in the TCP frame at an opening (m), for the grasp evaluator."""
    free_hand: tuple[HandPart, ...]
    """The rigid hand as free bodies (same shapes as the URDF's), checked before any IK."""
    pad_length: float
    """Length (m) of the fingertip pads along the approach."""
    pad_half_width: float
    """Half width (m) of the pads across the palm (TCP ``x``)."""
    forearm_core: tuple[tuple[float, float], float] | None = None
    """``((z_lo, z_hi), half_xy)``: a box on the approach axis behind the hand that the arm
    occupies in every configuration (added to the grasp evaluator's hand); None for none."""
    wrist_radius: float = 0.045
    """Half width (m) of the hand's rear parts across the approach (overhead grasps in front)."""
    extra_seeds: tuple[tuple[float, ...], ...] = ()
    """More IK seeds: solution families the nominal ones do not lead to."""

    @property
    def seeds(self) -> NDArray[np.float64]:
        """The nominal configurations and the extra seeds as IK seeds (home first)."""
        return np.array(
            [
                self.home,
                self.ready_grasp,
                self.ready_tool_edge,
                self.ready_tool_flat,
                *self.extra_seeds,
            ]
        )
