"""Grasp evaluation ``g(s)`` (paper Sec. III-D, III-G): candidate grasps on an object's cloud,
filtered by the cloud, by the shelf and other objects, and by the arm; ``g(s)`` is their count.

The pipeline follows the PR2 cluster grasp planner (Hsiao et al. 2010) that the paper used, with
the authors' shelf filter, for the configured robot's hand. One module a role, in the order
:class:`GraspEvaluator` (``evaluator``) composes them: ``cloud`` cleans the cloud; ``candidates``
lays the rays to try on its bounding box; ``cloud`` keeps the (ray, depth) poses the cloud admits;
``environment`` keeps those the hand reaches past the shelf boards and other objects; ``ranking``
orders the survivors; ``reach`` keeps those the arm reaches, and plans the motion to one. Beneath
them: ``params`` (:class:`GraspParams`), ``grasp`` (families, TCP frames, :class:`Grasp`,
:class:`GraspResult`), ``hand`` (the hand's boxes) and ``swept`` (swept-volume geometry). Above:
``predicted`` (:func:`grasps_at`, ``g`` of a predicted state). Everything is deterministic: no
randomness, fixed orders, order-independent caches.
"""

from toolgrasp_cli.grasping.evaluator import GraspEvaluator
from toolgrasp_cli.grasping.grasp import FAMILIES, Grasp, GraspResult
from toolgrasp_cli.grasping.params import GraspParams
from toolgrasp_cli.grasping.predicted import (
    CellWalls,
    graspable_at_many,
    grasps_at,
    grasps_at_many,
    move_cloud,
    moved_state,
    staged_at_many,
)

__all__ = [
    "FAMILIES",
    "CellWalls",
    "Grasp",
    "GraspEvaluator",
    "GraspParams",
    "GraspResult",
    "graspable_at_many",
    "grasps_at",
    "grasps_at_many",
    "move_cloud",
    "moved_state",
    "staged_at_many",
]
