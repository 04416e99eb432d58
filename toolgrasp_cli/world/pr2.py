"""A PR2-class robot (base, torso, right arm, parallel-jaw gripper) as a URDF written by the project.

Why generated: the project ships no meshes and downloads nothing; boxes, cylinders and a sphere of
the published sizes are enough for reachability, collision checks and a physical grasp in PyBullet.
:func:`pr2_urdf_text` makes the text, :func:`write_pr2_urdf` writes it, :func:`pr2_urdf_path`
caches it once per distinct text (digest-named file, written atomically).

Sources of the numbers. "Published" means the public ``pr2_description`` package of the PR2 (its
joint origins, axes and limits), as restated in this project's robot issue; "chosen" means picked
here, where the description has only meshes or nothing that matters for this project.

- **Frames, axes, limits (published).** Torso ``torso_lift_joint``: prismatic along ``z`` at
  ``(-0.05, 0, 0.739675)`` from ``base_link``, travel 0-0.33 m. Right arm from ``torso_lift_link``:
  ``r_shoulder_pan_joint`` at ``(0, -0.188, 0)``, axis ``z``, [-2.2854, 0.7146];
  ``r_shoulder_lift_joint`` at ``(0.1, 0, 0)``, axis ``y``, [-0.5236, 1.3963];
  ``r_upper_arm_roll_joint`` at 0, axis ``x``, [-3.9, 0.8]; ``r_elbow_flex_joint`` at
  ``(0.4, 0, 0)``, axis ``y``, [-2.3213, 0]; ``r_forearm_roll_joint`` at 0, axis ``x``,
  continuous; ``r_wrist_flex_joint`` at ``(0.321, 0, 0)``, axis ``y``, [-2.18, 0];
  ``r_wrist_roll_joint`` at 0, axis ``x``, continuous; ``r_gripper_tool_frame`` 0.18 m along
  ``x`` from the wrist roll (= palm) frame. Head pan at ``(-0.01707, 0, 0.38145)`` from the torso.
  With all joints at zero the arm points along the base's ``+x`` and the tool frame sits at
  ``(-0.05 + 0.1 + 0.4 + 0.321 + 0.18, -0.188, 0.739675 + torso)`` = ``(0.951, -0.188, ...)``.
- **Link sizes (approximate outline dimensions of the real links, from the issue).** Base footprint 0.668 x 0.668 m;
  shoulder body a cylinder of radius 0.1 m and 0.4 m height around the pan axis; shoulder lift a
  sphere of radius 0.1 m; upper arm 0.4 m long with a 0.12 x 0.12 m section; elbow a 0.1 m cube;
  forearm section 0.12 x 0.12 m, 0.26 m long; wrist flex 0.065 x 0.043 x 0.078 m (x, y, z) on its
  axis; palm 0.096 m along the approach ``x``, 0.101 m across the opening ``y``, 0.0485 m thick
  ``z``; fingers 0.078 m long, 0.023 m high (``z``), reaching 0.074 m past the palm's front (palm
  front at 0.18 - 0.074 = 0.106 m, so the palm spans x in [0.010, 0.106] from the wrist roll);
  the outer width of both fingers 0.166 m at a 0.077 m gap, i.e. 0.0445 m per finger.
- **Masses (published values, rounded).** Shoulder pan 25 kg, shoulder lift 2.7, upper arm 6, elbow 1.9,
  forearm 2.7, wrist flex 0.6, palm 0.58 kg. Chosen: base 100 kg (the base is fixed in the
  simulation anyway), torso 30 kg, head 6 kg, finger 0.17 + pad 0.04 kg, 0.1 kg on the shapeless
  roll links and 0.01 kg on the frame-only links (PyBullet needs a positive mass on every link).
  Inertias: solid box ``m (b^2 + c^2) / 12``, cylinder and sphere formulas, of a link's first
  (main) shape, about its centre, which is also the centre of mass.
- **Chosen shapes.** Base: box 0.668 x 0.668 x 0.30 m standing on ``z = 0`` of ``base_link``
  (the real base's top is at about 0.3 m). Torso: a 0.27 x 0.30 m column from 0.73 m below to
  0.05 m above the ``torso_lift_link`` frame (the spine between the shoulders; at the lowest torso
  position its bottom stays 1 cm above the floor ``z = 0``), a 0.10 m square neck
  up to the head pan, and the head as a 0.25 m cube standing on the head pan frame with a
  Kinect-sized bar (0.063 x 0.28 x 0.038 m, chosen) on top. Torso effort 10 kN and speed
  0.013 m/s: chosen (strong and slow; the torso is normally locked at a configured height).
- **Joint ends (chosen, so the elbow and wrist can fold).** Plain boxes of the published sections
  would collide with each other from 48 deg of wrist flex and 57 deg of elbow flex (measured with
  PyBullet), far inside the joints' ranges; the real links narrow at the joints. So: the upper
  arm's last 0.10 m (to the
  elbow axis) is only 0.06 m thick in its flex plane (``z``), a clevis; the forearm spans
  x in [0.04, 0.29] from the forearm roll axis (0.25 m of the published ~0.26), its first 0.05 m a
  cylinder of the section's diameter (it rolls inside the elbow cube, so it overlaps that cube the
  same way in every configuration), its last 0.06 m 0.06 m thick in ``z``, and it ends 3.1 cm
  short of the wrist flex axis, just beyond the palm's swing radius; the palm's rear 0.03 m is the
  round wrist roll flange (a cylinder as thick as the palm). Now the forearm first touches the
  upper arm at an elbow flex of -1.72 rad (of -2.32), and the hand first touches the forearm at a
  wrist flex of -1.76 rad (of -2.18), whatever the rolls.
- **Gripper (a departure).** The PR2's fingers are a four-bar linkage; here they are two parallel
  jaws on prismatic joints along the palm's ``+y`` (``r_gripper_l_finger_joint``) and ``-y``
  (``r_gripper_r_finger_joint``), each 0-0.045 m (gap 0-9 cm; the paper's gripper opens 8 cm),
  effort 50 N, velocity 0.1 m/s (chosen). Each finger is a *knuckle* box on the finger link,
  x in [0.106, 0.160], from 5 mm outside the pad plane to 0.0445 m out (the published outer width
  at a 7.7 cm gap, the opening at which the hand moves into clutter), and a *pad* on its own fixed
  link ``r_gripper_*_finger_tip_link``: x in [0.160, 0.184], 0.018 m thick (chosen, the PR2's
  fingertips are 1.5-2 cm thick), inner face at the joint value from the palm's centre plane. Only
  the pads touch a grasped object (the knuckles are recessed), and as their own links they can
  get their own friction (``changeDynamics`` on the tip link). Closed, the parallel jaws are 8.9 cm
  wide outside where the real linkage is 11.1 cm.
- **TCP frame (project convention).** ``r_gripper_tcp`` is fixed to ``r_gripper_tool_frame`` with
  ``rpy = (0, pi/2, 0)``: its ``z`` is the PR2 approach ``x``, its ``y`` the closing direction
  (PR2 ``y``, the left finger opens along ``+y``), and ``x = y cross z`` is PR2's ``-z``.
- **Omitted.** The left arm, the head's pan/tilt motion (the head is fixed, ``head_pan_joint`` is a
  fixed joint), the casters, laser tilt and the base's drive: the base stands still in this
  project's cell. Arm efforts and velocities are round values of the PR2's order (30 N m for the
  shoulder and elbow, 10 N m for the wrist), chosen; except the shoulder lift, 100 N m: the real
  arm's weight is carried by a passive spring counterbalance, which the model lacks, and holding
  the outstretched arm against gravity takes about 46 N m (PyBullet's inverse dynamics).

Shapes that overlap or touch in the zero configuration by construction (joint housings, the
shoulder sphere inside the torso and shoulder cylinder, ...) are listed in
:data:`PR2_OVERLAPPING`: never test those pairs for self-collision.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import tempfile
from dataclasses import dataclass, field
from typing import Any

PR2_BASE_LINK = "base_link"
PR2_TORSO_JOINT = "torso_lift_joint"
PR2_ARM_JOINTS: tuple[str, ...] = (
    "r_shoulder_pan_joint",
    "r_shoulder_lift_joint",
    "r_upper_arm_roll_joint",
    "r_elbow_flex_joint",
    "r_forearm_roll_joint",
    "r_wrist_flex_joint",
    "r_wrist_roll_joint",
)
"""The 7 arm joints, shoulder to wrist (the DOFs of a chain to the TCP with the torso locked)."""
PR2_FINGER_JOINTS: tuple[str, str] = ("r_gripper_l_finger_joint", "r_gripper_r_finger_joint")
PR2_PAD_LINKS: tuple[str, str] = ("r_gripper_l_finger_tip_link", "r_gripper_r_finger_tip_link")
PR2_TOOL_FRAME = "r_gripper_tool_frame"
PR2_TCP_LINK = "r_gripper_tcp"
"""The project's TCP frame: z = approach, y = closing (module docstring)."""

PR2_OVERLAPPING: tuple[tuple[str, str], ...] = (
    ("base_link", "torso_lift_link"),
    ("torso_lift_link", "r_shoulder_pan_link"),
    ("torso_lift_link", "r_shoulder_lift_link"),
    ("r_shoulder_pan_link", "r_shoulder_lift_link"),
    ("r_shoulder_pan_link", "r_upper_arm_link"),
    ("r_shoulder_lift_link", "r_upper_arm_link"),
    ("r_upper_arm_link", "r_elbow_flex_link"),
    ("r_elbow_flex_link", "r_forearm_link"),
    ("r_forearm_link", "r_wrist_flex_link"),
    ("r_wrist_flex_link", "r_gripper_palm_link"),
    ("r_gripper_palm_link", "r_gripper_l_finger_link"),
    ("r_gripper_palm_link", "r_gripper_r_finger_link"),
    ("r_gripper_l_finger_link", "r_gripper_l_finger_tip_link"),
    ("r_gripper_r_finger_link", "r_gripper_r_finger_tip_link"),
)
"""Link pairs whose shapes overlap or touch by construction (not a self-collision)."""


_V3 = tuple[float, float, float]


@dataclass(frozen=True)
class PR2Params:
    """What may be tuned in the generated PR2; the defaults are the module docstring's numbers."""

    torso_origin: _V3 = (-0.05, 0.0, 0.739675)
    torso_travel: float = 0.33
    shoulder_y: float = -0.188
    shoulder_lift_x: float = 0.1
    upper_arm_length: float = 0.4
    forearm_length: float = 0.321
    """Elbow (forearm roll) to wrist flex axis."""
    tool_frame_x: float = 0.18
    """Wrist roll to the tool frame along the approach."""
    arm_limits: tuple[tuple[float, float] | None, ...] = (
        (-2.2854, 0.7146),
        (-0.5236, 1.3963),
        (-3.9, 0.8),
        (-2.3213, 0.0),
        None,
        (-2.18, 0.0),
        None,
    )
    """Limits of :data:`PR2_ARM_JOINTS` (``None``: continuous)."""
    arm_effort: tuple[float, ...] = (30.0, 100.0, 30.0, 30.0, 30.0, 10.0, 10.0)
    """N m; the shoulder lift's 100 stands in for the PR2's gravity counterbalance spring."""
    arm_velocity: tuple[float, ...] = (2.0, 2.0, 3.0, 3.0, 3.5, 3.0, 3.5)
    forearm_x: tuple[float, float] = (0.04, 0.29)
    forearm_section: float = 0.12
    forearm_round: float = 0.05
    """Length of the forearm's round (cylinder) end at the elbow, so that it rolls in place."""
    forearm_taper: float = 0.06
    """Length of the forearm's end at the wrist that is only ``clevis_thickness`` thick."""
    upper_arm_section: float = 0.12
    upper_arm_clevis: float = 0.10
    """Length of the upper arm's end at the elbow that is only ``clevis_thickness`` thick."""
    clevis_thickness: float = 0.06
    """Thickness (in the flex plane) of the joint ends, so the elbow and wrist can fold."""
    wrist_flex_size: _V3 = (0.065, 0.043, 0.078)
    palm_x: tuple[float, float] = (0.010, 0.106)
    palm_width: float = 0.101
    palm_flange: float = 0.03
    """Length of the palm's round rear end (the wrist roll flange, as thick as the palm)."""
    palm_thickness: float = 0.0485
    finger_travel: float = 0.045
    """Upper limit of each finger joint (the gap is twice the joint value)."""
    finger_effort: float = 50.0
    finger_velocity: float = 0.1
    finger_length: float = 0.078
    finger_height: float = 0.023
    finger_outer: float = 0.0445
    """Outer face of a finger from its pad plane (y)."""
    pad_length: float = 0.024
    pad_thickness: float = 0.018
    knuckle_recess: float = 0.005
    """How far the knuckle's inner face stands back from the pad plane."""
    include_head: bool = True
    masses: dict[str, float] = field(
        default_factory=lambda: {
            "base_link": 100.0,
            "torso_lift_link": 30.0,
            "head_pan_link": 6.0,
            "r_shoulder_pan_link": 25.0,
            "r_shoulder_lift_link": 2.7,
            "r_upper_arm_link": 6.0,
            "r_elbow_flex_link": 1.9,
            "r_forearm_link": 2.7,
            "r_wrist_flex_link": 0.6,
            "r_gripper_palm_link": 0.58,
            "finger": 0.17,
            "pad": 0.04,
        }
    )


# --------------------------------------------------------------------------- URDF building blocks
def _num(v: float) -> str:
    r = round(float(v), 12)
    return "0" if r == 0 else repr(r)


def _vec(v: tuple[float, ...] | list[float]) -> str:
    return " ".join(_num(x) for x in v)


@dataclass(frozen=True)
class _Shape:
    kind: str  # "box", "cylinder" (along its local z), "sphere"
    size: tuple[float, ...]  # box (x, y, z); cylinder (radius, length); sphere (radius,)
    xyz: _V3 = (0.0, 0.0, 0.0)
    rpy: _V3 = (0.0, 0.0, 0.0)

    def geometry(self) -> str:
        if self.kind == "box":
            return f'<box size="{_vec(self.size)}"/>'
        if self.kind == "cylinder":
            return f'<cylinder radius="{_num(self.size[0])}" length="{_num(self.size[1])}"/>'
        return f'<sphere radius="{_num(self.size[0])}"/>'

    def inertia(self, m: float) -> _V3:
        """Principal moments (ixx, iyy, izz) of a solid shape of mass ``m`` about its centre."""
        if self.kind == "box":
            a, b, c = self.size
            return (m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12)
        if self.kind == "cylinder":
            r, h = self.size
            i = m * (3 * r * r + h * h) / 12
            return (i, i, m * r * r / 2)
        i = 2 * m * self.size[0] ** 2 / 5
        return (i, i, i)


def _box_span(x: tuple[float, float], y: tuple[float, float], z: tuple[float, float]) -> _Shape:
    """A box from its extent along each axis of the link frame."""
    return _Shape(
        "box",
        (x[1] - x[0], y[1] - y[0], z[1] - z[0]),
        ((x[0] + x[1]) / 2, (y[0] + y[1]) / 2, (z[0] + z[1]) / 2),
    )


def _nonempty(shapes: list[_Shape]) -> list[_Shape]:
    """The shapes with a positive size (a tunable part set to zero length disappears)."""
    return [s for s in shapes if min(s.size) > 1e-9]


def _link(name: str, mass: float, shapes: list[_Shape], color: str) -> str:
    if shapes:
        main = shapes[0]
        ixx, iyy, izz = main.inertia(mass)
        com, rpy = main.xyz, main.rpy
    else:
        ixx = iyy = izz = max(mass * 1e-3, 1e-6)
        com, rpy = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    out = [f'  <link name="{name}">']
    out.append(
        f'    <inertial><origin xyz="{_vec(com)}" rpy="{_vec(rpy)}"/><mass value="{_num(mass)}"/>'
        f'<inertia ixx="{_num(ixx)}" ixy="0" ixz="0" iyy="{_num(iyy)}" iyz="0" izz="{_num(izz)}"/>'
        "</inertial>"
    )
    for s in shapes:
        origin = f'<origin xyz="{_vec(s.xyz)}" rpy="{_vec(s.rpy)}"/>'
        out.append(
            f"    <visual>{origin}<geometry>{s.geometry()}</geometry>"
            f'<material name="{color}"/></visual>'
        )
        out.append(f"    <collision>{origin}<geometry>{s.geometry()}</geometry></collision>")
    out.append("  </link>")
    return "\n".join(out)


def _joint(
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz: tuple[float, ...] = (0.0, 0.0, 0.0),
    rpy: tuple[float, ...] = (0.0, 0.0, 0.0),
    axis: tuple[float, ...] | None = None,
    limit: tuple[float, float] | None = None,
    effort: float = 0.0,
    velocity: float = 0.0,
) -> str:
    out = [f'  <joint name="{name}" type="{kind}">']
    out.append(f'    <parent link="{parent}"/><child link="{child}"/>')
    out.append(f'    <origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>')
    if axis is not None:
        out.append(f'    <axis xyz="{_vec(axis)}"/>')
    if kind in ("revolute", "prismatic"):
        assert limit is not None
        out.append(
            f'    <limit lower="{_num(limit[0])}" upper="{_num(limit[1])}" '
            f'effort="{_num(effort)}" velocity="{_num(velocity)}"/>'
        )
    elif kind == "continuous":
        out.append(f'    <limit effort="{_num(effort)}" velocity="{_num(velocity)}"/>')
    out.append("  </joint>")
    return "\n".join(out)


_COLORS = {
    "dark": "0.25 0.25 0.27 1",
    "grey": "0.7 0.7 0.72 1",
    "red": "0.75 0.15 0.15 1",
    "white": "0.92 0.92 0.92 1",
    "black": "0.08 0.08 0.08 1",
}


# --------------------------------------------------------------------------- the robot
def pr2_urdf_text(params: PR2Params | None = None, **overrides: Any) -> str:
    """The URDF text of the PR2 model (``params``, then keyword overrides of its fields)."""
    p = params or PR2Params()
    if overrides:
        p = dataclasses.replace(p, **overrides)
    m = p.masses
    parts = ['<?xml version="1.0"?>', '<robot name="pr2_toolgrasp">']
    parts += [f'  <material name="{k}"><color rgba="{v}"/></material>' for k, v in _COLORS.items()]

    def link(name: str, mass: float, shapes: list[_Shape], color: str = "grey") -> None:
        parts.append(_link(name, mass, shapes, color))

    def joint(*args: Any, **kw: Any) -> None:
        parts.append(_joint(*args, **kw))

    # base and torso
    link("base_link", m["base_link"], [_box_span((-0.334, 0.334), (-0.334, 0.334), (0.0, 0.30))])
    joint(
        PR2_TORSO_JOINT,
        "prismatic",
        "base_link",
        "torso_lift_link",
        xyz=p.torso_origin,
        axis=(0.0, 0.0, 1.0),
        limit=(0.0, p.torso_travel),
        effort=10000.0,
        velocity=0.013,
    )
    head_z = 0.38145
    link(
        "torso_lift_link",
        m["torso_lift_link"],
        [
            _box_span((-0.135, 0.135), (-0.15, 0.15), (-0.73, 0.05)),
            _box_span((-0.067, 0.033), (-0.05, 0.05), (0.05, head_z)),
        ],
        "white",
    )
    if p.include_head:
        joint(
            "head_pan_joint", "fixed", "torso_lift_link", "head_pan_link", xyz=(-0.01707, 0, head_z)
        )
        link(
            "head_pan_link",
            m["head_pan_link"],
            [
                _box_span((-0.125, 0.125), (-0.125, 0.125), (0.0, 0.25)),
                _box_span((-0.0315, 0.0315), (-0.14, 0.14), (0.25, 0.288)),
            ],
            "dark",
        )

    # right arm
    lim, eff, vel = p.arm_limits, p.arm_effort, p.arm_velocity
    names = PR2_ARM_JOINTS

    def arm_joint(i: int, parent: str, child: str, xyz: _V3, axis: _V3) -> None:
        kind = "continuous" if lim[i] is None else "revolute"
        joint(names[i], kind, parent, child, xyz=xyz, axis=axis, limit=lim[i], effort=eff[i],
              velocity=vel[i])  # fmt: skip

    X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    arm_joint(0, "torso_lift_link", "r_shoulder_pan_link", (0.0, p.shoulder_y, 0.0), Z)
    link("r_shoulder_pan_link", m["r_shoulder_pan_link"], [_Shape("cylinder", (0.1, 0.4))], "white")
    arm_joint(1, "r_shoulder_pan_link", "r_shoulder_lift_link", (p.shoulder_lift_x, 0.0, 0.0), Y)
    link("r_shoulder_lift_link", m["r_shoulder_lift_link"], [_Shape("sphere", (0.1,))], "dark")
    arm_joint(2, "r_shoulder_lift_link", "r_upper_arm_roll_link", (0.0, 0.0, 0.0), X)
    link("r_upper_arm_roll_link", 0.1, [])
    joint("r_upper_arm_joint", "fixed", "r_upper_arm_roll_link", "r_upper_arm_link")
    h, t = p.upper_arm_section / 2, p.clevis_thickness / 2
    x1 = p.upper_arm_length - p.upper_arm_clevis
    link("r_upper_arm_link", m["r_upper_arm_link"], _nonempty([
        _box_span((0.0, x1), (-h, h), (-h, h)),
        _box_span((x1, p.upper_arm_length), (-h, h), (-t, t)),
    ]), "grey")  # fmt: skip
    arm_joint(3, "r_upper_arm_link", "r_elbow_flex_link", (p.upper_arm_length, 0.0, 0.0), Y)
    link("r_elbow_flex_link", m["r_elbow_flex_link"], [_Shape("box", (0.1, 0.1, 0.1))], "dark")
    arm_joint(4, "r_elbow_flex_link", "r_forearm_roll_link", (0.0, 0.0, 0.0), X)
    link("r_forearm_roll_link", 0.1, [])
    joint("r_forearm_joint", "fixed", "r_forearm_roll_link", "r_forearm_link")
    h = p.forearm_section / 2
    f0, f3 = p.forearm_x
    f1, f2 = f0 + p.forearm_round, f3 - p.forearm_taper
    link("r_forearm_link", m["r_forearm_link"], _nonempty([
        _box_span((f1, f2), (-h, h), (-h, h)),
        _Shape("cylinder", (h, f1 - f0), ((f0 + f1) / 2, 0.0, 0.0), (0.0, math.pi / 2, 0.0)),
        _box_span((f2, f3), (-h, h), (-t, t)),
    ]), "grey")  # fmt: skip
    arm_joint(5, "r_forearm_link", "r_wrist_flex_link", (p.forearm_length, 0.0, 0.0), Y)
    link("r_wrist_flex_link", m["r_wrist_flex_link"], [_Shape("box", p.wrist_flex_size)], "dark")
    arm_joint(6, "r_wrist_flex_link", "r_wrist_roll_link", (0.0, 0.0, 0.0), X)
    link("r_wrist_roll_link", 0.1, [])

    # gripper
    joint("r_gripper_palm_joint", "fixed", "r_wrist_roll_link", "r_gripper_palm_link")
    w, t = p.palm_width / 2, p.palm_thickness / 2
    xr = p.palm_x[0] + p.palm_flange
    link("r_gripper_palm_link", m["r_gripper_palm_link"], _nonempty([
        _box_span((xr, p.palm_x[1]), (-w, w), (-t, t)),
        _Shape("cylinder", (t, xr - p.palm_x[0]), ((p.palm_x[0] + xr) / 2, 0.0, 0.0),
               (0.0, math.pi / 2, 0.0)),
    ]))  # fmt: skip
    x0 = p.palm_x[1]
    x_pad = x0 + p.finger_length - p.pad_length
    fz = p.finger_height / 2
    for side, sign in (("l", 1.0), ("r", -1.0)):
        finger, tip = f"r_gripper_{side}_finger_link", f"r_gripper_{side}_finger_tip_link"
        joint(
            f"r_gripper_{side}_finger_joint",
            "prismatic",
            "r_gripper_palm_link",
            finger,
            axis=(0.0, sign, 0.0),
            limit=(0.0, p.finger_travel),
            effort=p.finger_effort,
            velocity=p.finger_velocity,
        )
        ys = sorted((sign * p.knuckle_recess, sign * p.finger_outer))
        link(finger, m["finger"], [_box_span((x0, x_pad), (ys[0], ys[1]), (-fz, fz))], "dark")
        joint(f"r_gripper_{side}_finger_tip_joint", "fixed", finger, tip)
        ys = sorted((0.0, sign * p.pad_thickness))
        link(tip, m["pad"], [_box_span((x_pad, x0 + p.finger_length), (ys[0], ys[1]), (-fz, fz))],
             "black")  # fmt: skip
    joint(
        "r_gripper_tool_joint",
        "fixed",
        "r_gripper_palm_link",
        PR2_TOOL_FRAME,
        xyz=(p.tool_frame_x, 0.0, 0.0),
    )
    link(PR2_TOOL_FRAME, 0.01, [])
    joint("r_gripper_tcp_joint", "fixed", PR2_TOOL_FRAME, PR2_TCP_LINK, rpy=(0.0, math.pi / 2, 0.0))
    link(PR2_TCP_LINK, 0.01, [])
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def write_pr2_urdf(path: str, params: PR2Params | None = None, **overrides: Any) -> str:
    """Write the PR2 URDF to ``path`` (atomically: a temporary file, then ``os.replace``)."""
    text = pr2_urdf_text(params, **overrides)
    _write_atomic(path, text)
    return path


def _write_atomic(path: str, text: str) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".pr2-", suffix=".urdf.tmp", dir=folder)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def pr2_urdf_path(
    params: PR2Params | None = None, cache_dir: str | None = None, **overrides: Any
) -> str:
    """Path of the PR2 URDF in a cache directory, written once per distinct text.

    The file name holds a digest of the text, and it is written to a temporary name and renamed,
    so parallel workers never read a half-written file and different parameters never collide.
    Default directory: ``<tempdir>/toolgrasp-urdf``.
    """
    text = pr2_urdf_text(params, **overrides)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = cache_dir or os.path.join(tempfile.gettempdir(), "toolgrasp-urdf")
    path = os.path.join(folder, f"pr2-{digest}.urdf")
    try:
        with open(path) as f:
            if f.read() == text:
                return path
    except OSError:
        pass
    _write_atomic(path, text)
    return path
