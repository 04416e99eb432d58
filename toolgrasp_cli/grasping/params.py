"""The grasp evaluator's parameters (:class:`GraspParams`), each with its default and why."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GraspParams:
    """Parameters of the grasp evaluator (SI units). Defaults and why:

    The cluster planner slides in 2 cm steps (the authors: 1 cm) and deepens in 5 mm steps; it asks
    15 points in its 1 cm slab between the fingers at about 5 points/cm^2 (~3 cm^2 of surface).
    Our clouds are voxel-downsampled at ``world.perception.voxel`` (4 mm: 6.25 points/cm^2 on a
    surface), so ``min_points`` defaults to ``min_contact_area / voxel^2`` = 2.5 cm^2 -> 16 points.
    """

    slide_step: float = 0.01
    """Step (m) of the slides along the object (the authors' 1 cm)."""
    deepen_step: float = 0.005
    """Step (m) of the palm deepening along the approach (cluster planner: 5 mm)."""
    keep_depths: int = 3
    """Per ray, the deepest collision-free depths kept as grasps (cluster planner: 5)."""
    min_points: int | None = None
    """Cloud points needed between the pads; None: ``round(min_contact_area / voxel**2)``."""
    min_contact_area: float = 2.5e-4
    """Surface (m^2) seen between the pads that counts as a grasp when ``min_points`` is None."""
    opening: float | None = None
    """Finger opening (m) for the approach; None: the world's ``gripper_max_opening`` (8 cm)."""
    pad_length: float | None = None
    """Length (m) of the fingertip pads along the approach; None: the robot spec's."""
    pad_half_width: float | None = None
    """Half width (m) of the pads across the palm; None: the robot spec's."""
    cloud_clearance: float = 0.002
    """Hand parts are inflated by this (m) against the cloud (a point this close is a contact)."""
    shelf_clearance: float = 0.005
    """Hand parts are inflated by this (m) against the shelf and obstacles (the arm model's default
    margin, so that the two checks agree; with an arm, the larger of the two is used)."""
    min_side_height: float = 0.015
    """Objects lower than this (m) get no horizontal (front/side) grasps: the lowest slide holds
    the fingers 8 mm above the floor (``shelf_clearance + floor_margin``), so the 17.6 mm pads
    start 9.7 mm up and would touch a lower object on less than 5 mm."""
    floor_margin: float = 0.003
    """Horizontal slides start with the fingers ``shelf_clearance + floor_margin`` above the floor
    (the extra covers the arm's IK tolerance: a solution may sit a few mm lower)."""
    slide_top_margin: float = 0.004
    """Horizontal slides stop this far (m) below the object's top."""
    edge_margin: float = 0.01
    """Slides along a horizontal object axis keep this far (m) from the cloud's ends."""
    max_lateral: float = 0.03
    """Largest shift (m) of the fingers' centre from the box axis towards the slice's middle."""
    lateral_step: float = 0.005
    """Lateral shifts are quantised to this (m) (rays with the same shift are batched)."""
    box_slack: float = 0.035
    """Orientations whose cloud is wider across the fingers than ``opening + box_slack`` are not
    tried (the cluster planner tries side grasps only across box dimensions under its opening;
    the slack keeps non-prisms whose box is loose, e.g. the duck's head on its 8.5 cm box)."""
    max_approach_deg: float = 100.0
    """Horizontal approaches deviating more than this from shelf ``+x`` are not tried."""
    min_yaw_separation_deg: float = 10.0
    """The approach along shelf ``+x`` is added to the box-axis approaches only when they all
    deviate from it by more than this (deg): nearly parallel approaches are the same grasps, and
    counting both would double ``g`` whenever perception noise turns a box by a degree."""
    min_overhang: float = 0.005
    """Points with ``x < -min_overhang`` are the overhanging part for edge grasps."""
    approach_clearance: float = 0.02
    """Pre-grasp: back off until the fingertips are this far (m) from the cloud in the hand's
    footprint."""
    min_backoff: float = 0.03
    """Shortest back-off (m) from the grasp to the pre-grasp."""
    exit_x: float = -0.05
    """The approach starts where the whole hand is at ``x`` below this (m): outside the cell."""
    forearm: bool = True
    """Add the robot spec's forearm core box (behind the flange) to the hand model."""
    neighbour_shift: float = 0.0
    """If > 0: a grasp also needs its neighbours shifted by +-this (m) along the slide axis to pass
    the cloud check (the cluster planner's 2 cm neighbour test). Off by default: on flat objects the
    vertical neighbours never exist."""
    reach_position_quantum: float = 0.01
    """Reachability is memoised on the TCP position rounded to this (m) in x and y (1 mm in z:
    heights sit on the slide grid already) and computed at the rounded pose."""
    reach_angle_quantum_deg: float = 2.0
    """...and on the approach azimuth rounded to this (deg)."""
    reach_per_ray: bool = True
    """One reachability query per ray (its deepest grasp) stands for the ray's other depths, which
    lie within ``(keep_depths - 1) * deepen_step`` (1 cm) along the same approach."""
    reach_pregrasp: bool = True
    """Also ask the arm for the pre-grasp (IK and collision there). Off: only the grasp pose (one
    IK per query instead of two; ~20% less arm time, the same counts on the D1 grid);
    ``plan``/``confirm`` always check the pre-grasp."""
    try_flipped: bool = True
    """Reachability: if the grasp is not reachable, try its twin turned by pi about the approach
    (the same grasp for a symmetric parallel gripper)."""
    max_reach_checks: int = 200
    """At most this many survivors (best first) are checked for reachability per evaluation."""
    confirm_max: int = 5
    """``confirm`` tries at most this many grasps (best first) with a full motion plan."""
    max_points: int = 6000
    """Larger clouds are voxel-downsampled (at the perception voxel) before evaluation."""

    def __post_init__(self) -> None:
        for name in ("slide_step", "deepen_step", "pad_length", "pad_half_width", "lateral_step"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise ValueError(f"GraspParams.{name} must be > 0, got {getattr(self, name)}")
        if self.keep_depths < 1:
            raise ValueError(f"GraspParams.keep_depths must be >= 1, got {self.keep_depths}")
        if self.min_points is not None and self.min_points < 1:
            raise ValueError(f"GraspParams.min_points must be >= 1, got {self.min_points}")

    def contact_points(self, voxel: float) -> int:
        """Cloud points needed between the pads: ``min_points``, or else ``min_contact_area``
        sampled at the perception's ``voxel``."""
        if self.min_points is not None:
            return int(self.min_points)
        return int(max(1, round(self.min_contact_area / voxel**2)))
