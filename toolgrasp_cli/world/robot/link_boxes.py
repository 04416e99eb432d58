"""The arm's collision shapes as oriented boxes placed by the chain's forward kinematics, for many
configurations at once: which links may come within a margin of which board, and which of the
self-collision pairs may touch, without asking PyBullet (:class:`LinkBoxes`).

Why: the arm model's collision check asked PyBullet for the arm's link boxes at every check, and a
plan tree's cold reach checks some 4,000 configurations; nearly three in four of them come near no
board once each link is an oriented box rather than an axis-aligned box around it (the forearm,
turned in the cell, fills much less than its axis-aligned box). The test is conservative, so the
answers stay PyBullet's: a pair it calls far is farther than the margin plus ``SLACK`` from the
shape's box, which holds the shape PyBullet tests; every other pair is asked of PyBullet as
before.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.world.kinematics import Chain, origin_transform, subtree_frames

SLACK = 2e-3
"""How much farther (m) than the margin a pair must be, by the boxes, to be called far: room
for PyBullet's own arithmetic. (Measured on 300 random configurations of the PR2: within 5 cm
of a board PyBullet's distance was never below the boxes' bound; 13-29 cm away, up to 1 mm
below, its distance algorithm's tolerance far from contact.)"""

_F = NDArray[np.float64]
_MANY_ROWS = 32
"""From this many rows on, :meth:`LinkBoxes.place` places the shapes a chain frame at a time
(measured on the PR2: 1 row 35 against 117 microseconds, 32 rows about even, 200 rows 1.0
against 0.7 ms, a plan tree's batches 34 against 15-19 ms)."""


def _shapes(link: ET.Element) -> list[tuple[_F, _F]] | None:
    """``(4x4 frame in the link frame, half extents)`` of a link's box, cylinder and sphere
    collisions as boxes; None if it has another geometry (a mesh: no box of it is known here)."""
    out = []
    name = link.get("name", "")
    for col in link.findall("collision"):
        T = origin_transform(col, f"{name} collision")
        box, cyl = col.find("geometry/box"), col.find("geometry/cylinder")
        ball = col.find("geometry/sphere")
        if box is not None:
            half = np.array([float(v) for v in box.get("size", "0 0 0").split()]) / 2
        elif cyl is not None:  # along the shape frame's z
            r, h = float(cyl.get("radius", "0")), float(cyl.get("length", "0"))
            half = np.array([r, r, h / 2])
        elif ball is not None:
            half = np.full(3, float(ball.get("radius", "0")))
        else:
            return None
        out.append((T, half))
    return out


class LinkBoxes:
    """Every collision shape of the arm's links as a box in its link frame, each link hung on the
    chain link above it (a frame of :meth:`Chain.frames`, or the fixed base): see the module
    docstring.

    ``links`` are the link names in the order of the arm model's collision links (the rows of
    :meth:`near`'s answer, one a link); ``self_pairs`` the self-collision pairs as rows of ``links``.
    ``finger_joints`` move with the opening by ``finger_value(opening)`` each, ``locked`` joints
    stay at their value, every other joint below the chain at zero (as the loaded arm has them).
    """

    def __init__(
        self,
        root: ET.Element,
        chain: Chain,
        links: Sequence[str],
        self_pairs: Sequence[tuple[int, int]],
        finger_joints: Sequence[str],
        finger_value: Callable[[float], float],
        locked: Mapping[str, float],
    ) -> None:
        by_name = {lk.get("name", ""): lk for lk in root.findall("link")}
        parent_of: dict[str, str] = {}
        for j in root.findall("joint"):
            p, c = j.find("parent"), j.find("child")
            if p is not None and c is not None:
                parent_of[c.get("link", "")] = p.get("link", "")
        self._root, self._chain = root, chain
        self._fingers, self._finger_value = tuple(finger_joints), finger_value
        self._locked = dict(locked)
        anchors, tails, halves, rows = [], [], [], []
        for row, name in enumerate(links):
            shapes = _shapes(by_name[name])
            if not shapes:  # (a link without shapes would have no row in near's answer)
                raise ValueError(f"link {name!r} has no collision shape or one that is not a box")
            anchor = name  # the nearest link at or above it on the chain
            while chain.anchor(anchor) is None:
                anchor = parent_of[anchor]
            for T, half in shapes:
                anchors.append(anchor)
                tails.append((name, T))
                halves.append(half)
                rows.append(row)
        self._anchor_names = anchors
        self._tails = tails
        self.half = np.array(halves).reshape(-1, 3)
        """Half extents (S, 3) of every shape's box."""
        self.row = np.asarray(rows, dtype=np.intp)
        """The link (row of ``links``) of every shape, shapes grouped by link."""
        self._starts = np.flatnonzero(np.r_[True, self.row[1:] != self.row[:-1]])
        # every pair of shapes of the self pairs' links, and the pair each belongs to
        sa, sb, pid = [], [], []
        for k, (a, b) in enumerate(self_pairs):
            for shape_a in np.flatnonzero(self.row == a):
                for shape_b in np.flatnonzero(self.row == b):
                    sa.append(shape_a)
                    sb.append(shape_b)
                    pid.append(k)
        self._sa, self._sb = np.asarray(sa, dtype=np.intp), np.asarray(sb, dtype=np.intp)
        self._pid, self._n_pairs = np.asarray(pid, dtype=np.intp), len(self_pairs)
        self._pair_starts = np.flatnonzero(np.r_[True, self._pid[1:] != self._pid[:-1]])
        self._dof = np.array([chain.anchor(a)[0] for a in anchors], dtype=np.intp)  # type: ignore[index]
        self._groups = [  # (not np.unique: its first call imports numpy.ma, 16 ms)
            (d, np.flatnonzero(self._dof == d)) for d in sorted(set(self._dof.tolist())) if d >= 0
        ]
        """The moving shapes by the chain frame they hang on (:meth:`place`)."""
        self._placed: dict[float, _F] = {}

    def _tail(self, opening: float) -> _F:
        """Each shape's frame (S, 4, 4) in its anchor's chain frame, at ``opening``."""
        got = self._placed.get(opening)
        if got is None:
            values: dict[str, Any] = dict(self._locked)
            values.update({j: self._finger_value(opening) for j in self._fingers})
            frames: dict[str, dict[str, _F]] = {}
            out = []
            for anchor, (name, T) in zip(self._anchor_names, self._tails, strict=True):
                if anchor not in frames:
                    frames[anchor] = subtree_frames(self._root, anchor, values)
                _, C = self._chain.anchor(anchor)  # type: ignore[misc]
                out.append(C @ frames[anchor][name] @ T)
            got = np.stack(out)
            if len(self._placed) > 16:
                self._placed.clear()
            self._placed[opening] = got
        return got

    def place(self, q: _F, opening: float) -> tuple[_F, _F, _F]:
        """Centres (K, S, 3), rotations (K, S, 3, 3) and world-axis half extents (K, S, 3) of every
        shape's box at the joint rows ``q`` (K, n) and ``opening``.

        From ``_MANY_ROWS`` rows on, the shapes that hang on one chain frame are placed by one
        2-D product for all rows, ``(K * 3, 4) @ (4, 4 * shapes)``: a stacked product of 4 x 4
        matrices costs numpy about 100 ns a row and shape (a plan tree places some 80,000),
        but below that the stacked product's fewer calls cost less (docs/benchmarks.md). The
        two may round differently in the last bit, far inside ``SLACK``."""
        T = self._chain.frames(q)  # (K, n, 4, 4)
        tail = self._tail(opening)  # (S, 4, 4)
        fixed = self._dof < 0
        K = len(q)
        if K < _MANY_ROWS:
            W = np.empty((K, len(self._dof), 4, 4))
            if fixed.any():
                W[:, fixed] = self._chain.base @ tail[fixed]
            moving = ~fixed
            W[:, moving] = T[:, self._dof[moving]] @ tail[moving]
            R = W[:, :, :3, :3]
            return W[:, :, :3, 3], R, (np.abs(R) @ self.half[:, :, None])[..., 0]
        c = np.empty((K, len(tail), 3))
        R = np.empty((K, len(tail), 3, 3))
        if fixed.any():  # (the base's shapes do not move)
            W0 = self._chain.base @ tail[fixed]
            c[:, fixed] = W0[:, :3, 3]
            R[:, fixed] = W0[:, :3, :3]
        for d, idx in self._groups:
            # M[k, 4 s + j] = tail[s][k, j]: the frame's top three rows times every shape's
            M = tail[idx].transpose(1, 0, 2).reshape(4, 4 * len(idx))
            W = (T[:, d, :3, :].reshape(K * 3, 4) @ M).reshape(K, 3, len(idx), 4)
            R[:, idx] = W[..., :3].transpose(0, 2, 1, 3)
            c[:, idx] = W[..., 3].transpose(0, 2, 1)
        A, h = np.abs(R), self.half[:, None, :]  # ext = |R| @ half, a shape each, summed
        ext = A[..., 0] * h[..., 0] + A[..., 1] * h[..., 1] + A[..., 2] * h[..., 2]  # as numpy does
        return c, R, ext

    def near(
        self, q: _F, opening: float, lo: _F, hi: _F, margin: float
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """For every row of ``q`` (K, n): which links may come within ``margin`` of which box
        (K, L, O) among the axis-aligned boxes ``lo``/``hi`` (O, 3), and which self pairs may
        touch (K, P). False only where the shapes' boxes prove it (by ``SLACK`` to spare)."""
        c, R, ext = self.place(np.atleast_2d(q), opening)
        m = margin + SLACK
        # apart along a world axis: the shape's box ends before the board's, either way; axis
        # by axis on (K, S, O), where one array over the three axes cost twice as much
        lo_s, hi_s = c - ext - m, c + ext + m  # (K, S, 3)
        near = np.less_equal.outer(lo_s[..., 0], hi[:, 0])
        near &= np.greater_equal.outer(hi_s[..., 0], lo[:, 0])
        for j in (1, 2):
            near &= np.less_equal.outer(lo_s[..., j], hi[:, j])
            near &= np.greater_equal.outer(hi_s[..., j], lo[:, j])
        # where the world's axes do not part them, the shape's own: along each, the board's
        # extent against the shape's half size
        k, sh, o = np.nonzero(near)
        if len(k):
            bc, bh = (lo + hi) / 2, (hi - lo) / 2
            Rt = np.swapaxes(R[k, sh], 1, 2)  # (N, 3, 3): the shape's axes as rows
            local = np.abs(Rt @ (bc[o] - c[k, sh])[:, :, None])[:, :, 0]
            reach = (np.abs(Rt) @ bh[o][:, :, None])[:, :, 0] + self.half[sh] + m
            near[k, sh, o] = np.all(local <= reach, axis=1)
        links = np.logical_or.reduceat(near, self._starts, axis=1)  # (K, L, O)
        if len(self._pid) == 0:
            return links, np.zeros((len(c), self._n_pairs), dtype=bool)
        # (np.take and one axis at a time: half the time of indexing and a reduction over 3)
        gap = np.abs(np.take(c, self._sa, axis=1) - np.take(c, self._sb, axis=1))
        gap -= np.take(ext, self._sa, axis=1)
        gap -= np.take(ext, self._sb, axis=1)
        touch = gap[..., 0] <= SLACK  # (K, shape pairs)
        touch &= gap[..., 1] <= SLACK
        touch &= gap[..., 2] <= SLACK
        pairs = np.zeros((len(c), self._n_pairs), dtype=bool)
        pairs[:, self._pid[self._pair_starts]] = np.logical_or.reduceat(
            touch, self._pair_starts, axis=1
        )
        return links, pairs
