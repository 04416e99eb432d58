"""Batched forward kinematics and damped-least-squares IK of a serial URDF chain, in numpy.

Why not PyBullet's: its IK ignores joint limits (clamping its answer often lands far from the
target) and solves one seed at a time; here many seeds run as one batch, limits clamped every step.

:class:`Chain` parses the joints from the root link down to a tip link of a URDF file. Supported
joint types: ``fixed``, ``revolute``, ``continuous`` and ``prismatic``, with any axis (normalised)
and origins with ``xyz`` and ``rpy`` (URDF convention ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``).
A joint named in ``locked`` is held at the given value and folded into the constant transforms
(the PR2's prismatic torso at a configured height keeps the arm a 7-DOF chain). The other movable
joints are the chain's degrees of freedom, in root-to-tip order.

Limits: revolute and prismatic joints use the URDF ``<limit>``; **continuous joints report
``[-pi, pi]``** and the IK wraps them into ``[-pi, pi)`` instead of clamping (a clamp at ``+pi``
would stop a joint that only has to pass through ``pi``). :meth:`Chain.fk` accepts any value.

The chain's root frame is placed at ``base_position`` (and ``base_rotation``, default identity)
in the world, like PyBullet's ``loadURDF(basePosition=...)`` places the root link frame.
"""

from __future__ import annotations

import itertools
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolgrasp_cli.geometry import Pose, rot_x, rot_y, rot_z

_F = NDArray[np.float64]
_MOVABLE = ("revolute", "continuous", "prismatic")
_SUPPORTED = ("fixed", *_MOVABLE)
_REACH_SAMPLES = 721
"""Values of the first DOF at which :meth:`Chain.beyond_reach` places the second DOF's origin."""
_FEW_ROWS = 4
"""Up to this many rows :meth:`Chain._fk_aligned` turns its frames on Python floats (measured:
36 against 137 microseconds for one row, 94 against 144 for four, 175 against 108 for eight)."""


class IKRequest(NamedTuple):
    """One IK query of :meth:`Chain.ik_groups`: the target (position (3,) and rotation (3, 3), or
    one per seed) and the seeds (K, n), run for at most ``iters`` DLS steps."""

    p_target: ArrayLike
    R_target: ArrayLike
    seeds: ArrayLike
    iters: int = 80


class SegmentRequest(NamedTuple):
    """One query of :meth:`Chain.segment_deviations`: straight joint-space lines from each row
    of ``q_from`` (K, n) to ``q_to`` (n,)."""

    q_from: ArrayLike
    q_to: ArrayLike


def _floats(text: str | None, default: str, what: str) -> list[float]:
    vals = (text if text is not None else default).split()
    try:
        out = [float(v) for v in vals]
    except ValueError as exc:
        raise ValueError(f"{what}: not three numbers: {text!r}") from exc
    if len(out) != 3:
        raise ValueError(f"{what}: not three numbers: {text!r}")
    return out


def _origin(joint: ET.Element, name: str) -> _F:
    """The 4x4 transform of a joint's ``<origin>`` (identity when absent)."""
    o = joint.find("origin")
    xyz = _floats(o.get("xyz") if o is not None else None, "0 0 0", f"joint {name} origin xyz")
    rpy = _floats(o.get("rpy") if o is not None else None, "0 0 0", f"joint {name} origin rpy")
    T = np.eye(4)
    T[:3, :3] = rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])
    T[:3, 3] = xyz
    return T


def _skew(a: _F) -> _F:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _motion(kind: str, axis: _F, value: float) -> _F:
    """The 4x4 motion of one joint at ``value`` (rotation about or translation along ``axis``)."""
    T = np.eye(4)
    if kind == "prismatic":
        T[:3, 3] = axis * value
    else:
        K = _skew(axis)
        T[:3, :3] = np.eye(3) + math.sin(value) * K + (1.0 - math.cos(value)) * (K @ K)
    return T


def origin_transform(element: ET.Element, what: str) -> _F:
    """The 4x4 transform of an element's ``<origin>`` (a joint's, a collision's), identity when
    absent; ``what`` names the element in errors."""
    return _origin(element, what)


def subtree_frames(root: ET.Element, base_link: str, values: Mapping[str, float]) -> dict[str, _F]:
    """4x4 frames of ``base_link`` and of every link below it (every branch, not one chain),
    relative to ``base_link``; movable joints at ``values`` (0 when absent)."""
    children: dict[str, list[ET.Element]] = {}
    for j in root.findall("joint"):
        parent = j.find("parent")
        if parent is not None:
            children.setdefault(parent.get("link", ""), []).append(j)
    out = {base_link: np.eye(4)}
    todo = [base_link]
    while todo:
        link = todo.pop()
        for j in children.get(link, []):
            child = j.find("child")
            if child is None:
                continue
            name, kind = j.get("name", ""), j.get("type", "")
            T = out[link] @ _origin(j, name)
            if kind in _MOVABLE:
                ax = j.find("axis")
                axis = np.asarray(
                    _floats(
                        ax.get("xyz") if ax is not None else None, "1 0 0", f"joint {name} axis"
                    )
                )
                T = T @ _motion(kind, axis / np.linalg.norm(axis), float(values.get(name, 0.0)))
            out[child.get("link", "")] = T
            todo.append(child.get("link", ""))
    return out


class Chain:
    """A serial kinematic chain of a URDF, from its root link to ``tip_link``.

    Attributes: ``names`` (the DOF joint names, root to tip), ``kinds`` (``"revolute"``,
    ``"continuous"`` or ``"prismatic"``), ``lower``/``upper`` (limits, see the module docstring),
    ``continuous`` (bool mask), ``n`` (number of DOFs), ``links`` (link names, root to tip) and
    ``root`` (the root link's name).
    """

    def __init__(
        self,
        urdf_path: str,
        base_position: ArrayLike,
        tip_link: str,
        locked: Mapping[str, float] | None = None,
        *,
        base_rotation: ArrayLike | None = None,
    ) -> None:
        locked = dict(locked or {})
        try:
            root = ET.parse(urdf_path).getroot()
        except (ET.ParseError, OSError) as exc:
            raise ValueError(f"{urdf_path}: cannot read URDF: {exc}") from exc
        link_names = {lk.get("name", "") for lk in root.findall("link")}
        if tip_link not in link_names:
            raise ValueError(f"{urdf_path}: tip link {tip_link!r} is not a link of the URDF")
        by_child: dict[str, ET.Element] = {}
        for j in root.findall("joint"):
            child = j.find("child")
            if child is not None:
                by_child[child.get("link", "")] = j
        joints: list[ET.Element] = []
        links = [tip_link]
        while links[-1] in by_child:
            j = by_child[links[-1]]
            parent = j.find("parent")
            links.append(parent.get("link", "") if parent is not None else "")
            joints.append(j)
            if len(joints) > len(by_child):
                raise ValueError(f"{urdf_path}: the joints above {tip_link!r} form a loop")
        joints.reverse()
        links.reverse()
        in_chain = {j.get("name", "") for j in joints}
        for name in locked:
            if name not in in_chain:
                raise ValueError(f"{urdf_path}: locked joint {name!r} is not between root and tip")

        base = np.eye(4)
        base[:3, 3] = np.asarray(base_position, dtype=float).reshape(3)
        if base_rotation is not None:
            base[:3, :3] = np.asarray(base_rotation, dtype=float).reshape(3, 3)

        names: list[str] = []
        kinds: list[str] = []
        lower: list[float] = []
        upper: list[float] = []
        consts: list[_F] = []  # the constant transform before each DOF
        axes: list[_F] = []
        link_at: dict[str, tuple[int, _F]] = {links[0]: (-1, np.eye(4))}
        pending = np.eye(4)
        for j, child_link in zip(joints, links[1:], strict=True):
            name, kind = j.get("name", ""), j.get("type", "")
            if kind not in _SUPPORTED:
                raise ValueError(
                    f"{urdf_path}: joint {name!r} has unsupported type {kind!r} "
                    f"(supported: {', '.join(_SUPPORTED)})"
                )
            pending = pending @ _origin(j, name)
            if kind != "fixed":
                ax = j.find("axis")
                xyz = ax.get("xyz") if ax is not None else None
                axis = np.asarray(_floats(xyz, "1 0 0", f"joint {name} axis"))
                norm = float(np.linalg.norm(axis))
                if norm < 1e-9:
                    raise ValueError(f"{urdf_path}: joint {name!r} has a zero axis")
                axis = axis / norm
                lim = j.find("limit")
                if kind == "continuous":
                    lo, hi = -math.pi, math.pi
                elif lim is None or lim.get("lower") is None or lim.get("upper") is None:
                    raise ValueError(f"{urdf_path}: {kind} joint {name!r} has no lower/upper limit")
                else:
                    lo, hi = float(lim.get("lower", "")), float(lim.get("upper", ""))
                if name in locked:
                    v = float(locked[name])
                    if kind != "continuous" and not lo - 1e-12 <= v <= hi + 1e-12:
                        raise ValueError(
                            f"{urdf_path}: locked joint {name!r} value {v} is outside [{lo}, {hi}]"
                        )
                    pending = pending @ _motion(kind, axis, v)
                else:
                    names.append(name)
                    kinds.append(kind)
                    lower.append(lo)
                    upper.append(hi)
                    consts.append(pending)
                    axes.append(axis)
                    pending = np.eye(4)
            link_at[child_link] = (len(names) - 1, pending.copy())
        if not names:
            raise ValueError(f"{urdf_path}: no movable joint between the root and {tip_link!r}")

        self.urdf_path = urdf_path
        self.root = links[0]
        self.links = tuple(links)
        self.tip = tip_link
        self.names = tuple(names)
        self.kinds = tuple(kinds)
        self.n = len(names)
        self.lower = np.asarray(lower)
        self.upper = np.asarray(upper)
        self.continuous = np.array([k == "continuous" for k in kinds])
        self.prismatic = np.array([k == "prismatic" for k in kinds])
        self.base = base
        self.tail = pending
        self._link_at = link_at
        self._axes = np.stack(axes)  # (n, 3) in each joint's frame
        # Local transform of DOF i at q: [A + sin(q) B + (1 - cos(q)) C, t + (A a) q * prismatic]
        # (Rodrigues' formula premultiplied by the constant rotation A of the joint's origin).
        A = np.stack([c[:3, :3] for c in consts])
        K = np.stack([_skew(a) for a in axes])
        rev = (~self.prismatic).astype(float)[:, None, None]
        self._A = A
        self._B = rev * (A @ K)
        self._C = rev * (A @ K @ K)
        self._t = np.stack([c[:3, 3] for c in consts])
        self._slide = (A @ self._axes[:, :, None])[:, :, 0] * self.prismatic[:, None]
        self._has_prismatic = bool(self.prismatic.any())
        self._clip_lo = np.where(self.continuous, -np.inf, self.lower)
        self._clip_hi = np.where(self.continuous, np.inf, self.upper)
        self._continuous_at = np.flatnonzero(self.continuous).tolist()
        self._reach = self._reach_bound()
        self._aligned = self._aligned_joints()
        self._aligned_sign = np.array([j[3] for j in self._aligned or ()])

    def _aligned_joints(self) -> tuple[tuple[int, int, int, float, tuple[int, ...]], ...] | None:
        """What :meth:`_fk_aligned` needs, per DOF: the axis index ``k``, the two other column
        indices ``(a, b)`` in cyclic order, the axis's sign and which components of the joint's
        offset are not zero; None unless every DOF is revolute about a coordinate axis of a frame
        its origin does not turn (the PR2's arm; the Panda's joints turn theirs)."""
        out = []
        for i in range(self.n):
            axis = self._axes[i]
            k = int(np.argmax(np.abs(axis)))
            if (
                self.prismatic[i]
                or not np.array_equal(self._A[i], np.eye(3))
                or abs(axis[k]) != 1.0
                or np.count_nonzero(axis) != 1
            ):
                return None
            nonzero = tuple(int(j) for j in np.flatnonzero(self._t[i]))
            out.append((k, (k + 1) % 3, (k + 2) % 3, float(axis[k]), nonzero))
        return tuple(out)

    def _reach_bound(self) -> tuple[_F, _F, float, float, float] | None:
        """What :meth:`beyond_reach` needs: the last DOF's origin in the tip frame (c), the
        second DOF's origin at ``_REACH_SAMPLES`` values of the first DOF over its range (the
        only DOF that moves it), their spacing's worst error, the length of the chain between
        the two origins (the sum of the constant offsets) and ``|c|``. None for a chain with a
        prismatic DOF (its offsets are not constant) or a single DOF."""
        if self._has_prismatic or self.n < 2:
            return None
        c = np.asarray(np.linalg.inv(self.tail)[:3, 3], dtype=np.float64)
        q0 = np.linspace(self.lower[0], self.upper[0], _REACH_SAMPLES)
        q = np.zeros((_REACH_SAMPLES, self.n))
        q[:, 0] = q0
        second = self._frames(q)[:, 0] @ np.append(self._t[1], 1.0)
        # the second origin moves on a circle of radius <= |t_1| about the first axis: between two
        # samples it is at most radius * half the step from the nearer one
        spacing = float(np.linalg.norm(self._t[1])) * float(q0[1] - q0[0]) / 2.0
        length = float(np.linalg.norm(self._t[2:], axis=1).sum())
        return np.asarray(second[:, :3], dtype=float), c, spacing, length, float(np.linalg.norm(c))

    def beyond_reach(
        self, p_target: ArrayLike, R_target: ArrayLike, pos_tol: float, rot_tol: float
    ) -> float:
        """How far (m) the tip pose (``p_target`` (3,), ``R_target`` (3, 3)) is beyond what any
        joint values within the limits reach, within ``pos_tol`` (m) and ``rot_tol`` (rad); 0 when
        it may be reachable (then only the IK can tell).

        A sound bound, not a guess: the last DOF's origin sits at a fixed offset ``c`` in the
        tip frame, and at most the sum of the constant offsets between them from the second
        DOF's origin, which only the first DOF moves. An accepted solution puts that origin
        within ``pos_tol + rot_tol * |c|`` of where the target puts it. Why: a plan tree asks the
        arm for hundreds of grasp poses, and proving one unreachable costs the IK some fifteen
        seeds of 80 steps, when for most of them (the far side of the object, seen from the
        shoulder) this answers in microseconds.
        """
        p = np.asarray(p_target, dtype=float).reshape(1, 3)
        R = np.asarray(R_target, dtype=float).reshape(1, 3, 3)
        return float(self.beyond_reach_many(p, R, pos_tol, rot_tol)[0])

    def beyond_reach_many(self, p_target: _F, R_target: _F, pos_tol: float, rot_tol: float) -> _F:
        """:meth:`beyond_reach` of N poses (``p_target`` (N, 3), ``R_target`` (N, 3, 3)) at
        once, 256 poses a chunk ((256, samples) arrays).

        The squared distances are summed coordinate by coordinate, ``(dx dx + dy dy) + dz dz``,
        the order in which numpy sums a length-3 axis, and the root is taken of the smallest
        only (a correctly rounded root is monotonic): the same bits as the root of every
        distance, at a twelfth of the cost (docs/benchmarks.md)."""
        out = np.zeros(len(p_target))
        if self._reach is None:
            return out
        second, c, spacing, length, c_norm = self._reach
        w = p_target + R_target @ c  # (N, 3): where each target puts the last DOF's origin
        sx, sy, sz = (np.ascontiguousarray(v)[None] for v in second.T)
        for a in range(0, len(w), 256):
            wa = w[a : a + 256]
            d2 = sx - wa[:, 0:1]
            d2 *= d2
            dy = sy - wa[:, 1:2]
            dy *= dy
            d2 += dy
            np.subtract(sz, wa[:, 2:3], out=dy)
            dy *= dy
            d2 += dy
            d = np.sqrt(d2.min(axis=1))
            out[a : a + 256] = np.maximum(0.0, d - spacing - length - pos_tol - rot_tol * c_norm)
        return out

    # ------------------------------------------------------------------ forward kinematics
    def anchor(self, link: str) -> tuple[int, _F] | None:
        """Where a link of the chain hangs: the DOF whose frame (:meth:`frames`) it follows (-1:
        the fixed base, ``base``) and its constant transform from that frame; None for a link off
        the chain."""
        return self._link_at.get(link)

    def frames(self, q: ArrayLike) -> _F:
        """World transforms (K, n, 4, 4) of the frame after each DOF's motion, at ``q`` (K, n)."""
        return self._frames(np.asarray(q, dtype=float))

    def _frames(self, q: _F) -> _F:
        """World transforms (K, n, 4, 4) of the frame after each DOF's motion."""
        q = np.asarray(q, dtype=float)
        K = q.shape[0]
        s = np.sin(q)[:, :, None, None]
        c = np.cos(q)[:, :, None, None]
        local = np.zeros((K, self.n, 4, 4))
        local[:, :, :3, :3] = self._A + s * self._B + (1.0 - c) * self._C
        local[:, :, :3, 3] = self._t
        if self._has_prismatic:
            local[:, :, :3, 3] += self._slide * q[:, :, None]
        local[:, :, 3, 3] = 1.0
        T = np.empty((K, self.n, 4, 4))
        np.matmul(self.base, local[:, 0], out=T[:, 0])
        for i in range(1, self.n):
            np.matmul(T[:, i - 1], local[:, i], out=T[:, i])
        return T

    def fk(self, q: ArrayLike) -> tuple[_F, _F, _F, _F]:
        """``q (K, n)`` -> tip position (K, 3), rotation (K, 3, 3), joint axes and origins (K, n, 3).

        Axes are unit vectors in the world; an origin is the joint frame's position (for a
        prismatic joint, before its own translation). The IK's Jacobian is built from these.
        """
        qa = np.asarray(q, dtype=float)
        if self._aligned is not None:
            return self._fk_aligned(qa)
        T = self._frames(qa)
        R = T[:, :, :3, :3]
        axes = (R @ self._axes[:, :, None])[..., 0]
        pts = T[:, :, :3, 3].copy()
        if self._has_prismatic:
            pts -= axes * (qa * self.prismatic)[:, :, None]
        tip = T[:, -1] @ self.tail
        return tip[:, :3, 3], tip[:, :3, :3], axes, pts

    def _fk_aligned(self, q: _F) -> tuple[_F, _F, _F, _F]:
        """:meth:`fk` for a chain of :meth:`_aligned_joints`, equal to rounding: a turn about a
        frame's own axis ``k`` changes two of its columns, ``(a, b) -> (c a + s b, c b - s a)``,
        and an offset along one axis adds one column. Columns are kept as (3, K) rows, so that
        each operation runs over contiguous memory. Why: the IK's every step runs this on
        hundreds of rows, where the 4 x 4 products cost numpy about 100 ns a matrix; there
        this is three times faster, and a reach answer does not move with the last bit of its
        steps (docs/benchmarks.md). Up to ``_FEW_ROWS`` rows, where numpy's cost is its calls
        (an IK of one seed, the last rows of a batch), the same operations run on Python floats
        (:meth:`_turn_rows`): each is one IEEE operation either way, so the bits are the same
        and a request's answer stays independent of its batch (``tests/test_kinematics.py``)."""
        assert self._aligned is not None
        K = q.shape[0]
        s = np.sin(q.T) * self._aligned_sign[:, None]  # a turn about -e_k is one by -q about e_k
        c = np.cos(q.T)
        col = np.empty((3, 3, K))  # col[j]: column j of the frame's rotation, (3, K)
        p = np.empty((3, K))
        axes = np.empty((self.n, 3, K))
        pts = np.empty((self.n, 3, K))
        if K <= _FEW_ROWS:
            self._turn_rows(s, c, col, p, axes, pts)
        else:
            self._turn_columns(s, c, col, p, axes, pts)
        R = col.transpose(2, 1, 0)  # (K, row, column)
        tip_p = p.T + R @ self.tail[:3, 3]
        return (
            tip_p,
            R @ self.tail[:3, :3],
            np.ascontiguousarray(axes.transpose(2, 0, 1)),
            np.ascontiguousarray(pts.transpose(2, 0, 1)),
        )

    def _turn_columns(self, s: _F, c: _F, col: _F, p: _F, axes: _F, pts: _F) -> None:
        """:meth:`_fk_aligned`'s joint loop over all K rows at once: fills the frame's columns
        ``col`` (3, 3, K), its origin ``p`` (3, K), and each DOF's axis and origin (n, 3, K)."""
        assert self._aligned is not None
        K = s.shape[1]
        col[:] = self.base[:3, :3].T[:, :, None]
        p[:] = self.base[:3, 3][:, None]
        new_a, tmp = np.empty((3, K)), np.empty((3, K))
        for i, (k, a, b, sign, nonzero) in enumerate(self._aligned):
            for j in nonzero:  # the joint's origin: p + R t
                p += col[j] * self._t[i, j]
            np.multiply(col[a], c[i], out=new_a)
            np.multiply(col[b], s[i], out=tmp)
            new_a += tmp  # c a + s b
            np.multiply(col[b], c[i], out=tmp)
            col[a] *= s[i]
            np.subtract(tmp, col[a], out=col[b])  # c b - s a
            col[a] = new_a
            if sign > 0:
                axes[i] = col[k]
            else:
                np.negative(col[k], out=axes[i])
            pts[i] = p

    def _turn_rows(self, s: _F, c: _F, col: _F, p: _F, axes: _F, pts: _F) -> None:
        """:meth:`_turn_columns` row by row on Python floats, the same operations in the same
        order (a quarter of the time for one row)."""
        assert self._aligned is not None
        ss, cc, t = s.T.tolist(), c.T.tolist(), self._t.tolist()
        base_cols = self.base[:3, :3].T.tolist()
        base_p = self.base[:3, 3].tolist()
        for r in range(s.shape[1]):
            cr = [list(v) for v in base_cols]
            pr = list(base_p)
            for i, (k, a, b, sign, nonzero) in enumerate(self._aligned):
                for j in nonzero:
                    tj, cj = t[i][j], cr[j]
                    pr = [pr[0] + cj[0] * tj, pr[1] + cj[1] * tj, pr[2] + cj[2] * tj]
                ci, si = cc[r][i], ss[r][i]
                ca, cb = cr[a], cr[b]
                cr[a] = [ca[0] * ci + cb[0] * si, ca[1] * ci + cb[1] * si, ca[2] * ci + cb[2] * si]
                cr[b] = [cb[0] * ci - ca[0] * si, cb[1] * ci - ca[1] * si, cb[2] * ci - ca[2] * si]
                ck = cr[k]
                axes[i, :, r] = ck if sign > 0 else [-ck[0], -ck[1], -ck[2]]
                pts[i, :, r] = pr
            col[:, :, r] = cr
            p[:, r] = pr

    def tip_transform(self, q: ArrayLike) -> _F:
        """World transforms (K, 4, 4) of the tip link."""
        return self._frames(np.asarray(q, dtype=float))[:, -1] @ self.tail

    def tip_pose(self, q: ArrayLike) -> Pose:
        """The tip's pose for one joint vector ``q`` (n,)."""
        T = self.tip_transform(np.asarray(q, dtype=float).reshape(1, self.n))[0]
        return Pose.from_matrix(T[:3, 3], T[:3, :3])

    def segment_deviations(
        self, requests: Sequence[SegmentRequest], points: int = 9
    ) -> list[tuple[_F, _F]]:
        """How far the tip strays on straight joint-space lines: for each request and each of its
        rows ``q_from``, the largest distance (m) of the tip from the straight line between the
        tip's two ends, and the largest angle (rad) by which its orientation turns from the one
        at ``q_to``, over ``points`` evenly spaced inner points. All requests' forward
        kinematics run as one batch, and each row's arithmetic is its own (an answer does not
        depend on its company). Why: an executed segment runs straight in joint space, and two
        IK solutions a few centimetres apart may lie in different families, between which the
        arm swings through half a metre (docs/design.md)."""
        if not requests:
            return []
        sizes = [len(np.atleast_2d(r.q_from)) for r in requests]
        a = np.vstack([np.atleast_2d(np.asarray(r.q_from, dtype=float)) for r in requests])
        ends = np.stack([np.asarray(r.q_to, dtype=float) for r in requests])  # one per request
        b = np.repeat(ends, sizes, axis=0)
        t = np.arange(1, points + 1)[None, :, None] / (points + 1)
        inner = (a[:, None] + (b - a)[:, None] * t).reshape(-1, self.n)
        p, R, _, _ = self.fk(np.vstack([a, ends, inner]))
        N, M = len(a), len(ends)
        p_a = p[:N]
        p_b = np.repeat(p[N : N + M], sizes, axis=0)
        R_b = np.repeat(R[N : N + M], sizes, axis=0)
        p_in = p[N + M :].reshape(N, points, 3)
        R_in = R[N + M :].reshape(N, points, 3, 3)
        chord = p_b - p_a
        d = p_in - p_a[:, None]
        length2 = (chord * chord).sum(axis=1)
        along = (d * chord[:, None]).sum(axis=2) / np.maximum(length2, 1e-18)[:, None]
        d = d - along[..., None] * chord[:, None]  # (a chord of zero length leaves d as it is)
        off = np.sqrt((d * d).sum(axis=2)).max(axis=1)
        cos = ((R_in * R_b[:, None]).sum(axis=(2, 3)) - 1.0) / 2.0
        turn = np.arccos(np.clip(cos, -1.0, 1.0)).max(axis=1)
        bounds = itertools.pairwise(np.cumsum([0, *sizes]).tolist())
        return [(off[i:j], turn[i:j]) for i, j in bounds]

    def link_transforms(self, q: ArrayLike) -> dict[str, _F]:
        """World transforms (K, 4, 4) of every link on the chain (root to tip), by link name."""
        qa = np.asarray(q, dtype=float)
        T = self._frames(qa)
        out: dict[str, _F] = {}
        for name, (i, C) in self._link_at.items():
            out[name] = (self.base if i < 0 else T[:, i]) @ C
            if i < 0:
                out[name] = np.broadcast_to(out[name], (qa.shape[0], 4, 4)).copy()
        return out

    # ------------------------------------------------------------------ inverse kinematics
    def nearest(self, q: ArrayLike, ref: ArrayLike) -> _F:
        """``q`` with each continuous joint turned by whole turns to lie within pi of ``ref``.

        The IK wraps continuous joints into [-pi, pi); a solution seeded from ``ref`` (the
        previous pose of a path) may then sit a full turn away, and a joint-space interpolation
        between the two would spin the joint once around.
        """
        out = np.array(q, dtype=float)
        r = np.asarray(ref, dtype=float)
        if out.ndim == 1 and r.ndim == 1:
            # one joint vector (most calls, a path's poses one by one): the same IEEE
            # operations on Python floats, without numpy's cost per call (Python's float %
            # is numpy's, sign of the divisor included)
            v, rv = out.tolist(), r.tolist()
            for i in self._continuous_at:
                out[i] = rv[i] + (v[i] - rv[i] + math.pi) % (2 * math.pi) - math.pi
            return out
        c = self.continuous
        if c.any():
            d = out[..., c] - r[..., c]
            out[..., c] = r[..., c] + (d + math.pi) % (2 * math.pi) - math.pi
        return out

    def clamp(self, q: ArrayLike) -> _F:
        """Joint values within limits: limited joints clipped, continuous ones wrapped to [-pi, pi)."""
        out = np.array(q, dtype=float)
        if self.continuous.any():
            out[..., self.continuous] = (out[..., self.continuous] + math.pi) % (
                2 * math.pi
            ) - math.pi
        return np.clip(out, self._clip_lo, self._clip_hi)

    def ik(
        self,
        p_target: ArrayLike,
        R_target: ArrayLike,
        seeds: ArrayLike,
        *,
        iters: int = 80,
        damping: float = 0.02,
        rot_weight: float = 0.3,
    ) -> tuple[_F, _F, _F]:
        """DLS IK from every seed at once, joints clamped to limits (see :meth:`clamp`) every step.

        ``p_target`` (3,) and ``R_target`` (3, 3), or one per seed ((K, 3), (K, 3, 3)). Returns
        joints (K, n), position errors (m) and orientation errors (rad) per seed. The seeds stop
        together: when all have converged, or when one has after 30 steps, or after ``iters``.
        """
        (out,) = self.ik_groups(
            [IKRequest(p_target, R_target, seeds, iters)], damping=damping, rot_weight=rot_weight
        )
        return out

    def ik_groups(
        self, requests: Sequence[IKRequest], *, damping: float = 0.02, rot_weight: float = 0.3
    ) -> list[tuple[_F, _F, _F]]:
        """Several independent :meth:`ik` calls as one batch: each request's answer is the one
        :meth:`ik` gives it alone, bit for bit (every row runs the same arithmetic, and a request
        stops on its own rule), but the per-step cost of numpy is paid once for all of them.

        Why: the arm's reachability asks hundreds of small IK queries per plan tree, and at one
        seed a query costs the interpreter's overhead of some 40 array operations per step.
        """
        if not requests:
            return []
        sizes, pts, qs, own = [], [], [], []
        for r in requests:
            q0 = np.atleast_2d(np.asarray(r.seeds, dtype=float))
            sizes.append(q0.shape[0])
            qs.append(q0)
            RtT = np.swapaxes(np.asarray(r.R_target, dtype=float), -1, -2)
            own.append(RtT if RtT.ndim == 3 else RtT[None])  # (1 or k, 3, 3)
            pts.append(np.asarray(r.p_target, dtype=float).reshape(-1, 3))  # (1 or k, 3)
        size = np.asarray(sizes)
        gid = np.repeat(np.arange(len(requests)), size)
        limit = np.asarray([r.iters for r in requests])
        q = self.clamp(np.vstack(qs))

        def per_row(parts: list[_F]) -> _F:
            """Each row's target, copied out; a request of one target for all its seeds (the
            usual case) is repeated in one call."""
            if all(len(v) == 1 for v in parts):
                return np.repeat(np.concatenate(parts), size, axis=0)
            return np.concatenate(
                [np.broadcast_to(v, (k, *v.shape[1:])) for v, k in zip(parts, sizes, strict=True)]
            )

        pt_all, RtT_all = per_row(pts), per_row(own)
        eye = np.eye(6) * damping**2
        rev = (~self.prismatic)[None, :, None]
        running = limit > 0
        # A row that has converged takes a zero step, and when clamping leaves its joints as
        # they are, every later step of it is the same arithmetic on the same numbers: it is
        # "settled", counted as converged without being computed again (the same answers, bit
        # for bit; in a batched grasp query a seed that converged early used to be computed
        # again at every step until its request stopped).
        settled = np.zeros(len(q), dtype=bool)
        any_settled = False  # (the bookkeeping is skipped while no row has settled)
        for it in range(int(limit.max(initial=0))):
            running &= limit > it
            live = running[gid]
            rows = np.flatnonzero(live & ~settled if any_settled else live)
            if len(rows) == 0:
                break
            qa, pt, RtT = q[rows], pt_all[rows], RtT_all[rows]
            p, R, axes, jpts = self.fk(qa)
            e_p = pt - p
            # Orientation error 0.5 * sum_i (r_i x r_i*) over the columns (Siciliano et al. 3.85).
            # (columns of R as rows, so that the cross product runs over the last axis)
            e_r = 0.5 * _cross(R.transpose(0, 2, 1), RtT).sum(axis=1)
            done = ((e_p * e_p).sum(axis=1) < 1e-8) & ((e_r * e_r).sum(axis=1) < 1e-6)
            g = gid[rows]
            n_done = np.bincount(g, weights=done, minlength=len(requests))
            if any_settled:
                n_done += np.bincount(gid[settled & live], minlength=len(requests))
            stop = (n_done == size) | ((n_done > 0) & (it >= 30))
            stop &= running
            if stop.any():
                running &= ~stop
                keep = ~stop[g]
                rows, qa, p, axes, jpts = rows[keep], qa[keep], p[keep], axes[keep], jpts[keep]
                e_p, e_r, done = e_p[keep], e_r[keep], done[keep]
                if len(rows) == 0:
                    continue
            lin = _cross(axes, p[:, None, :] - jpts)
            if self._has_prismatic:
                lin = np.where(rev, lin, axes)
                ang = np.where(rev, axes, 0.0)
            else:
                ang = axes
            Jt = np.concatenate([lin, rot_weight * ang], axis=2)  # (K, n, 6): J transposed
            e = np.concatenate([e_p, rot_weight * e_r], axis=1)
            A = np.transpose(Jt, (0, 2, 1)) @ Jt + eye
            dq = (Jt @ np.linalg.solve(A, e[..., None]))[..., 0]
            step = np.abs(dq).max(axis=1, keepdims=True)
            dq *= np.minimum(1.0, 0.4 / np.maximum(step, 1e-12))
            dq[done] = 0.0
            q_new = self.clamp(qa + dq)
            q[rows] = q_new
            if done.any():
                same = np.all(q_new.view(np.int64) == qa.view(np.int64), axis=1)  # bit for bit
                now = rows[done & same]
                if len(now):
                    settled[now] = True
                    any_settled = True
        p, R, _, _ = self.fk(q)
        pos_err = np.linalg.norm(p - pt_all, axis=1)
        # every row against its own target, materialised (einsum would sum a broadcast operand
        # in another order, and a request's answer would depend on its company)
        cos = (np.einsum("kij,kij->k", R, np.swapaxes(RtT_all, -1, -2)) - 1.0) / 2.0
        rot_err = np.arccos(np.clip(cos, -1.0, 1.0))
        bounds = itertools.pairwise(np.cumsum([0, *sizes]).tolist())
        return [(q[a:b], pos_err[a:b], rot_err[a:b]) for a, b in bounds]

    def random_q(self, rng: np.random.Generator, k: int) -> _F:
        """``k`` joint vectors drawn uniformly within the limits (a source of IK seeds)."""
        return rng.uniform(self.lower, self.upper, size=(k, self.n))


def _cross(a: _F, b: _F) -> _F:
    """Cross product over the last axis (broadcast): ``np.cross`` spends most of its time on
    argument handling for the small arrays of the IK loop."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out
