"""Collision bookkeeping of the kinematic arm model: value types, obstacle bodies, the free hand,
and the quantised keys that make memoised answers independent of query order."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from numpy.typing import NDArray
from pybullet_utils.bullet_client import BulletClient

from toolgrasp_cli.config import WorldConfig
from toolgrasp_cli.geometry import BoxGeom, Pose, rot_z
from toolgrasp_cli.state import ObjectState
from toolgrasp_cli.world.bullet import Client
from toolgrasp_cli.world.robot.spec import HandPart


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


def box_body(c: BulletClient, half: Sequence[float], pos: Sequence[float]) -> int:
    col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[float(h) for h in half])
    return int(c.createMultiBody(0.0, col, -1, basePosition=[float(v) for v in pos]))


Obstacle = tuple[int, str, tuple[float, ...], tuple[float, ...]]
"""A body of the collision world: id, name, AABB lower and upper corner."""

PARK = (0.0, 0.0, -50.0)
"""Where unused bodies of the kinematic model wait (far from everything)."""
NO_TURN = (0.0, 0.0, 0.0, 1.0)


def apart(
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


def first_hit(cid: int, body: int, others: Sequence[Obstacle], margin: float) -> str:
    """Name of the first of ``others`` within ``margin`` of ``body`` (a one-link body), or ""."""
    alo, ahi = pb.getAABB(body, -1, physicsClientId=cid)
    lo = [v - margin for v in alo]
    hi = [v + margin for v in ahi]
    for bid, name, olo, ohi in others:
        if apart(lo, hi, olo, ohi):
            continue
        if pb.getClosestPoints(body, bid, margin, physicsClientId=cid):
            return name
    return ""


def local_box(c: Client, body: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centre and half extents of a one-link body's AABB in its own frame (measured at the
    origin, so it holds PyBullet's collision margin too); the body is parked afterwards."""
    c.resetBasePositionAndOrientation(body, [0.0, 0.0, 0.0], NO_TURN)
    lo, hi = (np.asarray(v, dtype=float) for v in c.getAABB(body, -1))
    c.resetBasePositionAndOrientation(body, PARK, NO_TURN)
    return (lo + hi) / 2, (hi - lo) / 2


def near_obstacles(
    lo: NDArray[np.float64], hi: NDArray[np.float64], others: Sequence[Obstacle], margin: float
) -> NDArray[np.bool_]:
    """Which of ``others`` (columns) each box ``[lo, hi]`` (rows, (P, 3)) comes within
    ``margin`` of, by AABB: where it does not, no exact query can find a contact."""
    olo = np.asarray([o[2] for o in others], dtype=float).reshape(-1, 3)
    ohi = np.asarray([o[3] for o in others], dtype=float).reshape(-1, 3)
    return near_bounds(lo, hi, olo, ohi, margin)


def near_bounds(
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    olo: NDArray[np.float64],
    ohi: NDArray[np.float64],
    margin: float,
) -> NDArray[np.bool_]:
    """:func:`near_obstacles` with the obstacles' bounds given as arrays ``[olo, ohi]`` (O, 3)
    (built once where the same obstacles are tested again and again)."""
    return np.all((lo[:, None] - margin <= ohi[None]) & (olo[None] <= hi[:, None] + margin), axis=2)


class FreeHand:
    """The hand's rigid parts as free bodies placed at a TCP pose, the robot spec's shapes.

    The same shapes as the URDF links, so a hand pose can be refused before any IK. A check
    first bounds every part by its box in its own frame turned to the pose (numpy, all parts at
    once) and places and queries only the parts whose bound comes within the margin of an
    obstacle's box: most poses of a plan tree are refused or cleared without a PyBullet call,
    with the same answers (the bound holds the AABB PyBullet would test).
    """

    def __init__(self, c: Client, parts: Sequence[HandPart]) -> None:
        self.c, self.cid = c, c.client_id
        shapes: dict[tuple[object, ...], int] = {}
        self.parts: list[tuple[int, HandPart]] = []
        centre, half = [], []
        for part in parts:
            key = tuple(sorted((k, str(v)) for k, v in part.shape.items()))
            if key not in shapes:
                shapes[key] = int(c.createCollisionShape(**part.shape))
            body = int(c.createMultiBody(0.0, shapes[key], -1, basePosition=list(PARK)))
            ctr, hlf = local_box(c, body)
            centre.append(ctr)
            half.append(hlf)
            self.parts.append((body, part))
        self._centre = np.asarray(centre).reshape(-1, 3)
        self._half = np.asarray(half).reshape(-1, 3)
        self._frames: dict[float, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}

    def place(self, tcp: Pose, opening: float) -> None:
        for bid, part in self.parts:
            self._place(bid, tcp, part, opening)

    def _place(self, bid: int, tcp: Pose, part: HandPart, opening: float) -> None:
        w = tcp.compose(part.frame(opening))
        pb.resetBasePositionAndOrientation(
            bid, list(w.position), list(w.quat), physicsClientId=self.cid
        )

    def _at(self, opening: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Each part's rotation (P, 3, 3) and box centre (P, 3) in the TCP frame at ``opening``."""
        at = self._frames.get(opening)
        if at is None:
            fr = [part.frame(opening) for _, part in self.parts]
            R = np.asarray([f.R for f in fr]).reshape(-1, 3, 3)
            at = (
                R,
                np.asarray([f.p for f in fr]).reshape(-1, 3)
                + (R @ self._centre[..., None])[..., 0],
            )
            if len(self._frames) >= 16:  # a few openings in use (grasp, tool, approach)
                self._frames.clear()
            self._frames[opening] = at
        return at

    def check(self, tcp: Pose, opening: float, others: Sequence[Obstacle], margin: float) -> str:
        """Collision reason of the rigid hand at ``tcp`` against ``others`` ("" when free): the
        first part (in order) within ``margin`` of one of them, named with the first such."""
        return self.check_many([tcp], opening, others, margin)[0]

    def check_many(
        self, tcps: Sequence[Pose], opening: float, others: Sequence[Obstacle], margin: float
    ) -> list[str]:
        """:meth:`check` of several poses: their parts' bounds in one numpy pass, then the exact
        queries of each pose's near parts, pose by pose (the same answers)."""
        if not others or not tcps:
            return ["" for _ in tcps]
        # every part's box at every pose, bounded by a world box (the AABB PyBullet tests)
        R0, c0 = self._at(opening)
        Rt = np.asarray([t.rotation for t in tcps], dtype=float)  # (N, 3, 3)
        R = Rt[:, None] @ R0[None]  # (N, P, 3, 3): each part's rotation in the world
        p = np.asarray([t.position for t in tcps], dtype=float)
        c = p[:, None] + c0[None] @ np.swapaxes(Rt, 1, 2)
        h = (np.abs(R) @ self._half[..., None])[..., 0]
        lo, hi = (c - h).reshape(-1, 3), (c + h).reshape(-1, 3)
        near = near_obstacles(lo, hi, others, margin).reshape(len(tcps), len(self.parts), -1)
        # (N, P): which parts come near anything, and whether any does, for all at once
        parts = np.asarray(near.any(axis=2), dtype=bool)
        busy = np.asarray(parts.any(axis=1), dtype=bool).tolist()
        return [
            self._hit(tcp, opening, others, margin, n, pn) if b else ""
            for tcp, n, pn, b in zip(tcps, near, parts, busy, strict=True)
        ]

    def _hit(
        self,
        tcp: Pose,
        opening: float,
        others: Sequence[Obstacle],
        margin: float,
        near: NDArray[np.bool_],
        parts: NDArray[np.bool_],
    ) -> str:
        """The exact queries of :meth:`check` for one pose, given which parts' bounds come near
        which of ``others`` (parts, others) and which parts come near any (parts,)."""
        for i in parts.nonzero()[0].tolist():
            bid, part = self.parts[i]
            self._place(bid, tcp, part, opening)
            name = first_hit(
                self.cid, bid, [o for o, n in zip(others, near[i], strict=True) if n], margin
            )
            if name:
                return f"link {part.link} hits {name}"
        return ""

    def park(self) -> None:
        for bid, _ in self.parts:
            pb.resetBasePositionAndOrientation(bid, PARK, NO_TURN, physicsClientId=self.cid)


def ground_box(world: WorldConfig) -> BoxGeom:
    z = -world.shelf.floor_height
    return BoxGeom("ground", (0.0, 0.0, z - 0.05), (5.0, 5.0, 0.05))


def pose_keys(poses: Sequence[Pose]) -> list[tuple[int, ...]]:
    """Each pose quantised: its position to 2 mm and its rotation-matrix entries to 0.01
    (about 0.6 deg), twelve integers. In one numpy pass, the keys ``round(v / quantum)`` of
    each number gives: numpy divides as Python does and ``rint`` rounds halves to even as
    ``round`` does (a plan tree asks thousands of keys, and ``round`` of each of their twelve
    numbers was 1-2 % of it; ``tests/test_robot.py`` compares the two)."""
    if not poses:
        return []
    k = np.empty((len(poses), 12))
    k[:, :3] = np.asarray([p.position for p in poses], dtype=float)
    k[:, 3:] = np.asarray([p.rotation for p in poses], dtype=float).reshape(-1, 9)
    k[:, :3] /= 0.002
    k[:, 3:] /= 0.01
    return [tuple(row) for row in np.rint(k).astype(np.int64).tolist()]


def pose_from_key(key: Sequence[int]) -> Pose:
    """The pose a key stands for (rotation re-orthonormalised), so results depend on keys only."""
    return poses_from_keys([key])[0]


def poses_from_keys(keys: Sequence[Sequence[int]]) -> list[Pose]:
    """:func:`pose_from_key` of several keys, as one batch of SVDs (the same poses: a plan
    tree's grasps ask for hundreds at once, and one SVD call costs numpy more than its work)."""
    k = np.asarray([key[:12] for key in keys], dtype=float).reshape(-1, 12)
    p = k[:, :3] * 0.002
    U, _, Vt = np.linalg.svd(k[:, 3:].reshape(-1, 3, 3) * 0.01)
    R = U @ Vt
    flip = np.linalg.det(R) < 0
    if flip.any():
        U[flip, :, -1] *= -1
        R[flip] = U[flip] @ Vt[flip]
    return [Pose.from_matrix(p[i], R[i]) for i in range(len(p))]


def box_key(box: ObjectBox) -> tuple[int, ...]:
    c = tuple(round(v / 0.001) for v in box.center)
    h = tuple(round(v / 0.001) for v in box.half)
    return (*c, round(math.degrees(box.yaw) / 0.5), *h)


def box_from_key(key: Sequence[int]) -> ObjectBox:
    return ObjectBox(
        (key[0] * 0.001, key[1] * 0.001, key[2] * 0.001),
        math.radians(key[3] * 0.5),
        (key[4] * 0.001, key[5] * 0.001, key[6] * 0.001),
    )
