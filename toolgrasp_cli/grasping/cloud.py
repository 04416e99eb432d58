"""The cloud stage: the usable points of a cloud (:func:`clean_cloud`), and the (ray, depth) poses
of the candidate rays that the cloud admits (:func:`cloud_check`), vectorised over all rays and
depths.

A hand part collides with the cloud when a point lies in its footprint (across the approach) at
or behind its front face, since the hand came along the approach and swept those points; so the
first cloud collision of a ray is one window reduction per part
(:mod:`~toolgrasp_cli.grasping.swept`). The unseen part of the object is the column under each
visible point (a height field), so fingers never slip behind a visible face. A depth is kept when
no part collides and at least ``min_points`` points lie between the fingertip pads; the fingers of
a ray are centred on the slice they close on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolgrasp_cli.config import ShelfConfig
from toolgrasp_cli.grasping.candidates import Candidates, Orientation
from toolgrasp_cli.grasping.hand import HandModel
from toolgrasp_cli.grasping.params import GraspParams
from toolgrasp_cli.grasping.swept import rows_min
from toolgrasp_cli.perception import voxel_downsample


def clean_cloud(
    cloud: ArrayLike, shelf: ShelfConfig, *, min_points: int, max_points: int, voxel: float
) -> tuple[NDArray[np.float64], str]:
    """Finite points inside the cell region (overhang allowed), or a reason why not usable.

    A cloud of more than ``max_points`` is voxel-downsampled at ``voxel``."""
    try:
        a = np.asarray(cloud, dtype=float)
    except (TypeError, ValueError):
        return np.zeros((0, 3)), "cloud is not numeric"
    if a.size == 0:
        return np.zeros((0, 3)), "empty cloud"
    if a.ndim != 2 or a.shape[1] != 3:
        return np.zeros((0, 3)), f"cloud must be (N, 3), got shape {a.shape}"
    finite = finite_rows(a)
    n_bad = int((~finite).sum())
    if n_bad:
        a = a[finite]
    x, y, z = a[:, 0], a[:, 1], a[:, 2]
    inside = (
        (x > -0.15) & (x < shelf.cell_depth) & (np.abs(y) < shelf.cell_width / 2) & (z > -0.005)
    )
    inside &= z < shelf.cell_height
    n_out = int((~inside).sum())
    a = a[inside]
    notes = []
    if n_bad:
        notes.append(f"{n_bad} non-finite dropped")
    if n_out:
        notes.append(f"{n_out} outside the cell dropped")
    tail = f" ({', '.join(notes)})" if notes else ""
    if len(a) == 0:
        return a, ("no points inside the cell" if n_out else "empty cloud") + tail
    if len(a) < min_points:
        return a, f"only {len(a)} points{tail}"
    if len(a) > max_points:
        a = voxel_downsample(a, voxel).astype(float)
    return a, ""


def finite_rows(a: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which rows of ``a`` (N, 3) are finite: ``np.all(np.isfinite(a), axis=1)``, column by
    column (numpy reduces an axis of three slowly)."""
    return np.isfinite(a[:, 0]) & np.isfinite(a[:, 1]) & np.isfinite(a[:, 2])


@dataclass(frozen=True)
class CloudFrame:
    """Where a cloud lies as a rigid planar copy of a cloud of its own (a moved cloud,
    :func:`~toolgrasp_cli.grasping.predicted.move_cloud`): its points are ``L`` (the same for
    every cloud of the same ``root`` and ``shape``) turned by ``yaw`` about the vertical and
    carried to the centre of the box they are evaluated in.

    Why: a plan tree's nodes and ``p_grasp``'s sampled states are such copies of one perceived
    cloud, and the cloud stage of an orientation fixed to the box (its yaw a quarter turn
    from the copy's) sees the same points in its frame each time
    (:func:`cloud_check`'s ``memo``)."""

    root: object
    """The perceived cloud the copies are made of (its identity keys the memo, so a cloud
    must not be changed in place once evaluated: no code of the package does)."""
    shape: tuple[object, ...]
    """What else makes ``L``: the perceived box and, when the move re-shapes it, the new one."""
    yaw: float
    """The turn of ``L`` about the vertical (rad)."""


RayMemo = dict[tuple[object, ...], tuple[object, "_Rays"]]
"""The cloud stage of each orientation of a frame (:func:`cloud_check`), by its key."""


@dataclass(frozen=True, eq=False)
class _Rays:
    """The cloud stage of one orientation in its own frame (no world position in it)."""

    jj: NDArray[np.int64]
    kk: NDArray[np.int64]
    local: NDArray[np.float64]
    depth: NDArray[np.float64]
    count: NDArray[np.int64]
    width: NDArray[np.float64]
    backoff: NDArray[np.float64]
    centring: NDArray[np.float64]
    n_rays: int
    n_poses: int


_MEMO_SIZE = 1024
"""Orientations a :data:`RayMemo` holds before it starts afresh (bounded memory: each entry
keeps its perceived cloud alive)."""


def cloud_check(
    pts: NDArray[np.float64],
    orients: list[Orientation],
    hand: HandModel,
    params: GraspParams,
    min_points: int,
    *,
    frame: CloudFrame | None = None,
    memo: RayMemo | None = None,
) -> tuple[Candidates, int]:
    """Cloud-valid (ray, depth) poses of every orientation, and how many poses were examined.

    Per orientation the points are expressed in the TCP frame of the ray family and sorted
    along the slide axis; every slide (ray) is then a window of that order. The fingers of a
    ray are centred on the slice they close on (shift quantised to ``lateral_step``).

    The cloud shows only the surfaces seen from the front and above, so the object is taken to
    fill the column under every point down to the floor (a height field): a finger never passes
    behind a visible face into the unseen part of a box. For the slides of horizontal grasps
    (TCP ``x`` pointing down) a column meets a part's window iff the point is above the window's
    bottom, a prefix query; for edge grasps (``y`` up) it widens the height test; for overhead
    grasps (approach down) it changes nothing. Pad counts use the real points only.

    With a ``frame`` (``pts`` all of the copy, uncropped) and a ``memo``, an orientation a
    quarter turn from the copy's yaw (a box axis) takes its rays from the memo where a copy of
    the same cloud has had them: the points in its frame are the same, to rounding (the
    grasps agree within 1e-12 m, ``tests/test_grasping.py``).
    """
    parts: list[Candidates] = []
    n_poses = 0
    ray_base = 0
    for oi, o in enumerate(orients):
        key = _frame_key(frame, o) if memo is not None else None
        hit = memo.get(key) if memo is not None and key is not None else None
        if hit is not None and frame is not None and hit[0] is frame.root:
            rays = hit[1]
        else:
            rays = _orientation_rays(pts, o, hand, params, min_points)
            if memo is not None and key is not None and frame is not None:
                if len(memo) >= _MEMO_SIZE:
                    memo.clear()
                memo[key] = (frame.root, rays)
        n_poses += rays.n_poses
        if len(rays.jj):
            parts.append(
                Candidates(
                    orient=np.full(len(rays.jj), oi),
                    ray=ray_base + rays.jj,
                    pos=o.base + rays.local @ o.R.T,
                    depth_k=rays.kk,
                    depth=rays.depth,
                    count=rays.count,
                    width=rays.width,
                    backoff=rays.backoff,
                    centring=rays.centring,
                )
            )
        ray_base += rays.n_rays
    return Candidates.join(parts), n_poses


def _frame_key(frame: CloudFrame | None, o: Orientation) -> tuple[object, ...] | None:
    """The memo key of orientation ``o`` on a copy in ``frame``: None unless ``o`` is turned a
    whole number of quarter turns from the copy (then the points in its frame are the same on
    every copy); the orientation's slides and lateral range are part of the key."""
    if frame is None:
        return None
    q = (o.yaw - frame.yaw) / (math.pi / 2)
    k = round(q)
    if abs(q - k) > 1e-9:
        return None
    return (
        id(frame.root),
        frame.shape,
        o.family,
        k % 4,
        np.round(o.slides, 9).tobytes(),
        round(o.slide_centre, 9),
        round(o.slide_half, 9),
        round(o.lateral_lo, 9),
        round(o.lateral_hi, 9),
    )


def _orientation_rays(
    pts: NDArray[np.float64],
    o: Orientation,
    hand: HandModel,
    params: GraspParams,
    min_points: int,
) -> _Rays:
    """The cloud stage of one orientation (:func:`cloud_check`), in the orientation's frame."""
    p = params
    cc = p.cloud_clearance
    step = p.deepen_step
    tip, pad = hand.tip, hand.pad_length
    lo3, hi3 = hand.cloud_lo - cc, hand.cloud_hi + cc
    gap = hand.gap - cc
    pw = hand.pad_half_width
    band = hand.finger_hx + cc
    ql = p.lateral_step
    nb = p.neighbour_shift
    P = (pts - o.base) @ o.R
    order = np.argsort(P[:, 0], kind="stable")
    xs, ys, zs = P[order, 0], P[order, 1], P[order, 2]
    N = len(xs)
    d0 = float(zs.min()) - tip - cc - 1e-6
    K = int((float(zs.max()) - tip + pad - d0) / step) + 1
    deltas = d0 + step * np.arange(K)
    s = o.slides
    J = len(s)
    col = o.vert == 0
    # Centre the fingers on the slice they close on.
    ymin, ymax = _lateral_range(xs, ys, s - band, s + band, col)
    mid = np.zeros_like(ymin)  # rays with no point in the band (+-inf) stay centred
    seen = np.isfinite(ymin) & np.isfinite(ymax)
    mid[seen] = 0.5 * (ymin[seen] + ymax[seen])
    shift = np.clip(np.round(mid / ql) * ql, o.lateral_lo, o.lateral_hi)
    U, grp = np.unique(shift, return_inverse=True)
    # Rays (with the neighbour rays of the optional neighbour test).
    sx = np.concatenate([s, s - nb, s + nb]) if nb > 0 else s
    gx = np.concatenate([grp, grp, grp]) if nb > 0 else grp
    YU = ys[None, :] - U[:, None]  # (G, N): lateral coordinate of each point per shift
    YB = -U[:, None] * np.ones((1, N)) if o.vert == 1 else YU  # column bottom (edge)
    # the first collision of every part (B of them) at once: rows (B, G) of windows (B, J)
    nbox = len(lo3)
    m = (YU >= lo3[:, 1, None, None]) & (YB <= hi3[:, 1, None, None])
    vals = np.where(m, zs - hi3[:, 2, None, None], np.inf).reshape(nbox * len(U), N)
    rows = (len(U) * np.arange(nbox)[:, None] + gx).reshape(-1)
    wlo, whi = sx + lo3[:, :1], sx + hi3[:, :1]
    coll = rows_min(xs, vals, rows, wlo.reshape(-1), whi.reshape(-1), col)
    coll = coll.reshape(nbox, len(sx)).min(axis=0)
    um = (YU >= -hand.ymax - cc) & (YB <= hand.ymax + cc)
    zfoot = rows_min(
        xs,
        np.where(um, zs[None, :], np.inf),
        grp,
        s - hand.xmax - cc,
        s + hand.xmax + cc,
        col,
    )
    counts, width = _pad_counts(xs, ys, zs, sx, U[gx], gap, pw, tip, pad, step, d0, K)
    ok = (deltas[None, :] < coll[:, None]) & (counts >= min_points)
    if nb > 0:
        ok = ok[:J] & ok[J : 2 * J] & ok[2 * J :]
        counts, width = counts[:J], width[:J]
    jj, kk = np.nonzero(ok)
    # Pre-grasp back-off: fingertips approach_clearance before the cloud in the hand's
    # footprint.
    d = deltas[kk].astype(np.float64)
    zf = zfoot[jj]
    clear = np.where(np.isfinite(zf), zf - tip - p.approach_clearance, d)
    sl = s[jj]
    return _Rays(
        jj=jj,
        kk=kk,
        local=np.stack([sl, shift[jj], d], axis=1),
        depth=d,
        count=counts[jj, kk],
        width=width[jj],
        backoff=np.maximum(d - clear, p.min_backoff),
        centring=1.0 - np.minimum(1.0, np.abs(sl - o.slide_centre) / o.slide_half),
        n_rays=J,
        n_poses=J * K,
    )


def _lateral_range(
    xs: NDArray[np.float64],
    ys: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    columns: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The least and the greatest ``ys`` of the points in each window ``[lo_j, hi_j]`` of the
    sorted ``xs`` (``+inf``, ``-inf`` if none): the least of ``ys`` and of ``-ys`` as one
    :func:`rows_min`."""
    J = len(lo)
    rows = np.repeat(np.arange(2), J)
    lo2, hi2 = np.concatenate([lo, lo]), np.concatenate([hi, hi])
    both = rows_min(xs, np.stack([ys, -ys]), rows, lo2, hi2, columns)
    return both[:J], -both[J:]


def _pad_counts(
    xs: NDArray[np.float64],
    ys: NDArray[np.float64],
    zs: NDArray[np.float64],
    slides: NDArray[np.float64],
    shifts: NDArray[np.float64],
    gap: float,
    pw: float,
    tip: float,
    pad: float,
    step: float,
    d0: float,
    K: int,
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Points between the pads for every (slide, depth), (J, K), via difference arrays; and
    the width (lateral extent) of the slice between the pads per slide, (J,)."""
    J = len(slides)
    counts = np.zeros((J, K), dtype=np.int64)
    width = np.zeros(J)
    i0 = np.searchsorted(xs, slides - pw, side="left")
    i1 = np.searchsorted(xs, slides + pw, side="right")
    lens = np.maximum(i1 - i0, 0)
    total = int(lens.sum())
    if total == 0:
        return counts, width
    ray = np.repeat(np.arange(J), lens)
    idx = np.repeat(i0 - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens) + np.arange(total)
    y = ys[idx]
    inside = np.abs(y - shifts[ray]) <= gap
    ray, y, z = ray[inside], y[inside], zs[idx[inside]]
    if len(ray) == 0:
        return counts, width
    # width of the slice: pairs are in ray order, reduce per ray
    starts = np.flatnonzero(np.concatenate([[True], ray[1:] != ray[:-1]]))
    width[ray[starts]] = np.maximum.reduceat(y, starts) - np.minimum.reduceat(y, starts)
    # pad window: tip - pad <= z - delta_k <= tip
    klo = np.ceil((z - tip - d0) / step - 1e-9).astype(np.int64)
    khi = np.floor((z - tip + pad - d0) / step + 1e-9).astype(np.int64)
    klo = np.minimum(np.maximum(klo, 0), K)  # integer clips, cheaper than np.clip
    khi = np.minimum(np.maximum(khi, -1), K - 1)
    v = khi >= klo
    n = J * (K + 1)
    flat = np.bincount(ray[v] * (K + 1) + klo[v], minlength=n) - np.bincount(
        ray[v] * (K + 1) + khi[v] + 1, minlength=n
    )
    return np.cumsum(flat.reshape(J, K + 1), axis=1)[:, :K], width
