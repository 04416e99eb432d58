"""The arm: a Franka Panda that decides whether tool poses and grasps are *feasible*.

The physics of the tool is done by a force-limited gantry (``world/tool.py``); like the paper's
robot (Sec. III-D, III-E), the arm model answers what a real robot answers with IK, a collision
checker and a motion planner: can the hand reach this grasp, can the held tool go through this pose
sequence, is there a collision-free joint path to there.

Frames (all poses are in the shelf frame S, the simulation's world frame):

- **TCP frame** of the hand (URDF link ``panda_grasptarget``, 0.105 m along ``z`` from the
  ``panda_hand`` frame): origin between the centres of the two fingertip pads; ``z`` = approach
  direction (out of the palm); ``y`` = finger closing direction (the left finger opens along
  ``+y``); ``x = y cross z``, across the palm's thin (63 mm) side. In this frame the palm spans
  ``z in [-0.131, -0.039]`` and ``|y| <= 0.104`` (the hand is 20 cm wide along ``y``), the fingers
  ``z in [-0.047, +0.007]``; the flange (link 7) reaches back to ``z = -0.16``.
- **Tool grasp** (paper Sec. III-E: always the same grasp): approach ``z`` along the tool's
  ``+x_T`` (towards the tip), TCP on the tool's axis ``GRIP_FROM_END`` (22 mm) from its rear end,
  fingers closing across the 30 mm width (``y = y_T``, ``robot.tool_grip = "width"``) or across
  the 5 mm thickness (``y = z_T``, ``"thickness"``). ``ArmModel.tool_in_hand`` is this fixed
  transform (T in the TCP frame); ``hand = tool_pose * inverse(tool_in_hand)``.

Collision model: the URDF's collision meshes (PyBullet's convex hulls) against the boxes of
:func:`toolgrasp_cli.world.shelf.shelf_boxes` plus the room floor (``ground``) and object boxes,
by ``getClosestPoints`` with a clearance ``margin`` on the pairs whose AABBs come that close. The
rigid part of the hand (palm, fingers, flange) is tested at the target pose before any IK.
Self-collision is checked (at zero margin) between hand/fingers/flange and links 0-3, link 6 and
links 0-2, and link 5 and links 0-1 and the hand/fingers; adjacent links are never tested, and
neither is the held tool against the hand, fingers and flange that hold it. IK ignores collisions
and self-collisions, and keeps the joints within the URDF limits.

IK: PyBullet's solver from the seed (the previous pose of a path, or a fixed nominal pose),
polished by a batched numpy damped-least-squares IK; if that fails or collides, the batched IK
from fixed seeds yields up to four distinct solutions, each collision-checked. Accepted when forward
kinematics puts the TCP within ``POS_TOL`` (5 mm) and ``ROT_TOL`` (3 deg) of the target.

Every ``ArmModel`` / ``PhysicalArm`` uses one explicit client, nothing lives at module level, and
the same query gives the same answer whatever was asked before (seeds are fixed per query).

Base placement (``RobotConfig.base_position``, default 0.42 m in front of and 0.40 m below the
front edge of the cell floor, facing +x): chosen with :func:`reachability_map`; see the docstring
there and ``python -m toolgrasp_cli.world.robot``.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import time
import xml.etree.ElementTree as ET
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as pb
import pybullet_data
from numpy.typing import ArrayLike, NDArray
from pybullet_utils.bullet_client import BulletClient

from toolgrasp_cli.config import WorldConfig
from toolgrasp_cli.geometry import Pose, ToolPose, rot_x, rot_y, rot_z
from toolgrasp_cli.state import ObjectState
from toolgrasp_cli.world.bullet import connect_direct
from toolgrasp_cli.world.shelf import BoxGeom, shelf_boxes

GRIP_FROM_END = 0.022
"""Distance (m) of the TCP from the tool's rear end along its axis (the handle centre)."""

TCP_FROM_HAND = 0.105
"""Offset (m) of the TCP from the ``panda_hand`` link frame along its ``z`` (URDF grasptarget)."""

FINGER_FROM_HAND = 0.0584
"""Offset (m) of the finger joints from the ``panda_hand`` frame along ``z`` (URDF)."""

_FLANGE = 0.107
"""Offset (m) of the hand (link 8) from link 7 along ``z`` (URDF ``panda_joint8``)."""

N_ARM = 7

_Joints = Sequence[float] | NDArray[np.float64]

POS_TOL = 0.005
"""IK acceptance: TCP position error (m) measured by forward kinematics."""

ROT_TOL = math.radians(3.0)
"""IK acceptance: TCP orientation error (rad)."""

# Nominal joint configurations (IK solutions found with this model at the default base).
HOME: tuple[float, ...] = (0.0, -1.5, 0.0, -2.95, 0.0, 2.2, 0.785398)
"""Retracted in front of the shelf: TCP at about (-0.15, 0, 0.08), pointing 45 deg down into it."""
_READY_GRASP: tuple[float, ...] = (0.451, -0.525, -0.445, -2.529, -2.967, 2.649, 0.458)
"""Front grasp at (0.10, 0, 0.06), approach +x."""
_READY_TOOL_EDGE: tuple[float, ...] = (0.0, -0.616, 0.0, -2.551, 0.0, 2.982, 0.785)
"""Tool tip at (0.20, 0, 0.08), pitch 30 deg, on edge (roll pi/2)."""
_READY_TOOL_FLAT: tuple[float, ...] = (0.293, -1.02, -0.331, -2.792, -0.756, 2.793, -0.251)
"""Tool tip at (0.10, 0, 0.05), pitch 30 deg, flat (roll 0)."""
_READY = np.array([HOME, _READY_GRASP, _READY_TOOL_EDGE, _READY_TOOL_FLAT])


# --------------------------------------------------------------------------- value types
@dataclass(frozen=True)
class Reach:
    """The answer of a feasibility query.

    ``reason`` is empty when ``ok``, else one line naming the pose and the cause, e.g.
    ``"pose 2: IK error 0.031 m"`` or ``"pose 1: link panda_link6 hits wall_left"``. ``joints``
    holds the 7 arm joint values of every pose checked successfully (all of them when ``ok``).
    """

    ok: bool
    reason: str
    joints: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class ObjectBox:
    """An oriented box standing on the floor: the perceived bounding box of an object."""

    center: tuple[float, float, float]
    yaw: float
    half: tuple[float, float, float]

    @classmethod
    def from_state(cls, s: ObjectState, inflate: float = 0.0) -> ObjectBox:
        """Box of a state ``(x, y, theta, h, w, d)``: centre ``(x, y, h/2)``, half ``(d, w, h)/2``.

        ``inflate`` (m) grows every half extent (a safety margin for perception error).
        """
        return cls(
            (float(s.x), float(s.y), float(s.h) / 2),
            float(s.theta),
            (float(s.d) / 2 + inflate, float(s.w) / 2 + inflate, float(s.h) / 2 + inflate),
        )

    def contains(self, points: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Which points (N, 3) lie inside the box."""
        local = (np.asarray(points, dtype=float) - np.asarray(self.center)) @ rot_z(self.yaw)
        return np.all(np.abs(local) <= np.asarray(self.half), axis=-1)


# --------------------------------------------------------------------------- hand geometry
def _urdf_path(world: WorldConfig) -> str:
    path = world.robot.urdf
    return path if os.path.isabs(path) else os.path.join(pybullet_data.getDataPath(), path)


@functools.cache
def _mesh_vertices(name: str) -> NDArray[np.float64]:
    """Vertices of one Panda collision mesh (``hand``, ``finger``, ``link7``, ...)."""
    path = os.path.join(
        pybullet_data.getDataPath(), "franka_panda", "meshes", "collision", f"{name}.obj"
    )
    with open(path) as f:
        rows = [line.split()[1:4] for line in f if line.startswith("v ")]
    return np.asarray(rows, dtype=float)


def _aabb(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    return (lo + hi) / 2, (hi - lo) / 2


def hand_geometry(opening: float) -> list[tuple[str, NDArray[np.float64], NDArray[np.float64]]]:
    """Boxes ``(name, centre, half extents)`` of the Panda hand in the TCP frame.

    The bounding boxes of the URDF collision meshes (a conservative approximation of the hulls):
    ``palm``, ``finger_left`` (+y), ``finger_right`` (-y) at the given opening (m, 0..0.08) and
    ``flange`` (link 7, rigid with the hand). The forearm (links 5-6) turns with joint 7 relative
    to the hand, so it is not here; :meth:`ArmModel.reach_hand` checks it exactly.
    """
    q = float(np.clip(opening, 0.0, 0.08)) / 2
    out: list[tuple[str, NDArray[np.float64], NDArray[np.float64]]] = []
    palm = _mesh_vertices("hand") - np.array([0.0, 0.0, TCP_FROM_HAND])
    out.append(("palm", *_aabb(palm)))
    finger = _mesh_vertices("finger") + np.array([0.0, q, FINGER_FROM_HAND - TCP_FROM_HAND])
    out.append(("finger_left", *_aabb(finger)))
    right = finger * [-1.0, -1.0, 1.0]  # the right finger is the left one turned by pi about z
    out.append(("finger_right", *_aabb(right)))
    # link7 frame -> hand frame: the hand is link8 (link7 + 0.107 z) turned by -pi/4 about z.
    link7 = (_mesh_vertices("link7") - [0.0, 0.0, _FLANGE]) @ rot_z(-math.pi / 4)
    out.append(("flange", *_aabb(link7 - [0.0, 0.0, TCP_FROM_HAND])))
    return out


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


def _rot_angle(Ra: NDArray[np.float64], Rb: NDArray[np.float64]) -> float:
    c = (float(np.trace(Ra.T @ Rb)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


def _lerp_tool(a: ToolPose, b: ToolPose, t: float) -> ToolPose:
    """Tool pose a fraction ``t`` along a gantry move (every joint linear: x, y, z, yaw, pitch, roll)."""
    v = [float(x + (y - x) * t) for x, y in zip(a.as_list(), b.as_list(), strict=True)]
    return ToolPose(x=v[0], y=v[1], z=v[2], yaw=v[3], pitch=v[4], roll=v[5])


# --------------------------------------------------------------------------- kinematics
class _Kinematics:
    """Forward kinematics and batched damped-least-squares IK of the URDF chain, in numpy.

    Used where PyBullet's IK is weak: it ignores joint limits (clamping its answer often lands far
    from the target), and it solves one seed at a time. Here many seeds run as one batch.
    """

    def __init__(self, urdf_path: str, base_position: Sequence[float], tip: str) -> None:
        root = ET.parse(urdf_path).getroot()
        by_child: dict[str, tuple[ET.Element, str]] = {}
        for j in root.findall("joint"):
            child, parent = j.find("child"), j.find("parent")
            if child is not None and parent is not None:
                by_child[child.get("link", "")] = (j, parent.get("link", ""))
        chain = []
        link = tip
        while link in by_child:
            j, link = by_child[link]
            chain.append(j)
        chain.reverse()
        origins, lower, upper = [], [], []
        pending = np.eye(4)
        for j in chain:
            o = j.find("origin")
            xyz = [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
            rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
            T = np.eye(4)
            T[:3, :3] = rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])
            T[:3, 3] = xyz
            pending = pending @ T
            if j.get("type") == "revolute":
                ax, lim = j.find("axis"), j.find("limit")
                axis = [float(v) for v in (ax.get("xyz", "") if ax is not None else "").split()]
                if axis != [0.0, 0.0, 1.0] or lim is None:
                    raise ValueError(f"{urdf_path}: joint {j.get('name')} is not a limited z joint")
                lower.append(float(lim.get("lower", "nan")))
                upper.append(float(lim.get("upper", "nan")))
                origins.append(pending)
                pending = np.eye(4)
        self.base = np.eye(4)
        self.base[:3, 3] = base_position
        self.origins = np.stack(origins)
        self.tail = pending
        self.lower = np.asarray(lower)
        self.upper = np.asarray(upper)
        self.n = len(origins)

    def fk(
        self, q: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``q (K, n)`` -> tip position (K, 3), rotation (K, 3, 3), joint axes and origins (K, n, 3)."""
        K = q.shape[0]
        axes = np.empty((K, self.n, 3))
        pts = np.empty((K, self.n, 3))
        c, s = np.cos(q)[:, :, None], np.sin(q)[:, :, None]
        m = np.empty((K, 4, 4))  # a joint's origin times its rotation about z, one per seed
        T = np.broadcast_to(self.base, (K, 4, 4))
        for i in range(self.n):
            o = self.origins[i]
            m[:, :, 0] = o[:, 0] * c[:, i] + o[:, 1] * s[:, i]
            m[:, :, 1] = o[:, 1] * c[:, i] - o[:, 0] * s[:, i]
            m[:, :, 2:] = o[:, 2:]
            T = T @ m
            axes[:, i] = T[:, :3, 2]  # a rotation about z keeps the z axis and the origin
            pts[:, i] = T[:, :3, 3]
        T = T @ self.tail
        return T[:, :3, 3], T[:, :3, :3], axes, pts

    def ik(
        self,
        p_target: NDArray[np.float64],
        R_target: NDArray[np.float64],
        seeds: NDArray[np.float64],
        *,
        iters: int = 80,
        damping: float = 0.02,
        rot_weight: float = 0.3,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """DLS IK from every seed at once, joints clamped to limits every step.

        Returns joints (K, n), position errors (m) and orientation errors (rad) per seed.
        """
        q = np.array(seeds, dtype=float)
        eye = np.eye(6) * damping**2
        for it in range(iters):
            p, R, axes, pts = self.fk(q)
            e_p = p_target - p
            # Orientation error 0.5 * sum_i (r_i x r_i*) over the columns (Siciliano et al. 3.85).
            # (columns of R as rows, so that the cross product runs over the last axis)
            e_r = 0.5 * _cross(R.transpose(0, 2, 1), R_target.T[None]).sum(axis=1)
            done = ((e_p * e_p).sum(axis=1) < 1e-8) & ((e_r * e_r).sum(axis=1) < 1e-6)
            if done.all() or (done.any() and it >= 30):
                break
            J = np.concatenate([_cross(axes, p[:, None, :] - pts), rot_weight * axes], axis=2)
            Jt = J  # (K, n, 6): the transpose of the 6 x n Jacobian
            e = np.concatenate([e_p, rot_weight * e_r], axis=1)
            A = np.transpose(Jt, (0, 2, 1)) @ Jt + eye
            dq = (Jt @ np.linalg.solve(A, e[..., None]))[..., 0]
            step = np.abs(dq).max(axis=1, keepdims=True)
            dq *= np.minimum(1.0, 0.4 / np.maximum(step, 1e-12))
            dq[done] = 0.0
            q = np.clip(q + dq, self.lower, self.upper)
        p, R, _, _ = self.fk(q)
        pos_err = np.linalg.norm(p - p_target, axis=1)
        cos = (np.einsum("kij,ij->k", R, R_target) - 1.0) / 2.0
        return q, pos_err, np.arccos(np.clip(cos, -1.0, 1.0))


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cross product over the last axis (broadcast): ``np.cross`` spends most of its time on
    argument handling for the small arrays of the IK loop."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


class _Panda:
    """Joint/link bookkeeping of one loaded Panda (shared by the model and the physical arm)."""

    def __init__(self, c: BulletClient, world: WorldConfig) -> None:
        self.c = c
        self.cid: int = c._client
        self.body: int = c.loadURDF(
            _urdf_path(world),
            basePosition=list(world.robot.base_position),
            baseOrientation=[0.0, 0.0, 0.0, 1.0],
            useFixedBase=True,
        )
        self.link_names: dict[int, str] = {-1: "panda_link0"}
        self.arm_joints: list[int] = []
        self.finger_joints: list[int] = []
        lo, hi, effort = [], [], []
        self.tcp_link = self.hand_link = -1
        for j in range(c.getNumJoints(self.body)):
            info = c.getJointInfo(self.body, j)
            jtype, link = info[2], info[12].decode()
            self.link_names[j] = link
            if jtype == pb.JOINT_REVOLUTE:
                self.arm_joints.append(j)
                lo.append(info[8])
                hi.append(info[9])
                effort.append(info[10])
            elif jtype == pb.JOINT_PRISMATIC:
                self.finger_joints.append(j)
            if link == "panda_grasptarget":
                self.tcp_link = j
            elif link == "panda_hand":
                self.hand_link = j
        self.lower = np.asarray(lo)
        self.upper = np.asarray(hi)
        self.effort = np.asarray(effort)
        self.movable = self.arm_joints + self.finger_joints
        self.collision_links = [j for j in self.link_names if c.getCollisionShapeData(self.body, j)]

    def link_id(self, name: str) -> int:
        return next(j for j, n in self.link_names.items() if n == name)

    def set_arm(self, q: _Joints) -> None:
        pb.resetJointStatesMultiDof(
            self.body, self.arm_joints, [[float(v)] for v in q], physicsClientId=self.cid
        )

    def set_config(self, q: _Joints, opening: float) -> None:
        """Arm joints and finger opening in one call."""
        half = [float(np.clip(opening, 0.0, 0.08)) / 2]
        pb.resetJointStatesMultiDof(
            self.body,
            self.movable,
            [[float(v)] for v in q] + [half] * len(self.finger_joints),
            physicsClientId=self.cid,
        )

    def set_fingers(self, opening: float) -> None:
        half = float(np.clip(opening, 0.0, 0.08)) / 2
        for j in self.finger_joints:
            pb.resetJointState(self.body, j, half, 0.0, physicsClientId=self.cid)

    def arm_q(self) -> tuple[float, ...]:
        states = pb.getJointStates(self.body, self.arm_joints, physicsClientId=self.cid)
        return tuple(float(s[0]) for s in states)

    def finger_q(self) -> tuple[float, ...]:
        states = pb.getJointStates(self.body, self.finger_joints, physicsClientId=self.cid)
        return tuple(float(s[0]) for s in states)

    def tcp(self) -> Pose:
        ls = pb.getLinkState(
            self.body, self.tcp_link, computeForwardKinematics=True, physicsClientId=self.cid
        )
        R = np.asarray(pb.getMatrixFromQuaternion(ls[5]), dtype=float).reshape(3, 3)
        return Pose.from_matrix(ls[4], R)

    def ik_step(self, target: Pose, iters: int) -> NDArray[np.float64]:
        """PyBullet's DLS IK from the current joint state; the 7 arm joints, clamped to limits."""
        sol = pb.calculateInverseKinematics(
            self.body,
            self.tcp_link,
            targetPosition=list(target.position),
            targetOrientation=list(target.quat),
            maxNumIterations=iters,
            residualThreshold=1e-5,
            physicsClientId=self.cid,
        )
        return np.clip(np.asarray(sol[:N_ARM]), self.lower, self.upper)


def _box_body(c: BulletClient, half: Sequence[float], pos: Sequence[float]) -> int:
    col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[float(h) for h in half])
    return int(c.createMultiBody(0.0, col, -1, basePosition=[float(v) for v in pos]))


_Obstacle = tuple[int, str, tuple[float, ...], tuple[float, ...]]
"""A body of the collision world: id, name, AABB lower and upper corner."""

_PARK = (0.0, 0.0, -50.0)
"""Where unused bodies of the kinematic model wait (far from everything)."""
_NO_TURN = (0.0, 0.0, 0.0, 1.0)

_HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_link7")

# Link pairs checked for self-collision: hand, fingers and flange against the base and upper arm,
# the wrist (links 5-6) against the base and shoulder, the forearm (link 5) against the hand.
# Neighbouring links are left out (their hulls touch in every pose).
_SELF_PAIRS: tuple[tuple[str, str], ...] = (
    *(
        (a, b)
        for a in _HAND_LINKS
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


class ArmModel:
    """Kinematic model of the arm + hand (+ tool when held) in its OWN PyBullet DIRECT client.

    ``margin`` is the clearance (m) the arm and hand keep from the shelf and obstacles;
    ``tool_margin`` the clearance of the tool (use the actions' ``clearance``); ``tool_grip`` the
    handle grasp (default: ``world.robot.tool_grip``, see :func:`tool_in_hand_pose`). Nothing is
    ever stepped: bodies are placed, and ``getClosestPoints`` answers.
    """

    tool_in_hand: Pose
    """Fixed transform: the tool frame T expressed in the hand's TCP frame."""

    def __init__(
        self,
        world: WorldConfig,
        *,
        margin: float = 0.005,
        tool_margin: float = 0.003,
        cache_size: int = 200_000,
        tool_grip: str | None = None,
    ) -> None:
        self.world = world
        self.margin = float(margin)
        self.tool_margin = float(tool_margin)
        self._c = connect_direct()
        self._cid: int = self._c._client
        self._arm = _Panda(self._c, world)
        self._kin = _Kinematics(_urdf_path(world), world.robot.base_position, "panda_grasptarget")
        self._names = self._arm.link_names
        boxes = [*shelf_boxes(world.shelf), _ground_box(world)]
        self._shelf: list[tuple[int, str]] = [
            (_box_body(self._c, b.half, b.center), b.name) for b in boxes
        ]
        t = world.tool
        col = self._c.createCollisionShape(
            pb.GEOM_BOX,
            halfExtents=[t.length / 2, t.width / 2, t.thickness / 2],
            collisionFramePosition=[-t.length / 2, 0.0, 0.0],
        )
        self._tool = int(self._c.createMultiBody(0.0, col, -1, basePosition=list(_PARK)))
        self._free_hand = _FreeHand(self._c)
        self.tool_grip = world.robot.tool_grip if tool_grip is None else tool_grip
        self.tool_in_hand = tool_in_hand_pose(t.length, self.tool_grip)
        self._tcp_in_tool = self.tool_in_hand.inverse()
        self._tool_opening = t.width if self.tool_grip == "width" else t.thickness
        self._box_pool: dict[tuple[int, int, int], list[int]] = {}
        self._in_use: set[int] = set()
        links = self._arm.collision_links
        self._self_pairs = [(self._arm.link_id(a), self._arm.link_id(b)) for a, b in _SELF_PAIRS]
        self._self_idx = (
            np.array([links.index(a) for a, _ in self._self_pairs]),
            np.array([links.index(b) for _, b in self._self_pairs]),
        )
        # Links the held tool may not touch (the hand, fingers and flange hold it).
        held = {"panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_link7"}
        self._tool_vs_mask = np.array([self._names[j] not in held for j in links])
        self._shelf_aabb: list[_Obstacle] = []
        for bid, name in self._shelf:
            lo, hi = pb.getAABB(bid, -1, physicsClientId=self._cid)
            self._shelf_aabb.append((bid, name, tuple(lo), tuple(hi)))
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(20150917)))
        self._random_seeds = rng.uniform(self._kin.lower, self._kin.upper, size=(10, N_ARM))
        self._cache: OrderedDict[tuple[int, ...], Reach] = OrderedDict()
        self._cache_size = int(cache_size)
        self.stats: dict[str, int] = {"hand_queries": 0, "hand_cache_hits": 0}
        self.plan_resolution = 0.04
        """Joint-space step (rad, L2) between validity checks along planner motions."""
        self.plan_margin = self.margin + 0.005
        """Clearance (m) the planner's states keep; the final path is verified at ``margin``."""
        self.plan_range = 1.0
        """RRT-Connect's extension length (rad); 0 = OMPL's default (a fifth of the extent)."""

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if self._cid >= 0:
            self._c.disconnect()
            self._cid = -1

    def __enter__(self) -> ArmModel:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ public queries
    def home(self) -> tuple[float, ...]:
        """A collision-free configuration outside the cell, the start of every planned motion."""
        return HOME

    def hand_for_tool(self, pose: ToolPose) -> Pose:
        """The TCP pose that holds the tool at ``pose`` (``tool_pose * inverse(tool_in_hand)``)."""
        return pose.pose().compose(self._tcp_in_tool)

    def tcp_pose(self, joints: _Joints) -> Pose:
        """Forward kinematics: the TCP pose of 7 arm joint values."""
        p, R, _, _ = self._kin.fk(np.asarray(joints, dtype=float).reshape(1, N_ARM))
        return Pose.from_matrix(p[0], R[0])

    def reach_tool_path(
        self, poses: Sequence[ToolPose], object_box: ObjectBox | None = None
    ) -> Reach:
        """Can the arm, holding the tool, take it through ``poses`` in order without collision?

        Per pose: the tool against the shelf (and against ``object_box`` unless the pose is marked
        ``contact``), IK for the hand (seeded from the previous pose's solution), then arm + hand
        against the shelf, the held tool, self-collision and the object box (except at contact
        poses: there the object is being moved by the tool, and its initial box says nothing
        about where it is). Between
        consecutive poses the tool alone is swept along its straight gantry move (every ~1 cm /
        2 deg) against the shelf, and against the object when neither end is a contact pose. The
        first failure is returned with its reason.
        """
        obstacles = [] if object_box is None else [self._place_box(object_box, "object")]
        try:
            joints: list[tuple[float, ...]] = []
            prev: NDArray[np.float64] | None = None
            for i, tp in enumerate(poses):
                if i > 0:
                    a = poses[i - 1]
                    why = self._sweep_tool(a, tp, [] if a.contact or tp.contact else obstacles)
                    if why:
                        return Reach(False, f"segment {i - 1}-{i}: {why}", tuple(joints))
                why = self._tool_free(tp.pose(), [] if tp.contact else obstacles)
                if why:
                    return Reach(False, f"pose {i}: {why}", tuple(joints))
                if prev is None:
                    edge = abs(math.sin(tp.roll)) > math.sqrt(0.5)
                    prev = np.asarray(_READY_TOOL_EDGE if edge else _READY_TOOL_FLAT)
                seeds = [prev]
                q, why = self._solve(
                    self.hand_for_tool(tp),
                    seeds,
                    opening=self._tool_opening,
                    tool=tp.pose(),
                    obstacles=[] if tp.contact else obstacles,
                )
                if q is None:
                    return Reach(False, f"pose {i}: {why}", tuple(joints))
                joints.append(tuple(float(v) for v in q))
                prev = q
            return Reach(True, "", tuple(joints))
        finally:
            self._park_boxes()

    def reach_hand(
        self,
        hand: Pose,
        *,
        opening: float,
        approach: Sequence[Pose] = (),
        obstacles: Sequence[ObjectBox] = (),
    ) -> Reach:
        """Can the bare hand (tool parked) reach TCP pose ``hand`` with the fingers at ``opening``?

        IK, then arm + hand against the shelf and ``obstacles`` (not the target object: the grasp
        evaluator checks the hand against its cloud), and self-collision; then the same for every
        pose of ``approach`` (e.g. a pre-grasp backed off along the approach axis), seeded from the
        grasp's solution. Queries are memoised on the pose quantised to 2 mm / ~0.6 deg, and the
        computation uses the quantised pose, so answers never depend on the order of the queries.
        Reasons name ``grasp`` or ``approach k``.
        """
        self.stats["hand_queries"] += 1
        key_hand = _pose_key(hand)
        key = (
            *key_hand,
            round(opening / 0.001),
            *(k for a in approach for k in _pose_key(a)),
            -1,
            *(k for b in obstacles for k in _box_key(b)),
        )
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            self.stats["hand_cache_hits"] += 1
            return hit
        result = self._reach_hand(
            _pose_from_key(key_hand),
            round(opening / 0.001) * 0.001,
            [_pose_from_key(_pose_key(a)) for a in approach],
            [_box_from_key(_box_key(b)) for b in obstacles],
        )
        self._cache[key] = result
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return result

    def _reach_hand(
        self, hand: Pose, opening: float, approach: list[Pose], obstacles: list[ObjectBox]
    ) -> Reach:
        bodies = [self._place_box(b, f"obstacle {k}") for k, b in enumerate(obstacles)]
        try:
            q, why = self._solve(
                hand, [np.asarray(_READY_GRASP)], opening=opening, tool=None, obstacles=bodies
            )
            if q is None:
                return Reach(False, f"grasp: {why}")
            joints = [tuple(float(v) for v in q)]
            for k, a in enumerate(approach):
                qa, why = self._solve(a, [q], opening=opening, tool=None, obstacles=bodies)
                if qa is None:
                    return Reach(False, f"approach {k}: {why}", tuple(joints))
                joints.append(tuple(float(v) for v in qa))
            return Reach(True, "", tuple(joints))
        finally:
            self._park_boxes()

    def is_free(
        self,
        joints: _Joints,
        *,
        opening: float | None = None,
        obstacles: Sequence[ObjectBox] = (),
    ) -> str:
        """Collision reason of a configuration of the bare arm ("" when free): the planner's test."""
        bodies = [self._place_box(b, f"obstacle {k}") for k, b in enumerate(obstacles)]
        try:
            width = self.world.robot.gripper_max_opening if opening is None else opening
            return self._check_arm(np.asarray(joints, dtype=float), width, None, bodies)
        finally:
            self._park_boxes()

    def plan_to(
        self,
        joints: _Joints,
        *,
        obstacles: Sequence[ObjectBox] = (),
        timeout: float = 2.0,
        seed: int = 0,
        opening: float | None = None,
        start: _Joints | None = None,
    ) -> list[tuple[float, ...]] | None:
        """A collision-free joint path from ``home()`` (or ``start``) to ``joints`` (RRT-Connect).

        The bare arm with the fingers at ``opening`` (default: fully open) against the shelf,
        ``obstacles`` and itself, within the URDF's joint limits. The straight joint-space motion
        is tried first; otherwise OMPL's RRT-Connect searches with states keeping
        ``plan_margin`` clearance (``margin`` near the start and goal), motions checked every
        ``plan_resolution`` rad, and the simplified path is re-checked every 0.01 rad at
        ``margin`` (if that fails, the search is repeated at half the resolution). OMPL's random
        generator is seeded with ``seed`` and the path is simplified to convergence (not for a
        time budget): the same query gives the same path, unless the search itself runs into
        ``timeout``. Returns the
        waypoints (start ... goal), or None when there is no path within ``timeout`` s or the
        start or goal is in collision.
        """
        q_start = np.asarray(self.home() if start is None else start, dtype=float)
        q_goal = np.asarray(joints, dtype=float)
        width = self.world.robot.gripper_max_opening if opening is None else float(opening)
        bodies = [self._place_box(b, f"obstacle {k}") for k, b in enumerate(obstacles)]
        try:
            if self._check_arm(q_start, width, None, bodies) or self._check_arm(
                q_goal, width, None, bodies
            ):
                return None
            if not self._motion_reason(q_start, q_goal, width, bodies, 0.01):
                return [tuple(map(float, q_start)), tuple(map(float, q_goal))]
            deadline = time.perf_counter() + float(timeout)
            resolution = self.plan_resolution
            while True:
                path = self._rrt_connect(q_start, q_goal, width, bodies, deadline, seed, resolution)
                if path is None:
                    return None
                bad = any(
                    self._motion_reason(np.asarray(a), np.asarray(b), width, bodies, 0.01)
                    for a, b in itertools.pairwise(path)
                )
                if not bad:
                    return path
                self.stats["plan_verify_fail"] = self.stats.get("plan_verify_fail", 0) + 1
                resolution /= 2
        finally:
            self._park_boxes()

    # ------------------------------------------------------------------ internals
    def _rrt_connect(
        self,
        q_start: NDArray[np.float64],
        q_goal: NDArray[np.float64],
        width: float,
        bodies: list[_Obstacle],
        deadline: float,
        seed: int,
        resolution: float,
    ) -> list[tuple[float, ...]] | None:
        """One OMPL RRT-Connect query + simplification; states keep ``plan_margin`` clearance."""
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        budget = deadline - time.perf_counter()
        if budget <= 0:
            return None
        ou.setLogLevel(ou.LOG_NONE)  # setSeed complains once sampling has started; harmless
        ou.RNG.setSeed(int(seed) % (2**31 - 2) + 1)
        ou.setLogLevel(ou.LOG_WARN)
        space = ob.RealVectorStateSpace(N_ARM)
        bounds = ob.RealVectorBounds(N_ARM)
        for i in range(N_ARM):
            bounds.setLow(i, float(self._kin.lower[i]))
            bounds.setHigh(i, float(self._kin.upper[i]))
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        ends = np.stack([q_start, q_goal])

        def valid(state: Any) -> bool:
            q = np.fromiter((state[i] for i in range(N_ARM)), float, N_ARM)
            near_end = float(np.abs(ends - q).max(axis=1).min()) < 0.15
            margin = self.margin if near_end else self.plan_margin
            return not self._check_arm(q, width, None, bodies, margin)

        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(resolution / space.getMaximumExtent())
        s0, s1 = space.allocState(), space.allocState()
        for i in range(N_ARM):
            s0[i] = float(q_start[i])
            s1[i] = float(q_goal[i])
        ss.setStartAndGoalStates(s0, s1)
        planner = og.RRTConnect(si)
        if self.plan_range > 0:
            planner.setRange(self.plan_range)
        ss.setPlanner(planner)
        out: list[tuple[float, ...]] | None = None
        if ss.solve(budget) and ss.haveExactSolutionPath():
            path = ss.getSolutionPath()
            # Simplify to convergence, not for a time budget: the result must not depend on load.
            ss.getPathSimplifier().simplifyMax(path)
            out = [
                tuple(float(path.getState(k)[i]) for i in range(N_ARM))
                for k in range(path.getStateCount())
            ]
            out[0], out[-1] = tuple(map(float, q_start)), tuple(map(float, q_goal))
            del path
        del ss, si, space, planner, s0, s1, bounds
        return out

    def _motion_reason(
        self,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        opening: float,
        bodies: list[_Obstacle],
        step: float,
    ) -> str:
        n = max(1, math.ceil(float(np.abs(b - a).max()) / step))
        for k in range(n + 1):
            why = self._check_arm(a + (b - a) * (k / n), opening, None, bodies)
            if why:
                return why
        return ""

    def _fast_ik(
        self, target: Pose, seed: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64] | None, float, float]:
        """PyBullet's IK from one seed (a few rounds), polished by DLS to ~0.1 mm."""
        arm = self._arm
        arm.set_arm(seed)
        q = np.asarray(seed, dtype=float)
        for _ in range(3):
            q = arm.ik_step(target, 20)
            arm.set_arm(q)
        qs, pe, re = self._kin.ik(target.p, target.R, q[None], iters=12)
        if pe[0] < POS_TOL and re[0] < ROT_TOL:
            return qs[0], float(pe[0]), float(re[0])
        return None, float(pe[0]), float(re[0])

    def _batch_ik(
        self, target: Pose, seeds: list[NDArray[np.float64]]
    ) -> tuple[list[NDArray[np.float64]], float, float]:
        """Batched DLS from ``seeds`` plus fixed ones: distinct solutions in seed order."""
        S = np.vstack([*seeds, _READY, self._random_seeds])
        qs, pe, re = self._kin.ik(target.p, target.R, S)
        out: list[NDArray[np.float64]] = []
        for k in np.flatnonzero((pe < POS_TOL) & (re < ROT_TOL)):
            if all(np.abs(qs[k] - o).max() > 0.05 for o in out):
                out.append(qs[k])
        b = int(np.argmin(pe + 0.1 * re))
        return out, float(pe[b]), float(re[b])

    def _solve(
        self,
        target: Pose,
        seeds: list[NDArray[np.float64]],
        *,
        opening: float,
        tool: Pose | None,
        obstacles: list[_Obstacle],
        max_checks: int = 4,
    ) -> tuple[NDArray[np.float64] | None, str]:
        """A collision-free IK solution for the TCP at ``target``, or None and the reason.

        The rigid hand is tested first (no IK needed); then the fast IK from the first seed; if it
        fails or collides, up to ``max_checks`` distinct solutions of the batched IK.
        """
        why = self._free_hand.check(target, opening, [*self._shelf_aabb, *obstacles], self.margin)
        if why:
            return None, why
        tried: list[NDArray[np.float64]] = []
        first = ""
        q, pe, re = self._fast_ik(target, seeds[0])
        if q is not None:
            why = self._check_arm(q, opening, tool, obstacles)
            if not why:
                return q, ""
            tried.append(q)
            first = why
        cands, pe2, re2 = self._batch_ik(target, seeds)
        for q in cands:
            if len(tried) >= max_checks:
                break
            if any(np.abs(q - t).max() < 0.05 for t in tried):
                continue
            why = self._check_arm(q, opening, tool, obstacles)
            if not why:
                return q, ""
            tried.append(q)
            first = first or why
        if first:
            return None, first
        pe, re = min(pe, pe2), min(re, re2)
        if pe >= POS_TOL:
            return None, f"IK error {pe:.3f} m"
        return None, f"IK orientation error {math.degrees(re):.1f} deg"

    def _link_aabbs(self) -> NDArray[np.float64]:
        """AABBs (L, 2, 3) of the arm's collision links, in ``self._arm.collision_links`` order."""
        body, cid = self._arm.body, self._cid
        return np.asarray(
            [pb.getAABB(body, j, physicsClientId=cid) for j in self._arm.collision_links]
        )

    def _check_arm(
        self,
        q: NDArray[np.float64],
        opening: float,
        tool: Pose | None,
        obstacles: list[_Obstacle],
        margin: float | None = None,
    ) -> str:
        """Collision reason of the arm at ``q`` ("" when free); the tool (if any) is at ``tool``.

        Bounding boxes pick the link pairs worth an exact ``getClosestPoints`` query.
        """
        arm, body, cid = self._arm, self._arm.body, self._cid
        arm.set_config(q, opening)
        box = self._link_aabbs()
        lo, hi = box[:, 0], box[:, 1]
        a, b = self._self_idx
        near = np.all((lo[a] <= hi[b]) & (lo[b] <= hi[a]), axis=1)
        for k in np.flatnonzero(near):
            la, lb = self._self_pairs[k]
            if pb.getClosestPoints(body, body, 0.0, la, lb, physicsClientId=cid):
                return f"self-collision {self._names[la]} / {self._names[lb]}"
        m = self.margin if margin is None else margin
        all_lo = (lo.min(axis=0) - m).tolist()
        all_hi = (hi.max(axis=0) + m).tolist()
        for bid, name, olo, ohi in (*self._shelf_aabb, *obstacles):
            if _apart(all_lo, all_hi, olo, ohi):
                continue
            pts = pb.getClosestPoints(body, bid, m, physicsClientId=cid)
            if pts:
                worst = min(pts, key=lambda c: c[8])
                return f"link {self._names[worst[3]]} hits {name}"
        if tool is not None:
            self._place_tool(tool)
            tlo, thi = (np.asarray(v) for v in pb.getAABB(self._tool, -1, physicsClientId=cid))
            hit = np.all((lo <= thi) & (tlo <= hi), axis=1)
            for k in np.flatnonzero(hit & self._tool_vs_mask):
                j = arm.collision_links[k]
                if pb.getClosestPoints(self._tool, body, 0.0, -1, j, physicsClientId=cid):
                    return f"link {self._names[j]} hits the tool"
        return ""

    def _place_tool(self, pose: Pose) -> None:
        pb.resetBasePositionAndOrientation(
            self._tool, list(pose.position), list(pose.quat), physicsClientId=self._cid
        )

    def _tool_free(self, pose: Pose, obstacles: list[_Obstacle]) -> str:
        self._place_tool(pose)
        name = _first_hit(self._cid, self._tool, [*self._shelf_aabb, *obstacles], self.tool_margin)
        return f"tool hits {name}" if name else ""

    def _sweep_tool(self, a: ToolPose, b: ToolPose, obstacles: list[_Obstacle]) -> str:
        dist = float(np.linalg.norm(b.tip - a.tip))
        turn = max(abs(b.yaw - a.yaw), abs(b.pitch - a.pitch), abs(b.roll - a.roll))
        n = max(1, math.ceil(dist / 0.01), math.ceil(turn / math.radians(2.0)))
        for k in range(1, n):
            why = self._tool_free(_lerp_tool(a, b, k / n).pose(), obstacles)
            if why:
                return f"{why} at {100 * k / n:.0f}%"
        return ""

    def _place_box(self, box: ObjectBox, name: str) -> _Obstacle:
        """Put a box body of the right size (from a pool, 0.5 mm steps) at ``box``."""
        key = tuple(round(h / 0.0005) for h in box.half)
        pool = self._box_pool.setdefault(key, [])  # type: ignore[arg-type]
        free = [b for b in pool if b not in self._in_use]
        if free:
            bid = free[0]
        else:
            bid = _box_body(self._c, [k * 0.0005 for k in key], _PARK)
            pool.append(bid)
        self._in_use.add(bid)
        quat = (0.0, 0.0, math.sin(box.yaw / 2), math.cos(box.yaw / 2))
        pb.resetBasePositionAndOrientation(bid, list(box.center), quat, physicsClientId=self._cid)
        lo, hi = pb.getAABB(bid, -1, physicsClientId=self._cid)
        return (bid, name, tuple(lo), tuple(hi))

    def _park_boxes(self) -> None:
        for bid in self._in_use:
            pb.resetBasePositionAndOrientation(bid, _PARK, _NO_TURN, physicsClientId=self._cid)
        self._in_use.clear()
        pb.resetBasePositionAndOrientation(self._tool, _PARK, _NO_TURN, physicsClientId=self._cid)
        self._free_hand.park()


def _apart(
    alo: Sequence[float], ahi: Sequence[float], blo: Sequence[float], bhi: Sequence[float]
) -> bool:
    """True when two AABBs do not overlap (plain floats: faster than numpy for one pair)."""
    return (
        alo[0] > bhi[0]
        or alo[1] > bhi[1]
        or alo[2] > bhi[2]
        or blo[0] > ahi[0]
        or blo[1] > ahi[1]
        or blo[2] > ahi[2]
    )


def _first_hit(cid: int, body: int, others: Sequence[_Obstacle], margin: float) -> str:
    """Name of the first of ``others`` within ``margin`` of ``body`` (a one-link body), or ""."""
    alo, ahi = pb.getAABB(body, -1, physicsClientId=cid)
    lo = [v - margin for v in alo]
    hi = [v + margin for v in ahi]
    for bid, name, olo, ohi in others:
        if _apart(lo, hi, olo, ohi):
            continue
        if pb.getClosestPoints(body, bid, margin, physicsClientId=cid):
            return name
    return ""


class _FreeHand:
    """The hand's rigid parts (palm + flange, two fingers) as free bodies placed at a TCP pose.

    Same convex hulls as the URDF links, so a hand pose can be refused before any IK.
    """

    def __init__(self, c: BulletClient) -> None:
        self.c, self.cid = c, c._client
        mesh = os.path.join(pybullet_data.getDataPath(), "franka_panda", "meshes", "collision")

        def shape(name: str) -> int:
            path = os.path.join(mesh, f"{name}.obj")
            return int(c.createCollisionShape(pb.GEOM_MESH, fileName=path, meshScale=[1, 1, 1]))

        def body(col: int) -> int:
            return int(c.createMultiBody(0.0, col, -1, basePosition=list(_PARK)))

        finger = shape("finger")
        self.parts = [
            (body(shape("hand")), "panda_hand"),
            (body(finger), "panda_leftfinger"),
            (body(finger), "panda_rightfinger"),
            (body(shape("link7")), "panda_link7"),
        ]

    def place(self, tcp: Pose, opening: float) -> None:
        q = float(np.clip(opening, 0.0, 0.08)) / 2
        z = FINGER_FROM_HAND - TCP_FROM_HAND
        frames = [  # link frames in the TCP frame (URDF: hand, fingers, link 7 = flange)
            Pose.from_matrix((0.0, 0.0, -TCP_FROM_HAND), np.eye(3)),
            Pose.from_matrix((0.0, q, z), np.eye(3)),
            Pose.from_matrix((0.0, -q, z), rot_z(math.pi)),
            Pose.from_matrix((0.0, 0.0, -TCP_FROM_HAND - _FLANGE), rot_z(math.pi / 4)),
        ]
        for (bid, _), f in zip(self.parts, frames, strict=True):
            w = tcp.compose(f)
            pb.resetBasePositionAndOrientation(
                bid, list(w.position), list(w.quat), physicsClientId=self.cid
            )

    def check(self, tcp: Pose, opening: float, others: Sequence[_Obstacle], margin: float) -> str:
        """Collision reason of the rigid hand at ``tcp`` against ``others`` ("" when free)."""
        self.place(tcp, opening)
        for bid, link in self.parts:
            name = _first_hit(self.cid, bid, others, margin)
            if name:
                return f"link {link} hits {name}"
        return ""

    def park(self) -> None:
        for bid, _ in self.parts:
            pb.resetBasePositionAndOrientation(bid, _PARK, _NO_TURN, physicsClientId=self.cid)


def _ground_box(world: WorldConfig) -> BoxGeom:
    z = -world.shelf.floor_height
    return BoxGeom("ground", (0.0, 0.0, z - 0.05), (5.0, 5.0, 0.05))


def _pose_key(pose: Pose) -> tuple[int, ...]:
    """A pose quantised to 2 mm and rotation-matrix entries to 0.01 (about 0.6 deg)."""
    p = tuple(round(v / 0.002) for v in pose.position)
    r = tuple(round(v / 0.01) for row in pose.rotation for v in row)
    return p + r


def _pose_from_key(key: Sequence[int]) -> Pose:
    """The pose a key stands for (rotation re-orthonormalised), so results depend on keys only."""
    p = np.asarray(key[:3], dtype=float) * 0.002
    M = np.asarray(key[3:12], dtype=float).reshape(3, 3) * 0.01
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return Pose.from_matrix(p, R)


def _box_key(box: ObjectBox) -> tuple[int, ...]:
    c = tuple(round(v / 0.001) for v in box.center)
    h = tuple(round(v / 0.001) for v in box.half)
    return (*c, round(math.degrees(box.yaw) / 0.5), *h)


def _box_from_key(key: Sequence[int]) -> ObjectBox:
    return ObjectBox(
        (key[0] * 0.001, key[1] * 0.001, key[2] * 0.001),
        math.radians(key[3] * 0.5),
        (key[4] * 0.001, key[5] * 0.001, key[6] * 0.001),
    )


# --------------------------------------------------------------------------- the physical arm
class PhysicalArm:
    """The same Panda in a *physics* client (the lead's ``World``), to execute a grasp for real.

    Joints are driven by position control with high gains and the URDF's effort limits; the
    fingers (prismatic, 0-0.04 m each) by force-limited position control, with friction 1.5 and a
    friction anchor. Every motion method steps the client itself (``stepSimulation``), at the
    client's time step. Load it only when a grasp is executed: the arm is a real body in that
    world (it collides, and the camera sees it).
    """

    def __init__(
        self, client: BulletClient, world: WorldConfig, *, finger_friction: float = 1.5
    ) -> None:
        self.c = client
        self.world = world
        self._arm = _Panda(client, world)
        self._kin = _Kinematics(_urdf_path(world), world.robot.base_position, "panda_grasptarget")
        self.body = self._arm.body
        for j in self._arm.finger_joints:
            client.changeDynamics(
                self.body,
                j,
                lateralFriction=finger_friction,
                spinningFriction=0.01,
                rollingFriction=0.0,
                frictionAnchor=True,
            )
        self._finger_target = world.robot.gripper_max_opening / 2
        self._finger_force = 20.0
        self._q_target: tuple[float, ...] = HOME
        self.set_joints(HOME, opening=world.robot.gripper_max_opening)

    # ------------------------------------------------------------------ state
    def set_joints(self, q: _Joints, *, opening: float | None = None) -> None:
        """Teleport the arm (and fingers) to ``q`` and hold it there (no stepping)."""
        self._arm.set_arm(q)
        if opening is not None:
            self._arm.set_fingers(opening)
            self._finger_target = float(np.clip(opening, 0.0, 0.08)) / 2
        self._command(q)

    def joints(self) -> tuple[float, ...]:
        """Current 7 arm joint values."""
        return self._arm.arm_q()

    def width(self) -> float:
        """Current finger opening (m): the sum of the two finger joints."""
        return float(sum(self._arm.finger_q()))

    def tcp_pose(self) -> Pose:
        """Current TCP pose (the frame documented in the module docstring)."""
        return self._arm.tcp()

    # ------------------------------------------------------------------ motion
    def _command(self, q: _Joints) -> None:
        self._q_target = tuple(float(v) for v in q)
        self.c.setJointMotorControlArray(
            self.body,
            self._arm.arm_joints,
            pb.POSITION_CONTROL,
            targetPositions=list(self._q_target),
            targetVelocities=[0.0] * N_ARM,
            forces=list(self._arm.effort),
            positionGains=[0.3] * N_ARM,
            velocityGains=[1.0] * N_ARM,
        )
        for j in self._arm.finger_joints:
            self.c.setJointMotorControl2(
                self.body,
                j,
                pb.POSITION_CONTROL,
                targetPosition=self._finger_target,
                force=self._finger_force,
                positionGain=0.3,
                velocityGain=1.0,
                maxVelocity=0.1,
            )

    def _step(self, n: int) -> None:
        for _ in range(n):
            self.c.stepSimulation()

    def follow(
        self,
        path: Sequence[Sequence[float]],
        *,
        steps_per_segment: int = 30,
        max_joint_speed: float = 1.0,
    ) -> None:
        """Drive through a joint path, interpolating each segment linearly in joint space.

        A segment takes at least ``steps_per_segment`` steps, more if a joint would move faster
        than ``max_joint_speed`` (rad/s); then the arm settles on the last waypoint.
        """
        if not path:
            return
        dt = float(self.c.getPhysicsEngineParameters()["fixedTimeStep"])
        prev = np.asarray(self._q_target)
        for waypoint in path:
            q = np.asarray(waypoint, dtype=float)
            slow = math.ceil(float(np.abs(q - prev).max()) / (max_joint_speed * dt))
            n = max(1, steps_per_segment, slow)
            for k in range(1, n + 1):
                self._command(prev + (q - prev) * (k / n))
                self._step(1)
            prev = q
        self.settle()

    def settle(self, max_steps: int = 120, tol: float = 1e-3) -> None:
        """Step until the arm is within ``tol`` rad of its target (at most ``max_steps``)."""
        target = np.asarray(self._q_target)
        for _ in range(max_steps):
            if np.abs(np.asarray(self._arm.arm_q()) - target).max() < tol:
                return
            self._step(1)

    def open_gripper(self, width: float, *, max_steps: int = 240) -> None:
        """Open (or close without force) the fingers to ``width`` (m)."""
        self._finger_target = float(np.clip(width, 0.0, 0.08)) / 2
        self._finger_force = 20.0
        self._command(self._q_target)
        for _ in range(max_steps):
            if abs(self.width() - 2 * self._finger_target) < 5e-4:
                break
            self._step(1)

    def close_gripper(self, force: float = 20.0, *, max_steps: int = 360) -> float:
        """Close the fingers with at most ``force`` N each until they stop; the final width (m)."""
        self._finger_target = 0.0
        self._finger_force = float(force)
        self._command(self._q_target)
        still = 0
        last = self.width()
        for _ in range(max_steps):
            self._step(1)
            w = self.width()
            still = still + 1 if abs(w - last) < 2e-5 else 0
            last = w
            if still >= 10:
                break
        return self.width()

    def lift(self, dz: float, *, step: float = 0.005, steps_per_waypoint: int = 8) -> None:
        """Move the TCP straight up by ``dz`` (m), keeping its orientation (IK every ``step``)."""
        start = self.tcp_pose()
        n = max(1, math.ceil(abs(dz) / step))
        q = np.asarray(self._q_target)
        for k in range(1, n + 1):
            target = Pose.from_matrix(start.p + np.array([0.0, 0.0, dz * k / n]), start.R)
            qs, _, _ = self._kin.ik(target.p, target.R, q[None])
            q = qs[0]
            for _ in range(steps_per_waypoint):
                self._command(q)
                self._step(1)
        self.settle()


# --------------------------------------------------------------------------- measurements
def reachability_map(world: WorldConfig, *, fine: bool = True) -> dict[str, tuple[int, ...]]:
    """Count reachable poses over the cell grid used to choose the base placement.

    Tool tips at pitch ``tool_pitch_deg``: x in [0.02, 0.34], y in [-0.15, 0.15], z in [0.01,
    0.20], yaw in [-45, 45] deg, roll 0 ("flat") or pi/2 ("edge"); front grasps (approach +x,
    either finger orientation, opening 6 cm): x in [0, 0.2], y in [-0.1, 0.1], z in [0.01, 0.15].
    Per family: ``(poses, tool clear of the shelf, hand clear of the shelf, reachable)``; the
    first two filters do not depend on the base, the last does.
    """
    pitch = math.radians(world.robot.tool_pitch_deg)
    n = (9, 7, 6, 5) if fine else (5, 5, 4, 3)
    xs, ys = np.linspace(0.02, 0.34, n[0]), np.linspace(-0.15, 0.15, n[1])
    zs, yaws = np.linspace(0.01, 0.20, n[2]), np.radians(np.linspace(-45, 45, n[3]))
    out: dict[str, list[int]] = {"flat": [0] * 4, "edge": [0] * 4, "grasp": [0] * 4}
    with ArmModel(world) as arm:
        for x, y, z, yaw, roll in itertools.product(xs, ys, zs, yaws, (0.0, math.pi / 2)):
            tp = ToolPose(float(x), float(y), float(z), float(yaw), pitch, roll)
            c = out["edge" if roll else "flat"]
            c[0] += 1
            if arm._tool_free(tp.pose(), []):
                continue
            c[1] += 1
            hand = arm.hand_for_tool(tp)
            if arm._free_hand.check(hand, arm._tool_opening, arm._shelf_aabb, arm.margin):
                continue
            c[2] += 1
            c[3] += arm.reach_tool_path([tp]).ok
        g = out["grasp"]
        for x, y, z in itertools.product(
            np.linspace(0.0, 0.2, 5),
            np.linspace(-0.1, 0.1, 5 if fine else 3),
            np.linspace(0.01, 0.15, 8),
        ):
            hands = [hand_from_axes([x, y, z], [1, 0, 0], [0, s, 0]) for s in (1.0, -1.0)]
            g[0] += 1
            g[1] += 1  # grasps have no tool
            clear = [
                h for h in hands if not arm._free_hand.check(h, 0.06, arm._shelf_aabb, arm.margin)
            ]
            g[2] += bool(clear)
            g[3] += any(arm.reach_hand(h, opening=0.06).ok for h in clear)
        arm._park_boxes()
    return {k: tuple(v) for k, v in out.items()}


def _main() -> None:  # pragma: no cover - a measurement, run by hand
    """``python -m toolgrasp_cli.world.robot [configs]``: timings and the reachability map."""
    import statistics
    import sys

    from toolgrasp_cli.config import load_config

    world = load_config(sys.argv[1] if len(sys.argv) > 1 else "configs").world
    pitch = math.radians(world.robot.tool_pitch_deg)
    with ArmModel(world) as arm:
        per_pose = []
        for k in range(40):
            y, x = -0.08 + 0.004 * k, 0.05 + 0.003 * k
            path = [
                ToolPose(x, y, 0.03, 0.1, pitch, math.pi / 2),
                ToolPose(x + 0.08, y, 0.03, 0.1, pitch, math.pi / 2, contact=True),
                ToolPose(x, y, 0.03, 0.1, pitch, math.pi / 2),
                ToolPose(x, y, 0.09, 0.1, pitch, 0.0),
            ]
            t = time.perf_counter()
            arm.reach_tool_path(path)
            per_pose.append((time.perf_counter() - t) / len(path) * 1e3)
        uncached, cached = [], []
        for k in range(100):
            h = hand_from_axes(
                [0.02 + 0.0017 * k, 0.1 * math.sin(k), 0.05 + 0.0008 * k], [1, 0, 0], [0, 1, 0]
            )
            pre = hand_from_axes(h.p - [0.08, 0, 0], [1, 0, 0], [0, 1, 0])
            t = time.perf_counter()
            arm.reach_hand(h, opening=0.06, approach=[pre])
            uncached.append((time.perf_counter() - t) * 1e3)
            t = time.perf_counter()
            arm.reach_hand(h, opening=0.06, approach=[pre])
            cached.append((time.perf_counter() - t) * 1e3)
        plans = []
        for k in range(12):
            r = arm.reach_hand(
                hand_from_axes([0.1 + 0.008 * k, 0.06 * math.cos(k), 0.12], [1, 0, 0], [0, 1, 0]),
                opening=0.06,
            )
            if r.ok:
                t = time.perf_counter()
                arm.plan_to(r.joints[0], opening=0.06, seed=k)
                plans.append(time.perf_counter() - t)
    med = statistics.median
    print(f"reach_tool_path: median {med(per_pose):.2f} ms per pose (max {max(per_pose):.2f})")
    print(f"reach_hand: uncached median {med(uncached):.2f} ms, cached median {med(cached):.4f} ms")
    print(f"plan_to: median {med(plans):.3f} s, max {max(plans):.3f} s over {len(plans)} goals")
    for name, (n, tool_ok, hand_ok, ok) in reachability_map(world).items():
        print(
            f"{name}: {ok}/{n} reachable; clear of the shelf: tool {tool_ok}, tool+hand {hand_ok}"
        )


if __name__ == "__main__":  # pragma: no cover
    _main()
