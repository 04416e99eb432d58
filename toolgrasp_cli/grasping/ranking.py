"""The survivors of the environment stage as grasps (:class:`~toolgrasp_cli.grasping.grasp.Grasp`),
best first: scored by their support (points between the pads), their centring on the object and
their family's preference."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.geometry import Pose
from toolgrasp_cli.grasping.candidates import Candidates, Orientation
from toolgrasp_cli.grasping.grasp import FAMILIES, Grasp

FAMILY_BONUS = {"front": 0.3, "edge": 0.2, "side": 0.1, "overhead": 0.0}
"""Score added per family: front grasps are preferred, then edge, side, overhead."""


def ranked_grasps(
    cand: Candidates, orients: list[Orientation], keep: NDArray[np.bool_], min_points: int
) -> list[Grasp]:
    """The kept candidates as grasps (with their pre-grasps), best score first; ties broken by
    family, ray and depth (deepest first), so the order is total and deterministic."""
    r = Ranked.of(cand, orients, keep, min_points)
    return r.grasps(r.rows)


@dataclass(frozen=True, eq=False)
class Ranked:
    """A state's kept candidates in :func:`ranked_grasps`' order, scored once; grasps made of
    any of its rows on demand (``p_grasp``'s samples build only those the arm is asked)."""

    cand: Candidates
    orients: list[Orientation]
    rows: NDArray[np.intp]
    """The kept rows, best score first, then by family, ray and depth (deepest first)."""
    fam_idx: NDArray[np.int64]
    score: NDArray[np.float64]

    @classmethod
    def of(
        cls,
        cand: Candidates,
        orients: list[Orientation],
        keep: NDArray[np.bool_],
        min_points: int,
    ) -> Ranked:
        """Score every candidate (support, centring, family) and order the kept ones."""
        fam_idx = np.array([FAMILIES.index(o.family) for o in orients])[cand.orient]
        support = np.minimum(1.0, cand.count / (2.0 * min_points))
        bonus = np.array([FAMILY_BONUS[f] for f in FAMILIES])[fam_idx]
        score = np.round(support + 0.5 * cand.centring + bonus, 9)
        ray, k = cand.ray, cand.depth_k
        sel = np.flatnonzero(keep)
        rows = sel[np.lexsort((-k[sel], ray[sel], fam_idx[sel], -score[sel]))]
        return cls(cand, orients, rows, fam_idx, score)

    @cached_property
    def approach(self) -> NDArray[np.float64]:
        """Each orientation's approach direction (its TCP ``z``), (orientations, 3)."""
        return np.array([o.R[:, 2] for o in self.orients])

    @cached_property
    def _rots(self) -> list[tuple[tuple[float, ...], ...]]:
        """Each orientation's rotation as the nested tuples a :class:`Pose` holds."""
        return [tuple(tuple(row) for row in o.R.tolist()) for o in self.orients]

    def grasps(self, order: NDArray[np.intp]) -> list[Grasp]:
        """The candidates ``order`` (rows of :attr:`cand`) as grasps, in that order (called
        again for more rows of the same state: the orientations are converted once)."""
        cand, fam_idx, score = self.cand, self.fam_idx, self.score
        oidx = cand.orient
        pos, count, width, back = cand.pos, cand.count, cand.width, cand.backoff
        ray = cand.ray
        rots = self._rots
        pre = pos[order] - back[order][:, None] * self.approach[oidx[order]]
        # the grasps' fields as Python values, converted once for all of them
        return [
            Grasp(Pose(tuple(p), rots[o]), FAMILIES[f], w, n, Pose(tuple(q), rots[o]), sc, r)
            for p, q, o, f, w, n, sc, r in zip(
                pos[order].tolist(),
                pre.tolist(),
                oidx[order].tolist(),
                fam_idx[order].tolist(),
                width[order].tolist(),
                count[order].tolist(),
                score[order].tolist(),
                ray[order].tolist(),
                strict=True,
            )
        ]
