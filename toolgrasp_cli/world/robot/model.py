"""The kinematic arm model: can the robot reach a tool pose sequence or a grasp without collision?

The physics of the tool is done by a force-limited gantry (``world/tool.py``); like the paper's
robot (Sec. III-D, III-E), the arm model answers what a real robot answers with IK, a collision
checker and a motion planner: can the hand reach this grasp, can the held tool go through this pose
sequence, is there a collision-free joint path to there. The robot is the configured
:class:`~toolgrasp_cli.world.robot.spec.RobotSpec` (PR2 or Panda); frames are in the module
docstring of :mod:`toolgrasp_cli.world.robot`.

Collision model: the URDF's collision shapes against the boxes of
:func:`toolgrasp_cli.world.shelf.shelf_boxes` plus the room floor (``ground``) and object boxes,
by ``getClosestPoints`` with a clearance ``margin`` on the pairs whose bounding boxes come that
close (PyBullet's boxes of the links, or, for the checks batched over queries, the links' own
shapes as oriented boxes, :mod:`~toolgrasp_cli.world.robot.link_boxes`). The
rigid part of the hand is tested at the target pose before any IK. Self-collision is checked (at
zero margin) on the spec's link pairs; the held tool is not tested against the hand links that
hold it. IK ignores collisions and keeps the joints within the URDF limits.

IK: from the seed (the previous pose of a path, or a nominal pose of the spec), PyBullet's solver
polished by a batched numpy damped-least-squares IK (DLS alone for a robot with locked joints);
if that fails or collides, the batched IK from fixed seeds yields up to four distinct solutions,
each collision-checked, its seeds solved in stages (``IK_SEED_STAGES``), each only where the
stages before it left no solution to take. Accepted when forward kinematics puts the TCP within
``[robot] ik_position_tolerance`` (5 mm) and ``ik_rotation_tolerance_deg`` (3 deg) of the
target; a grasp's approach pose (the pre-grasp) only where the straight joint-space line to the
grasp's solution keeps the TCP within ``approach_deviation`` (1 cm) of the straight approach and
the hand within ``approach_turn_deg`` (5 deg) of the grasp's orientation
(:meth:`Chain.segment_deviations`), and where the arm keeps its clearance at
``approach_checks`` (3) inner points of the line as at its ends. A query is written as steps
that yield their IK problems and segment tests (:meth:`ArmModel._solve_steps`);
:meth:`ArmModel.reach_hands` and :meth:`ArmModel.reach_tool_paths` run many side by side, their
IK batched by :meth:`Chain.ik_groups`, their segment tests by
:meth:`Chain.segment_deviations` and their collision checks' link boxes by
:meth:`LinkBoxes.near`, each answer the one the query gets alone.

Every ``ArmModel`` uses one explicit client, nothing lives at module level, and the same query
gives the same answer whatever was asked before (seeds are fixed per query).
"""

from __future__ import annotations

import itertools
import math
import xml.etree.ElementTree as ET
from collections import OrderedDict
from collections.abc import Callable, Generator, Sequence
from typing import Any, NamedTuple, TypeVar, cast

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from toolgrasp_cli.config import WorldConfig
from toolgrasp_cli.geometry import Pose, ToolPose, tool_rotations
from toolgrasp_cli.world.bullet import connect_direct
from toolgrasp_cli.world.kinematics import Chain, IKRequest, SegmentRequest
from toolgrasp_cli.world.robot.collision import (
    NO_TURN,
    PARK,
    FreeHand,
    ObjectBox,
    Obstacle,
    Reach,
    box_body,
    box_from_key,
    box_key,
    first_hit,
    ground_box,
    local_box,
    near_bounds,
    near_obstacles,
    pose_keys,
    poses_from_keys,
)
from toolgrasp_cli.world.robot.hand import lerp_tool, tool_in_hand_pose
from toolgrasp_cli.world.robot.link_boxes import LinkBoxes
from toolgrasp_cli.world.robot.loaded import Joints, LoadedArm
from toolgrasp_cli.world.robot.planner import rrt_connect
from toolgrasp_cli.world.robot.robots import robot_spec
from toolgrasp_cli.world.shelf import shelf_boxes

PLAN_CHECKS_PER_SECOND = 15_000
"""Validity checks a second of a motion plan's budget: RRT-Connect's searches on the
development machine ran 11,900-13,800 checks a second (the PR2 among the shelf boards), so a
grasp plan's 2 s budget (30,000 checks) is a little more than it had there in wall time, now
counted in checks."""

IK_SEED_STAGES = (2, 8)
"""Where the batched IK's seeds (:meth:`ArmModel._ik_seeds`) are cut into stages: a stage runs
only where the solutions of the ones before it leave none to take. Why: the first two seeds
give the solution taken in about 60-70 % of the fallbacks of a cold plan tree, and solving all
17 seeds for every fallback was most of the batched IK's rows (docs/benchmarks.md); more cuts
cost more rounds than they save."""

_T = TypeVar("_T")
_IKAnswer = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
"""What :meth:`Chain.ik_groups` answers a request: joints, position and orientation errors."""
_Near = tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]
"""What :meth:`LinkBoxes.near` answers for configurations: the links that may come near each
board or obstacle (K, L, O), the self pairs that may touch (K, P), and whether either holds
anything at all (K,), computed once for the batch (most configurations have nothing near, and
asking two arrays of each costs more than its check); one row of each for one configuration."""


class _CheckRequest(NamedTuple):
    """Collision checks of the bare arm at the joint rows ``q`` (K, n) among the shelf and
    ``obstacles``, with the arm model's ``margin``: answered by :class:`LinkBoxes` for every
    pending check of a round at once (:meth:`ArmModel._near_many`), then finished one by one."""

    q: NDArray[np.float64]
    opening: float
    obstacles: list[Obstacle]


_Request = IKRequest | SegmentRequest | _CheckRequest
"""What a query's steps ask :meth:`ArmModel._run_batched` for."""
_Steps = Generator[_Request, Any, _T]
"""A query's computation as a generator: it yields IK, segment and collision-check requests,
receives what :meth:`Chain.ik_groups`, :meth:`Chain.segment_deviations` or
:meth:`ArmModel._near_many` answers each, and returns its answer."""
_Accept = Callable[[list[NDArray[np.float64]]], _Steps[list[str]]]
"""A test of IK solutions as steps: why each will not do ("" where it will)."""


class HandQuery(NamedTuple):
    """One query of :meth:`ArmModel.reach_hands`: the TCP pose, the finger opening (m) and the
    approach poses (e.g. the pre-grasp)."""

    hand: Pose
    opening: float
    approach: tuple[Pose, ...] = ()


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
        self.pos_tol = float(world.robot.ik_position_tolerance)
        """IK acceptance: TCP position error (m) measured by forward kinematics."""
        self.rot_tol = math.radians(world.robot.ik_rotation_tolerance_deg)
        """IK acceptance: TCP orientation error (rad)."""
        self.approach_deviation = float(world.robot.approach_deviation)
        """How far (m) the TCP may stray from a straight approach on its joint-space line."""
        self.approach_turn = math.radians(world.robot.approach_turn_deg)
        """How far (rad) the hand may turn on it from the grasp's orientation."""
        self.approach_checks = int(world.robot.approach_checks)
        """Inner points of the approach's joint-space line checked for collisions."""
        self.tool_margin = float(tool_margin)
        self._c = connect_direct()
        self._cid: int = self._c.client_id
        self.spec = robot_spec(world)
        self._arm = LoadedArm(self._c, self.spec, world.robot.base_position)
        self._kin = Chain(
            self.spec.urdf, world.robot.base_position, self.spec.tcp_link, self.spec.locked
        )
        self._ready = self.spec.seeds
        self._bullet_ik = not self.spec.locked
        self._names = self._arm.link_names
        boxes = [*shelf_boxes(world.shelf), ground_box(world)]
        self._shelf: list[tuple[int, str]] = [
            (box_body(self._c, b.half, b.center), b.name) for b in boxes
        ]
        t = world.tool
        col = self._c.createCollisionShape(
            pb.GEOM_BOX,
            halfExtents=[t.length / 2, t.width / 2, t.thickness / 2],
            collisionFramePosition=[-t.length / 2, 0.0, 0.0],
        )
        self._tool = int(self._c.createMultiBody(0.0, col, -1, basePosition=list(PARK)))
        self._tool_box = local_box(self._c, self._tool)
        self._free_hand = FreeHand(self._c, self.spec.free_hand)
        self.tool_grip = world.robot.tool_grip if tool_grip is None else tool_grip
        self.tool_in_hand = tool_in_hand_pose(t.length, self.tool_grip)
        self._tcp_in_tool = self.tool_in_hand.inverse()
        self._tool_opening = t.width if self.tool_grip == "width" else t.thickness
        self._box_pool: dict[tuple[int, int, int], list[int]] = {}
        self._in_use: set[int] = set()
        links = self._arm.collision_links
        ids = [(self._arm.link_id(a), self._arm.link_id(b)) for a, b in self.spec.self_pairs]
        self._self_pairs = [(a, b) for a, b in ids if a in links and b in links]  # with shapes
        self._self_idx = (
            np.array([links.index(a) for a, _ in self._self_pairs]),
            np.array([links.index(b) for _, b in self._self_pairs]),
        )
        # Links the held tool may not touch (the hand, fingers and flange hold it).
        held = self.spec.hand_links
        self._tool_vs_mask = np.array([self._names[j] not in held for j in links])
        self._shelf_aabb: list[Obstacle] = []
        for bid, name in self._shelf:
            lo, hi = pb.getAABB(bid, -1, physicsClientId=self._cid)
            self._shelf_aabb.append((bid, name, tuple(lo), tuple(hi)))
        self._shelf_lo = np.asarray([o[2] for o in self._shelf_aabb], dtype=float).reshape(-1, 3)
        self._shelf_hi = np.asarray([o[3] for o in self._shelf_aabb], dtype=float).reshape(-1, 3)
        # Links no arm or finger joint moves (the base, the torso at its locked height, the
        # head) keep their boxes: only the others are asked of PyBullet at each check.
        body, n_joints = self._arm.body, pb.getNumJoints(self._arm.body, physicsClientId=self._cid)
        parent = [
            int(pb.getJointInfo(body, j, physicsClientId=self._cid)[16]) for j in range(n_joints)
        ]
        moved = set(self._arm.movable)

        def moves(j: int) -> bool:
            while j >= 0 and j not in moved:
                j = parent[j]
            return j >= 0

        self._moving = np.array([moves(j) for j in links])
        self._moving_links = [j for j, m in zip(links, self._moving, strict=True) if m]
        self._boxes = self._all_link_aabbs()  # the static rows stay as they are
        # The links as oriented boxes, for checks batched over a round of queries (a robot
        # whose collision shapes are meshes, the Panda, is checked by PyBullet's boxes alone).
        self._link_boxes: LinkBoxes | None
        try:
            self._link_boxes = LinkBoxes(
                ET.parse(self.spec.urdf).getroot(),
                self._kin,
                [self._names[j] for j in links],
                [(links.index(a), links.index(b)) for a, b in self._self_pairs],
                self.spec.finger_joints,
                self._arm.finger_value,
                self.spec.locked,
            )
        except ValueError:
            self._link_boxes = None
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(20150917)))
        self._random_seeds = rng.uniform(self._kin.lower, self._kin.upper, size=(10, self._kin.n))
        self._fixed_seeds = np.vstack([self._ready, self._random_seeds])
        # The planner's bounds: continuous joints one turn either way, since path ends are
        # unwrapped towards their neighbours (Chain.nearest) and may leave [-pi, pi).
        self._plan_lower = np.where(self._kin.continuous, -2 * math.pi, self._kin.lower)
        self._plan_upper = np.where(self._kin.continuous, 2 * math.pi, self._kin.upper)
        self._cache: OrderedDict[tuple[int, ...], Reach] = OrderedDict()
        self._cache_size = int(cache_size)
        self.stats: dict[str, int] = {"hand_queries": 0, "hand_cache_hits": 0}
        self.plan_resolution = float(world.robot.plan_resolution)
        """Joint-space step (rad, L2) between validity checks along planner motions."""
        self.plan_margin = self.margin + float(world.robot.plan_extra_margin)
        """Clearance (m) the planner's states keep; the final path is verified at ``margin``."""
        self.plan_range = float(world.robot.plan_range)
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
        return self.spec.home

    def hand_for_tool(self, pose: ToolPose) -> Pose:
        """The TCP pose that holds the tool at ``pose`` (``tool_pose * inverse(tool_in_hand)``)."""
        return pose.pose().compose(self._tcp_in_tool)

    def tcp_pose(self, joints: Joints) -> Pose:
        """Forward kinematics: the TCP pose of 7 arm joint values."""
        p, R, _, _ = self._kin.fk(np.asarray(joints, dtype=float).reshape(1, self._kin.n))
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
        return self.reach_tool_paths([(poses, object_box)])[0]

    def reach_tool_paths(
        self, paths: Sequence[tuple[Sequence[ToolPose], ObjectBox | None]]
    ) -> list[Reach]:
        """:meth:`reach_tool_path` of several (poses, object box) pairs, with the same answers,
        their IK run as one batch (e.g. every action at every node of a plan tree's level).
        Each path is checked against its own box only; the boxes of the others stand elsewhere
        in this model's client, where no check looks."""
        try:
            steps = [
                self._tool_path_steps(
                    poses, [] if box is None else [self._place_box(box, "object")]
                )
                for poses, box in paths
            ]
            return self._run_batched(steps)
        finally:
            self._park_boxes()

    def _tool_path_steps(
        self, poses: Sequence[ToolPose], obstacles: list[Obstacle]
    ) -> _Steps[Reach]:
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
                prev = np.asarray(self.spec.ready_tool_edge if edge else self.spec.ready_tool_flat)
            q, why = yield from self._solve_steps(
                self.hand_for_tool(tp),
                [prev],
                opening=self._tool_opening,
                tool=tp.pose(),
                obstacles=[] if tp.contact else obstacles,
            )
            if q is None:
                return Reach(False, f"pose {i}: {why}", tuple(joints))
            q = self._kin.nearest(q, prev)
            joints.append(tuple(float(v) for v in q))
            prev = q
        return Reach(True, "", tuple(joints))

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
        pose of ``approach``, a path backwards from the grasp (e.g. a pre-grasp backed off along
        the approach axis): each pose seeded from the solution of the one before it, and a
        solution taken only where the straight joint-space line to that one keeps the TCP on the
        straight approach (``[robot] approach_deviation``, ``approach_turn_deg``). Queries are
        memoised on the pose quantised to 2 mm / ~0.6 deg, and the computation uses the
        quantised pose, so answers never depend on the order of the queries.
        Reasons name ``grasp`` or ``approach k``.
        """
        return self.reach_hands([HandQuery(hand, opening, tuple(approach))], obstacles)[0]

    def clear_cache(self) -> None:
        """Forget the memoised hand queries (a benchmark's cold start; answers do not depend
        on the memo)."""
        self._cache.clear()

    def reach_hands(
        self, queries: Sequence[HandQuery], obstacles: Sequence[ObjectBox] = ()
    ) -> list[Reach]:
        """:meth:`reach_hand` for several queries among the same ``obstacles``, with the same
        answers (and memo), their IK run as one batch (:meth:`Chain.ik_groups`): a plan tree's
        grasps cost the interpreter's overhead of each IK step once, not once per grasp."""
        out: list[Reach | None] = [None] * len(queries)
        todo: dict[tuple[int, ...], list[int]] = {}
        obs_key = tuple(k for b in obstacles for k in box_key(b))
        # every query's poses (the grasp, then its approach) keyed in one pass
        flat = pose_keys([p for qr in queries for p in (qr.hand, *qr.approach)])
        at = 0
        pose_keys_of: list[list[tuple[int, ...]]] = []
        for i, qr in enumerate(queries):
            self.stats["hand_queries"] += 1
            own = flat[at : at + 1 + len(qr.approach)]
            at += len(own)
            pose_keys_of.append(own)
            key = (
                *own[0],
                round(qr.opening / 0.001),
                *(k for a in own[1:] for k in a),
                -1,
                *obs_key,
            )
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                self.stats["hand_cache_hits"] += 1
                out[i] = hit
            elif key in todo:  # asked one after the other, the second would find the first
                self.stats["hand_cache_hits"] += 1
                todo[key].append(i)
            else:
                todo[key] = [i]
        if todo:
            bodies = [
                self._place_box(box_from_key(box_key(b)), f"obstacle {k}")
                for k, b in enumerate(obstacles)
            ]
            try:
                asked = [queries[idx[0]] for idx in todo.values()]
                widths = [round(q.opening / 0.001) * 0.001 for q in asked]
                sizes = [1 + len(q.approach) for q in asked]  # the grasp, then its approach
                # every query's poses as their keys stand for them, screened, in one batch each
                poses = poses_from_keys([k for idx in todo.values() for k in pose_keys_of[idx[0]]])
                why = self._screen(
                    poses, [w for w, n in zip(widths, sizes, strict=True) for _ in range(n)], bodies
                )
                steps, at = [], 0
                for w, n in zip(widths, sizes, strict=True):
                    steps.append(
                        self._reach_hand_steps(
                            poses[at], w, poses[at + 1 : at + n], bodies, why[at : at + n]
                        )
                    )
                    at += n
                results = self._run_batched(steps)
            finally:
                self._park_boxes()
            for (key, idx), r in zip(todo.items(), results, strict=True):
                self._cache[key] = r
                if len(self._cache) > self._cache_size:
                    self._cache.popitem(last=False)
                for i in idx:
                    out[i] = r
        return [r for r in out if r is not None]

    def _reach_hand_steps(
        self,
        hand: Pose,
        opening: float,
        approach: list[Pose],
        bodies: list[Obstacle],
        screened: list[str],
    ) -> _Steps[Reach]:
        """:meth:`reach_hand`'s computation as steps; ``screened`` is :meth:`_screen`'s answer
        for the hand and each approach pose."""
        q, why = yield from self._solve_steps(
            hand,
            [np.asarray(self.spec.ready_grasp)],
            opening=opening,
            tool=None,
            obstacles=bodies,
            screened=screened[0],
        )
        if q is None:
            return Reach(False, f"grasp: {why}")
        joints = [tuple(float(v) for v in q)]
        prev = q
        for k, a in enumerate(approach):
            qa, why = yield from self._solve_steps(
                a,
                [prev],
                opening=opening,
                tool=None,
                obstacles=bodies,
                screened=screened[k + 1],
                accept=self._straight_to(prev),
                path_free=self._approach_free(prev, opening, bodies),
            )
            if qa is None:
                return Reach(False, f"approach {k}: {why}", tuple(joints))
            qa = self._kin.nearest(qa, prev)  # the straight approach: no full turn of a joint
            joints.append(tuple(float(v) for v in qa))
            prev = qa
        return Reach(True, "", tuple(joints))

    def _straight_to(self, q_to: NDArray[np.float64]) -> _Accept:
        """The test of solutions ``qs`` for the pose before ``q_to`` on a straight approach, as
        steps: why the straight joint-space line from each (turned by whole turns towards
        ``q_to``, as the path will be) strays from the straight approach ("" where it keeps to
        it; ``[robot] approach_deviation`` and ``approach_turn_deg``). Why: the batched IK's
        other seeds may solve a pre-grasp in another family than its grasp's, and the arm
        would swing between them (docs/design.md)."""

        def reasons(qs: list[NDArray[np.float64]]) -> _Steps[list[str]]:
            off, turn = yield SegmentRequest(self._kin.nearest(np.stack(qs), q_to), q_to)
            out = []
            for o, t in zip(off.tolist(), turn.tolist(), strict=True):
                if o > self.approach_deviation:
                    out.append(
                        f"the straight joint path strays {o * 1000:.0f} mm from the approach"
                    )
                elif t > self.approach_turn:
                    out.append(f"the straight joint path turns the hand {math.degrees(t):.0f} deg")
                else:
                    out.append("")
            return out

        return reasons

    def _approach_free(
        self, q_to: NDArray[np.float64], opening: float, bodies: list[Obstacle]
    ) -> Callable[[NDArray[np.float64]], _Steps[str]]:
        """The collision test of the straight joint-space line from a solution (turned by whole
        turns towards ``q_to``, as the path will be) to ``q_to``: the first of its
        ``approach_checks`` evenly spaced inner points where the arm comes within its margin of
        the shelf or ``bodies``, or hits itself ("" when none does). Why: the line's two ends
        are checked as any pose is, and between them the forearm may sweep through a wall
        (docs/design.md)."""

        def why(q: NDArray[np.float64]) -> _Steps[str]:
            n = self.approach_checks + 1
            hit = yield from self._line_steps(
                self._kin.nearest(q, q_to), q_to, n, range(1, n), opening, bodies
            )
            return f"on the way to the grasp, {hit}" if hit else ""

        return why

    def is_free(
        self,
        joints: Joints,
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
        joints: Joints,
        *,
        obstacles: Sequence[ObjectBox] = (),
        timeout: float = 2.0,
        seed: int = 0,
        opening: float | None = None,
        start: Joints | None = None,
    ) -> list[tuple[float, ...]] | None:
        """A collision-free joint path from ``home()`` (or ``start``) to ``joints`` (RRT-Connect).

        The bare arm with the fingers at ``opening`` (default: fully open) against the shelf,
        ``obstacles`` and itself, within the URDF's joint limits. The straight joint-space motion
        is tried first; otherwise OMPL's RRT-Connect searches with states keeping
        ``plan_margin`` clearance (``margin`` near the start and goal), motions checked every
        ``plan_resolution`` rad, and the simplified path is re-checked every 0.01 rad at
        ``margin`` (if that fails, the search is repeated at half the resolution). OMPL's random
        generator is seeded with ``seed`` and the path is simplified to convergence. ``timeout``
        is a budget of validity checks, ``PLAN_CHECKS_PER_SECOND`` a second (what the
        development machine's searches do a second), not of wall time: the same query gives the
        same path on any machine under any load. Returns the waypoints (start ... goal), or None
        when there is no path within the budget or the start or goal is in collision.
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
            budget = round(float(timeout) * PLAN_CHECKS_PER_SECOND)
            resolution = self.plan_resolution
            while True:
                path, spent = self._rrt_connect(
                    q_start, q_goal, width, bodies, budget, seed, resolution
                )
                budget -= spent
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
        bodies: list[Obstacle],
        max_checks: int,
        seed: int,
        resolution: float,
    ) -> tuple[list[tuple[float, ...]] | None, int]:
        """One RRT-Connect query within ``max_checks`` validity checks (the path or None, and the
        checks spent); states keep ``plan_margin`` clearance, ``margin`` near the ends."""
        ends = np.stack([q_start, q_goal])

        def valid(q: NDArray[np.float64]) -> bool:
            near_end = float(np.abs(ends - q).max(axis=1).min()) < 0.15
            margin = self.margin if near_end else self.plan_margin
            return not self._check_arm(q, width, None, bodies, margin)

        return rrt_connect(
            valid,
            q_start,
            q_goal,
            self._plan_lower,
            self._plan_upper,
            max_checks=max_checks,
            seed=seed,
            resolution=resolution,
            extension=self.plan_range,
        )

    def _motion_reason(
        self,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        opening: float,
        bodies: list[Obstacle],
        step: float,
    ) -> str:
        n = max(1, math.ceil(float(np.abs(b - a).max()) / step))
        return self._line_reason(a, b, n, range(n + 1), opening, bodies)

    def _line_reason(
        self,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        n: int,
        ks: range,
        opening: float,
        bodies: list[Obstacle],
    ) -> str:
        """The first collision reason of the bare arm at the points ``a + (b - a) * k / n`` of
        a straight joint-space line, ``k`` in ``ks`` in order ("" when all are free): the
        steps of :meth:`_line_steps`, run alone."""
        return self._run_batched([self._line_steps(a, b, n, ks, opening, bodies)])[0]

    def _line_steps(
        self,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        n: int,
        ks: range,
        opening: float,
        bodies: list[Obstacle],
    ) -> _Steps[str]:
        """:meth:`_line_reason` as steps: the link boxes of all its points asked at once, in
        the round of the queries beside it, then PyBullet where they cannot tell (PyBullet's
        boxes alone for a robot without link boxes)."""
        if not len(ks):
            return ""
        qs = a + (b - a) * (np.asarray(ks, dtype=float) / n)[:, None]  # (k / n as Python's)
        near = yield _CheckRequest(qs, opening, bodies)
        # in order, only the points whose link boxes leave something to ask PyBullet
        rows = range(len(qs)) if near is None else np.flatnonzero(near[2]).tolist()
        for i in rows:
            why = self._check_arm(qs[i], opening, None, bodies, near=_row(near, i))
            if why:
                return why
        return ""

    def _check_steps(
        self, q: NDArray[np.float64], opening: float, tool: Pose | None, obstacles: list[Obstacle]
    ) -> _Steps[str]:
        """:meth:`_check_arm` as steps: for the bare arm, its link boxes asked in the round of
        the queries beside it."""
        if tool is not None or self._link_boxes is None:
            return self._check_arm(q, opening, tool, obstacles)
        near = yield _CheckRequest(q[None], opening, obstacles)
        return self._check_arm(q, opening, None, obstacles, near=_row(near, 0))

    def _near_many(self, requests: Sequence[_CheckRequest]) -> list[_Near | None]:
        """:meth:`LinkBoxes.near` of every request, with the arm model's margin, those among the
        same obstacles with the same opening as one batch; None for each without link boxes."""
        lb = self._link_boxes
        if lb is None:
            return [None] * len(requests)
        groups: dict[tuple[Any, ...], list[int]] = {}
        for i, r in enumerate(requests):
            key = (r.opening, tuple((o[0], o[2], o[3]) for o in r.obstacles))
            groups.setdefault(key, []).append(i)
        out: list[_Near | None] = [None] * len(requests)
        for idx in groups.values():
            r0 = requests[idx[0]]
            lo, hi = self._shelf_lo, self._shelf_hi
            if r0.obstacles:
                lo = np.vstack([lo, [o[2] for o in r0.obstacles]])
                hi = np.vstack([hi, [o[3] for o in r0.obstacles]])
            boards, pairs = lb.near(
                np.vstack([requests[i].q for i in idx]), r0.opening, lo, hi, self.margin
            )
            busy = np.asarray(boards.any(axis=(1, 2)) | pairs.any(axis=1), dtype=bool)
            at = 0
            for i in idx:
                k = len(requests[i].q)
                out[i] = (boards[at : at + k], pairs[at : at + k], busy[at : at + k])
                at += k
        return out

    def _run_batched(self, queries: Sequence[_Steps[_T]]) -> list[_T]:
        """Drive the steps of one query or several side by side: the IK requests pending at each
        round go to the chain as one batch, and so do the segment tests and the link boxes'
        checks. These two are cheap, so they are answered first, again and again, until every
        query left waits on an IK: each IK batch then holds every query that needs one (fewer,
        fuller batches; an IK step costs numpy's overhead once a batch). Each query sets the
        arm, hand and tool bodies it checks itself, so interleaving them changes no answer."""
        results: list[_T | None] = [None] * len(queries)

        def advance(answered: Sequence[tuple[int, Any]]) -> list[tuple[int, _Request]]:
            """Send each query its answer; its next request, or its result where it is done."""
            out = []
            for i, ans in answered:
                try:
                    out.append((i, queries[i].send(ans)))
                except StopIteration as stop:
                    results[i] = stop.value
            return out

        pending = advance([(i, None) for i in range(len(queries))])  # (send(None) starts one)
        while pending:
            ik = [(i, r) for i, r in pending if isinstance(r, IKRequest)]
            if len(ik) == len(pending):
                pending = advance(_answered(ik, self._kin.ik_groups))
                continue
            seg = [(i, r) for i, r in pending if isinstance(r, SegmentRequest)]
            chk = [(i, r) for i, r in pending if isinstance(r, _CheckRequest)]
            answered = [
                *_answered(seg, self._kin.segment_deviations),
                *_answered(chk, self._near_many),
            ]
            pending = ik + advance(answered)
        return cast(list[_T], results)

    def _fast_ik(
        self, target: Pose, seed: NDArray[np.float64]
    ) -> Generator[
        IKRequest, _IKAnswer, tuple[NDArray[np.float64] | None, NDArray[np.float64], float, float]
    ]:
        """PyBullet's IK from one seed (a few rounds), polished by DLS to ~0.1 mm; DLS alone for a
        robot with locked joints (PyBullet's IK would move them). The accepted solution (None if
        there is none), the joints where the IK stopped, and its errors."""
        arm = self._arm
        q = np.asarray(seed, dtype=float)
        if self._bullet_ik:
            arm.set_arm(seed)
            for _ in range(3):
                q = arm.ik_step(target, 20)
                arm.set_arm(q)
        qs, pe, re = yield IKRequest(target.p, target.R, q[None], 12 if self._bullet_ik else 40)
        if pe[0] < self.pos_tol and re[0] < self.rot_tol:
            return qs[0], qs[0], float(pe[0]), float(re[0])
        return None, qs[0], float(pe[0]), float(re[0])

    def _ik_seeds(
        self, seeds: list[NDArray[np.float64]], fast_end: NDArray[np.float64] | None
    ) -> NDArray[np.float64]:
        """The batched IK's seeds: ``seeds``, then the fixed ones, in that order.

        A fixed seed equal to one of ``seeds`` (the grasp's first seed is a nominal pose) is
        left out: its row would repeat the other's arithmetic, and its solution be dropped as
        a repeat. Where the fast IK was DLS alone from the first seed (a robot with locked
        joints, the PR2), that seed's row would repeat the fast IK's own 40 steps: it goes
        last instead, continued from where the fast IK stopped (``fast_end``, None where the
        fast IK found a solution, which was then refused), so that only its later steps are
        computed, and only where every other seed has left nothing to take
        (docs/design.md)."""
        given = np.vstack(seeds)
        fixed = self._fixed_seeds[
            ~np.any(np.all(self._fixed_seeds[:, None] == given, axis=2), axis=1)
        ]
        if self._bullet_ik:
            return np.vstack([given, fixed])
        last = [] if fast_end is None else [fast_end[None]]
        return np.vstack([given[1:], fixed, *last])

    def _batch_ik(
        self, target: Pose, S: NDArray[np.float64], kept: list[NDArray[np.float64]]
    ) -> Generator[IKRequest, _IKAnswer, tuple[list[NDArray[np.float64]], float, float]]:
        """Batched DLS from the seeds ``S``: the solutions that repeat neither one in ``kept``
        nor an earlier one, in seed order, and the errors of the best row."""
        qs, pe, re = yield IKRequest(target.p, target.R, S, 80)
        ok = np.flatnonzero((pe < self.pos_tol) & (re < self.rot_tol))
        # a solution repeats an earlier kept one within 0.05 rad on every joint: the largest
        # joint difference of every pair at once, then one pass in seed order
        sol = np.vstack([*kept, qs[ok]]) if kept else qs[ok]
        far = np.abs(sol[:, None] - sol[None]).max(axis=2) > 0.05
        have = list(range(len(kept)))
        for i in range(len(kept), len(sol)):
            if far[i, have].all():
                have.append(i)
        out = [sol[i] for i in have[len(kept) :]]
        b = int(np.argmin(pe + 0.1 * re))
        return out, float(pe[b]), float(re[b])

    def _solve_steps(
        self,
        target: Pose,
        seeds: list[NDArray[np.float64]],
        *,
        opening: float,
        tool: Pose | None,
        obstacles: list[Obstacle],
        max_checks: int = 4,
        screened: str | None = None,
        accept: _Accept | None = None,
        path_free: Callable[[NDArray[np.float64]], _Steps[str]] | None = None,
    ) -> _Steps[tuple[NDArray[np.float64] | None, str]]:
        """A collision-free IK solution for the TCP at ``target``, or None and the reason, as
        steps that yield their IK requests and receive the answers (:meth:`_run_batched`).

        The rigid hand is tested first (no IK needed), then whether the pose is beyond the arm's
        reach (:meth:`Chain.beyond_reach`, no IK either): :meth:`_screen`, or its answer
        ``screened`` where the caller asked it for many targets at once. Then the fast IK from
        the first seed; if it fails or collides, up to ``max_checks`` distinct solutions of the
        batched IK, in seed order, a stage of seeds at a time (``IK_SEED_STAGES``). ``accept``,
        if given, tells as steps why solutions will not do, before their
        collision check (a reason each, "" where one will); a refused solution counts as a
        checked one. ``path_free``, if given, tells why a solution that passed its collision
        check will not do all the same (the way to it collides; "" where it will), and a
        solution it refuses counts as checked too.
        """
        why = self._screen([target], [opening], obstacles)[0] if screened is None else screened
        if why:
            return None, why
        tried: list[NDArray[np.float64]] = []
        first = ""
        q, q_end, pe, re = yield from self._fast_ik(target, seeds[0])
        if q is not None:
            why = (yield from accept([q]))[0] if accept is not None else ""
            why = why or (yield from self._check_steps(q, opening, tool, obstacles))
            why = why or ((yield from path_free(q)) if path_free is not None else "")
            if not why:
                return q, ""
            tried.append(q)
            first = why
        S = self._ik_seeds(seeds, None if q is not None else q_end)
        kept: list[NDArray[np.float64]] = []
        best = (math.inf, math.inf, math.inf)
        cuts = [0, *(c for c in IK_SEED_STAGES if c < len(S)), len(S)] if len(S) else []
        for a, b in itertools.pairwise(cuts):
            if len(tried) >= max_checks:
                break
            cands, pe2, re2 = yield from self._batch_ik(target, S[a:b], kept)
            kept += cands
            best = min(best, (pe2 + 0.1 * re2, pe2, re2))
            refused = [""] * len(cands)
            if accept is not None and cands:
                refused = yield from accept(cands)
            for q, why in zip(cands, refused, strict=True):
                if len(tried) >= max_checks:
                    break
                if any(np.abs(q - t).max() < 0.05 for t in tried):
                    continue
                why = why or (yield from self._check_steps(q, opening, tool, obstacles))
                why = why or ((yield from path_free(q)) if path_free is not None else "")
                if not why:
                    return q, ""
                tried.append(q)
                first = first or why
        pe2, re2 = best[1], best[2]
        if first:
            return None, first
        pe, re = min(pe, pe2), min(re, re2)
        if pe >= self.pos_tol:
            return None, f"IK error {pe:.3f} m"
        return None, f"IK orientation error {math.degrees(re):.1f} deg"

    def _screen(
        self, targets: Sequence[Pose], openings: Sequence[float], obstacles: list[Obstacle]
    ) -> list[str]:
        """Why each TCP target is refused before any IK ("" when it is not): the rigid hand at
        its opening against the shelf and ``obstacles``, else how far beyond the arm's reach it
        lies. For many targets at once, the same answers as one by one (numpy passes over all
        of them; a plan tree asks hundreds)."""
        others = [*self._shelf_aabb, *obstacles]
        why = [""] * len(targets)
        for width in dict.fromkeys(openings):
            idx = [i for i, o in enumerate(openings) if o == width]
            hits = self._free_hand.check_many([targets[i] for i in idx], width, others, self.margin)
            for i, r in zip(idx, hits, strict=True):
                why[i] = r
        rest = [i for i, r in enumerate(why) if not r]
        if rest:
            far = self._kin.beyond_reach_many(
                np.asarray([targets[i].position for i in rest], dtype=float),
                np.asarray([targets[i].rotation for i in rest], dtype=float),
                self.pos_tol,
                self.rot_tol,
            )
            for i, f in zip(rest, far.tolist(), strict=True):
                if f > 0.0:  # no IK can succeed: the reason says by how much
                    why[i] = f"out of reach by {f * 1000:.2g} mm"
        return why

    def _all_link_aabbs(self) -> NDArray[np.float64]:
        """AABBs (L, 2, 3) of the arm's collision links, in ``self._arm.collision_links`` order."""
        body, cid = self._arm.body, self._cid
        return np.asarray(
            [pb.getAABB(body, j, physicsClientId=cid) for j in self._arm.collision_links]
        )

    def _link_aabbs(self) -> NDArray[np.float64]:
        """:meth:`_all_link_aabbs` at the arm's configuration, PyBullet asked only for the
        links the joints move (in a buffer the next call overwrites)."""
        body, cid = self._arm.body, self._cid
        self._boxes[self._moving] = [
            pb.getAABB(body, j, physicsClientId=cid) for j in self._moving_links
        ]
        return self._boxes

    def _check_arm(
        self,
        q: NDArray[np.float64],
        opening: float,
        tool: Pose | None,
        obstacles: list[Obstacle],
        margin: float | None = None,
        near: _Near | None = None,
    ) -> str:
        """Collision reason of the arm at ``q`` ("" when free); the tool (if any) is at ``tool``.

        Bounding boxes pick the link pairs worth an exact ``getClosestPoints`` query: PyBullet's
        boxes of the links, or ``near``, the pairs the link boxes (:class:`LinkBoxes`) could not
        call far at ``q`` (the bare arm only; where it calls every pair far, PyBullet is not
        asked at all). Either way the pairs left out are farther than the margin, so the
        answer is the same.
        """
        arm, body, cid = self._arm, self._arm.body, self._cid
        m = self.margin if margin is None else margin
        if near is None:
            arm.set_config(q, opening)
            box = self._link_aabbs()
            lo, hi = box[:, 0], box[:, 1]
            a, b = self._self_idx
            touch = np.all((lo[a] <= hi[b]) & (lo[b] <= hi[a]), axis=1)
            # Which links come within the margin of which obstacle, by AABB: only those pairs
            # are queried (the same points as a query of the whole arm, which tests every link).
            olo, ohi = self._shelf_lo, self._shelf_hi
            if obstacles:
                olo = np.vstack([olo, [o[2] for o in obstacles]])
                ohi = np.vstack([ohi, [o[3] for o in obstacles]])
            near_links = near_bounds(lo, hi, olo, ohi, m)
        else:
            if tool is not None:
                raise ValueError("the link boxes check the bare arm only")
            near_links, touch, busy = near
            if not busy:
                return ""
            arm.set_config(q, opening)
        for k in touch.nonzero()[0].tolist():  # (1-D: flatnonzero's ravel is not needed)
            la, lb = self._self_pairs[k]
            if pb.getClosestPoints(body, body, 0.0, la, lb, physicsClientId=cid):
                return f"self-collision {self._names[la]} / {self._names[lb]}"
        others = (*self._shelf_aabb, *obstacles)
        links = arm.collision_links
        for o in np.asarray(near_links.any(axis=0)).nonzero()[0].tolist():
            bid, name = others[o][0], others[o][1]
            pts = [
                c
                for k in near_links[:, o].nonzero()[0].tolist()
                for c in pb.getClosestPoints(body, bid, m, links[k], physicsClientId=cid)
            ]
            if pts:
                worst = min(pts, key=lambda c: c[8])
                return f"link {self._names[worst[3]]} hits {name}"
        if tool is not None:  # (with the links' boxes of this check read from PyBullet)
            self._place_tool(tool)
            tlo, thi = (np.asarray(v) for v in pb.getAABB(self._tool, -1, physicsClientId=cid))
            lo, hi = self._boxes[:, 0], self._boxes[:, 1]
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

    def _tool_free(self, pose: Pose, obstacles: list[Obstacle]) -> str:
        """What the tool at ``pose`` comes within ``tool_margin`` of ("" when free): placed and
        queried only when its bounding box is near one (same answers, fewer PyBullet calls)."""
        R, (centre, half) = pose.R, self._tool_box
        c = pose.p + R @ centre
        h = np.abs(R) @ half
        others = [*self._shelf_aabb, *obstacles]
        if not near_obstacles((c - h)[None], (c + h)[None], others, self.tool_margin).any():
            return ""
        self._place_tool(pose)
        name = first_hit(self._cid, self._tool, others, self.tool_margin)
        return f"tool hits {name}" if name else ""

    def _sweep_tool(self, a: ToolPose, b: ToolPose, obstacles: list[Obstacle]) -> str:
        """What the tool meets along the gantry move from ``a`` to ``b`` ("" when nothing),
        checked at every ~1 cm / 2 deg in order (:meth:`_tool_free` at each).

        The bounding boxes of all the intermediate poses come first, in one numpy pass (a
        hair wider than :meth:`_tool_free`'s, so never skipping a pose it would check); only
        the poses near an obstacle are placed and queried. Why: a plan tree sweeps the tool
        through thousands of intermediate poses, nearly all far from everything."""
        dist = float(np.linalg.norm(b.tip - a.tip))
        turn = max(abs(b.yaw - a.yaw), abs(b.pitch - a.pitch), abs(b.roll - a.roll))
        n = max(1, math.ceil(dist / 0.01), math.ceil(turn / math.radians(2.0)))
        if n < 2:
            return ""
        t = np.arange(1, n) / n
        va, vb = np.asarray(a.as_list()), np.asarray(b.as_list())
        v = va[None] + (vb - va)[None] * t[:, None]  # (n - 1, 6) as lerp_tool
        R = tool_rotations(v[:, 3], v[:, 4], v[:, 5])
        centre, half = self._tool_box
        c = v[:, :3] + R @ centre
        h = np.abs(R) @ half
        others = [*self._shelf_aabb, *obstacles]
        near = near_obstacles(c - h, c + h, others, self.tool_margin + 1e-9).any(axis=1)
        for k in np.flatnonzero(near) + 1:
            why = self._tool_free(lerp_tool(a, b, k / n).pose(), obstacles)
            if why:
                return f"{why} at {100 * k / n:.0f}%"
        return ""

    def _place_box(self, box: ObjectBox, name: str) -> Obstacle:
        """Put a box body of the right size (from a pool, 0.5 mm steps) at ``box``."""
        key = tuple(round(h / 0.0005) for h in box.half)
        pool = self._box_pool.setdefault(key, [])  # type: ignore[arg-type]
        free = [b for b in pool if b not in self._in_use]
        if free:
            bid = free[0]
        else:
            bid = box_body(self._c, [k * 0.0005 for k in key], PARK)
            pool.append(bid)
        self._in_use.add(bid)
        quat = (0.0, 0.0, math.sin(box.yaw / 2), math.cos(box.yaw / 2))
        pb.resetBasePositionAndOrientation(bid, list(box.center), quat, physicsClientId=self._cid)
        lo, hi = pb.getAABB(bid, -1, physicsClientId=self._cid)
        return (bid, name, tuple(lo), tuple(hi))

    def _park_boxes(self) -> None:
        for bid in self._in_use:
            pb.resetBasePositionAndOrientation(bid, PARK, NO_TURN, physicsClientId=self._cid)
        self._in_use.clear()
        pb.resetBasePositionAndOrientation(self._tool, PARK, NO_TURN, physicsClientId=self._cid)
        self._free_hand.park()


_R = TypeVar("_R")


def _answered(
    asked: Sequence[tuple[int, _R]], answer: Callable[[list[_R]], Sequence[Any]]
) -> list[tuple[int, Any]]:
    """The (query, answer) pairs of some queries' requests, answered as one batch."""
    return list(zip([i for i, _ in asked], answer([r for _, r in asked]), strict=True))


def _row(near: _Near | None, i: int) -> _Near | None:
    """One configuration's rows of a :data:`_Near` answer (None stays None)."""
    return None if near is None else (near[0][i], near[1][i], near[2][i])
