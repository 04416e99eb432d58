"""The reach stage: which grasps the arm reaches (:class:`Reachability`), and the motion plan that
confirms one.

:meth:`ArmModel.reach_hand` (IK + arm collision) at the grasp with the pre-grasp as approach,
memoised on the pose rounded to ``reach_position_quantum`` / ``reach_angle_quantum_deg`` and
computed at the rounded pose, so the answers do not depend on the order of the queries.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from typing import overload

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.forked import CAN_FORK, run_shares
from toolgrasp_cli.geometry import Pose
from toolgrasp_cli.grasping.grasp import FAMILIES, Grasp, GraspResult, tcp_rows
from toolgrasp_cli.grasping.params import GraspParams
from toolgrasp_cli.grasping.ranking import Ranked
from toolgrasp_cli.world.robot import ArmModel, HandQuery, ObjectBox, Reach

_FLIP = np.diag([-1.0, -1.0, 1.0])
"""A turn by pi about the approach: the same grasp for a symmetric parallel gripper."""

PLAN_RETRY_FACTOR = 4.0
"""The budget of :meth:`Reachability.plan`'s retry, as a multiple of its first pass's (a
measured narrow way in took RRT-Connect 24,000-121,000 checks over six seeds, median 55,000,
against the first pass's 30,000)."""


REACH_SPLIT_MIN = 64
"""Poses a worker process must have to compute before the reach stage forks it
(:attr:`Reachability.workers`): a fork of a planner's process took 4-13 ms here, a pose's
answer about half a millisecond."""


class Reachability:
    """The arm's answers on grasps, memoised on quantised poses (and the obstacles).

    ``workers`` > 1: the poses a call has to compute are dealt to that many processes, this
    one and forked copies of it (:func:`~toolgrasp_cli.forked.run_shares`), at least
    :data:`REACH_SPLIT_MIN` each. A pose's answer does not depend on which others are asked
    with it, so the answers, and the memo, are those of one process. For a process that is the
    only work on its cores (a planner in the foreground); worker processes of a parallel run
    keep 1 (``docs/design.md``, "The reach stage over the cores")."""

    def __init__(
        self, arm: ArmModel, params: GraspParams, opening: float, *, workers: int = 1
    ) -> None:
        self.arm = arm
        self.params = params
        self.opening = opening
        self.workers = max(1, int(workers))
        self._memo: dict[tuple[int, ...], Reach] = {}
        self.stats = {"reach_queries": 0, "reach_memo_hits": 0}
        """Queries asked, and how many the memo answered."""

    def clear(self) -> None:
        """Forget every memoised answer (the statistics stay)."""
        self._memo.clear()

    @property
    def memo(self) -> Mapping[tuple[int, ...], Reach]:
        """The memoised answers, by quantised pose and obstacles (read only)."""
        return self._memo

    def remember(self, answers: Mapping[tuple[int, ...], Reach]) -> None:
        """Take ``answers`` (another :meth:`memo`'s, e.g. a worker process's) into the memo.
        Safe with the answers of any other evaluator of the same world, grasp parameters and
        arm clearance: an answer is computed at the quantised pose its key stands for,
        whatever else was asked."""
        for key, r in answers.items():
            self._memo.setdefault(key, r)

    def filter(
        self, grasps: list[Grasp], obstacles: tuple[ObjectBox, ...]
    ) -> tuple[list[Grasp], str]:
        """Grasps the arm reaches (IK + arm collision at grasp and pre-grasp), in their order, and
        why none is when none is."""
        out, reason = self.filter_many([grasps], obstacles)[0]
        return out, reason

    def filter_many(
        self, lists: Sequence[list[Grasp]], obstacles: tuple[ObjectBox, ...]
    ) -> list[tuple[list[Grasp], str]]:
        """:meth:`filter` of several grasp lists among the same obstacles (e.g. a plan tree's
        states), with the same answers and memo; the arm's IK for all of them runs as one batch
        (:meth:`ArmModel.reach_hands`)."""
        p = self.params
        obs_key = _obstacle_key(obstacles)
        asked = [self._asked(grasps) for grasps in lists]
        answers = self._reach_all([k for keys in asked for k in keys], obstacles, obs_key)
        results: list[tuple[list[Grasp], str]] = []
        for grasps, keys in zip(lists, asked, strict=True):
            checked = grasps[: p.max_reach_checks]
            by_ray: dict[int, Reach] = {}
            todo = iter(keys)
            kept: list[Grasp] = []
            first_reason = ""
            for g in checked:
                if p.reach_per_ray and g.ray in by_ray:
                    if by_ray[g.ray].ok:
                        kept.append(g)
                    continue
                r = answers[(*next(todo), *obs_key)]
                by_ray[g.ray] = r
                if r.ok:
                    kept.append(g)
                elif not first_reason:
                    first_reason = r.reason
            n = len(checked)
            results.append(
                (kept, f"none of {n} grasps reachable by the arm (first: {first_reason})")
            )
        return results

    def any_many(
        self, lists: Sequence[list[Grasp]], obstacles: tuple[ObjectBox, ...]
    ) -> list[bool]:
        """Whether :meth:`filter_many` would keep a grasp of each list, asking the arm only
        until one is reachable: the lists' poses go in rounds, the first of each list, then
        the next two, four, ... of the lists not yet answered (each round one IK batch).

        Why: ``p_grasp`` needs only whether each sampled state has a grasp, and most
        graspable states have their first pose reachable, so a sample costs one reach query
        instead of one a ray. The answers are those of :meth:`filter_many` (a pose's answer
        does not depend on which others are asked, or when).
        """
        return self.any_asked([self._asked(grasps) for grasps in lists], obstacles)

    def any_asked(
        self, asked: Sequence[Sequence[tuple[int, ...]]], obstacles: tuple[ObjectBox, ...]
    ) -> list[bool]:
        """:meth:`any_many` of the quantised poses each list asks, in order (:meth:`_asked`,
        or :meth:`asked_of` without the grasps built)."""
        obs_key = _obstacle_key(obstacles)
        found = [False] * len(asked)
        start = [0] * len(asked)
        todo = [i for i, keys in enumerate(asked) if keys]
        size = 1
        while todo:
            chunks = {i: asked[i][start[i] : start[i] + size] for i in todo}
            answers = self._reach_all([k for i in todo for k in chunks[i]], obstacles, obs_key)
            left = []
            for i in todo:
                if any(answers[(*k, *obs_key)].ok for k in chunks[i]):
                    found[i] = True
                    continue
                start[i] += size
                if start[i] < len(asked[i]):
                    left.append(i)
            todo, size = left, 2 * size
        return found

    def asked_of(self, ranked: Ranked) -> Sequence[tuple[int, ...]]:
        """:meth:`_asked` of the grasps a state's ranked candidates make
        (:class:`~toolgrasp_cli.grasping.ranking.Ranked`), building only the grasps it asks:
        one a ray (its deepest among the first ``max_reach_checks``) when ``reach_per_ray``,
        in the order the rays first appear; each pose made when it is first read
        (:meth:`any_asked` reads the first, then the next two, four ...). Why: ``p_grasp``'s
        samples need only whether one pose is reachable, and building every grasp cost more
        than asking."""
        p, cand = self.params, ranked.cand
        checked = ranked.rows[: p.max_reach_checks]
        if p.reach_per_ray and len(checked):
            rays = cand.ray[checked]
            approach = ranked.approach[cand.orient[checked]]
            along = np.einsum("ij,ij->i", cand.pos[checked], approach)
            # per ray the deepest, the first in rank order among equals; rays by first rank
            by_ray = np.lexsort((np.arange(len(checked)), -along, rays))
            head = np.concatenate([[True], rays[by_ray][1:] != rays[by_ray][:-1]])
            rep = by_ray[head]  # one per ray, by ray number
            _, first = np.unique(rays, return_index=True)
            checked = checked[rep[np.argsort(first, kind="stable")]]
        return _AskedPoses(self, ranked, checked)

    def _representatives(self, grasps: Sequence[Grasp]) -> dict[int, Grasp]:
        """Each ray's deepest grasp among ``grasps`` (the first of equals), by ray; none
        unless ``reach_per_ray``."""
        rep: dict[int, Grasp] = {}
        if self.params.reach_per_ray:
            for g in grasps:
                r0 = rep.get(g.ray)
                if r0 is None or _along(g) > _along(r0):
                    rep[g.ray] = g
        return rep

    def _asked(self, grasps: list[Grasp]) -> list[tuple[int, ...]]:
        """The quantised poses a list of grasps asks, in the order a one-by-one pass asks
        them: one per ray (its deepest grasp) when ``reach_per_ray`` (depths differ by at most
        1 cm), of the first ``max_reach_checks`` grasps."""
        p = self.params
        checked = grasps[: p.max_reach_checks]
        rep = self._representatives(checked)
        keys, seen = [], set()
        for g in checked:
            if p.reach_per_ray and g.ray in seen:
                continue
            seen.add(g.ray)
            keys.append(self._key(rep.get(g.ray, g)))
        return keys

    def plan(
        self,
        result: GraspResult,
        *,
        timeout: float = 2.0,
        retry_timeout: float | None = None,
    ) -> tuple[Grasp, list[tuple[float, ...]]] | None:
        """The first grasp of ``result`` (best first, at most ``confirm_max``) with a full
        RRT-Connect plan from home, and its joint path (home -> pre-grasp -> grasp); or None.

        Per grasp: IK at the exact grasp and pre-grasp, then RRT-Connect from home to the
        pre-grasp with the object's box as an obstacle (so the arm does not sweep through it); the
        last segment, pre-grasp to grasp, is a straight line in joint space that the reach
        query checked for collisions at its ends and ``[robot] approach_checks`` inner points,
        and along which it checked that the TCP keeps to the straight approach
        (docs/design.md). The box is an obstacle only where it leaves both
        ends of the transit free (below). Where no grasp is reached at its exact pose, the
        solutions at the quantised poses that ``g`` counted are planned instead
        (:meth:`_reached`).

        When no grasp has a plan within ``timeout``, the first one the arm reached is planned
        once more within ``retry_timeout`` (default ``PLAN_RETRY_FACTOR`` times ``timeout``;
        both are budgets of validity checks, :meth:`ArmModel.plan_to`; a ``retry_timeout`` no
        larger than ``timeout`` means no retry). Why: a narrow way in, such as a tall pouch
        standing against a wall, can take RRT-Connect several times the usual budget, while
        the arm is known to reach the grasp and its pre-grasp collision free; without the
        retry such a state with ``g > 0`` failed for want of a plan. Every grasp planned in the
        first pass is planned as before: the retry only answers where the first pass found
        nothing.
        """
        retry = PLAN_RETRY_FACTOR * timeout if retry_timeout is None else retry_timeout
        extra = (result.object_box,) if result.object_box is not None else ()
        # The hand at home waits some 6 cm in front of the cell: the box of an object that
        # sticks out over the front edge (tipped there, or pulled out) may reach it, and with
        # the box as an obstacle every transit would start in collision, so no grasp could be
        # planned however free the way. As for a pre-grasp inside the box (below), the box is
        # then no obstacle of the transit; the physical grasp tells whether the grasp holds.
        if extra and self.arm.is_free(self.arm.home(), obstacles=extra):
            extra = ()

        def transit(
            r: Reach, box: tuple[ObjectBox, ...], budget: float
        ) -> list[tuple[float, ...]] | None:
            """Home to the pre-grasp of ``r`` among the obstacles and ``box``, within ``budget``."""
            return self.arm.plan_to(
                r.joints[1], obstacles=(*result.obstacles, *box), timeout=budget, seed=0
            )

        first: tuple[Grasp, Reach, tuple[ObjectBox, ...]] | None = None
        for g, r in self._reached(result):
            # The box of a non-prism (the duck on its card) is loose: a pre-grasp whose
            # fingertips stop short of the cloud may still lie inside it. Then the box
            # cannot be an obstacle of the transit (its goal would be in collision); the
            # last segment from the pre-grasp is the approach the reach query checked.
            box = extra if not self.arm.is_free(r.joints[1], obstacles=extra) else ()
            path = transit(r, box, timeout)
            if path is not None:
                return g, [*path, r.joints[0]]
            if first is None:
                first = (g, r, box)
        if first is None or retry <= timeout:
            return None
        g, r, blocking = first
        path = transit(r, blocking, retry)
        return None if path is None else (g, [*path, r.joints[0]])

    def _reached(self, result: GraspResult) -> Iterator[tuple[Grasp, Reach]]:
        """The arm's solutions that :meth:`plan` tries for the first ``confirm_max`` grasps of
        ``result``, best first, each asked only when the one before it is refused: at each
        grasp's exact pose (and its twin), and where no exact pose is reached, the answers
        ``g`` counted them by.

        Why the second: ``g`` asks the arm at quantised poses (up to half a quantum from the
        candidate: 5 mm a coordinate, 1 degree), and near a wall the approach can be free at
        the quantised pose and sweep the forearm into the wall at the exact one. Then every
        grasp counted was refused for want of a motion plan, the state graspable by ``g`` and
        not by the robot (D2's t7, the cat-food pouch against the left wall, after two a3
        pushes: 33 grasps, all five tried refused at their exact poses). The quantised
        solution is the one the arm was checked at, its approach included, so the robot
        executes what ``g`` counted; the physical grasp decides whether it holds. Such a
        solution comes with the grasp ``g`` asked (its ray's deepest), whose pose it reaches
        to within the quantum. Where an exact pose is reached nothing changes."""
        p, obstacles = self.params, result.obstacles
        head = result.grasps[: p.confirm_max]
        exact = False
        for g in head:
            for pose, pre in self._twins(g):
                r = self.arm.reach_hand(
                    pose, opening=self.opening, approach=[pre], obstacles=obstacles
                )
                if r.ok and len(r.joints) >= 2:
                    exact = True
                    yield g, r
        if exact:
            return
        # the pose g asked for each grasp: its ray's deepest when reach_per_ray
        rep = self._representatives(result.grasps[: p.max_reach_checks])
        asked = [rep.get(g.ray, g) for g in head]
        keys = [self._key(g) for g in asked]
        obs_key = _obstacle_key(obstacles)
        answers = self._reach_all(keys, obstacles, obs_key)
        seen: set[tuple[int, ...]] = set()
        for g, key in zip(asked, keys, strict=True):
            r = answers[(*key, *obs_key)]
            if key not in seen and r.ok and len(r.joints) >= 2:
                seen.add(key)
                yield g, r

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

    def _key(self, g: Grasp) -> tuple[int, ...]:
        """The quantised pose a grasp is asked at: family, azimuth, position, back-off (on the
        pose's own floats: a plan tree's states ask thousands, and arrays of three numbers cost
        numpy more than the arithmetic)."""
        p = self.params
        qp, qa = p.reach_position_quantum, math.radians(p.reach_angle_quantum_deg)
        R = g.pose.rotation
        fam = FAMILIES.index(g.family)
        axis = 1 if g.family == "overhead" else 2  # the column whose azimuth is the grasp's
        yaw = math.atan2(R[1][axis], R[0][axis])
        pre = g.pregrasp if g.pregrasp is not None else g.pose
        back = math.dist(g.pose.position, pre.position)
        x, y, z = g.pose.position
        return (
            fam,
            round(yaw / qa),
            round(x / qp),
            round(y / qp),
            round(z / 0.001),
            round(back / qp),
        )

    def _reach_all(
        self,
        keys: list[tuple[int, ...]],
        obstacles: tuple[ObjectBox, ...],
        obs_key: tuple[int, ...],
    ) -> dict[tuple[int, ...], Reach]:
        """The arm's answers at the poses the keys stand for (memoised; computed at those poses),
        by memo key. A pose is tried as the twin turned by pi about the approach first: on the
        D1 grid it is reachable for 86% of the front grasps against 74% for the canonical frame.
        """
        found: dict[tuple[int, ...], Reach] = {}
        missing: dict[tuple[int, ...], None] = {}  # in the order first asked
        for key in keys:
            self.stats["reach_queries"] += 1
            memo_key = (*key, *obs_key)
            hit = self._memo.get(memo_key, found.get(memo_key))
            if hit is not None or memo_key in missing:
                self.stats["reach_memo_hits"] += 1
                if hit is not None:
                    found[memo_key] = hit
                continue
            missing[memo_key] = None
        todo = list(missing)
        # (without a fork the shares would run one after the other, as smaller IK batches)
        n = max(1, min(self.workers, len(todo) // REACH_SPLIT_MIN)) if CAN_FORK else 1
        computed: dict[tuple[int, ...], Reach] = {}
        # every n-th pose to each process (one share: this process alone); their costs come
        # out about even
        shares = [todo[i::n] for i in range(n)]
        for part in run_shares(lambda ks: self._compute(ks, obstacles), shares):
            computed.update(part)
        for key in todo:  # in the order first asked, as one process fills it
            found[key] = computed[key]
        for key in found:
            self._memo.setdefault(key, found[key])
        return found

    def _compute(
        self, keys: list[tuple[int, ...]], obstacles: tuple[ObjectBox, ...]
    ) -> dict[tuple[int, ...], Reach]:
        """The arm's answers at the poses the memo keys ``keys`` stand for, each computed
        there, every one of them asked (none is in the memo)."""
        p = self.params
        found: dict[tuple[int, ...], Reach] = {}
        missing = dict.fromkeys(keys)
        qp, qa = p.reach_position_quantum, math.radians(p.reach_angle_quantum_deg)
        for flipped in [True, False] if p.try_flipped else [False]:
            if not missing:  # every pose not reached yet, in the next frame
                break
            queries = []
            for key in missing:
                # on Python floats (the arm computes at the pose its key stands for, so only
                # the quantised pose matters; numpy arrays of each cost more than this)
                R = tcp_rows(FAMILIES[key[0]], key[1] * qa)
                if flipped:  # _FLIP: x and y turned over, the approach kept
                    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = R
                    R = ((-a0, -a1, a2), (-b0, -b1, b2), (-c0, -c1, c2))
                pos = (key[2] * qp, key[3] * qp, key[4] * 0.001)
                back = key[5] * qp  # the pre-grasp: backed off along the approach, R's z
                start = (pos[0] - back * R[0][2], pos[1] - back * R[1][2], pos[2] - back * R[2][2])
                pre = (Pose(start, R),) if p.reach_pregrasp else ()
                queries.append(HandQuery(Pose(pos, R), self.opening, pre))
            replies = self.arm.reach_hands(queries, obstacles)
            for key, r in zip(missing, replies, strict=True):
                found[key] = r
            missing = {k: None for k, r in zip(missing, replies, strict=True) if not r.ok}
        return found


class _AskedPoses(Sequence[tuple[int, ...]]):
    """The quantised poses of some ranked candidate rows (:meth:`Reachability.asked_of`),
    each made (its grasp built, its key taken) when it is first read."""

    def __init__(self, reach: Reachability, ranked: Ranked, rows: NDArray[np.intp]) -> None:
        self._reach, self._ranked, self._rows = reach, ranked, rows
        self._keys: list[tuple[int, ...]] = []

    def __len__(self) -> int:
        return len(self._rows)

    def _upto(self, n: int) -> None:
        """Make the first ``n`` poses (at most all)."""
        have = len(self._keys)
        if n > have:
            grasps = self._ranked.grasps(self._rows[have:n])
            self._keys += [self._reach._key(g) for g in grasps]

    @overload
    def __getitem__(self, i: int) -> tuple[int, ...]: ...
    @overload
    def __getitem__(self, i: slice) -> list[tuple[int, ...]]: ...
    def __getitem__(self, i: int | slice) -> tuple[int, ...] | list[tuple[int, ...]]:
        if isinstance(i, slice):
            _, stop, step = i.indices(len(self))
            self._upto(len(self) if step < 0 else stop)
            return self._keys[i]
        self._upto(len(self) if i < 0 else i + 1)
        return self._keys[i]


def _obstacle_key(obstacles: tuple[ObjectBox, ...]) -> tuple[int, ...]:
    """The obstacles as part of a memo key (positions and sizes to 1 mm, yaw to 1 urad)."""
    return tuple(round(v / 0.001) for b in obstacles for v in (*b.center, b.yaw * 1000, *b.half))


def _along(g: Grasp) -> float:
    """How deep the grasp is along its approach (for picking a ray's deepest grasp)."""
    (x, y, z), R = g.pose.position, g.pose.rotation
    return x * R[0][2] + y * R[1][2] + z * R[2][2]
