"""The physical check of a grasp (issue 3, paper Sec. III-D): plan, approach, close, lift.

The arm is loaded into the trial's physics world only now (it would otherwise be in the camera's
view and in the object's way). The grasp is the evaluator's best grasp that has a full
RRT-Connect motion plan; success means the object rose with the gripper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.grasping import GraspEvaluator
from toolgrasp_cli.world.client import World
from toolgrasp_cli.world.robot import PhysicalArm


@dataclass(frozen=True)
class GraspOutcome:
    success: bool
    reason: str
    lift: float = 0.0
    """How far (m) the object rose."""


def execute_best_grasp(
    world: World, grasps: GraspEvaluator, cloud: NDArray[np.floating], *, timeout: float = 2.0
) -> GraspOutcome:
    """Execute the best motion-planned grasp on ``cloud`` in ``world`` and report the result."""
    res = grasps.evaluate(cloud)
    if not res.graspable:
        return GraspOutcome(False, f"not graspable: {res.reason}")
    planned = grasps.plan(res, timeout=timeout)
    if planned is None:
        return GraspOutcome(False, "no grasp has a collision-free motion plan (RRT-Connect)")
    grasp, path = planned
    if not path:
        return GraspOutcome(False, "no arm model to plan with")
    world.rebuild_at_rest()  # a function of the object's pose, however the world got here
    z0 = float(world.object_pose()[0][2])
    arm = PhysicalArm(world.c, world.cfg.world)
    arm.set_joints(path[0], opening=world.cfg.world.robot.gripper_max_opening)
    arm.follow(path[1:])
    width = arm.close_gripper()
    if width < 0.002:
        return GraspOutcome(False, "the fingers closed on nothing")
    lift = world.cfg.world.grasping.check_lift
    arm.lift(lift)
    world.step(round(0.3 / world.cfg.world.sim.timestep), check_every=0)
    rise = float(world.object_pose()[0][2]) - z0
    ok = rise > 0.6 * lift
    why = (
        ""
        if ok
        else f"object rose {rise * 1000:.0f} mm of {lift * 1000:.0f} ({grasp.family} grasp)"
    )
    return GraspOutcome(ok, why, rise)
