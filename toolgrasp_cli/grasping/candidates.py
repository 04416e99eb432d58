"""The candidate grasps on an object's bounding box: the rays to try (:func:`orientations`) and
the poses on them that the cloud admits (:class:`Candidates`, made by the cloud stage).

After the PR2 cluster grasp planner (Hsiao et al. 2010), in the frame of the cloud's bounding box
(:func:`~toolgrasp_cli.perception.fit_box`): *front* / *side* horizontal approaches along a box
axis (or along shelf ``+x``) with the fingers closing horizontally, slid up the object in
``slide_step`` steps; *overhead* approaches straight down, only where the cell leaves room above
the object (never inside the 26 cm cell: the hand and wrist need 28 cm) or over what lies in front
of it; *edge* approaches along ``+x`` with the fingers closing vertically on what overhangs the
shelf's front edge (paper Fig. 11a). Each slide is a ray along the approach; the palm is deepened
along it in ``deepen_step`` steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.grasping.grasp import tcp_frame
from toolgrasp_cli.grasping.hand import HandModel
from toolgrasp_cli.grasping.params import GraspParams
from toolgrasp_cli.state import ObjectState, wrap_half_turn


@dataclass(frozen=True)
class Orientation:
    """A family of rays: one TCP rotation, slid along its ``x`` axis from ``base``."""

    family: str
    yaw: float
    R: NDArray[np.float64]
    base: NDArray[np.float64]
    slides: NDArray[np.float64]
    slide_centre: float
    slide_half: float
    lateral_lo: float
    lateral_hi: float

    @property
    def vert(self) -> int:
        """Index of the TCP axis that is vertical (0 = x for front/side, 2 = z overhead, 1 = y edge)."""
        return {"front": 0, "side": 0, "overhead": 2, "edge": 1}[self.family]


@dataclass(frozen=True, eq=False)
class Candidates:
    """Cloud-valid candidate poses, one row each, orientation by orientation and ray by ray."""

    orient: NDArray[np.int64]
    """Index of the row's orientation."""
    ray: NDArray[np.int64]
    """The ray the pose lies on (numbered across all orientations)."""
    pos: NDArray[np.float64]
    """TCP position (C, 3), shelf frame."""
    depth_k: NDArray[np.int64]
    """Depth step along the ray."""
    depth: NDArray[np.float64]
    """Depth (m) along the approach."""
    count: NDArray[np.int64]
    """Cloud points between the pads."""
    width: NDArray[np.float64]
    """Extent (m) of the slice between the pads, across the fingers."""
    backoff: NDArray[np.float64]
    """Distance (m) from the pose back to its pre-grasp along the approach."""
    centring: NDArray[np.float64]
    """1 at the middle of the orientation's slides, 0 at their ends."""

    def __len__(self) -> int:
        return len(self.ray)

    @classmethod
    def join(cls, parts: Sequence[Candidates]) -> Candidates:
        """The rows of ``parts`` in order (no rows if there are no parts)."""
        if not parts:
            i, f = np.zeros(0, np.int64), np.zeros(0)
            return cls(i, i, np.zeros((0, 3)), i, f, i, f, f, f)
        return cls(*(np.concatenate([getattr(c, x.name) for c in parts]) for x in fields(cls)))


def orientations(
    pts: NDArray[np.float64],
    s: ObjectState,
    hand: HandModel,
    params: GraspParams,
    *,
    cell_height: float,
    min_points: int,
) -> list[Orientation]:
    """The ray families to try on the cloud ``pts`` in its box ``s``, in a fixed order: horizontal
    approaches (along the box axes that point into the shelf, and along ``+x``), overhead, edge."""
    p = params
    out: list[Orientation] = []
    th = float(s.theta)
    axes_yaw = [th, th + math.pi, th + math.pi / 2, th - math.pi / 2]
    centre = np.array([s.x, s.y, 0.0])
    max_dev = math.radians(p.max_approach_deg)
    # Horizontal approaches: along the box axes that point into the shelf, and along +x.
    if s.h >= p.min_side_height:
        yaws = [float(np.arctan2(math.sin(a), math.cos(a))) for a in axes_yaw]
        yaws = [a for a in yaws if abs(a) <= max_dev + 1e-9]
        if all(abs(a) > math.radians(p.min_yaw_separation_deg) for a in yaws):
            yaws.append(0.0)
        z_lo = hand.finger_hx + p.shelf_clearance + p.floor_margin
        z_hi = max(z_lo, s.h - p.slide_top_margin)
        n_h = int((z_hi - z_lo) / p.slide_step + 1e-9) + 1
        heights = z_lo + p.slide_step * np.arange(n_h, dtype=float)
        for yaw in sorted(yaws, key=lambda a: (abs(a), a)):
            fam = "front" if abs(yaw) <= math.pi / 4 + 1e-9 else "side"
            if _too_wide(pts, centre, hand.opening + p.box_slack, tcp_frame(fam, yaw)):
                continue
            out.append(
                Orientation(
                    fam,
                    yaw,
                    tcp_frame(fam, yaw),
                    centre,
                    -heights,
                    -s.h / 2,
                    max(s.h / 2, 1e-3),
                    -p.max_lateral,
                    p.max_lateral,
                )
            )
    # Overhead: where the cell leaves room above the object, or over what is in front of it.
    need = (hand.tip - hand.zback) - hand.pad_length
    room = cell_height - s.h >= need
    front_part = bool(np.any(pts[:, 0] < -(hand.wrist_radius + p.shelf_clearance)))
    if room or front_part:
        for yaw in (th, th + math.pi / 2):
            yaw = float(wrap_half_turn(yaw))
            R = tcp_frame("overhead", yaw)
            if _too_wide(pts, centre, hand.opening + p.box_slack, R):
                continue
            px = (pts - centre) @ R[:, 0]
            sl, mid, half = _slides_over(px, p)
            out.append(
                Orientation(
                    "overhead", yaw, R, centre, sl, mid, half, -p.max_lateral, p.max_lateral
                )
            )
    # Edge: fingers closing vertically on the part that overhangs the front edge.
    over = pts[pts[:, 0] < -p.min_overhang]
    if len(over) >= min_points:
        yaws = [0.0]
        near = float(wrap_half_turn(th))
        near = near - math.copysign(math.pi / 2, near) if abs(near) > math.pi / 4 else near
        if abs(near) > math.radians(p.min_yaw_separation_deg):
            yaws.append(near)
        for yaw in yaws:
            R = tcp_frame("edge", yaw)
            px = (over - centre) @ R[:, 0]
            sl, mid, half = _slides_over(px, p)
            out.append(Orientation("edge", yaw, R, centre, sl, mid, half, 0.0, hand.gap))
    return out


def _too_wide(
    pts: NDArray[np.float64], centre: NDArray[np.float64], max_width: float, R: NDArray[np.float64]
) -> bool:
    """Prune an orientation whose cloud extent across the fingers exceeds ``max_width`` (the
    opening plus ``box_slack``): no slice of it can fit (the cloud check is the real test)."""
    py = (pts - centre) @ R[:, 1]
    return float(py.max() - py.min()) > max_width


def _slides_over(
    px: NDArray[np.float64], p: GraspParams
) -> tuple[NDArray[np.float64], float, float]:
    """Slide positions centred on the extent of ``px``, ``edge_margin`` from its ends."""
    lo, hi = float(px.min()), float(px.max())
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    room = max(0.0, half - min(p.edge_margin, half))
    n = int(room / p.slide_step + 1e-9)
    slides = mid + p.slide_step * np.arange(-n, n + 1, dtype=float)
    return slides, mid, max(half, 1e-3)
