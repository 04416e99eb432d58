"""The grasp evaluator (:class:`GraspEvaluator`): ``g(s)`` of a cloud, as the stages of the
package composed in order (see :mod:`toolgrasp_cli.grasping`)."""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolgrasp_cli.config import WorldConfig
from toolgrasp_cli.grasping.candidates import Candidates, Orientation, orientations
from toolgrasp_cli.grasping.cloud import CloudFrame, RayMemo, clean_cloud, cloud_check
from toolgrasp_cli.grasping.environment import Environment
from toolgrasp_cli.grasping.grasp import FAMILIES, Grasp, GraspResult
from toolgrasp_cli.grasping.hand import HandModel
from toolgrasp_cli.grasping.params import GraspParams
from toolgrasp_cli.grasping.ranking import Ranked, ranked_grasps
from toolgrasp_cli.grasping.reach import Reachability
from toolgrasp_cli.perception import fit_box
from toolgrasp_cli.state import ObjectState
from toolgrasp_cli.world.robot import ArmModel, ObjectBox, Reach

_BATCH = 256
"""States whose reach stage :meth:`GraspEvaluator.evaluate_many` runs as one batch: a plan
tree's 111 at once; bounds what a long batch (e.g. p_grasp's sampled states) holds."""


_Staged = tuple[list[Grasp], int, int, int, ObjectBox]
"""What the reach stage needs of a cloud: its ranked grasps and the counts of its result
(poses, cloud-, shelf-admitted) and its box."""

CloudItem = tuple[ArrayLike, ObjectState | None] | tuple[ArrayLike, ObjectState | None, CloudFrame]
"""A cloud to evaluate and its box (None: fitted), and optionally the frame it is a rigid copy
in (:class:`~toolgrasp_cli.grasping.cloud.CloudFrame`: its cloud stage may come from the
memo)."""

Staged = GraspResult | _Staged
"""A state after the stages before the arm's: a final result (no grasp left), or what the
reach stage needs (:meth:`GraspEvaluator.staged_many`)."""

_Checked = tuple[Candidates, list[Orientation], ObjectBox, int, NDArray[np.bool_]]
"""A cloud after the environment stage: its candidates, their orientations, its box, the
poses examined and which candidates the stage keeps."""


def _chunks(clouds: Iterable[CloudItem]) -> Iterator[list[CloudItem]]:
    """``clouds`` ``_BATCH`` at a time, drawn lazily (a tree's moved clouds are made as read)."""
    it = iter(clouds)
    while chunk := list(itertools.islice(it, _BATCH)):
        yield chunk


class GraspEvaluator:
    """Counts the grasps on an object's cloud in the shelf: ``g(s) = evaluate(cloud).count``.

    Holds the shelf geometry and the hand model (built once) and, with an arm, a memo of
    reachability answers on quantised poses; no simulation state of its own. ``reach_workers``:
    the processes the arm's reach stage may spread a batch over (:class:`Reachability
    <toolgrasp_cli.grasping.reach.Reachability>`; the same answers, 1 in a worker process).
    """

    def __init__(
        self,
        world: WorldConfig,
        arm: ArmModel | None = None,
        *,
        params: GraspParams | None = None,
        reach_workers: int = 1,
    ) -> None:
        self.world = world
        self.arm = arm
        p = params if params is not None else world.grasping
        if arm is not None and getattr(arm, "margin", 0.0) > p.shelf_clearance:
            # the hand keeps the arm model's margin, so that the two checks agree
            p = p.model_copy(update={"shelf_clearance": float(arm.margin)})
        self.params = p
        self.hand = HandModel.of(world, p)
        """The hand's boxes in the TCP frame, at the approach opening."""
        self.opening = self.hand.opening
        self._voxel = float(world.perception.voxel)
        self.min_points = p.contact_points(world.perception.voxel)
        """Cloud points needed between the pads."""
        self.environment = Environment(world.shelf, self.hand, p)
        self._reach = (
            Reachability(arm, p, self.opening, workers=reach_workers) if arm is not None else None
        )
        self._rays: RayMemo = {}
        """The cloud stage of box-fixed orientations on rigid copies (:class:`CloudFrame`)."""

    @property
    def stats(self) -> dict[str, int]:
        """Reachability queries asked and answered by the memo (zeros without an arm)."""
        if self._reach is None:
            return {"reach_queries": 0, "reach_memo_hits": 0}
        return self._reach.stats

    @property
    def reach_memo(self) -> Mapping[tuple[int, ...], Reach]:
        """The arm's memoised answers on grasp poses (:attr:`Reachability.memo`; empty without
        an arm): what another evaluator of the same world may :meth:`remember`."""
        return {} if self._reach is None else self._reach.memo

    def remember(self, answers: Mapping[tuple[int, ...], Reach]) -> None:
        """Take another evaluator's :attr:`reach_memo` into this one's (nothing without an
        arm); the answers are the same either way, only fewer are computed."""
        if self._reach is not None:
            self._reach.remember(answers)

    def clear_memo(self) -> None:
        """Forget the memoised reachability answers, the arm's own included, and the cloud
        stages of rigid copies (a benchmark's cold start)."""
        self._rays.clear()
        if self._reach is not None:
            self._reach.clear()
        if self.arm is not None:
            self.arm.clear_cache()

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
        to, :func:`~toolgrasp_cli.grasping.predicted.moved_state`); otherwise it is fitted
        (:func:`fit_box`).
        """
        return self.evaluate_many([(cloud, state)], obstacles)[0]

    def evaluate_many(
        self,
        clouds: Iterable[CloudItem],
        obstacles: Sequence[ObjectBox] = (),
    ) -> list[GraspResult]:
        """:meth:`evaluate` of several (cloud, state) pairs among the same ``obstacles``, with
        the same results: the arm's reach stage runs once for all of them, its IK batched
        (:meth:`Reachability.filter_many <toolgrasp_cli.grasping.reach.Reachability.filter_many>`)
        (e.g. the 111 states of a plan tree)."""
        obstacles = tuple(obstacles)
        out: list[GraspResult] = []
        for staged in self._staged_chunks(clouds, obstacles):
            out += self._reached(staged, obstacles)
        return out

    def staged_many(
        self,
        clouds: Iterable[CloudItem],
        obstacles: Sequence[ObjectBox] = (),
    ) -> list[Staged]:
        """The stages before the arm's of each (cloud, state), for :meth:`reached_many` to
        finish on any subset: a caller that needs the exact ``g`` of only some states (the
        planner's best nodes) learns from :meth:`count_bound` what the others could at most
        be, without their IK."""
        obstacles = tuple(obstacles)
        return [s for chunk in self._staged_chunks(clouds, obstacles) for s in chunk]

    def reached_many(
        self, staged: Sequence[Staged], obstacles: Sequence[ObjectBox] = ()
    ) -> list[GraspResult]:
        """The results of :meth:`staged_many`'s states (the same as :meth:`evaluate_many`'s:
        a pose's reach does not depend on which others are asked), the arm's IK batched."""
        return self._reached(list(staged), tuple(obstacles))

    def count_bound(self, staged: Staged) -> int:
        """The most grasps the arm's stage can leave of a staged state: its ranked grasps up
        to ``max_reach_checks`` (0 when an earlier stage left none)."""
        if isinstance(staged, GraspResult):
            return staged.count
        return min(len(staged[0]), self.params.max_reach_checks)

    def graspable_many(
        self,
        clouds: Iterable[CloudItem],
        obstacles: Sequence[ObjectBox] = (),
    ) -> list[bool]:
        """``[r.graspable for r in evaluate_many(clouds, obstacles)]``, the arm asked only
        until each cloud has a reachable grasp
        (:meth:`Reachability.any_many <toolgrasp_cli.grasping.reach.Reachability.any_many>`):
        the stages before the arm's run in full, the arm's answers are the same."""
        obstacles = tuple(obstacles)
        out: list[bool] = []
        for chunk in _chunks(clouds):
            checked = self._checked_many(chunk, obstacles)
            if self._reach is None:
                out += [not isinstance(c, GraspResult) for c in checked]
                continue
            # the poses each state asks, without building its grasps (Reachability.asked_of)
            asked = [
                self._reach.asked_of(Ranked.of(c[0], c[1], c[4], self.min_points))
                for c in checked
                if not isinstance(c, GraspResult)
            ]
            reached = iter(self._reach.any_asked(asked, obstacles))
            out += [False if isinstance(c, GraspResult) else next(reached) for c in checked]
        return out

    def _staged_chunks(
        self,
        clouds: Iterable[CloudItem],
        obstacles: tuple[ObjectBox, ...],
    ) -> Iterator[list[Staged]]:
        """The stages before the arm's of ``_BATCH`` clouds at a time (bounded memory for long
        batches): a final result, or what the reach stage needs (:meth:`_before_reach_many`)."""
        for chunk in _chunks(clouds):
            yield self._before_reach_many(chunk, obstacles)

    def _reached(self, staged: list[Staged], obstacles: tuple[ObjectBox, ...]) -> list[GraspResult]:
        """The results of one staged chunk, the arm's reach stage run once for all of it."""
        pending = [s for s in staged if not isinstance(s, GraspResult)]
        if self._reach is not None and pending:
            reached = self._reach.filter_many([s[0] for s in pending], obstacles)
        else:
            reached = [(s[0], "") for s in pending]
        out: list[GraspResult] = []
        answers = iter(zip(pending, reached, strict=True))
        for s in staged:
            if isinstance(s, GraspResult):
                out.append(s)
                continue
            (_, n_poses, n_cloud, n_free, box), (grasps, why) = next(answers)
            if not grasps and self._reach is not None:
                out.append(GraspResult((), why, n_poses, n_cloud, n_free, box, obstacles))
                continue
            fam = {f: sum(1 for g in grasps if g.family == f) for f in FAMILIES}
            out.append(
                GraspResult(tuple(grasps), "", n_poses, n_cloud, n_free, box, obstacles, fam)
            )
        return out

    def _before_reach_many(
        self, clouds: list[CloudItem], obstacles: tuple[ObjectBox, ...]
    ) -> list[Staged]:
        """The stages before the arm's: a final result when one of them leaves no grasp, else
        the ranked grasps and the counts of the result (poses, cloud-, shelf-admitted, box)."""
        out: list[Staged] = []
        for c in self._checked_many(clouds, obstacles):
            if isinstance(c, GraspResult):
                out.append(c)
                continue
            cand, orients, box, n_poses, keep = c
            grasps = ranked_grasps(cand, orients, keep, self.min_points)
            out.append((grasps, n_poses, len(cand), int(keep.sum()), box))
        return out

    def _checked_many(
        self, clouds: list[CloudItem], obstacles: tuple[ObjectBox, ...]
    ) -> list[GraspResult | _Checked]:
        """The stages up to the environment's: a final result when one of them leaves no
        grasp, else the candidates, their orientations, the box, the poses examined and which
        candidates the environment keeps. The environment stage runs once for all the clouds
        (:meth:`Environment.check_many <toolgrasp_cli.grasping.environment.Environment.check_many>`)."""
        out: list[GraspResult | _Checked | None] = []
        pending: list[tuple[int, Candidates, list[Orientation], ObjectBox, int]] = []
        for cloud, state, *frame in clouds:
            first = self._cloud_stages(cloud, obstacles, state, frame[0] if frame else None)
            if isinstance(first, GraspResult):
                out.append(first)
            else:
                pending.append((len(out), *first))
                out.append(None)
        checked = self.environment.check_many([(c, o, b) for _, c, o, b, _ in pending], obstacles)
        for (i, cand, orients, box, n_poses), (keep, hits) in zip(pending, checked, strict=True):
            if not keep.any():
                why = self.environment.reason(len(cand), hits, len(obstacles))
                out[i] = GraspResult((), why, n_poses, len(cand), 0, box, obstacles)
            else:
                out[i] = cand, orients, box, n_poses, keep
        return [c for c in out if c is not None]

    def _cloud_stages(
        self,
        cloud: ArrayLike,
        obstacles: tuple[ObjectBox, ...],
        state: ObjectState | None,
        frame: CloudFrame | None = None,
    ) -> GraspResult | tuple[Candidates, list[Orientation], ObjectBox, int]:
        """The stages before the environment's: a final result when one leaves no grasp, else
        the cloud-valid candidates, their orientations, the box and the poses examined. With a
        ``frame``, the box given and every point kept, the cloud stage uses the memo."""
        p = self.params
        pts, why = clean_cloud(
            cloud,
            self.world.shelf,
            min_points=self.min_points,
            max_points=p.max_points,
            voxel=self._voxel,
        )
        if why:
            return GraspResult((), why, 0, 0, 0, None, obstacles)
        if frame is not None and (state is None or len(pts) != len(np.asarray(cloud))):
            frame = None  # a fitted box, or points cropped: not the frame's copy
        if state is None or not np.all(np.isfinite(state.as_array())):
            frame = None
            try:
                state = fit_box(pts)
            except (ValueError, np.linalg.LinAlgError) as e:
                return GraspResult((), f"no bounding box: {e}", 0, 0, 0, None, obstacles)
        box = ObjectBox.from_state(state)
        orients = orientations(
            pts,
            state,
            self.hand,
            p,
            cell_height=self.world.shelf.cell_height,
            min_points=self.min_points,
        )
        cand, n_poses = cloud_check(
            pts, orients, self.hand, p, self.min_points, frame=frame, memo=self._rays
        )
        if len(cand) == 0:
            return GraspResult(
                (), "no candidate fits between the fingers", n_poses, 0, 0, box, obstacles
            )
        return cand, orients, box, n_poses

    def confirm(
        self, result: GraspResult, *, timeout: float = 2.0, retry_timeout: float | None = None
    ) -> Grasp | None:
        """The first grasp (best first) with a full RRT-Connect plan from home, or None
        (``retry_timeout``: :meth:`plan`).

        Without an arm model there is nothing to plan with: the best grasp is returned as is.
        """
        found = self.plan(result, timeout=timeout, retry_timeout=retry_timeout)
        return None if found is None else found[0]

    def plan(
        self, result: GraspResult, *, timeout: float = 2.0, retry_timeout: float | None = None
    ) -> tuple[Grasp, list[tuple[float, ...]]] | None:
        """Like :meth:`confirm`, also returning the joint path (home -> pre-grasp -> grasp)
        (:meth:`Reachability.plan <toolgrasp_cli.grasping.reach.Reachability.plan>`)."""
        if not result.grasps:
            return None
        if self._reach is None:
            return result.grasps[0], []
        return self._reach.plan(result, timeout=timeout, retry_timeout=retry_timeout)
