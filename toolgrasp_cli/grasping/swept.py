"""Swept-volume geometry of the hand along its approach: plain numpy kernels, batched per row.

Against the cloud, a hand part coming along the approach has swept every point in its footprint
at or behind its front face, so the first collision along a ray is a minimum over a window of
points sorted along the slide axis (:func:`rows_min`). Against boxes (shelf
boards, obstacles), every shape is a vertical prism, so a moving hand box is tested by separating
axes on horizontal sections plus height ranges: the exact first contact of a straight motion
(:func:`time_of_impact`) and the overlap of a swept box (:func:`prism_hits`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def time_of_impact(
    c: NDArray[np.float64],
    a: NDArray[np.float64],
    e1: NDArray[np.float64],
    e2: NDArray[np.float64],
    h1: NDArray[np.float64],
    h2: NDArray[np.float64],
    hz: NDArray[np.float64],
    o: NDArray[np.float64],
    f1: NDArray[np.float64],
    f2: NDArray[np.float64],
    q: NDArray[np.float64],
    t0: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Per row: the first ``t >= t0`` at which the vertical box at ``c + t a`` (``a`` horizontal)
    touches the static vertical box, or inf. Boxes as in :func:`prism_hits`.

    A translating box meets a box iff on every separating axis of the pair (the four horizontal
    face normals, and the vertical) the projections overlap: each axis gives an interval of ``t``,
    their intersection ``[t_in, t_out]`` is the contact interval.
    """
    n_rows = len(c)
    t_in = np.maximum(t0, -np.inf)
    t_out = np.full(n_rows, np.inf)
    ok = np.abs(o[:, 2] - c[:, 2]) <= hz + q[:, 2]
    d = o[:, :2] - c[:, :2]

    def dot(u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        return u[:, 0] * v[:, 0] + u[:, 1] * v[:, 1]

    a2 = a[:, :2]
    for n in (e1, e2, f1, f2):
        r = (
            h1 * np.abs(dot(n, e1))
            + h2 * np.abs(dot(n, e2))
            + q[:, 0] * np.abs(dot(n, f1))
            + q[:, 1] * np.abs(dot(n, f2))
        )
        pn, an = dot(n, d), dot(n, a2)
        moving = np.abs(an) > 1e-12
        safe = np.where(moving, an, 1.0)
        lo = np.where(moving, np.minimum((pn - r) / safe, (pn + r) / safe), -np.inf)
        hi = np.where(moving, np.maximum((pn - r) / safe, (pn + r) / safe), np.inf)
        ok &= moving | (np.abs(pn) <= r)
        t_in = np.maximum(t_in, lo)
        t_out = np.minimum(t_out, hi)
    ok &= t_in <= t_out
    return np.where(ok, t_in, np.inf)


def rows_min(
    xs: NDArray[np.float64],
    vals: NDArray[np.float64],
    rows: NDArray[np.intp],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    columns: bool,
) -> NDArray[np.float64]:
    """Per window ``j``: the min of row ``rows[j]`` of ``vals`` (G, N) over the points in
    ``[lo_j, hi_j]`` (inf if none); ``xs`` (N,) sorted.

    With ``columns``, each point stands for the column from it down to the floor, which lies at
    ``x = 0`` (TCP ``x`` pointing down, base on the floor): a column meets the window iff
    ``x <= hi`` and ``lo <= 0``, a prefix query.
    """
    G, N = vals.shape
    out = np.full(len(lo), np.inf)
    if N == 0 or len(lo) == 0:
        return out
    if columns:
        pre = np.minimum.accumulate(vals, axis=1)
        i = np.searchsorted(xs, hi, side="right") - 1
        ok = (i >= 0) & (lo <= 1e-12)
        out[ok] = pre[rows[ok], i[ok]]
        return out
    flat = np.concatenate([vals, np.full((G, 1), np.inf)], axis=1).reshape(-1)
    i0 = np.searchsorted(xs, lo, side="left")
    i1 = np.searchsorted(xs, hi, side="right")
    ok = i1 > i0
    if ok.any():
        base = rows[ok] * (N + 1)
        idx = np.empty(2 * int(ok.sum()), dtype=np.intp)
        idx[0::2], idx[1::2] = base + i0[ok], base + i1[ok]
        out[ok] = np.minimum.reduceat(flat, idx)[0::2]
    return out


def prism_hits(
    c: NDArray[np.float64],
    e1: NDArray[np.float64],
    e2: NDArray[np.float64],
    h1: NDArray[np.float64],
    h2: NDArray[np.float64],
    hz: NDArray[np.float64],
    v: NDArray[np.float64],
    o: NDArray[np.float64],
    f1: NDArray[np.float64],
    f2: NDArray[np.float64],
    q: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """Exact overlap test, per row, of a vertical box swept along ``v`` and a vertical box.

    Every shape here is a *vertical prism*: the hand boxes of every family have one axis vertical,
    shelf boards are axis-aligned, objects are boxes yawed about ``z``. The moving box has centre
    ``c`` (T, 3) at the start, horizontal unit axes ``e1``, ``e2`` (T, 2) with half extents ``h1``,
    ``h2`` and vertical half extent ``hz``; the static box centre ``o``, horizontal unit axes
    ``f1``, ``f2`` and half extents ``q`` (T, 3). A sweep with a horizontal or a vertical ``v`` is
    again a vertical prism, so the shapes overlap iff their height ranges overlap and their
    horizontal sections do; the sections are 2-D zonotopes (generators: the box axes, plus ``v``),
    separated iff one of the 5 generator normals separates them. (A sweep with both a horizontal
    and a vertical component is tested as the prism over its whole height range: conservative.)
    """
    zlo = np.minimum(c[:, 2], c[:, 2] + v[:, 2]) - hz
    zhi = np.maximum(c[:, 2], c[:, 2] + v[:, 2]) + hz
    hit = (zlo <= o[:, 2] + q[:, 2]) & (zhi >= o[:, 2] - q[:, 2])
    v2 = v[:, :2]
    d = o[:, :2] - c[:, :2] - 0.5 * v2
    nv = np.hypot(v2[:, 0], v2[:, 1])
    turned = np.empty_like(v2)  # v2 turned a quarter turn
    turned[:, 0], turned[:, 1] = -v2[:, 1], v2[:, 0]
    perp = np.where((nv > 1e-9)[:, None], turned / np.maximum(nv, 1e-12)[:, None], 0.0)

    def dot(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.abs(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])

    axes = (e1, e2, f1, f2)
    halves = (h1, h2, q[:, 0], q[:, 1])
    # |axis_i . axis_j| of every pair of box axes, once: the product is symmetric bit for bit
    pair = [[dot(a, b) for b in axes[: i + 1]] for i, a in enumerate(axes)]
    proj = [[pair[max(i, j)][min(i, j)] for j in range(4)] for i in range(4)]
    proj.append([dot(perp, b) for b in axes])
    for n, pn in zip((*axes, perp), proj, strict=True):
        reach = halves[0] * pn[0] + halves[1] * pn[1] + halves[2] * pn[2] + halves[3] * pn[3]
        hit &= dot(n, d) <= reach + 0.5 * dot(n, v2) + 1e-9
    return hit
