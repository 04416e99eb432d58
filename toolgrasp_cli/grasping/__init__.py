"""Grasp evaluation ``g(s)`` (paper Sec. III-D, III-G): candidate grasps on an object's cloud,
filtered by the cloud, by the shelf and other objects, and by the arm; ``g(s)`` is their count.

The pipeline follows the PR2 cluster grasp planner (Hsiao et al. 2010) that the paper used, with
the authors' shelf filter, for the configured robot's hand (``RobotSpec.hand_boxes``):

1. **Candidates** in the frame of the cloud's bounding box (:func:`~toolgrasp_cli.perception.fit_box`):
   *front* / *side* horizontal approaches along a box axis (or along shelf ``+x``) with the fingers
   closing horizontally, slid up the object in ``slide_step`` steps; *overhead* approaches straight
   down, only where the cell leaves room above the object (never inside the 26 cm cell: the hand
   and wrist need 28 cm) or over what lies in front of it; *edge* approaches along ``+x`` with the
   fingers closing vertically on what overhangs the shelf's front edge (paper Fig. 11a). Each slide
   is a ray along the approach, its fingers centred on the slice they close on; the palm is
   deepened in ``deepen_step`` steps.
2. **Cloud check**, vectorised over all rays and depths: a hand part collides with the cloud when
   a point lies in its footprint (across the approach) at or behind its front face, since the hand
   came along the approach and swept those points; so the first cloud collision of a ray is one
   reduction per part. The unseen part of the object is the column under each visible point (a
   height field), so fingers never slip behind a visible face. A depth is kept when no part
   collides and at least ``min_points`` points lie between the fingertip pads.
3. **Environment check**: the hand boxes (palm, fingers, flange from
   :func:`~toolgrasp_cli.world.robot.hand_geometry`, plus the spec's forearm core box) come from outside the
   cell (``x < exit_x``) against the shelf boards and ``obstacles``: along the approach for front
   and edge grasps (exact first time of impact per ray), along ``-x`` to the pre-grasp and then
   along the approach for side and overhead grasps (exact swept-box tests). Every shape is a
   vertical prism, so the tests are separating-axis tests on horizontal sections plus height
   ranges. The space between the fingers must not hold a board. Per ray the ``keep_depths``
   deepest collision-free depths are kept (the cluster planner's back-off grasps).
4. **Reachability**: :meth:`ArmModel.reach_hand` (IK + arm collision) at the grasp with the
   pre-grasp as approach, memoised on the pose rounded to ``reach_position_quantum`` /
   ``reach_angle_quantum_deg`` and computed at the rounded pose; skipped when no arm is given.

Frames: the shelf frame S (``x`` into the shelf from the front edge, ``y`` to the robot's left,
``z`` up from the cell floor). TCP frame of the hand: ``z`` = approach, ``y`` = closing direction,
``x = y x z``. Everything is deterministic: no randomness, fixed orders, order-independent caches.
"""

from toolgrasp_cli.grasping.evaluator import GraspEvaluator
from toolgrasp_cli.grasping.grasp import FAMILIES, Grasp, GraspResult
from toolgrasp_cli.grasping.params import GraspParams
from toolgrasp_cli.grasping.predicted import grasps_at, move_cloud, moved_state

__all__ = [
    "FAMILIES",
    "Grasp",
    "GraspEvaluator",
    "GraspParams",
    "GraspResult",
    "grasps_at",
    "move_cloud",
    "moved_state",
]
