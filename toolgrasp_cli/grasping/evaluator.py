"""The grasp evaluator (:class:`GraspEvaluator`): ``g(s)`` of a cloud (see :mod:`toolgrasp_cli.grasping`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolgrasp_cli.config import WorldConfig
from toolgrasp_cli.geometry import Pose
from toolgrasp_cli.grasping.grasp import FAMILIES, Grasp, GraspResult, tcp_frame
from toolgrasp_cli.grasping.params import GraspParams
from toolgrasp_cli.grasping.swept import footprint_min, prism_hits, rows_min, time_of_impact
from toolgrasp_cli.perception import fit_box, voxel_downsample
from toolgrasp_cli.state import ObjectState, wrap_half_turn
from toolgrasp_cli.world.robot import ArmModel, ObjectBox, Reach, robot_spec
from toolgrasp_cli.world.shelf import shelf_boxes

_FAMILY_BONUS = {"front": 0.3, "edge": 0.2, "side": 0.1, "overhead": 0.0}

_FLIP = np.diag([-1.0, -1.0, 1.0])


@dataclass(frozen=True)
class _Orientation:
    """A family of rays: one TCP rotation, slid along its ``x`` axis from ``base``."""

    family: str
    yaw: float
    R: NDArray[np.float64]
    base: NDArray[np.float64]
    slides: NDArray[np.float64]
    slide_centre: float
    slide_half: float
    lateral_lo: float
    lateral_hi: float

    @property
    def vert(self) -> int:
        """Index of the TCP axis that is vertical (0 = x for front/side, 2 = z overhead, 1 = y edge)."""
        return {"front": 0, "side": 0, "overhead": 2, "edge": 1}[self.family]


@dataclass
class _Candidates:
    """Cloud-valid candidate poses (one row each)."""

    orient: list[int] = field(default_factory=list)
    ray: list[NDArray[np.int64]] = field(default_factory=list)
    pos: list[NDArray[np.float64]] = field(default_factory=list)
    depth_k: list[NDArray[np.int64]] = field(default_factory=list)
    depth: list[NDArray[np.float64]] = field(default_factory=list)
    count: list[NDArray[np.int64]] = field(default_factory=list)
    width: list[NDArray[np.float64]] = field(default_factory=list)
    backoff: list[NDArray[np.float64]] = field(default_factory=list)
    centring: list[NDArray[np.float64]] = field(default_factory=list)


# --------------------------------------------------------------------------- the evaluator
class GraspEvaluator:
    """Counts the grasps on an object's cloud in the shelf: ``g(s) = evaluate(cloud).count``.

    Holds the shelf geometry and the hand model (built once) and, with an arm, a memo of
    reachability answers on quantised poses; no simulation state of its own.
    """

    def __init__(
        self, world: WorldConfig, arm: ArmModel | None = None, *, params: GraspParams | None = None
    ) -> None:
        self.world = world
        self.arm = arm
        p = params if params is not None else GraspParams()
        if arm is not None and getattr(arm, "margin", 0.0) > p.shelf_clearance:
            p = replace(p, shelf_clearance=float(arm.margin))
        spec = robot_spec(world)
        self._wrist_radius = spec.wrist_radius
        self._pad_len = float(p.pad_length if p.pad_length is not None else spec.pad_length)
        self._pad_hw = float(
            p.pad_half_width if p.pad_half_width is not None else spec.pad_half_width
        )
        self.params = p
        shelf = world.shelf
        self._W, self._H, self._D = shelf.cell_width, shelf.cell_height, shelf.cell_depth
        self.opening = float(
            p.opening if p.opening is not None else world.robot.gripper_max_opening
        )
        voxel = world.perception.voxel
        self._voxel = float(voxel)
        self.min_points = int(
            p.min_points
            if p.min_points is not None
            else max(1, round(p.min_contact_area / voxel**2))
        )
        # Hand model in the TCP frame.
        parts = [
            (n, np.asarray(c, float), np.asarray(h, float))
            for n, c, h in spec.hand_boxes(self.opening)
        ]
        if p.forearm and spec.forearm_core is not None:
            (z0, z1), half_xy = spec.forearm_core
            parts.append(
                (
                    "forearm",
                    np.array([0.0, 0.0, 0.5 * (z0 + z1)]),
                    np.array([half_xy, half_xy, 0.5 * (z1 - z0)]),
                )
            )
        self.part_names = tuple(n for n, _, _ in parts)
        self._pc = np.stack([c for _, c, _ in parts])
        self._ph = np.stack([h for _, _, h in parts])
        # Against the cloud, the parts behind the palm (flange, forearm) act as one box.
        lo, hi = self._pc - self._ph, self._pc + self._ph
        front = [
            i for i, n in enumerate(self.part_names) if n in ("palm",) or n.startswith("finger")
        ]
        rear = [i for i in range(len(parts)) if i not in front]
        self._cloud_lo = np.vstack([lo[front], *([lo[rear].min(axis=0)] if rear else [])])
        self._cloud_hi = np.vstack([hi[front], *([hi[rear].max(axis=0)] if rear else [])])
        fingers = [i for i, n in enumerate(self.part_names) if n.startswith("finger")]
        if not fingers:
            raise ValueError("hand_geometry gave no finger boxes")
        self._tip = float(max(self._pc[i, 2] + self._ph[i, 2] for i in fingers))
        self._finger_hx = float(max(self._ph[i, 0] for i in fingers))
        self._finger_zlo = float(min(self._pc[i, 2] - self._ph[i, 2] for i in fingers))
        # half the space between the fingers: the innermost finger face
        self._gap = float(min(abs(self._pc[i, 1]) - self._ph[i, 1] for i in fingers))
        self._ymax = float(np.max(np.abs(self._pc[:, 1]) + self._ph[:, 1]))
        self._xmax = float(np.max(np.abs(self._pc[:, 0]) + self._ph[:, 0]))
        self._zback = float(np.min(self._pc[:, 2] - self._ph[:, 2]))
        # The space between the fingers (must hold no shelf board when the fingers close).
        self._gap_c = np.array([0.0, 0.0, 0.5 * (self._finger_zlo + self._tip)])
        self._gap_h = np.array(
            [self._finger_hx, max(self._gap - 0.002, 1e-4), 0.5 * (self._tip - self._finger_zlo)]
        )
        # Shelf boards near the cell, as oriented boxes (identity rotation).
        # (the hand reaches at most ~0.35 m beyond the cell: TCP to forearm end plus the palm)
        lo_r = np.array([p.exit_x - 0.45, -self._W / 2 - 0.35, -0.35])
        hi_r = np.array([self._D + 0.05, self._W / 2 + 0.35, self._H + 0.35])
        boards = [b for b in shelf_boxes(shelf) if np.all(b.lo <= hi_r) and np.all(b.hi >= lo_r)]
        self.shelf_names = tuple(b.name for b in boards)
        self._sc = np.array([b.center for b in boards], dtype=float).reshape(-1, 3)
        self._sh = np.array([b.half for b in boards], dtype=float).reshape(-1, 3)
        self._reach_memo: dict[tuple[int, ...], Reach] = {}
        self.stats = {"reach_queries": 0, "reach_memo_hits": 0}

    # ------------------------------------------------------------------ public API
    def evaluate(
        self,
        cloud: ArrayLike,
        obstacles: Sequence[ObjectBox] = (),
        *,
        state: ObjectState | None = None,
    ) -> GraspResult:
        """All grasps on ``cloud`` (N, 3) in the shelf frame, best first; never raises on bad data.

        ``obstacles`` are other objects (boxes) that the hand and arm must avoid. ``state`` is the
        cloud's bounding box when the caller knows it (e.g. the predicted state a cloud was moved
        to, :func:`moved_state`); otherwise it is fitted (:func:`fit_box`, ~0.5-2 ms).
        """
        obstacles = tuple(obstacles)
        pts, why = self._clean(cloud)
        if why:
            return GraspResult((), why, 0, 0, 0, None, obstacles)
        if state is None or not np.all(np.isfinite(state.as_array())):
            try:
                state = fit_box(pts)
            except (ValueError, np.linalg.LinAlgError) as e:
                return GraspResult((), f"no bounding box: {e}", 0, 0, 0, None, obstacles)
        box = ObjectBox.from_state(state)
        orients = self._orientations(pts, state)
        cand, n_poses = self._cloud_stage(pts, orients)
        n_cloud = int(sum(len(k) for k in cand.depth_k))
        if n_cloud == 0:
            return GraspResult(
                (), "no candidate fits between the fingers", n_poses, 0, 0, box, obstacles
            )
        keep, hits = self._collision_stage(cand, orients, box, obstacles)
        n_free = int(keep.sum())
        if n_free == 0:
            return GraspResult(
                (),
                self._collision_reason(n_cloud, hits, len(obstacles)),
                n_poses,
                n_cloud,
                0,
                box,
                obstacles,
            )
        grasps = self._build_grasps(cand, orients, keep)
        if self.arm is not None:
            grasps, why = self._reach_stage(grasps, obstacles)
            if not grasps:
                return GraspResult((), why, n_poses, n_cloud, n_free, box, obstacles)
        fam = {f: sum(1 for g in grasps if g.family == f) for f in FAMILIES}
        return GraspResult(tuple(grasps), "", n_poses, n_cloud, n_free, box, obstacles, fam)

    def confirm(self, result: GraspResult, *, timeout: float = 2.0) -> Grasp | None:
        """The first grasp (best first) with a full RRT-Connect plan from home, or None.

        Without an arm model there is nothing to plan with: the best grasp is returned as is.
        """
        found = self.plan(result, timeout=timeout)
        return None if found is None else found[0]

    def plan(
        self, result: GraspResult, *, timeout: float = 2.0
    ) -> tuple[Grasp, list[tuple[float, ...]]] | None:
        """Like :meth:`confirm`, also returning the joint path (home -> pre-grasp -> grasp).

        Per grasp (at most ``confirm_max``): IK at the exact grasp and pre-grasp, then RRT-Connect
        from home to the pre-grasp with the object's box as an obstacle (so the arm does not sweep
        through it); the last, straight segment to the grasp is the approach already checked.
        """
        if not result.grasps:
            return None
        if self.arm is None:
            return result.grasps[0], []
        extra = (result.object_box,) if result.object_box is not None else ()
        for g in result.grasps[: self.params.confirm_max]:
            for pose, pre in self._twins(g):
                r = self.arm.reach_hand(
                    pose, opening=self.opening, approach=[pre], obstacles=result.obstacles
                )
                if not r.ok or len(r.joints) < 2:
                    continue
                # The box of a non-prism (the duck on its card) is loose: a pre-grasp whose
                # fingertips stop short of the cloud may still lie inside it. Then the box
                # cannot be an obstacle of the transit (its goal would be in collision); the
                # last, straight segment from the pre-grasp is the approach already checked.
                box = extra if not self.arm.is_free(r.joints[1], obstacles=extra) else ()
                path = self.arm.plan_to(
                    r.joints[1], obstacles=(*result.obstacles, *box), timeout=timeout, seed=0
                )
                if path is not None:
                    return g, [*path, r.joints[0]]
        return None

    # ------------------------------------------------------------------ stage 0: the cloud
    def _clean(self, cloud: ArrayLike) -> tuple[NDArray[np.float64], str]:
        """Finite points inside the cell region (overhang allowed), or a reason why not usable."""
        try:
            a = np.asarray(cloud, dtype=float)
        except (TypeError, ValueError):
            return np.zeros((0, 3)), "cloud is not numeric"
        if a.size == 0:
            return np.zeros((0, 3)), "empty cloud"
        if a.ndim != 2 or a.shape[1] != 3:
            return np.zeros((0, 3)), f"cloud must be (N, 3), got shape {a.shape}"
        finite = np.all(np.isfinite(a), axis=1)
        n_bad = int((~finite).sum())
        a = a[finite]
        x, y, z = a[:, 0], a[:, 1], a[:, 2]
        inside = (x > -0.15) & (x < self._D) & (np.abs(y) < self._W / 2) & (z > -0.005)
        inside &= z < self._H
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
        if len(a) < self.min_points:
            return a, f"only {len(a)} points{tail}"
        if len(a) > self.params.max_points:
            a = voxel_downsample(a, self._voxel).astype(float)
        return a, ""

    # ------------------------------------------------------------------ stage 1: candidates
    def _orientations(self, pts: NDArray[np.float64], s: ObjectState) -> list[_Orientation]:
        p = self.params
        out: list[_Orientation] = []
        th = float(s.theta)
        axes_yaw = [th, th + math.pi, th + math.pi / 2, th - math.pi / 2]
        centre = np.array([s.x, s.y, 0.0])
        max_dev = math.radians(p.max_approach_deg)
        # Horizontal approaches: along the box axes that point into the shelf, and along +x.
        if s.h >= p.min_side_height:
            yaws = [float(np.arctan2(math.sin(a), math.cos(a))) for a in axes_yaw]
            yaws = [a for a in yaws if abs(a) <= max_dev + 1e-9]
            if all(abs(a) > math.radians(p.min_yaw_separation_deg) for a in yaws):
                yaws.append(0.0)
            z_lo = self._finger_hx + p.shelf_clearance + p.floor_margin
            z_hi = max(z_lo, s.h - p.slide_top_margin)
            n_h = int((z_hi - z_lo) / p.slide_step + 1e-9) + 1
            heights = z_lo + p.slide_step * np.arange(n_h, dtype=float)
            for yaw in sorted(yaws, key=lambda a: (abs(a), a)):
                fam = "front" if abs(yaw) <= math.pi / 4 + 1e-9 else "side"
                if self._too_wide(pts, centre, tcp_frame(fam, yaw)):
                    continue
                out.append(
                    _Orientation(
                        fam,
                        yaw,
                        tcp_frame(fam, yaw),
                        centre,
                        -heights,
                        -s.h / 2,
                        max(s.h / 2, 1e-3),
                        -p.max_lateral,
                        p.max_lateral,
                    )
                )
        # Overhead: where the cell leaves room above the object, or over what is in front of it.
        need = (self._tip - self._zback) - self._pad_len
        room = self._H - s.h >= need
        front_part = bool(np.any(pts[:, 0] < -(self._wrist_radius + p.shelf_clearance)))
        if room or front_part:
            for yaw in (th, th + math.pi / 2):
                yaw = float(wrap_half_turn(yaw))
                R = tcp_frame("overhead", yaw)
                if self._too_wide(pts, centre, R):
                    continue
                px = (pts - centre) @ R[:, 0]
                sl, mid, half = self._slides_over(px)
                out.append(
                    _Orientation(
                        "overhead", yaw, R, centre, sl, mid, half, -p.max_lateral, p.max_lateral
                    )
                )
        # Edge: fingers closing vertically on the part that overhangs the front edge.
        over = pts[pts[:, 0] < -p.min_overhang]
        if len(over) >= self.min_points:
            yaws = [0.0]
            near = float(wrap_half_turn(th))
            near = near - math.copysign(math.pi / 2, near) if abs(near) > math.pi / 4 else near
            if abs(near) > math.radians(p.min_yaw_separation_deg):
                yaws.append(near)
            for yaw in yaws:
                R = tcp_frame("edge", yaw)
                px = (over - centre) @ R[:, 0]
                sl, mid, half = self._slides_over(px)
                out.append(_Orientation("edge", yaw, R, centre, sl, mid, half, 0.0, self._gap))
        return out

    def _too_wide(
        self, pts: NDArray[np.float64], centre: NDArray[np.float64], R: NDArray[np.float64]
    ) -> bool:
        """Prune an orientation whose cloud extent across the fingers exceeds the opening by more
        than ``box_slack``: no slice of it can fit (the cloud check is the real test)."""
        py = (pts - centre) @ R[:, 1]
        return float(np.ptp(py)) > self.opening + self.params.box_slack

    def _slides_over(self, px: NDArray[np.float64]) -> tuple[NDArray[np.float64], float, float]:
        """Slide positions centred on the extent of ``px``, ``edge_margin`` from its ends."""
        p = self.params
        lo, hi = float(px.min()), float(px.max())
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        room = max(0.0, half - min(p.edge_margin, half))
        n = int(room / p.slide_step + 1e-9)
        slides = mid + p.slide_step * np.arange(-n, n + 1, dtype=float)
        return slides, mid, max(half, 1e-3)

    # ------------------------------------------------------------------ stage 2: cloud check
    def _cloud_stage(
        self, pts: NDArray[np.float64], orients: list[_Orientation]
    ) -> tuple[_Candidates, int]:
        """Cloud-valid (ray, depth) poses of every orientation (see the module docstring).

        Per orientation the points are expressed in the TCP frame of the ray family and sorted
        along the slide axis; every slide (ray) is then a window of that order. The fingers of a
        ray are centred on the slice they close on (shift quantised to ``lateral_step``).

        The cloud shows only the surfaces seen from the front and above, so the object is taken to
        fill the column under every point down to the floor (a height field): a finger never passes
        behind a visible face into the unseen part of a box. For the slides of horizontal grasps
        (TCP ``x`` pointing down) a column meets a part's window iff the point is above the window's
        bottom, a prefix query; for edge grasps (``y`` up) it widens the height test; for overhead
        grasps (approach down) it changes nothing. Pad counts use the real points only.
        """
        p = self.params
        cc = p.cloud_clearance
        step = p.deepen_step
        tip, pad = self._tip, self._pad_len
        lo3, hi3 = self._cloud_lo - cc, self._cloud_hi + cc
        gap = self._gap - cc
        pw = self._pad_hw
        band = self._finger_hx + cc
        ql = p.lateral_step
        nb = p.neighbour_shift
        cand = _Candidates()
        n_poses = 0
        ray_base = 0
        for oi, o in enumerate(orients):
            P = (pts - o.base) @ o.R
            order = np.argsort(P[:, 0], kind="stable")
            xs, ys, zs = P[order, 0], P[order, 1], P[order, 2]
            N = len(xs)
            d0 = float(zs.min()) - tip - cc - 1e-6
            K = int((float(zs.max()) - tip + pad - d0) / step) + 1
            deltas = d0 + step * np.arange(K)
            s = o.slides
            J = len(s)
            n_poses += J * K
            col = o.vert == 0
            # Centre the fingers on the slice they close on.
            ymin = footprint_min(xs, ys, s - band, s + band, col)
            ymax = -footprint_min(xs, -ys, s - band, s + band, col)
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
            coll = np.full(len(sx), np.inf)
            for b in range(len(lo3)):
                m = (YU >= lo3[b, 1]) & (YB <= hi3[b, 1])
                vals = np.where(m, zs[None, :] - hi3[b, 2], np.inf)
                coll = np.minimum(coll, rows_min(xs, vals, gx, sx + lo3[b, 0], sx + hi3[b, 0], col))
            um = (YU >= -self._ymax - cc) & (YB <= self._ymax + cc)
            zfoot = rows_min(
                xs,
                np.where(um, zs[None, :], np.inf),
                grp,
                s - self._xmax - cc,
                s + self._xmax + cc,
                col,
            )
            counts, width = self._pad_counts(xs, ys, zs, sx, U[gx], gap, pw, d0, K)
            ok = (deltas[None, :] < coll[:, None]) & (counts >= self.min_points)
            if nb > 0:
                ok = ok[:J] & ok[J : 2 * J] & ok[2 * J :]
                counts, width = counts[:J], width[:J]
            jj, kk = np.nonzero(ok)
            if len(jj) == 0:
                ray_base += J
                continue
            # Pre-grasp back-off: fingertips approach_clearance before the cloud in the hand's
            # footprint.
            d = deltas[kk].astype(np.float64)
            zf = zfoot[jj]
            clear = np.where(np.isfinite(zf), zf - tip - p.approach_clearance, d)
            sl = s[jj]
            local = np.stack([sl, shift[jj], d], axis=1)
            cand.orient.append(oi)
            cand.ray.append(ray_base + jj)
            cand.pos.append(o.base + local @ o.R.T)
            cand.depth_k.append(kk)
            cand.depth.append(d)
            cand.count.append(counts[jj, kk])
            cand.width.append(width[jj])
            cand.backoff.append(np.maximum(d - clear, p.min_backoff))
            cand.centring.append(1.0 - np.minimum(1.0, np.abs(sl - o.slide_centre) / o.slide_half))
            ray_base += J
        return cand, n_poses

    def _pad_counts(
        self,
        xs: NDArray[np.float64],
        ys: NDArray[np.float64],
        zs: NDArray[np.float64],
        slides: NDArray[np.float64],
        shifts: NDArray[np.float64],
        gap: float,
        pw: float,
        d0: float,
        K: int,
    ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Points between the pads for every (slide, depth), (J, K), via difference arrays; and
        the width (lateral extent) of the slice between the pads per slide, (J,)."""
        p = self.params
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
        klo = np.ceil((z - self._tip - d0) / p.deepen_step - 1e-9).astype(np.int64)
        khi = np.floor((z - self._tip + self._pad_len - d0) / p.deepen_step + 1e-9).astype(np.int64)
        klo = np.clip(klo, 0, K)
        khi = np.clip(khi, -1, K - 1)
        v = khi >= klo
        n = J * (K + 1)
        flat = np.bincount(ray[v] * (K + 1) + klo[v], minlength=n) - np.bincount(
            ray[v] * (K + 1) + khi[v] + 1, minlength=n
        )
        return np.cumsum(flat.reshape(J, K + 1), axis=1)[:, :K], width

    # ------------------------------------------------------------------ stage 3: environment
    def _collision_stage(
        self,
        cand: _Candidates,
        orients: list[_Orientation],
        box: ObjectBox,
        obstacles: tuple[ObjectBox, ...],
    ) -> tuple[NDArray[np.bool_], dict[str, int]]:
        """Which cloud-valid candidates survive the shelf/obstacle check and the depth selection.

        The hand (inflated by ``shelf_clearance``) comes from outside the cell (``x < exit_x``).
        When the approach points into the shelf (``a_x >= 0.5``: front and edge grasps) it comes
        straight along the approach: every depth of a ray lies on one line, so the deepest
        collision-free depth is the first time of impact of the moving hand with any box, found
        exactly per ray (separating axes on the horizontal sections, the height ranges apart).
        Otherwise (side, overhead) it comes along ``-x`` to the pre-grasp and then along the
        approach: both sweeps are tested per candidate, the first one also against the object's
        own box. The space between the fingers at the grasp must be free of shelf boards and
        obstacles (else the fingers would close on them).
        """
        p = self.params
        sizes = [len(k) for k in cand.depth_k]
        C = int(sum(sizes))
        oi = np.concatenate([np.full(n, o) for o, n in zip(cand.orient, sizes, strict=True)])
        pos = np.concatenate(cand.pos)
        back = np.concatenate(cand.backoff)
        depth = np.concatenate(cand.depth)
        ray = np.concatenate(cand.ray)
        # Per orientation: part offsets (B, 3), horizontal axes, half extents (hand is a prism).
        ph = self._ph + p.shelf_clearance
        offs, e1s, e2s, h1s, h2s, hzs, gcs, ghs, axs = [], [], [], [], [], [], [], [], []
        for o in orients:
            i1, i2 = (i for i in range(3) if i != o.vert)
            offs.append(self._pc @ o.R.T)
            e1s.append(o.R[:2, i1])
            e2s.append(o.R[:2, i2])
            h1s.append(ph[:, i1])
            h2s.append(ph[:, i2])
            hzs.append(ph[:, o.vert])
            gcs.append(o.R @ self._gap_c)
            ghs.append([self._gap_h[i1], self._gap_h[i2], self._gap_h[o.vert]])
            axs.append(o.R[:, 2])
        off, e1, e2 = np.stack(offs)[oi], np.stack(e1s)[oi], np.stack(e2s)[oi]
        h1, h2, hz = np.stack(h1s)[oi], np.stack(h2s)[oi], np.stack(hzs)[oi]  # (C, B)
        a = np.stack(axs)[oi]
        # Static boxes: shelf boards, obstacles, the target's own box (side/overhead exits only).
        ob = [*obstacles, box]
        nsh = len(self._sc)
        nk = nsh + len(obstacles)
        oc = np.concatenate([self._sc, np.array([b.center for b in ob], float)])
        oh = np.concatenate([self._sh, np.array([b.half for b in ob], float)])
        yaws = np.array([0.0] * nsh + [b.yaw for b in ob])
        f1 = np.stack([np.cos(yaws), np.sin(yaws)], axis=1)
        f2 = np.stack([-np.sin(yaws), np.cos(yaws)], axis=1)
        names = [*self.shelf_names, *(["obstacle"] * len(obstacles)), "object"]
        oex = np.abs(f1) * oh[:, :1] + np.abs(f2) * oh[:, 1:2]
        o_lo = np.concatenate([oc[:, :2] - oex, oc[:, 2:] - oh[:, 2:]], axis=1)
        o_hi = np.concatenate([oc[:, :2] + oex, oc[:, 2:] + oh[:, 2:]], axis=1)
        ext_xy = np.abs(e1[:, None, :]) * h1[..., None] + np.abs(e2[:, None, :]) * h2[..., None]
        ext = np.concatenate([ext_xy, hz[..., None]], axis=2)  # (C, B, 3) world half extents
        bad = np.zeros(C, dtype=bool)
        hits: dict[str, int] = {}

        def count(ks: NDArray[np.intp], suffix: str = "") -> None:
            for k_i in ks:
                key = names[k_i] + suffix
                hits[key] = hits.get(key, 0) + 1

        # --- straight approaches: the first time of impact per ray
        straight = a[:, 0] >= 0.5
        if straight.any():
            ci = np.flatnonzero(straight)
            rays, first = np.unique(ray[ci], return_index=True)
            rc = ci[first]  # one representative candidate per ray
            r_of = np.searchsorted(rays, ray[ci])
            t_max = np.full(len(rays), -np.inf)
            np.maximum.at(t_max, r_of, depth[ci])
            ar = a[rc]
            c0 = (pos[rc] - depth[rc][:, None] * ar)[:, None, :] + off[rc]  # (Rn, B, 3) at t = 0
            ex_r = ext[rc]
            # the exit: the whole hand at x < exit_x
            t_exit = ((p.exit_x - c0[:, :, 0] - ex_r[:, :, 0]) / ar[:, None, 0]).min(axis=1)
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
            near = np.all(lo[:, :, None, :] <= o_hi[None, None, :nk], axis=3) & np.all(
                hi[:, :, None, :] >= o_lo[None, None, :nk], axis=3
            )
            ri, bi, ki = np.nonzero(near)
            t_in = time_of_impact(
                c0[ri, bi],
                ar[ri],
                e1[rc[ri]],
                e2[rc[ri]],
                h1[rc[ri], bi],
                h2[rc[ri], bi],
                hz[rc[ri], bi],
                oc[ki],
                f1[ki],
                f2[ki],
                oh[ki],
                t_exit[ri],
            )
            free_to = np.full(len(rays), np.inf)
            np.minimum.at(free_to, ri, t_in)
            blocked = depth[ci] >= free_to[r_of] - 1e-9
            bad[ci[blocked]] = True
            # name, per blocked candidate, the box met first on its ray
            if blocked.any():
                limit = np.isclose(t_in, free_to[ri])
                first_box = np.full(len(rays), -1)
                first_box[ri[limit]] = ki[limit]
                count(first_box[r_of[blocked]])
        # --- side and overhead: sweeps along -x to the pre-grasp, then along the approach
        two = np.flatnonzero(~straight)
        if len(two):
            pre = pos[two] - back[two][:, None] * a[two]
            xmax = (pre[:, None, 0] + off[two][:, :, 0] + ext[two][:, :, 0]).max(axis=1)
            L = np.maximum(0.0, xmax - p.exit_x)
            s_c = np.concatenate([two, two])
            s_start = np.concatenate([pos[two], pre])
            s_vec = np.concatenate([-back[two][:, None] * a[two], np.outer(L, [-1.0, 0.0, 0.0])])
            s_target = np.concatenate([np.zeros(len(two), bool), np.ones(len(two), bool)])
            c0 = s_start[:, None, :] + off[s_c]
            end = c0 + s_vec[:, None, :]
            lo = np.minimum(c0, end) - ext[s_c]
            hi = np.maximum(c0, end) + ext[s_c]
            # whole hand per sweep first, then the parts of the sweeps near a box
            near = np.all(lo.min(axis=1)[:, None, :] <= o_hi[None], axis=2) & np.all(
                hi.max(axis=1)[:, None, :] >= o_lo[None], axis=2
            )
            near[:, nk:] &= s_target[:, None]
            ps, pk = np.nonzero(near)
            part_near = np.all(lo[ps] <= o_hi[pk][:, None], axis=2) & np.all(
                hi[ps] >= o_lo[pk][:, None], axis=2
            )
            pi, bi = np.nonzero(part_near)
            si, ki = ps[pi], pk[pi]
            cs = s_c[si]
            hit = prism_hits(
                c0[si, bi],
                e1[cs],
                e2[cs],
                h1[cs, bi],
                h2[cs, bi],
                hz[cs, bi],
                s_vec[si],
                oc[ki],
                f1[ki],
                f2[ki],
                oh[ki],
            )
            bad[cs[hit]] = True
            count(ki[hit])
        # --- the space between the fingers must not close on a board or another object
        gc = pos + np.stack(gcs)[oi]
        gh = np.array(ghs)[oi]  # (C, 3): h1, h2, hz
        gex = np.abs(e1) * gh[:, :1] + np.abs(e2) * gh[:, 1:2]
        glo = np.concatenate([gc[:, :2] - gex, gc[:, 2:] - gh[:, 2:]], axis=1)
        ghi = np.concatenate([gc[:, :2] + gex, gc[:, 2:] + gh[:, 2:]], axis=1)
        gnear = np.all(glo[:, None] <= o_hi[None, :nk], axis=2) & np.all(
            ghi[:, None] >= o_lo[None, :nk], axis=2
        )
        gi, gk = np.nonzero(gnear)
        ghit = prism_hits(
            gc[gi],
            e1[gi],
            e2[gi],
            gh[gi, 0],
            gh[gi, 1],
            gh[gi, 2],
            np.zeros((len(gi), 3)),
            oc[gk],
            f1[gk],
            f2[gk],
            oh[gk],
        )
        bad[gi[ghit]] = True
        count(gk[ghit], " between the fingers")
        # --- keep the deepest keep_depths collision-free depths of each ray
        k = np.concatenate(cand.depth_k)
        free = np.flatnonzero(~bad)
        order = free[np.lexsort((-k[free], ray[free]))]
        keep = np.zeros(C, dtype=bool)
        if len(order):
            r_sorted = ray[order]
            first_of = np.concatenate([[True], r_sorted[1:] != r_sorted[:-1]])
            start = np.maximum.accumulate(np.where(first_of, np.arange(len(order)), 0))
            rank = np.arange(len(order)) - start
            keep[order[rank < p.keep_depths]] = True
        return keep, hits

    @staticmethod
    def _collision_reason(n: int, hits: dict[str, int], n_obstacles: int) -> str:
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

    # ------------------------------------------------------------------ results and reach
    def _build_grasps(
        self, cand: _Candidates, orients: list[_Orientation], keep: NDArray[np.bool_]
    ) -> list[Grasp]:
        sizes = [len(k) for k in cand.depth_k]
        fam_idx = np.concatenate(
            [
                np.full(n, FAMILIES.index(orients[o].family))
                for o, n in zip(cand.orient, sizes, strict=True)
            ]
        )
        oidx = np.concatenate([np.full(n, o) for o, n in zip(cand.orient, sizes, strict=True)])
        pos = np.concatenate(cand.pos)
        count = np.concatenate(cand.count)
        width = np.concatenate(cand.width)
        back = np.concatenate(cand.backoff)
        centring = np.concatenate(cand.centring)
        ray = np.concatenate(cand.ray)
        k = np.concatenate(cand.depth_k)
        support = np.minimum(1.0, count / (2.0 * self.min_points))
        bonus = np.array([_FAMILY_BONUS[FAMILIES[f]] for f in fam_idx])
        score = np.round(support + 0.5 * centring + bonus, 9)
        sel = np.flatnonzero(keep)
        order = sel[np.lexsort((-k[sel], ray[sel], fam_idx[sel], -score[sel]))]
        rots = [tuple(tuple(row) for row in o.R.tolist()) for o in orients]
        out: list[Grasp] = []
        for i in order:
            R = orients[int(oidx[i])].R
            rot = rots[int(oidx[i])]
            pose = Pose(tuple(pos[i].tolist()), rot)
            pre = Pose(tuple((pos[i] - back[i] * R[:, 2]).tolist()), rot)
            out.append(
                Grasp(
                    pose,
                    FAMILIES[int(fam_idx[i])],
                    float(width[i]),
                    int(count[i]),
                    pre,
                    float(score[i]),
                    int(ray[i]),
                )
            )
        return out

    def _twins(self, g: Grasp) -> list[tuple[Pose, Pose]]:
        """The grasp and (if ``try_flipped``) its twin turned by pi about the approach."""
        pre = g.pregrasp if g.pregrasp is not None else g.pose
        out = [(g.pose, pre)]
        if self.params.try_flipped:
            out.append(
                (
                    Pose.from_matrix(g.pose.p, g.pose.R @ _FLIP),
                    Pose.from_matrix(pre.p, pre.R @ _FLIP),
                )
            )
        return out

    def _reach_key(self, g: Grasp) -> tuple[int, ...]:
        p = self.params
        qp, qa = p.reach_position_quantum, math.radians(p.reach_angle_quantum_deg)
        R = g.pose.R
        fam = FAMILIES.index(g.family)
        axis = R[:, 1] if g.family == "overhead" else R[:, 2]
        yaw = math.atan2(axis[1], axis[0])
        pre = g.pregrasp if g.pregrasp is not None else g.pose
        back = float(np.linalg.norm(g.pose.p - pre.p))
        x, y, z = g.pose.position
        return (
            fam,
            round(yaw / qa),
            round(x / qp),
            round(y / qp),
            round(z / 0.001),
            round(back / qp),
        )

    def _reach(
        self, key: tuple[int, ...], obstacles: tuple[ObjectBox, ...], obs_key: tuple[int, ...]
    ) -> Reach:
        """The arm's answer at the pose a key stands for (memoised; computed at that pose)."""
        assert self.arm is not None
        p = self.params
        self.stats["reach_queries"] += 1
        memo_key = (*key, *obs_key)
        hit = self._reach_memo.get(memo_key)
        if hit is not None:
            self.stats["reach_memo_hits"] += 1
            return hit
        qp, qa = p.reach_position_quantum, math.radians(p.reach_angle_quantum_deg)
        R = tcp_frame(FAMILIES[key[0]], key[1] * qa)
        pos = np.array([key[2] * qp, key[3] * qp, key[4] * 0.001])
        back = key[5] * qp
        r = Reach(False, "no pose tried")
        # The twin turned by pi about the approach is tried first: on the D1 grid it is
        # reachable for 86% of the front grasps against 74% for the canonical frame.
        for flip in [_FLIP, np.eye(3)] if p.try_flipped else [np.eye(3)]:
            Rf = R @ flip
            r = self.arm.reach_hand(
                Pose.from_matrix(pos, Rf),
                opening=self.opening,
                approach=[Pose.from_matrix(pos - back * Rf[:, 2], Rf)] if p.reach_pregrasp else (),
                obstacles=obstacles,
            )
            if r.ok:
                break
        self._reach_memo[memo_key] = r
        return r

    @staticmethod
    def _along(g: Grasp) -> float:
        """How deep the grasp is along its approach (for picking a ray's deepest grasp)."""
        return float(g.pose.p @ g.pose.R[:, 2])

    def _reach_stage(
        self, grasps: list[Grasp], obstacles: tuple[ObjectBox, ...]
    ) -> tuple[list[Grasp], str]:
        """Grasps the arm reaches (IK + arm collision at grasp and pre-grasp), memoised."""
        p = self.params
        obs_key = tuple(
            round(v / 0.001) for b in obstacles for v in (*b.center, b.yaw * 1000, *b.half)
        )
        out: list[Grasp] = []
        first_reason = ""
        checked = grasps[: p.max_reach_checks]
        # One query per ray (its deepest grasp) when reach_per_ray: depths differ by <= 1 cm.
        rep: dict[int, Grasp] = {}
        if p.reach_per_ray:
            for g in checked:
                r0 = rep.get(g.ray)
                if r0 is None or self._along(g) > self._along(r0):
                    rep[g.ray] = g
        answers: dict[int, Reach] = {}
        for g in checked:
            if p.reach_per_ray and g.ray in answers:
                r = answers[g.ray]
                if r.ok:
                    out.append(g)
                continue
            r = self._reach(self._reach_key(rep.get(g.ray, g)), obstacles, obs_key)
            answers[g.ray] = r
            if r.ok:
                out.append(g)
            elif not first_reason:
                first_reason = r.reason
        n = len(checked)
        return out, f"none of {n} grasps reachable by the arm (first: {first_reason})"
