"""The grasp evaluator (:class:`GraspEvaluator`): ``g(s)`` of a cloud, as the stages of the
package composed in order (see :mod:`toolgrasp_cli.grasping`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from toolgrasp_cli.config import WorldConfig
from toolgrasp_cli.grasping.candidates import orientations
from toolgrasp_cli.grasping.cloud import clean_cloud, cloud_check
from toolgrasp_cli.grasping.environment import Environment
from toolgrasp_cli.grasping.grasp import FAMILIES, Grasp, GraspResult
from toolgrasp_cli.grasping.hand import HandModel
from toolgrasp_cli.grasping.params import GraspParams
from toolgrasp_cli.grasping.ranking import ranked_grasps
from toolgrasp_cli.grasping.reach import Reachability
from toolgrasp_cli.perception import fit_box
from toolgrasp_cli.state import ObjectState
from toolgrasp_cli.world.robot import ArmModel, ObjectBox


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
        self._reach = Reachability(arm, p, self.opening) if arm is not None else None

    @property
    def stats(self) -> dict[str, int]:
        """Reachability queries asked and answered by the memo (zeros without an arm)."""
        if self._reach is None:
            return {"reach_queries": 0, "reach_memo_hits": 0}
        return self._reach.stats

    def clear_memo(self) -> None:
        """Forget the memoised reachability answers (a benchmark's cold start)."""
        if self._reach is not None:
            self._reach.clear()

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
        p = self.params
        obstacles = tuple(obstacles)
        pts, why = clean_cloud(
            cloud,
            self.world.shelf,
            min_points=self.min_points,
            max_points=p.max_points,
            voxel=self._voxel,
        )
        if why:
            return GraspResult((), why, 0, 0, 0, None, obstacles)
        if state is None or not np.all(np.isfinite(state.as_array())):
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
        cand, n_poses = cloud_check(pts, orients, self.hand, p, self.min_points)
        n_cloud = len(cand)
        if n_cloud == 0:
            return GraspResult(
                (), "no candidate fits between the fingers", n_poses, 0, 0, box, obstacles
            )
        keep, hits = self.environment.check(cand, orients, box, obstacles)
        n_free = int(keep.sum())
        if n_free == 0:
            why = self.environment.reason(n_cloud, hits, len(obstacles))
            return GraspResult((), why, n_poses, n_cloud, 0, box, obstacles)
        grasps = ranked_grasps(cand, orients, keep, self.min_points)
        if self._reach is not None:
            grasps, why = self._reach.filter(grasps, obstacles)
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
        """Like :meth:`confirm`, also returning the joint path (home -> pre-grasp -> grasp)
        (:meth:`Reachability.plan <toolgrasp_cli.grasping.reach.Reachability.plan>`)."""
        if not result.grasps:
            return None
        if self._reach is None:
            return result.grasps[0], []
        return self._reach.plan(result, timeout=timeout)
