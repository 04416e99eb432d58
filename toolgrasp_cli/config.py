"""Typed, validated configuration: the one home for the world's constants.

Every number the simulation, perception, actions and grids use is read from TOML files in a
config directory (default ``configs/``) into frozen pydantic models. A bad file is refused before any
simulation with :class:`ConfigError`, whose message is one line naming the file, the field and the
problem. Units are SI (metres, radians, seconds, kilograms) unless a field name says otherwise
(``_deg``, ``_mm``, ``_px``).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

ACTION_IDS: tuple[str, ...] = tuple(f"a{i}" for i in range(1, 11))
"""The ten tool actions of the paper, in its order (Sec. III-E)."""
ACTION_PARAM_FIELDS: dict[str, frozenset[str]] = {
    **dict.fromkeys(
        ("a1",), frozenset({"push_distance", "push_height", "approach_gap", "push_yaw"})
    ),
    **dict.fromkeys(
        ("a2", "a3"),
        frozenset(
            {"front_side_push_distance", "push_height", "approach_gap", "side_inset", "push_yaw"}
        ),
    ),
    **dict.fromkeys(
        ("a4", "a5"),
        frozenset(
            {"corner_push_distance", "push_height", "corner_inset", "side_approach_gap", "push_yaw"}
        ),
    ),
    **dict.fromkeys(
        ("a6", "a7"),
        frozenset({"push_distance", "push_height", "beyond_back", "side_approach_gap", "push_yaw"}),
    ),
    "a8": frozenset({"pull_distance", "pull_contact_offset", "hover"}),
    **dict.fromkeys(("a9", "a10"), frozenset({"side_pull_distance", "hover"})),
}
"""The :class:`ActionParams` fields each action's tool path reads (``actions.ToolPathBuilder``):
the ones ``[parameters.<action>]`` may vary."""
UNRECORDED_AT: dict[str, float] = {
    "push_yaw": 0.0,
    "pull_overhang": 0.0,
    "pull_overhang_fraction": 0.35,
    "pull_overhang_max_height": 0.05,
    "max_pull_distance": 0.25,
}
"""Action parameters added later, and the value at which the digest leaves them out: there the
paths are the ones built before the parameter existed (:meth:`Config.digest`)."""
SIGNED_PARAMS = frozenset({"pull_contact_offset", "push_yaw"})
"""Parameters whose range may reach below zero (offsets and angles; the rest are lengths)."""

Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
MIN_OBJECT_EXTENT = 0.005
"""Smallest object extent (m): below it, a side spans about one depth pixel and one voxel."""
GRID_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"
"""A grid name is a file-name-safe word: it names trial ids, reports and files."""


_M = TypeVar("_M", bound=BaseModel)


class ConfigError(ValueError):
    """A configuration file is missing, unreadable or invalid; the message is one line."""


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class Range(_Model):
    """A closed interval ``[lo, hi]`` that per-trial variation is drawn from uniformly."""

    lo: Finite
    hi: Finite

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if self.hi < self.lo:
            raise ValueError(f"hi ({self.hi}) is below lo ({self.lo})")
        return self


# --------------------------------------------------------------------------- world.toml
class SimConfig(_Model):
    timestep: Pos = 1.0 / 120.0
    solver_iterations: Annotated[int, Field(ge=1, le=1000)] = 50
    gravity: Finite = -9.81
    settle_time: Pos = 0.6
    max_object_speed: Pos = 3.0
    """An object faster than this (m/s) during a trial means the physics blew up: trial invalid."""
    max_penetration: Pos = 0.01
    """Deeper contact penetration (m) than this marks a trial invalid."""
    object_linear_damping: NonNeg = 0.04
    """PyBullet's linear damping of the objects (a little air and contact drag)."""
    object_angular_damping: NonNeg = 0.04
    object_spinning_friction: NonNeg = 0.002
    """Friction torque (PyBullet's coefficient) against an object spinning on the floor."""
    object_rolling_friction: NonNeg = 0.0005


class ShelfConfig(_Model):
    """The cell (38 x 26 x 38 cm, open front, no lip) inside a bookcase of boards."""

    cell_width: Pos = 0.38
    cell_height: Pos = 0.26
    cell_depth: Pos = 0.38
    board_thickness: Pos = 0.02
    floor_height: Pos = 0.80
    """Height of the cell floor above the ground (the room floor)."""
    side_cells: Annotated[int, Field(ge=0, le=3)] = 1
    """Neighbouring cells on each side, so the side walls are real boards of a bookcase."""
    friction: Pos = 0.4


class ToolConfig(_Model):
    """The flat tool: 160 x 30 x 5 mm with a high-friction silicone tip."""

    length: Pos = 0.16
    width: Pos = 0.03
    thickness: Pos = 0.005
    tip_length: Pos = 0.03
    mass: Pos = 0.08
    shaft_friction: Pos = 0.3
    tip_friction: Pos = 1.6
    max_force_xy: Pos = 60.0
    """Force limit (N) of the gantry's horizontal joints."""
    max_force_z: Pos = 40.0
    max_torque: Pos = 20.0
    speed: Pos = 0.10
    """Tool speed (m/s) along a path segment."""
    press_speed: Pos = 0.03
    position_gain: Pos = 0.3
    """The gantry's position servo gain (PyBullet ``positionGains``), every joint."""
    velocity_gain: Pos = 1.0
    """The gantry's velocity servo gain (PyBullet ``velocityGains``), every joint."""

    @model_validator(mode="after")
    def _tip_on_the_tool(self) -> ToolConfig:
        if self.tip_length > self.length:
            raise ValueError(
                f"tip_length ({self.tip_length} m) is longer than the tool ({self.length} m)"
            )
        return self


class CameraConfig(_Model):
    """A Kinect-like depth camera in front of and above the shelf."""

    position: tuple[Finite, Finite, Finite] = (-0.75, 0.0, 0.52)
    target: tuple[Finite, Finite, Finite] = (0.20, 0.0, 0.04)
    width_px: Annotated[int, Field(ge=16, le=4096)] = 640
    height_px: Annotated[int, Field(ge=16, le=4096)] = 480
    hfov_deg: Annotated[float, Field(gt=1, lt=170)] = 58.0
    near: Pos = 0.3
    far: Pos = 3.0
    noise_a: NonNeg = 0.0012
    """Axial noise sigma_z = noise_a + noise_b * (z - 0.4)^2 (Nguyen et al. 2012), metres."""
    noise_b: NonNeg = 0.0019

    @model_validator(mode="after")
    def _near_below_far(self) -> CameraConfig:
        if self.near >= self.far:
            raise ValueError(f"near ({self.near} m) must be below far ({self.far} m)")
        return self


class RobotConfig(_Model):
    """The robot whose arm decides reachability and executes grasps (docs/design.md).

    ``pr2``: the paper's robot, a PR2-class arm and slim gripper generated from published
    dimensions; ``panda``: the Franka Panda of ``pybullet_data`` (20.4 cm wide hand).
    """

    model: Literal["pr2", "panda"] = "pr2"
    base_position: tuple[Finite, Finite, Finite] = (-0.62, 0.28, -0.749)
    """The robot's base frame in the shelf frame (m): the PR2's base_link on the room floor."""
    torso_height: Annotated[float, Field(ge=0.0, le=0.33)] = 0.1
    """The PR2's torso lift (m, 0..0.33), held while it works; ignored for the Panda."""
    gripper_max_opening: Pos = 0.08
    tool_pitch_deg: Finite = 30.0
    tool_grip: Literal["width", "thickness"] = "width"
    """How the hand holds the tool's handle: fingers across its 30 mm width or 5 mm thickness."""
    ik_position_tolerance: Pos = 0.005
    """An IK solution is accepted when forward kinematics puts the TCP this close (m) to the
    target..."""
    ik_rotation_tolerance_deg: Pos = 3.0
    """...and turned at most this much (deg) from it."""
    approach_deviation: Pos = 0.01
    """A grasp's last motion, pre-grasp to grasp, is a straight line in joint space: a pre-grasp
    solution is accepted only when, along that line, forward kinematics keeps the TCP this close
    (m) to the straight approach (half the fingertips' 2 cm clearance from the cloud)..."""
    approach_turn_deg: Pos = 5.0
    """...and the hand turned at most this much (deg) from the grasp's orientation. Why: a
    pre-grasp solution of another IK family than the grasp's would swing the arm, not approach
    (docs/design.md)."""
    approach_checks: Annotated[int, Field(ge=1, le=100)] = 3
    """Evenly spaced inner points of that line at which the arm's collisions are checked, as
    at its ends (3: at a quarter, half and three quarters of the way). Why: between two free
    ends the forearm may sweep through a wall (docs/design.md, "A grasp's approach is checked
    on its way")."""
    plan_resolution: Pos = 0.04
    """Joint-space step (rad, L2) between validity checks along the motion planner's motions."""
    plan_extra_margin: NonNeg = 0.005
    """The planner's states keep the arm model's margin plus this (m) from the shelf; the final
    path is verified at the margin itself."""
    plan_range: NonNeg = 1.0
    """RRT-Connect's extension length (rad); 0 = OMPL's default (a fifth of the extent)."""


class PerceptionConfig(_Model):
    n_clusters_max: Annotated[int, Field(ge=1, le=10)] = 3
    crop_margin: NonNeg = 0.004
    """Points closer than this to a shelf surface are shelf, not object."""
    min_cluster_points: Annotated[int, Field(ge=1)] = 30
    voxel: Pos = 0.004
    sight_edge: Pos = 0.006
    """A point whose ray passes this close to an edge of the cell's opening (measured in the
    opening's plane) lies on the camera's sight boundary (``perception.hidden_faces``)."""
    face_band: Pos = 0.004
    """Points this close to a face of the fitted box are that face's points."""
    hidden_share: Annotated[float, Field(gt=0, lt=1)] = 0.5
    """A face is hidden when more than this share of its points lie on the sight boundary."""
    cluster_cell: Pos = 0.015
    """Cell (m) of the occupancy grid whose connected components give k for k-means."""
    outlier_radius: Pos = 0.012
    """Radius outlier removal (as PCL's): a point needs ``outlier_min_neighbours`` others
    within this (m) of it to stay."""
    outlier_min_neighbours: Annotated[int, Field(ge=0)] = 3


class GraspingConfig(_Model):
    """Parameters of the grasp evaluator (``toolgrasp_cli.grasping``, SI units), and of the
    physical grasp check. Defaults and why:

    The cluster planner slides in 2 cm steps (the authors: 1 cm) and deepens in 5 mm steps; it asks
    15 points in its 1 cm slab between the fingers at about 5 points/cm^2 (~3 cm^2 of surface).
    Our clouds are voxel-downsampled at ``world.perception.voxel`` (4 mm: 6.25 points/cm^2 on a
    surface), so ``min_points`` defaults to ``min_contact_area / voxel^2`` = 2.5 cm^2 -> 16 points.
    """

    slide_step: Pos = 0.01
    """Step (m) of the slides along the object (the authors' 1 cm)."""
    deepen_step: Pos = 0.005
    """Step (m) of the palm deepening along the approach (cluster planner: 5 mm)."""
    keep_depths: Annotated[int, Field(ge=1)] = 3
    """Per ray, the deepest collision-free depths kept as grasps (cluster planner: 5)."""
    min_points: Annotated[int, Field(ge=1)] | None = None
    """Cloud points needed between the pads; None: ``round(min_contact_area / voxel**2)``."""
    min_contact_area: Finite = 2.5e-4
    """Surface (m^2) seen between the pads that counts as a grasp when ``min_points`` is None."""
    opening: Pos | None = None
    """Finger opening (m) for the approach; None: the world's ``gripper_max_opening`` (8 cm)."""
    pad_length: Pos | None = None
    """Length (m) of the fingertip pads along the approach; None: the robot spec's."""
    pad_half_width: Pos | None = None
    """Half width (m) of the pads across the palm; None: the robot spec's."""
    cloud_clearance: Finite = 0.002
    """Hand parts are inflated by this (m) against the cloud (a point this close is a contact)."""
    shelf_clearance: Finite = 0.005
    """Hand parts are inflated by this (m) against the shelf and obstacles (the arm model's default
    margin, so that the two checks agree; with an arm, the larger of the two is used)."""
    min_side_height: Finite = 0.015
    """Objects lower than this (m) get no horizontal (front/side) grasps: the lowest slide holds
    the fingers 8 mm above the floor (``shelf_clearance + floor_margin``), so the 17.6 mm pads
    start 9.7 mm up and would touch a lower object on less than 5 mm."""
    floor_margin: Finite = 0.003
    """Horizontal slides start with the fingers ``shelf_clearance + floor_margin`` above the floor
    (the extra covers the arm's IK tolerance: a solution may sit a few mm lower)."""
    slide_top_margin: Finite = 0.004
    """Horizontal slides stop this far (m) below the object's top."""
    edge_margin: Finite = 0.01
    """Slides along a horizontal object axis keep this far (m) from the cloud's ends."""
    max_lateral: Finite = 0.03
    """Largest shift (m) of the fingers' centre from the box axis towards the slice's middle."""
    lateral_step: Pos = 0.005
    """Lateral shifts are quantised to this (m) (rays with the same shift are batched)."""
    box_slack: Finite = 0.035
    """Orientations whose cloud is wider across the fingers than ``opening + box_slack`` are not
    tried (the cluster planner tries side grasps only across box dimensions under its opening;
    the slack keeps non-prisms whose box is loose, e.g. the duck's head on its 8.5 cm box)."""
    max_approach_deg: Finite = 100.0
    """Horizontal approaches deviating more than this from shelf ``+x`` are not tried."""
    min_yaw_separation_deg: Finite = 10.0
    """The approach along shelf ``+x`` is added to the box-axis approaches only when they all
    deviate from it by more than this (deg): nearly parallel approaches are the same grasps, and
    counting both would double ``g`` whenever perception noise turns a box by a degree."""
    min_overhang: Finite = 0.005
    """Points with ``x < -min_overhang`` are the overhanging part for edge grasps."""
    approach_clearance: Finite = 0.02
    """Pre-grasp: back off until the fingertips are this far (m) from the cloud in the hand's
    footprint."""
    min_backoff: Finite = 0.03
    """Shortest back-off (m) from the grasp to the pre-grasp."""
    exit_x: Finite = -0.05
    """The approach starts where the whole hand is at ``x`` below this (m): outside the cell."""
    forearm: bool = True
    """Add the robot spec's forearm core box (behind the flange) to the hand model."""
    neighbour_shift: Finite = 0.0
    """If > 0: a grasp also needs its neighbours shifted by +-this (m) along the slide axis to pass
    the cloud check (the cluster planner's 2 cm neighbour test). Off by default: on flat objects the
    vertical neighbours never exist."""
    reach_position_quantum: Finite = 0.01
    """Reachability is memoised on the TCP position rounded to this (m) in x and y (1 mm in z:
    heights sit on the slide grid already) and computed at the rounded pose."""
    reach_angle_quantum_deg: Finite = 2.0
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

    check_lift: Pos = 0.05
    """The physical grasp check lifts the closed hand this far (m); the grasp held when the
    object rose by more than 60% of it (``grasp_check``)."""
    finger_friction: Pos = 2.0
    """Lateral friction of the fingers and their pads in the physical grasp (PyBullet combines
    it with the object's as a product): rubber pads on card and plastic. At 1.5, five of the
    seven grasps that failed in the rescue benchmark were front grasps on the duck's ball that
    slipped out of the closing jaws; at 2.0 they hold (docs/calibration.md)."""

    def contact_points(self, voxel: float) -> int:
        """Cloud points needed between the pads: ``min_points``, or else ``min_contact_area``
        sampled at the perception's ``voxel``."""
        if self.min_points is not None:
            return int(self.min_points)
        return int(max(1, round(self.min_contact_area / voxel**2)))


class WorldConfig(_Model):
    sim: SimConfig = SimConfig()
    shelf: ShelfConfig = ShelfConfig()
    tool: ToolConfig = ToolConfig()
    camera: CameraConfig = CameraConfig()
    robot: RobotConfig = RobotConfig()
    perception: PerceptionConfig = PerceptionConfig()
    grasping: GraspingConfig = GraspingConfig()

    @model_validator(mode="after")
    def _tool_step_below_its_thickness(self) -> WorldConfig:
        """A tool that moves farther in one step than it is thick passes through thin objects
        unseen (tunnelling): the trial would look fine and be wrong."""
        step = max(self.tool.speed, self.tool.press_speed) * self.sim.timestep
        if step > self.tool.thickness:
            raise ValueError(
                f"tool.speed {self.tool.speed} m/s moves the tool {step * 1000:.1f} mm a step "
                f"(sim.timestep {self.sim.timestep:.4g} s), more than its "
                f"{self.tool.thickness * 1000:.0f} mm thickness: contacts would be missed"
            )
        return self


# --------------------------------------------------------------------------- objects.toml
class ObjectConfig(_Model):
    """One object: its shape, size in its resting pose, mass and friction (with variation)."""

    shape: Literal["box", "pouch", "duck_card"]
    size: tuple[Pos, Pos, Pos]
    """Extents (m) in the object's resting frame: along x (depth), y (width), z (height)."""
    mass: Pos
    friction: Pos
    mass_range: tuple[Pos, Pos] | None = None
    friction_range: tuple[Pos, Pos] | None = None
    apc_name: str = ""

    def footprint_half(self, yaw: float) -> tuple[float, float]:
        """Half extents (m) of the object's floor footprint along shelf x and y at a yaw."""
        dx, dy = self.size[0], self.size[1]
        c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
        return c * dx / 2 + s * dy / 2, s * dx / 2 + c * dy / 2

    @field_validator("mass_range", "friction_range")
    @classmethod
    def _ordered(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and v[1] < v[0]:
            raise ValueError(f"upper bound {v[1]} below lower bound {v[0]}")
        return v

    @field_validator("size")
    @classmethod
    def _perceivable(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(v) < MIN_OBJECT_EXTENT:
            raise ValueError(
                f"extent {min(v):g} m is below {MIN_OBJECT_EXTENT * 1000:.0f} mm: too small "
                "for the depth camera to see"
            )
        return v

    @model_validator(mode="after")
    def _nominal_in_range(self) -> ObjectConfig:
        for name, value, rng in (
            ("mass", self.mass, self.mass_range),
            ("friction", self.friction, self.friction_range),
        ):
            if rng is not None and not rng[0] <= value <= rng[1]:
                raise ValueError(
                    f"{name} {value} is outside its own {name}_range [{rng[0]}, {rng[1]}]"
                )
        return self


# --------------------------------------------------------------------------- actions.toml
class ActionParams(_Model):
    """Parameters of the ten actions (paper Sec. III-E); tuned as the paper did, empirically."""

    approach_gap: Pos = 0.05
    """Distance (m) from the front face where a front push starts."""
    side_approach_gap: Pos = 0.03
    """Distance (m) from the side face where a side push starts (less room there)."""
    push_pitch_deg: Annotated[float, Field(ge=0, le=80)] = 30.0
    """Tool pitch (tip down) for pushes: the arm reaches in over the floor's front edge."""
    pull_pitch_deg: Annotated[float, Field(ge=0, le=80)] = 10.0
    """Tool pitch for pulls: lower leaves room above tall objects, higher presses better."""
    fit_yaw_step_deg: Annotated[float, Field(ge=0, le=45)] = 10.0
    """A push whose tool, along the box's axis, has no collision-free path turns its tool
    towards the shelf's axis in steps of this many degrees (about the tip, which keeps its
    path) until one has; 0: never (the tool always along the box's axis). Only where the
    action's ``push_yaw`` is not chosen (a parameterized push chooses its own)."""
    fit_yaw_past_deg: Annotated[float, Field(ge=0, le=45)] = 20.0
    """How far past the shelf's axis the fitted push tool may turn."""
    fit_pitch_step_deg: Annotated[float, Field(ge=0, le=45)] = 2.0
    """A pull with no collision-free path lowers its tool's pitch in steps of this many degrees,
    down to level, until one has (the hand behind the tip then stays lower, under the ceiling
    above a tall object); 0: never."""
    fit_shift_step: Annotated[float, Field(ge=0, le=0.05)] = 0.01
    """Then, still with no way, a pull presses this much (m) nearer the cell's middle along the
    box's y, step by step up to ``fit_shift_max`` and never within 1 cm of the top's edge: the
    hand above a box against a side wall clears it; 0: never."""
    fit_shift_max: Annotated[float, Field(ge=0, le=0.1)] = 0.03
    push_distance: Pos = 0.06
    """How far (m) past the face a push goes (authors: 0.06); a1 and a6/a7."""
    front_side_push_distance: Pos = 0.12
    """How far (m) past the front face a front side push (a2/a3) goes: it turns the box about
    the far corner of that face, and 6 cm turned a standing box too little to expose a grasp
    (docs/calibration.md)."""
    push_height: Pos = 0.025
    """Height (m) of the pushing tool's centre above the floor, capped at half the box height."""
    push_height_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.35
    push_yaw: Annotated[float, Field(ge=-math.pi / 2, le=math.pi / 2)] = 0.0
    """Yaw (rad) of the pushing tool relative to the box's x axis, about the tip (+ = towards
    the box's left): the tool's shank swings within the cell while the tip's path stays on the
    box's axes. 0 (the paper's pushes) points the tool along the box's axis, which puts the
    shank and hand into a side wall when the box stands turned near it."""
    side_inset: Pos = 0.02
    """For front side pushes: distance (m) of the contact from the box side."""
    corner_push_distance: Pos = 0.08
    """How far (m) past the side a side corner push goes: it turns the box about its far corner."""
    corner_inset: Pos = 0.03
    """For side corner pushes: how far (m) past the front edge the tool tip reaches."""
    beyond_back: Pos = 0.02
    """For side surface pushes: how far (m) past the back edge the tool tip reaches."""
    pull_distance: Pos = 0.10
    """How far (m) a top pull (a8) drags the tip along -x; a fixed a8 drags a flat box farther
    (``pull_overhang``)."""
    pull_overhang: NonNeg = 0.045
    """A fixed a8 on a box lower than ``pull_overhang_max_height`` drags it until its front
    overhangs the shelf's front edge by this much (m; paper Fig. 11a: the overhang is what an
    edge grasp closes on), when that is farther than ``pull_distance``; 0: ``pull_distance``
    always. A parameterized a8 drags the ``pull_distance`` it chose."""
    pull_overhang_fraction: Annotated[float, Field(gt=0, lt=0.5)] = 0.35
    """The overhang is at most this share of the box's extent along x: its centre stays on the
    shelf."""
    pull_overhang_max_height: Pos = 0.05
    """Boxes at least this high (m) are dragged ``pull_distance`` only: they are grasped from the
    front or side, and an overhanging standing box topples off the edge."""
    max_pull_distance: Pos = 0.25
    """The longest drag (m) the overhang rule asks of a fixed a8."""
    side_pull_distance: Pos = 0.06
    pull_contact_offset: Finite = 0.02
    """Where the tip presses on the top, along x from the box centre (m, + = deeper)."""
    hover: Pos = 0.015
    """Height (m) above the top surface where pulls start and end: about four perception voxels
    above the perceived top. At 3 cm the hand met the 26 cm ceiling at the hover pose above the
    19 cm cat-food pouch (17 of D1's 29 unavailable pulls; docs/calibration.md)."""
    press_force: Pos = 6.0
    """Normal force (N) the gantry presses the tip down with during pulls."""
    clearance: NonNeg = 0.003
    """Minimum tool-to-shelf clearance (m) along a path for the action to be available."""


class ActionsConfig(_Model):
    params: ActionParams = ActionParams()
    """The nominal parameters: the fixed actions of the paper (D1, D2)."""
    enabled: tuple[str, ...] = ACTION_IDS
    parameters: dict[str, dict[str, Range]] = {}
    """Per action, the continuous parameters a parameterized grid draws and a parameterized
    planner chooses, each with its range ``[lo, hi]``; the nominal value (``params``) must lie
    in it. An action without an entry has no free parameter."""

    @field_validator("enabled")
    @classmethod
    def _known(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for a in v:
            if a not in ACTION_IDS:
                raise ValueError(f"unknown action {a!r} (known: a1..a10)")
        return v

    @model_validator(mode="after")
    def _parameters_read_by_their_action(self) -> ActionsConfig:
        for a, ranges in self.parameters.items():
            if a not in ACTION_IDS:
                raise ValueError(f"parameters.{a}: unknown action (known: a1..a10)")
            for name, rng in ranges.items():
                if name not in ACTION_PARAM_FIELDS[a]:
                    raise ValueError(
                        f"parameters.{a}.{name}: {a} does not read {name!r} (it reads "
                        f"{', '.join(sorted(ACTION_PARAM_FIELDS[a]))})"
                    )
                nominal = getattr(self.params, name)
                if not rng.lo <= nominal <= rng.hi or rng.hi <= rng.lo:
                    raise ValueError(
                        f"parameters.{a}.{name}: the range [{rng.lo}, {rng.hi}] must be wider "
                        f"than a point and hold the nominal params.{name} = {nominal}"
                    )
                if rng.lo <= 0 and name not in SIGNED_PARAMS:
                    raise ValueError(f"parameters.{a}.{name}: lo must be above 0, got {rng.lo}")
        return self

    def free_parameters(self, action: str) -> tuple[str, ...]:
        """The action's declared parameters, in the order of its ``[parameters]`` table."""
        return tuple(self.parameters.get(action, {}))

    def nominal(self, action: str) -> tuple[float, ...]:
        """The nominal values of :meth:`free_parameters`."""
        return tuple(float(getattr(self.params, n)) for n in self.free_parameters(action))


# --------------------------------------------------------------------------- datasets/*.toml
class Variation(_Model):
    """Per-trial variation drawn from the trial's seed (as real trials vary)."""

    position_error: NonNeg = 0.004
    """Std (m) of the placement error in x and y."""
    orientation_error_deg: NonNeg = 3.0
    mass_scale: Range = Range(lo=0.85, hi=1.15)
    friction_scale: Range = Range(lo=0.8, hi=1.2)
    depth_noise: bool = True


class Layout(_Model):
    """Positions x orientations of one object in a grid (paper Fig. 4).

    A position is ``(x, y)`` of the box centre in the shelf frame; ``y`` may instead be ``"left"``
    or ``"right"``: the object is then placed against that side wall (its footprint ``wall_gap``
    from it), as in D2. Orientations are yaws (deg) of the object's resting frame.
    """

    positions: tuple[tuple[Finite, Finite | Literal["left", "right"]], ...]
    orientations_deg: tuple[Finite, ...]
    wall_gap: NonNeg = 0.002

    @field_validator("positions", "orientations_deg")
    @classmethod
    def _non_empty(cls, v: tuple[Any, ...]) -> tuple[Any, ...]:
        if not v:
            raise ValueError("must not be empty")
        return v


class Sampling(_Model):
    """Configurations drawn instead of enumerated (``toolgrasp_cli.sampling``): per object,
    ``configurations`` poses of a scrambled Sobol sequence over its free footprint in the cell,
    and at each pose every action of the grid or a seeded subset of them."""

    method: Literal["sobol"] = "sobol"
    configurations: Annotated[int, Field(ge=1, le=1_000_000)]
    """Poses per object."""
    seed: Annotated[int, Field(ge=0)] = 0
    """The draw's seed: part of the grid (the same file, the same configurations), not of a run."""
    actions_per_configuration: Annotated[int, Field(ge=1)] | None = None
    """A seeded subset of the grid's actions at each pose (``None``: all of them)."""
    parameters: bool = False
    """Draw every trial's action parameters over their ranges (``actions.toml``
    ``[parameters]``), from a Sobol sequence of the grid's seed, instead of the nominal ones."""


class GridConfig(_Model):
    """A trial grid: objects x (positions x orientations, or sampled poses) x actions x repeats."""

    name: str
    description: str = ""
    objects: Annotated[tuple[str, ...], Field(min_length=1)]
    actions: Annotated[tuple[str, ...], Field(min_length=1)] = ACTION_IDS
    repeats: Annotated[int, Field(ge=1, le=100)] = 1
    layout: dict[str, Layout] = {}
    """Key ``default`` for every object, or an object name to override it."""
    sampling: Sampling | None = None
    """Instead of ``layout``: poses (and, if asked, action parameters) drawn per object."""
    variation: Variation = Variation()

    @field_validator("actions")
    @classmethod
    def _known(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for a in v:
            if a not in ACTION_IDS:
                raise ValueError(f"unknown action {a!r} (known: a1..a10)")
        return v

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        if not re.fullmatch(GRID_NAME_PATTERN, v) or ".." in v or len(v) > 64:
            raise ValueError(
                f"grid name {v!r} must be a plain word (letters, digits, '_', '.', '-'; no "
                "'..'): it names trial ids and files"
            )
        return v

    @model_validator(mode="after")
    def _layout_for_objects(self) -> GridConfig:
        if self.sampling is not None:
            if self.layout:
                raise ValueError("give either 'layout' (enumerated poses) or 'sampling', not both")
            k = self.sampling.actions_per_configuration
            if k is not None and k > len(self.actions):
                raise ValueError(
                    f"sampling.actions_per_configuration {k} exceeds the {len(self.actions)} "
                    "actions of the grid"
                )
            return self
        if not self.layout:
            raise ValueError("no 'layout' (enumerated poses) and no 'sampling' (drawn poses)")
        for o in self.objects:
            if o not in self.layout and "default" not in self.layout:
                raise ValueError(f"object {o!r} has no layout and there is no default layout")
        return self

    def layout_of(self, obj: str) -> Layout:
        return self.layout.get(obj) or self.layout["default"]

    def size(self, objects: Sequence[str] = (), actions: Sequence[str] = ()) -> int:
        """Trials in the grid (or in its ``objects`` x ``actions`` subset), by arithmetic alone."""
        objs = [o for o in self.objects if not objects or o in objects]
        n_actions = sum(1 for a in self.actions if not actions or a in actions)
        if self.sampling is not None:
            per_pose = min(n_actions, self.sampling.actions_per_configuration or n_actions)
            return len(objs) * self.sampling.configurations * per_pose * self.repeats
        n_places = sum(
            len(lay.positions) * len(lay.orientations_deg) for lay in map(self.layout_of, objs)
        )
        return n_places * n_actions * self.repeats


class Config(_Model):
    """Everything loaded from a config directory."""

    world: WorldConfig
    objects: dict[str, ObjectConfig]
    actions: ActionsConfig
    root: str = ""

    def digest(self) -> str:
        """A short hash of the config content, recorded with every dataset and model.

        The parameter ranges (``actions.parameters``) are left out: they change no fixed-action
        trial, and a parameterized trial records the values it was drawn with, which resuming
        checks trial by trial (``collect``), as it checks the seeds. So is a parameter added
        after datasets were recorded while it holds the value that builds their paths
        (``UNRECORDED_AT``), so that those datasets and models keep their digest."""
        dump = self.model_dump(mode="json", exclude={"root": True, "actions": {"parameters"}})
        for name, value in UNRECORDED_AT.items():
            if dump["actions"]["params"][name] == value:
                del dump["actions"]["params"][name]
        blob = json.dumps(dump, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- loading
def _read_toml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"{path}: file not found")
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def _format_error(path: Path, err: ValidationError, prefix: str = "") -> ConfigError:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"] if p != "__root__")
    field = f"{prefix}{'.' if prefix and loc else ''}{loc}" or "(top level)"
    msg = str(first["msg"]).removeprefix("Value error, ")
    if first["type"] == "missing":
        msg = "missing required field"
    more = len(err.errors()) - 1
    tail = f" (+{more} more problem{'s' if more > 1 else ''})" if more else ""
    return ConfigError(f"{path}: field '{field}': {msg}{tail}")


def _validate(model: type[_M], data: Any, path: Path, prefix: str = "") -> _M:
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise _format_error(path, e, prefix) from None


def check_fits(cfg: Config, path: Path) -> None:
    """Refuse an object that cannot stand in the cell in its resting pose."""
    shelf = cfg.world.shelf
    for name, obj in cfg.objects.items():
        dx, dy, dz = obj.size
        if min(dx, dy) > min(shelf.cell_width, shelf.cell_depth) or dz >= shelf.cell_height:
            raise ConfigError(
                f"{path}: field '{name}.size': object {dx:.3f} x {dy:.3f} x {dz:.3f} m "
                f"does not fit the {shelf.cell_depth:.2f} x {shelf.cell_width:.2f} x "
                f"{shelf.cell_height:.2f} m cell"
            )


def load_config(config_dir: str | Path = "configs") -> Config:
    """Load and validate ``world.toml``, ``objects.toml`` and ``actions.toml`` from a directory."""
    root = Path(config_dir)
    if not root.is_dir():
        raise ConfigError(
            f"{root}: config directory not found (run from the project's root, where configs/ "
            "lies, or give --config-dir)"
        )
    wpath, opath, apath = root / "world.toml", root / "objects.toml", root / "actions.toml"
    world = _validate(WorldConfig, _read_toml(wpath), wpath)
    raw_objects = _read_toml(opath)
    if not raw_objects:
        raise ConfigError(f"{opath}: field '(top level)': no objects defined")
    objects = {
        name: _validate(ObjectConfig, data, opath, prefix=name)
        for name, data in raw_objects.items()
    }
    actions = _validate(ActionsConfig, _read_toml(apath), apath)
    cfg = Config(world=world, objects=objects, actions=actions, root=str(root))
    check_fits(cfg, opath)
    return cfg


def resolve_grid_path(grid: str, config_dir: str | Path = "configs") -> Path:
    """A grid argument is a name in ``<config_dir>/datasets/`` or a path to a TOML file; a name
    with no file there is refused with the names there are (a mistyped name is the usual
    cause)."""
    p = Path(grid)
    if p.suffix == ".toml" or p.exists():
        return p
    path = Path(config_dir) / "datasets" / f"{grid}.toml"
    if not path.is_file() and path.parent.is_dir():
        known = sorted(f.stem for f in path.parent.glob("*.toml"))
        raise ConfigError(
            f"no grid {grid!r} in {path.parent} (there is no {path.name}; there are: "
            f"{', '.join(known) or 'none'}; or give a path to a .toml file)"
        )
    return path


def load_grid(
    grid: str | Path,
    cfg: Config,
    config_dir: str | Path = "configs",
    *,
    check_size: Callable[[GridConfig, Path], None] | None = None,
) -> GridConfig:
    """Load a grid and check it against the objects, actions and cell of ``cfg``
    (``check_size`` first: it can refuse a huge grid before its positions are checked)."""
    path = resolve_grid_path(str(grid), config_dir)
    g = _validate(GridConfig, _read_toml(path), path)
    if check_size is not None:
        check_size(g, path)
    shelf = cfg.world.shelf
    for o in g.objects:
        if o not in cfg.objects:
            raise ConfigError(
                f"{path}: field 'objects': unknown object {o!r} (known: {', '.join(cfg.objects)})"
            )
    for a in g.actions:
        if a not in cfg.actions.enabled:
            raise ConfigError(f"{path}: field 'actions': action {a!r} is not enabled")
    for key, lay in g.layout.items():
        if key != "default" and key not in cfg.objects:
            raise ConfigError(f"{path}: field 'layout.{key}': unknown object {key!r}")
        for i, (x, y) in enumerate(lay.positions):
            y_ok = isinstance(y, str) or abs(y) < shelf.cell_width / 2
            if not (0.0 < x < shelf.cell_depth and y_ok):
                raise ConfigError(
                    f"{path}: field 'layout.{key}.positions[{i}]': centre ({x}, {y}) m "
                    "is outside the cell"
                )
            for j, yaw_deg in enumerate(lay.orientations_deg):
                for o in g.objects if key == "default" else (key,):
                    if key == "default" and o in g.layout:
                        continue
                    hx, hy = cfg.objects[o].footprint_half(math.radians(yaw_deg))
                    yy = 0.0 if isinstance(y, str) else y
                    if abs(yy) + hy > shelf.cell_width / 2 or x + hx > shelf.cell_depth:
                        raise ConfigError(
                            f"{path}: field 'layout.{key}.positions[{i}]': {o} at ({x}, {y}) "
                            f"turned {yaw_deg} deg (orientation {j}) does not fit in the cell"
                        )
    return g
