"""The hand the evaluator tests: the robot spec's boxes in the TCP frame at the approach opening,
and the extents the stages read off them.

The boxes are the palm, the fingers and the flange (:func:`~toolgrasp_cli.world.robot.hand_geometry`
through ``RobotSpec.hand_boxes``), plus the spec's forearm core box behind the flange. Every box
has one axis vertical for every grasp family, so the hand is a set of vertical prisms wherever it
goes (see :mod:`~toolgrasp_cli.grasping.swept`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.config import WorldConfig
from toolgrasp_cli.grasping.params import GraspParams
from toolgrasp_cli.world.robot import robot_spec


@dataclass(frozen=True, eq=False)
class HandModel:
    """The hand's boxes (TCP frame: ``z`` approach, ``y`` closing) and what follows from them."""

    names: tuple[str, ...]
    """Name of each box (``palm``, ``finger...``, the flange, ``forearm``)."""
    centres: NDArray[np.float64]
    """Box centres (B, 3)."""
    halves: NDArray[np.float64]
    """Box half extents (B, 3)."""
    opening: float
    """Finger opening (m) the boxes are placed at."""
    pad_length: float
    """Length (m) of the fingertip pads along the approach."""
    pad_half_width: float
    """Half width (m) of the pads across the palm."""
    wrist_radius: float
    """Radius (m) of the wrist, for the room an overhead approach needs in front of the shelf."""
    cloud_lo: NDArray[np.float64]
    """Against the cloud: lower corners of the palm, the fingers and one box enclosing the parts
    behind the palm (flange, forearm), which act as one."""
    cloud_hi: NDArray[np.float64]
    """...and their upper corners."""
    tip: float
    """The fingertips along the approach."""
    finger_hx: float
    """Largest finger half extent along TCP ``x`` (vertical for front and side grasps)."""
    finger_zlo: float
    """Where the fingers begin along the approach."""
    gap: float
    """Half the space between the fingers: the innermost finger face."""
    ymax: float
    """Half the hand's extent along the closing direction."""
    xmax: float
    """Half the hand's extent along TCP ``x``."""
    zback: float
    """The rearmost point of the hand along the approach."""
    gap_centre: NDArray[np.float64]
    """Centre of the space between the fingers (which must hold no shelf board at the grasp)."""
    gap_half: NDArray[np.float64]
    """Half extents of that space."""

    @classmethod
    def of(cls, world: WorldConfig, params: GraspParams) -> HandModel:
        """The configured robot's hand at ``params.opening`` (or the gripper's widest)."""
        p = params
        spec = robot_spec(world)
        opening = float(p.opening if p.opening is not None else world.robot.gripper_max_opening)
        parts = [
            (n, np.asarray(c, float), np.asarray(h, float)) for n, c, h in spec.hand_boxes(opening)
        ]
        if p.forearm and spec.forearm_core is not None:
            (z0, z1), half_xy = spec.forearm_core
            parts.append(
                (
                    "forearm",
                    np.array([0.0, 0.0, 0.5 * (z0 + z1)]),
                    np.array([half_xy, half_xy, 0.5 * (z1 - z0)]),
                )
            )
        names = tuple(n for n, _, _ in parts)
        pc = np.stack([c for _, c, _ in parts])
        ph = np.stack([h for _, _, h in parts])
        # Against the cloud, the parts behind the palm (flange, forearm) act as one box.
        lo, hi = pc - ph, pc + ph
        front = [i for i, n in enumerate(names) if n in ("palm",) or n.startswith("finger")]
        rear = [i for i in range(len(parts)) if i not in front]
        fingers = [i for i, n in enumerate(names) if n.startswith("finger")]
        if not fingers:
            raise ValueError("hand_geometry gave no finger boxes")
        tip = float(max(pc[i, 2] + ph[i, 2] for i in fingers))
        finger_hx = float(max(ph[i, 0] for i in fingers))
        finger_zlo = float(min(pc[i, 2] - ph[i, 2] for i in fingers))
        gap = float(min(abs(pc[i, 1]) - ph[i, 1] for i in fingers))
        return cls(
            names=names,
            centres=pc,
            halves=ph,
            opening=opening,
            pad_length=float(p.pad_length if p.pad_length is not None else spec.pad_length),
            pad_half_width=float(
                p.pad_half_width if p.pad_half_width is not None else spec.pad_half_width
            ),
            wrist_radius=spec.wrist_radius,
            cloud_lo=np.vstack([lo[front], *([lo[rear].min(axis=0)] if rear else [])]),
            cloud_hi=np.vstack([hi[front], *([hi[rear].max(axis=0)] if rear else [])]),
            tip=tip,
            finger_hx=finger_hx,
            finger_zlo=finger_zlo,
            gap=gap,
            ymax=float(np.max(np.abs(pc[:, 1]) + ph[:, 1])),
            xmax=float(np.max(np.abs(pc[:, 0]) + ph[:, 0])),
            zback=float(np.min(pc[:, 2] - ph[:, 2])),
            gap_centre=np.array([0.0, 0.0, 0.5 * (finger_zlo + tip)]),
            gap_half=np.array([finger_hx, max(gap - 0.002, 1e-4), 0.5 * (tip - finger_zlo)]),
        )
