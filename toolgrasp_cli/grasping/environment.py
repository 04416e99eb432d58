"""The environment stage: the hand's way in to each cloud-valid candidate, against the shelf boards
and the other objects (:class:`Environment`).

The hand boxes (:class:`~toolgrasp_cli.grasping.hand.HandModel`, inflated by ``shelf_clearance``)
come from outside the cell (``x < exit_x``): along the approach for front and edge grasps (exact
first time of impact per ray), along ``-x`` to the pre-grasp and then along the approach for side
and overhead grasps (exact swept-box tests). Every shape is a vertical prism, so the tests are
separating-axis tests on horizontal sections plus height ranges
(:mod:`~toolgrasp_cli.grasping.swept`). The space between the fingers must not hold a board. Per
ray the ``keep_depths`` deepest collision-free depths are kept (the cluster planner's back-off
grasps).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.config import ShelfConfig
from toolgrasp_cli.grasping.candidates import Candidates, Orientation
from toolgrasp_cli.grasping.hand import HandModel
from toolgrasp_cli.grasping.params import GraspParams
from toolgrasp_cli.grasping.swept import prism_hits, time_of_impact
from toolgrasp_cli.world.robot import ObjectBox
from toolgrasp_cli.world.shelf import shelf_boxes

Hits = tuple[NDArray[np.intp], NDArray[np.intp]]
"""What a test found: the candidates that collide, and for each the box it meets."""


@dataclass(frozen=True, eq=False)
class _HandPrisms:
    """Every candidate's hand as vertical prisms in the shelf frame (C candidates, B boxes)."""

    off: NDArray[np.float64]
    """Box centres relative to the TCP (C, B, 3)."""
    e1: NDArray[np.float64]
    """First horizontal axis of the boxes (C, 2)."""
    e2: NDArray[np.float64]
    """Second horizontal axis (C, 2)."""
    h1: NDArray[np.float64]
    """Half extents along ``e1`` (C, B), inflated by the clearance; ``h2``, ``hz`` likewise."""
    h2: NDArray[np.float64]
    hz: NDArray[np.float64]
    ext: NDArray[np.float64]
    """Half extents along the shelf axes (C, B, 3)."""
    a: NDArray[np.float64]
    """Approach direction (C, 3)."""
    gap_off: NDArray[np.float64]
    """Centre of the space between the fingers relative to the TCP (C, 3)."""
    gap_half: NDArray[np.float64]
    """Its half extents along ``e1``, ``e2`` and the vertical (C, 3)."""

    @classmethod
    def of(
        cls,
        hand: HandModel,
        orients: list[Orientation],
        oi: NDArray[np.int64],
        clearance: float,
    ) -> _HandPrisms:
        """Per orientation: box offsets, horizontal axes and half extents (the hand is a prism
        for every family); then per candidate, by its orientation ``oi``."""
        ph = hand.halves + clearance
        offs, e1s, e2s, h1s, h2s, hzs, gcs, ghs, axs = [], [], [], [], [], [], [], [], []
        for o in orients:
            i1, i2 = (i for i in range(3) if i != o.vert)
            offs.append(hand.centres @ o.R.T)
            e1s.append(o.R[:2, i1])
            e2s.append(o.R[:2, i2])
            h1s.append(ph[:, i1])
            h2s.append(ph[:, i2])
            hzs.append(ph[:, o.vert])
            gcs.append(o.R @ hand.gap_centre)
            ghs.append([hand.gap_half[i1], hand.gap_half[i2], hand.gap_half[o.vert]])
            axs.append(o.R[:, 2])
        e1, e2 = np.array(e1s), np.array(e2s)
        h1, h2, hz = np.array(h1s), np.array(h2s), np.array(hzs)
        ext = np.empty((*h1.shape, 3))  # per orientation (O, B, 3), then per candidate
        ext[..., :2] = (
            np.abs(e1[:, None, :]) * h1[..., None] + np.abs(e2[:, None, :]) * h2[..., None]
        )
        ext[..., 2] = hz
        return cls(
            off=np.array(offs)[oi],
            e1=e1[oi],
            e2=e2[oi],
            h1=h1[oi],
            h2=h2[oi],
            hz=hz[oi],
            ext=ext[oi],
            a=np.array(axs)[oi],
            gap_off=np.array(gcs)[oi],
            gap_half=np.array(ghs)[oi],
        )


@dataclass(frozen=True, eq=False)
class _Boxes:
    """The static boxes: shelf boards, then obstacles, then the targets' own boxes (one a
    state checked, last)."""

    centre: NDArray[np.float64]
    half: NDArray[np.float64]
    f1: NDArray[np.float64]
    """First horizontal axis of each box (K, 2); ``f2`` the second."""
    f2: NDArray[np.float64]
    lo: NDArray[np.float64]
    """Lower corner of each box's axis-aligned bounds (K, 3); ``hi`` the upper."""
    hi: NDArray[np.float64]
    names: list[str]
    n_env: int
    """The first ``n_env`` boxes are the shelf and the obstacles; then one target box a state."""


class Environment:
    """The shelf boards near the cell, and which candidates the hand reaches past them and the
    other objects (:meth:`check_many`)."""

    def __init__(self, shelf: ShelfConfig, hand: HandModel, params: GraspParams) -> None:
        self.hand = hand
        self.params = params
        p = params
        W, H, D = shelf.cell_width, shelf.cell_height, shelf.cell_depth
        # Shelf boards near the cell, as oriented boxes (identity rotation).
        # (the hand reaches at most ~0.35 m beyond the cell: TCP to forearm end plus the palm)
        lo_r = np.array([p.exit_x - 0.45, -W / 2 - 0.35, -0.35])
        hi_r = np.array([D + 0.05, W / 2 + 0.35, H + 0.35])
        boards = [b for b in shelf_boxes(shelf) if np.all(b.lo <= hi_r) and np.all(b.hi >= lo_r)]
        self.names = tuple(b.name for b in boards)
        """Names of the boards tested."""
        self._centres = np.array([b.center for b in boards], dtype=float).reshape(-1, 3)
        self._halves = np.array([b.half for b in boards], dtype=float).reshape(-1, 3)

    def check_many(
        self,
        staged: Sequence[tuple[Candidates, list[Orientation], ObjectBox]],
        obstacles: tuple[ObjectBox, ...],
    ) -> list[tuple[NDArray[np.bool_], dict[str, int]]]:
        """Which cloud-valid candidates of each state survive the shelf/obstacle check and the
        depth selection, and how many candidates each box blocked (by name), per state.

        When the approach points into the shelf (``a_x >= 0.5``: front and edge grasps) the hand
        comes straight along the approach; otherwise (side, overhead) along ``-x`` to the
        pre-grasp and then along the approach. The space between the fingers at the grasp must
        be free of shelf boards and obstacles (else the fingers would close on them).

        The states share ``obstacles`` and are checked as one batch with the answers each gets
        alone: every test is per candidate (or per ray), so the states' candidates are joined
        (rays and orientations renumbered apart) and each state's own box is tested only
        against its own candidates.

        Why: a state has some two hundred candidates, and the tests' numpy calls cost more than
        their arithmetic; a plan tree's states, or ``p_grasp``'s sampled ones, share them."""
        if not staged:
            return []
        p = self.params
        n = len(staged)
        sizes = np.array([len(c) for c, _, _ in staged])
        if n == 1:  # (one state: its candidates as they are)
            cand = staged[0][0]
        else:
            cand = Candidates.join(
                [
                    _renumbered(c, o_off, r_off)
                    for (c, _, _), o_off, r_off in zip(staged, *_offsets(staged), strict=True)
                ]
            )
        orients = [o for _, os, _ in staged for o in os]
        owner = np.repeat(np.arange(n), sizes)
        hp = _HandPrisms.of(self.hand, orients, cand.orient, p.shelf_clearance)
        boxes = self._boxes([b for _, _, b in staged], obstacles)
        bad = np.zeros(len(cand), dtype=bool)
        hits: list[dict[str, int]] = [{} for _ in range(n)]
        n_names = len(boxes.names)

        def count(found: Hits, suffix: str = "") -> None:
            cs, ks = found
            bad[cs] = True
            # (ks % len: a box index of -1 names the last box, as Python's indexing does)
            flat = owner[cs] * n_names + ks % n_names
            per_box = np.bincount(flat, minlength=n * n_names).reshape(n, n_names)
            for i, k_i in zip(*np.nonzero(per_box), strict=True):
                key = boxes.names[k_i] + suffix
                hits[i][key] = hits[i].get(key, 0) + int(per_box[i, k_i])

        straight = hp.a[:, 0] >= 0.5
        if straight.any():
            count(_straight_hits(np.flatnonzero(straight), cand, hp, boxes, p.exit_x))
        two = np.flatnonzero(~straight)
        if len(two):
            count(_two_sweep_hits(two, cand, hp, boxes, p.exit_x, owner))
        count(_between_fingers(cand, hp, boxes), " between the fingers")
        keep = _deepest_per_ray(cand, ~bad, p.keep_depths)
        ends = np.cumsum(sizes)
        return [
            (keep[e - k : e], h)
            for e, k, h in zip(ends.tolist(), sizes.tolist(), hits, strict=True)
        ]

    def _boxes(self, targets: list[ObjectBox], obstacles: tuple[ObjectBox, ...]) -> _Boxes:
        """Shelf boards, obstacles, and the targets' own boxes, one a state (each tested on its
        own state's side/overhead exits only)."""
        ob = [*obstacles, *targets]
        nsh = len(self._centres)
        oc = np.concatenate([self._centres, np.array([b.center for b in ob], float)])
        oh = np.concatenate([self._halves, np.array([b.half for b in ob], float)])
        yaws = np.array([0.0] * nsh + [b.yaw for b in ob])
        f1 = np.stack([np.cos(yaws), np.sin(yaws)], axis=1)
        f2 = np.stack([-np.sin(yaws), np.cos(yaws)], axis=1)
        oex = np.abs(f1) * oh[:, :1] + np.abs(f2) * oh[:, 1:2]
        return _Boxes(
            centre=oc,
            half=oh,
            f1=f1,
            f2=f2,
            lo=np.concatenate([oc[:, :2] - oex, oc[:, 2:] - oh[:, 2:]], axis=1),
            hi=np.concatenate([oc[:, :2] + oex, oc[:, 2:] + oh[:, 2:]], axis=1),
            names=[*self.names, *(["obstacle"] * len(obstacles)), *(["object"] * len(targets))],
            n_env=nsh + len(obstacles),
        )

    @staticmethod
    def reason(n: int, hits: dict[str, int], n_obstacles: int) -> str:
        """E.g. "all 37 candidates collide with the shelf (most: wall_left, floor)"."""
        kinds = {"obstacle" if k.startswith("obstacle") else k.split()[0] for k in hits}
        parts = []
        if kinds - {"obstacle", "object"}:
            parts.append("the shelf")
        if "obstacle" in kinds and n_obstacles:
            parts.append("other objects")
        if "object" in kinds:
            parts.append("the object itself on the way out")
        what = " or ".join(parts) or "the shelf"
        top = sorted(hits.items(), key=lambda kv: (-kv[1], kv[0]))[:2]
        detail = f" (most: {', '.join(k for k, _ in top)})" if top else ""
        return f"all {n} candidates collide with {what}{detail}"


def _overlap(
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    box_lo: NDArray[np.float64],
    box_hi: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """Whether the axis-aligned bounds ``[lo, hi]`` and ``[box_lo, box_hi]`` (..., 3, broadcast)
    overlap, coordinate by coordinate (faster than ``np.all`` over an axis of three)."""
    out = (lo[..., 0] <= box_hi[..., 0]) & (hi[..., 0] >= box_lo[..., 0])
    for i in (1, 2):
        out &= (lo[..., i] <= box_hi[..., i]) & (hi[..., i] >= box_lo[..., i])
    return out


def _straight_hits(
    ci: NDArray[np.intp], cand: Candidates, hp: _HandPrisms, bx: _Boxes, exit_x: float
) -> Hits:
    """Straight approaches ``ci``: every depth of a ray lies on one line, so the deepest
    collision-free depth is the first time of impact of the moving hand with any box (the target
    excluded), found exactly per ray; a blocked candidate is named by the box met first."""
    nk = bx.n_env
    ray, depth = cand.ray, cand.depth
    rays, first = np.unique(ray[ci], return_index=True)
    rc = ci[first]  # one representative candidate per ray
    r_of = np.searchsorted(rays, ray[ci])
    t_max = np.full(len(rays), -np.inf)
    np.maximum.at(t_max, r_of, depth[ci])
    ar = hp.a[rc]
    c0 = (cand.pos[rc] - depth[rc][:, None] * ar)[:, None, :] + hp.off[rc]  # (Rn, B, 3) at t = 0
    ex_r = hp.ext[rc]
    # the exit: the whole hand at x < exit_x
    t_exit = ((exit_x - c0[:, :, 0] - ex_r[:, :, 0]) / ar[:, None, 0]).min(axis=1)
    lo = (
        np.minimum(
            c0 + t_exit[:, None, None] * ar[:, None],
            c0 + t_max[:, None, None] * ar[:, None],
        )
        - ex_r
    )
    hi = (
        np.maximum(
            c0 + t_exit[:, None, None] * ar[:, None],
            c0 + t_max[:, None, None] * ar[:, None],
        )
        + ex_r
    )
    near = _overlap(lo[:, :, None], hi[:, :, None], bx.lo[:nk], bx.hi[:nk])
    ri, bi, ki = np.nonzero(near)
    t_in = time_of_impact(
        c0[ri, bi],
        ar[ri],
        hp.e1[rc[ri]],
        hp.e2[rc[ri]],
        hp.h1[rc[ri], bi],
        hp.h2[rc[ri], bi],
        hp.hz[rc[ri], bi],
        bx.centre[ki],
        bx.f1[ki],
        bx.f2[ki],
        bx.half[ki],
        t_exit[ri],
    )
    free_to = np.full(len(rays), np.inf)
    np.minimum.at(free_to, ri, t_in)
    blocked = depth[ci] >= free_to[r_of] - 1e-9
    # name, per blocked candidate, the box met first on its ray
    limit = np.isclose(t_in, free_to[ri])
    first_box = np.full(len(rays), -1)
    first_box[ri[limit]] = ki[limit]
    return ci[blocked], first_box[r_of[blocked]]


def _two_sweep_hits(
    two: NDArray[np.intp],
    cand: Candidates,
    hp: _HandPrisms,
    bx: _Boxes,
    exit_x: float,
    owner: NDArray[np.intp],
) -> Hits:
    """Side and overhead approaches ``two``: the sweep along ``-x`` from outside the cell to the
    pre-grasp (also against the target's own box: the ``owner[c]``-th after the others) and the
    sweep along the approach to the grasp, each tested exactly per candidate."""
    nk = bx.n_env
    pos, back, a, off, ext = cand.pos, cand.backoff, hp.a, hp.off, hp.ext
    pre = pos[two] - back[two][:, None] * a[two]
    xmax = (pre[:, None, 0] + off[two][:, :, 0] + ext[two][:, :, 0]).max(axis=1)
    L = np.maximum(0.0, xmax - exit_x)
    s_c = np.concatenate([two, two])
    s_start = np.concatenate([pos[two], pre])
    s_vec = np.concatenate([-back[two][:, None] * a[two], np.outer(L, [-1.0, 0.0, 0.0])])
    s_target = np.concatenate([np.zeros(len(two), bool), np.ones(len(two), bool)])
    c0 = s_start[:, None, :] + off[s_c]
    end = c0 + s_vec[:, None, :]
    lo = np.minimum(c0, end) - ext[s_c]
    hi = np.maximum(c0, end) + ext[s_c]
    # whole hand per sweep first, then the parts of the sweeps near a box
    # (the parts' bounds reduce faster from part-major copies)
    lo_all = np.ascontiguousarray(lo.transpose(1, 0, 2)).min(axis=0)
    hi_all = np.ascontiguousarray(hi.transpose(1, 0, 2)).max(axis=0)
    near = _overlap(lo_all[:, None], hi_all[:, None], bx.lo, bx.hi)
    own = np.zeros((len(s_c), len(bx.names) - nk), dtype=bool)
    own[np.arange(len(s_c)), owner[s_c]] = s_target
    near[:, nk:] &= own
    ps, pk = np.nonzero(near)
    part_near = _overlap(lo[ps], hi[ps], bx.lo[pk][:, None], bx.hi[pk][:, None])
    pi, bi = np.nonzero(part_near)
    si, ki = ps[pi], pk[pi]
    cs = s_c[si]
    hit = prism_hits(
        c0[si, bi],
        hp.e1[cs],
        hp.e2[cs],
        hp.h1[cs, bi],
        hp.h2[cs, bi],
        hp.hz[cs, bi],
        s_vec[si],
        bx.centre[ki],
        bx.f1[ki],
        bx.f2[ki],
        bx.half[ki],
    )
    return cs[hit], ki[hit]


def _between_fingers(cand: Candidates, hp: _HandPrisms, bx: _Boxes) -> Hits:
    """Candidates whose fingers would close on a board or another object."""
    nk = bx.n_env
    e1, e2 = hp.e1, hp.e2
    gc = cand.pos + hp.gap_off
    gh = hp.gap_half  # (C, 3): h1, h2, hz
    gex = np.abs(e1) * gh[:, :1] + np.abs(e2) * gh[:, 1:2]
    glo = np.concatenate([gc[:, :2] - gex, gc[:, 2:] - gh[:, 2:]], axis=1)
    ghi = np.concatenate([gc[:, :2] + gex, gc[:, 2:] + gh[:, 2:]], axis=1)
    gnear = _overlap(glo[:, None], ghi[:, None], bx.lo[:nk], bx.hi[:nk])
    gi, gk = np.nonzero(gnear)
    ghit = prism_hits(
        gc[gi],
        e1[gi],
        e2[gi],
        gh[gi, 0],
        gh[gi, 1],
        gh[gi, 2],
        np.zeros((len(gi), 3)),
        bx.centre[gk],
        bx.f1[gk],
        bx.f2[gk],
        bx.half[gk],
    )
    return gi[ghit], gk[ghit]


def _offsets(
    staged: Sequence[tuple[Candidates, list[Orientation], ObjectBox]],
) -> tuple[list[int], list[int]]:
    """Where each state's orientations and rays start once joined: rays are numbered apart
    (past each state's highest), so that no two states share one."""
    o_off, r_off, o, r = [], [], 0, 0
    for c, os, _ in staged:
        o_off.append(o)
        r_off.append(r)
        o += len(os)
        r += int(c.ray.max()) + 1 if len(c) else 0
    return o_off, r_off


def _renumbered(c: Candidates, o_off: int, r_off: int) -> Candidates:
    """``c`` with its orientation and ray indices shifted by the offsets."""
    return dataclasses.replace(c, orient=c.orient + o_off, ray=c.ray + r_off)


def _deepest_per_ray(cand: Candidates, free: NDArray[np.bool_], n: int) -> NDArray[np.bool_]:
    """The ``n`` deepest of the ``free`` candidates on each ray."""
    k, ray = cand.depth_k, cand.ray
    idx = np.flatnonzero(free)
    order = idx[np.lexsort((-k[idx], ray[idx]))]
    keep = np.zeros(len(cand), dtype=bool)
    if len(order):
        r_sorted = ray[order]
        first_of = np.concatenate([[True], r_sorted[1:] != r_sorted[:-1]])
        start = np.maximum.accumulate(np.where(first_of, np.arange(len(order)), 0))
        rank = np.arange(len(order)) - start
        keep[order[rank < n]] = True
    return keep
