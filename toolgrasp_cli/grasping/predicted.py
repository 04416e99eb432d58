"""``g`` of a predicted state (paper Sec. III-G): the perceived cloud moved to the state a model
predicts (:func:`move_cloud`, into the box :func:`moved_state`) and evaluated there
(:func:`grasps_at`)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolgrasp_cli.config import ShelfConfig
from toolgrasp_cli.grasping.cloud import CloudFrame, finite_rows
from toolgrasp_cli.grasping.evaluator import CloudItem, GraspEvaluator, Staged
from toolgrasp_cli.grasping.grasp import GraspResult
from toolgrasp_cli.perception import voxel_downsample
from toolgrasp_cli.state import ObjectState, wrap_half_turn
from toolgrasp_cli.world.robot import ObjectBox

_RESHAPE_TOL = 0.3
"""A move re-shapes the box when one of its dimensions changes by more than this share."""


def _tipped(
    before: ObjectState, after: ObjectState, tol: float
) -> tuple[bool, NDArray[np.float64]]:
    """Whether the move re-shapes the box (some dimension changes by more than ``tol``), and the
    ratios of the dimensions (d, w, h) after to before."""
    tipped, ratio = _tipped_many(before, np.array([[after.d, after.w, after.h]]), tol)
    return bool(tipped[0]), ratio[0]


def _tipped_many(
    before: ObjectState, dims_after: NDArray[np.float64], tol: float
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """:func:`_tipped` of many moves, their dimensions (d, w, h) after as rows (N, 3)."""
    dims_b = np.array([before.d, before.w, before.h])
    ratio = np.where(dims_b > 1e-6, dims_after / np.maximum(dims_b, 1e-6), 1.0)
    return np.any(np.abs(ratio - 1.0) > tol, axis=1), ratio


def moved_state(
    before: ObjectState, after: ObjectState, *, reshape_tol: float = _RESHAPE_TOL
) -> ObjectState:
    """The bounding box of ``move_cloud(cloud, before, after)``: ``after``'s position, the yaw
    ``before.theta`` turned by the wrapped change, and ``before``'s dimensions unless the move
    re-shapes the cloud (then ``after``'s). Pass it as ``evaluate(..., state=)`` to skip the fit."""
    dth = float(wrap_half_turn(after.theta - before.theta))
    tipped, _ = _tipped(before, after, reshape_tol)
    src = after if tipped else before
    theta = float(wrap_half_turn(before.theta + dth))
    return ObjectState(after.x, after.y, theta, src.h, src.w, src.d)


class CellWalls:
    """Keeps predicted states inside the cell: a moved cloud may not pass through the side walls
    or the back wall (the front is open: an object may overhang the floor's edge).

    A learned model knows no walls: pushed towards one, it may predict the box a few
    centimetres inside it (the cat-food pouch at y = 0.12 m pushed left by a5: observed
    y 0.120, predicted 0.168). The cloud moved there would lose the points the crop to the cell
    drops, and look thinner, and often graspable, to the evaluator. The projection shifts such a
    state along y (and back along x) until the moved cloud's outermost point meets the wall,
    where the real object stops. Built once per perceived cloud (its points, or any subset
    holding its 2-D convex hull: the outermost points are the same); :meth:`project` then
    takes many predicted states at once.
    """

    def __init__(
        self, cloud: ArrayLike, before: ObjectState, shelf: ShelfConfig, *, hull: bool = False
    ) -> None:
        pts = np.asarray(cloud, dtype=float).reshape(-1, 3)
        pts = pts[finite_rows(pts)]
        rel = pts[:, :2] - np.array([before.x, before.y])
        if hull and len(rel) > 8:
            from scipy.spatial import ConvexHull, QhullError

            try:
                rel = rel[ConvexHull(rel).vertices]
            except QhullError:  # a degenerate (collinear) cloud: keep every point
                pass
        self.rel = rel
        """The cloud's points in the plane, relative to the perceived box centre (K, 2)."""
        self.before = before
        self.half_width = shelf.cell_width / 2
        self.depth = shelf.cell_depth

    def project(
        self, states: ArrayLike, *, reshape_tol: float = _RESHAPE_TOL
    ) -> NDArray[np.float64]:
        """``states`` (N, 6) as a rigid object inside the cell: their extents
        :func:`rigid_extents` of the perceived box's, and x and y shifted so that the cloud
        moved to each (as :func:`move_cloud` moves it) lies within the walls; unchanged where
        it does. A state that re-shapes the box (tipping) is judged by its box's corners, which
        the re-shaped cloud fills; a cloud wider than the cell keeps its y."""
        s = np.array(states, dtype=float, ndmin=2)
        if len(s) == 0:
            return s
        b = self.before
        s[:, 3:6] = rigid_extents(np.array([b.h, b.w, b.d]), s[:, 3:6])
        if len(self.rel) == 0:
            return s
        dth = wrap_half_turn(s[:, 2] - b.theta)
        c, sn = np.cos(dth)[:, None], np.sin(dth)[:, None]
        ox = c * self.rel[None, :, 0] - sn * self.rel[None, :, 1]  # (N, K)
        oy = sn * self.rel[None, :, 0] + c * self.rel[None, :, 1]
        x_hi, y_lo, y_hi = ox.max(axis=1), oy.min(axis=1), oy.max(axis=1)
        tipped, _ = _tipped_many(b, s[:, [5, 4, 3]], reshape_tol)
        if tipped.any():  # the predicted box's footprint: half extents along x and y
            t = s[tipped]
            ca, sa = np.abs(np.cos(t[:, 2])), np.abs(np.sin(t[:, 2]))
            hx = 0.5 * (t[:, 5] * ca + t[:, 4] * sa)
            hy = 0.5 * (t[:, 5] * sa + t[:, 4] * ca)
            x_hi[tipped], y_lo[tipped], y_hi[tipped] = hx, -hy, hy
        x, y = s[:, 0], s[:, 1]
        w = self.half_width
        fits = y_hi - y_lo <= 2 * w
        dy = np.where(y + y_hi > w, w - (y + y_hi), np.where(y + y_lo < -w, -w - (y + y_lo), 0.0))
        s[:, 1] = np.where(fits, y + dy, y)
        s[:, 0] = np.where(x + x_hi > self.depth, self.depth - x_hi, x)
        return s


_PERMUTATIONS = np.array(list(itertools.permutations(range(3))))
"""The six orders of three extents, the identity first."""


def rigid_extents(before: ArrayLike, after: ArrayLike) -> NDArray[np.float64]:
    """The extents (h, w, d) a rigid box of extents ``before`` (3,) can have that are nearest
    to the predicted ``after`` (N, 3): the order of ``before``'s extents closest in the sum of
    absolute log ratios (the identity on a tie; an extent at or below zero counts as 1 mm).

    Why: a regressor predicts each extent's change on its own, and away from its data (the D1
    models against a wall) predicts boxes no object becomes: the D1 GP on D2's 2.8 cm-thick
    cat-food pouch, 1 mm thick after a9, 10.5 cm thick and 4 cm shorter after a8. The object is rigid:
    it keeps its extents when it slides or turns, and when it tips onto another face its
    extents are the same three in another order (``docs/design.md``, "Predicted boxes are
    rigid")."""
    b = np.asarray(before, dtype=float).reshape(3)
    raw = np.asarray(after, dtype=float).reshape(-1, 3)
    a = np.maximum(raw, 1e-3)
    cand = np.maximum(b[_PERMUTATIONS], 1e-3)  # (6, 3)
    with np.errstate(invalid="ignore"):
        cost = np.abs(np.log(a[:, None, :] / cand[None, :, :])).sum(axis=2)
    out = np.asarray(b[_PERMUTATIONS][np.nan_to_num(cost, nan=0.0).argmin(axis=1)], dtype=float)
    out[~np.isfinite(raw).all(axis=1)] = np.nan  # not a prediction: stays one
    return out


def grasps_at(
    evaluator: GraspEvaluator,
    cloud: ArrayLike,
    before: ObjectState,
    after: ObjectState | None = None,
    obstacles: Sequence[ObjectBox] = (),
) -> GraspResult:
    """``g`` of a predicted state (paper Sec. III-G): the perceived cloud moved from ``before``
    to ``after`` (kept inside the cell's walls, :class:`CellWalls`), evaluated in the box it
    was moved into.

    The one function the planner, the grasp-prediction analysis and the benchmarks use. The box
    is :func:`moved_state`, not a re-fit of the moved cloud: a rigid move carries the fitted box
    exactly, while a re-fit would add the fit's own error (and its axis choice, near 45 degrees)
    to every node. With ``after`` None (or equal to ``before``) the cloud is evaluated as seen.
    """
    return grasps_at_many(evaluator, [(cloud, before, after)], obstacles)[0]


def grasps_at_many(
    evaluator: GraspEvaluator,
    moves: Sequence[tuple[ArrayLike, ObjectState, ObjectState | None]],
    obstacles: Sequence[ObjectBox] = (),
) -> list[GraspResult]:
    """:func:`grasps_at` of several (cloud, before, after) moves, with the same results, as one
    :meth:`GraspEvaluator.evaluate_many` (the arm's IK batched over all of them)."""
    out, where, clouds = _prepared(evaluator, moves, obstacles)
    for i, r in zip(where, evaluator.evaluate_many(clouds, obstacles), strict=True):
        out[i] = r
    return [r for r in out if r is not None]


def staged_at_many(
    evaluator: GraspEvaluator,
    moves: Sequence[tuple[ArrayLike, ObjectState, ObjectState | None]],
    obstacles: Sequence[ObjectBox] = (),
) -> list[Staged]:
    """:func:`grasps_at_many` up to the arm's stage: each move staged
    (:meth:`GraspEvaluator.staged_many`), for ``evaluator.reached_many`` to finish on the moves
    whose exact ``g`` is needed; ``evaluator.count_bound`` bounds the others."""
    slots, where, clouds = _prepared(evaluator, moves, obstacles)
    staged = evaluator.staged_many(clouds, obstacles)  # draws every cloud: slots filled
    out: list[Staged | None] = list(slots)
    for i, st in zip(where, staged, strict=True):
        out[i] = st
    return [st for st in out if st is not None]


def _prepared(
    evaluator: GraspEvaluator,
    moves: Sequence[tuple[ArrayLike, ObjectState, ObjectState | None]],
    obstacles: Sequence[ObjectBox],
) -> tuple[list[GraspResult | None], list[int], Iterator[CloudItem]]:
    """What the ``*_at_many`` functions share: a result slot per move (an implausible predicted
    state's filled at once: nothing to grasp), and the moved clouds to evaluate, lazily, whose
    moves' indices are appended to the list as they are drawn."""
    out: list[GraspResult | None] = [None] * len(moves)
    where: list[int] = []

    def implausible_state(i: int, why: str) -> None:
        out[i] = GraspResult((), f"predicted state {why}", 0, 0, 0, None, tuple(obstacles))

    return out, where, _moved_clouds(evaluator, moves, where, implausible_state)


def graspable_at_many(
    evaluator: GraspEvaluator,
    moves: Sequence[tuple[ArrayLike, ObjectState, ObjectState | None]],
    obstacles: Sequence[ObjectBox] = (),
) -> list[bool]:
    """``[r.graspable for r in grasps_at_many(evaluator, moves, obstacles)]``, the arm asked
    only until each move has a reachable grasp (:meth:`GraspEvaluator.graspable_many`): what
    ``p_grasp`` needs of its sampled states."""
    out = [False] * len(moves)
    where: list[int] = []
    staged = _moved_clouds(evaluator, moves, where, lambda i, why: None)
    for i, ok in zip(where, evaluator.graspable_many(staged, obstacles), strict=True):
        out[i] = ok
    return out


def _moved_clouds(
    evaluator: GraspEvaluator,
    moves: Sequence[tuple[ArrayLike, ObjectState, ObjectState | None]],
    where: list[int],
    implausible_state: Callable[[int, str], None],
) -> Iterator[CloudItem]:
    """The (cloud, state) pairs the evaluator sees for ``moves``, lazily (a tree's moved
    clouds are not all held at once): the cloud as seen where nothing moved, else the root
    cloud moved to the predicted state kept inside the walls. Appends each evaluated move's
    index to ``where``; an implausible predicted state is handed to ``implausible_state``
    instead (no cloud to move, nothing to grasp)."""
    targets = _targets(evaluator.world.shelf, moves, implausible_state)
    box_points: dict[tuple[int, tuple[bytes, ...]], NDArray[np.float64]] = {}
    for i, ((cloud, before, _), after) in enumerate(zip(moves, targets, strict=True)):
        key = before.as_array().tobytes()
        if after is None:
            where.append(i)
            yield cloud, before, CloudFrame(cloud, (key,), before.theta)
            continue
        if isinstance(after, str):  # implausible: handed over already
            continue
        where.append(i)
        # the moved cloud: the before cloud in its box (re-shaped if tipped), turned and carried
        tipped, _ = _tipped(before, after, _RESHAPE_TOL)
        shape = (key, np.array([after.d, after.w, after.h]).tobytes()) if tipped else (key,)
        if (id(cloud), shape) not in box_points:
            if any(k[0] != id(cloud) or k[1][0] != key for k in box_points):
                box_points.clear()  # another root: hold one root's points at a time
            box_points[id(cloud), shape] = _box_points(cloud, before, after)
        yield (
            _placed(box_points[id(cloud), shape], before, after),
            moved_state(before, after),
            CloudFrame(cloud, shape, _turn(before, after)),
        )


def _targets(
    shelf: ShelfConfig,
    moves: Sequence[tuple[ArrayLike, ObjectState, ObjectState | None]],
    implausible_state: Callable[[int, str], None],
) -> list[ObjectState | str | None]:
    """Where each move's cloud goes: None where nothing moved, why not where the predicted
    state is implausible (handed to ``implausible_state``), else the state with rigid extents
    kept inside the walls (:class:`CellWalls`). The moves of one root cloud are projected as
    one batch (the projection is row by row, so each row is what it is alone)."""
    out: list[ObjectState | str | None] = [None] * len(moves)
    roots: dict[tuple[int, bytes], list[int]] = {}  # a tree's moves share their root cloud
    for i, (cloud, before, after) in enumerate(moves):
        if after is not None and not np.array_equal(after.as_array(), before.as_array()):
            roots.setdefault((id(cloud), before.as_array().tobytes()), []).append(i)
    for idx in roots.values():
        cloud, before, _ = moves[idx[0]]
        rows = np.array([m.as_array() for m in (moves[i][2] for i in idx) if m is not None])
        rows[:, 3:6] = rigid_extents([before.h, before.w, before.d], rows[:, 3:6])
        plausible = []  # positions in idx
        for k, (i, row) in enumerate(zip(idx, rows, strict=True)):
            why = implausible(ObjectState.from_array(row), shelf)
            if why:  # e.g. a linear model extrapolated far
                out[i] = why
                implausible_state(i, why)
            else:
                plausible.append(k)
        if plausible:
            inside = CellWalls(cloud, before, shelf, hull=True).project(rows[plausible])
            for k, row in zip(plausible, inside, strict=True):
                out[idx[k]] = ObjectState.from_array(row)
    return out


PLAUSIBLE_MARGIN = 0.25
"""How far (m) a predicted box may reach beyond the cell and still be evaluated."""


def implausible(s: ObjectState, shelf: ShelfConfig) -> str:
    """Why a predicted state is no object the cell can hold ('' when it is plausible): a
    non-finite value, an extent at or below zero, or a box beyond ``PLAUSIBLE_MARGIN`` of the
    cell. There is nothing to grasp there, and moving a cloud there and evaluating it only
    costs time (a linear model's leave-one-object-out folds predict such states)."""
    v = s.as_array()
    if not np.all(np.isfinite(v)):
        return "is not finite"
    if min(s.h, s.w, s.d) <= 0:
        return f"has an extent at or below zero (h {s.h:.3f}, w {s.w:.3f}, d {s.d:.3f} m)"
    m = PLAUSIBLE_MARGIN
    reach = max(s.w, s.d)
    if (
        not -m - reach < s.x < shelf.cell_depth + m + reach
        or abs(s.y) > shelf.cell_width / 2 + m + reach
        or s.h > shelf.cell_height + m
        or reach > max(shelf.cell_depth, shelf.cell_width) + m
    ):
        return f"lies beyond the cell (x {s.x:.2f}, y {s.y:.2f} m, extents {reach:.2f} m)"
    return ""


def move_cloud(
    cloud: ArrayLike,
    before: ObjectState,
    after: ObjectState,
    *,
    reshape_tol: float = _RESHAPE_TOL,
    voxel: float = 0.004,
) -> NDArray[np.float64]:
    """Move a cloud from the perceived state ``before`` to a predicted state ``after``.

    Rigid case (paper Sec. III-G): rotate about ``z`` by the wrapped yaw change around the box
    centre, then translate the centre to ``after``'s ``(x, y)``; heights are kept.

    Tipping (some of h, w, d changes by more than ``reshape_tol``): the points are mapped into the
    predicted box by scaling each box-frame coordinate (along the first axis by ``d'/d``, the second
    by ``w'/w``, height by ``h'/h``), so the visible faces of the old box (top, front) land on the
    faces of the new box. Where a face is stretched its points are replicated along the stretch
    (only along axes the point is not on the boundary of, so faces stay faces) and the result is
    voxel-downsampled at ``voxel``, keeping the perception's density.
    """
    return _placed(_box_points(cloud, before, after, reshape_tol, voxel), before, after)


def _box_points(
    cloud: ArrayLike,
    before: ObjectState,
    after: ObjectState,
    reshape_tol: float = _RESHAPE_TOL,
    voxel: float = 0.004,
) -> NDArray[np.float64]:
    """The finite points of ``cloud`` in the frame of the box ``before`` (u, v along its axes,
    z from the floor), re-shaped into ``after``'s box where the move tips it (see
    :func:`move_cloud`): what every move of the cloud to the same extents shares."""
    pts = np.asarray(cloud, dtype=float).reshape(-1, 3)
    finite = finite_rows(pts)
    if not finite.all():
        pts = pts[finite]
    if len(pts) == 0:
        return pts
    c, s = math.cos(before.theta), math.sin(before.theta)
    rel = pts[:, :2] - np.array([before.x, before.y])
    loc = np.stack([rel @ np.array([c, s]), rel @ np.array([-s, c]), pts[:, 2]], axis=1)
    tipped, ratio = _tipped(before, after, reshape_tol)
    if tipped:
        dims_b = np.array([before.d, before.w, before.h])
        dims_a = np.array([after.d, after.w, after.h])
        loc = _reshape(loc, dims_b, dims_a, ratio, voxel)
    return loc


def _turn(before: ObjectState, after: ObjectState) -> float:
    """The yaw the moved cloud's box frame is turned to: ``before``'s turned by the change to
    ``after``, wrapped to a half turn (a box's yaw is defined to a half turn)."""
    return before.theta + float(wrap_half_turn(after.theta - before.theta))


def _placed(
    loc: NDArray[np.float64], before: ObjectState, after: ObjectState
) -> NDArray[np.float64]:
    """Box-frame points (:func:`_box_points`) turned by the wrapped yaw change and carried to
    ``after``'s centre."""
    if len(loc) == 0:
        return loc
    th = _turn(before, after)
    cn, sn = math.cos(th), math.sin(th)
    out = np.empty_like(loc)
    out[:, 0] = after.x + cn * loc[:, 0] - sn * loc[:, 1]
    out[:, 1] = after.y + sn * loc[:, 0] + cn * loc[:, 1]
    out[:, 2] = loc[:, 2]
    return out


def _reshape(
    loc: NDArray[np.float64],
    dims_b: NDArray[np.float64],
    dims_a: NDArray[np.float64],
    ratio: NDArray[np.float64],
    voxel: float,
) -> NDArray[np.float64]:
    """Scale box-frame points (u, v, z from the floor) into the predicted box (see move_cloud)."""
    lo_b = np.array([-dims_b[0] / 2, -dims_b[1] / 2, 0.0])
    hi_b = np.array([dims_b[0] / 2, dims_b[1] / 2, dims_b[2]])
    tol = 1.5 * voxel
    on_lo = np.abs(loc - lo_b) <= tol
    on_hi = np.abs(loc - hi_b) <= tol
    inner = ~(on_lo | on_hi)
    out = loc * ratio
    lo_a = np.array([-dims_a[0] / 2, -dims_a[1] / 2, 0.0])
    hi_a = np.array([dims_a[0] / 2, dims_a[1] / 2, dims_a[2]])
    for ax in range(3):
        n = math.ceil(ratio[ax] - 1e-9)
        if n <= 1:
            continue
        offs = (np.arange(n) / n) * ratio[ax] * voxel
        reps = [out]
        masks = [inner]
        for o in offs[1:]:
            extra = out[inner[:, ax]].copy()
            extra[:, ax] += o
            reps.append(extra)
            masks.append(inner[inner[:, ax]])
        out = np.concatenate(reps)
        inner = np.concatenate(masks)
    out = np.clip(out, lo_a, hi_a)
    return voxel_downsample(out, voxel).astype(float)
