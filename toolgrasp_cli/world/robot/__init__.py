"""The robot: a kinematic model that decides feasibility, and a physical arm that grasps.

The physics of the tool is done by a force-limited gantry (``world/tool.py``); like the paper's
robot (Sec. III-D, III-E), the arm model answers what a real robot answers with IK, a collision
checker and a motion planner. The robot is chosen by ``[robot] model`` (``world.toml``): the PR2
(default, the paper's robot, generated from published dimensions by :mod:`toolgrasp_cli.world.pr2`)
or the Franka Panda of ``pybullet_data``.

Frames (all poses are in the shelf frame S, the simulation's world frame): the **TCP frame** of
the hand has its origin between the fingertip pads, ``z`` = approach direction, ``y`` = finger
closing direction (the left finger opens along ``+y``), ``x = y cross z``. The **tool grasp** is
fixed (:mod:`~toolgrasp_cli.world.robot.hand`).

Modules, one role each: ``spec`` (what a robot is to the arm model), ``pr2_spec`` and
``panda_spec`` (the two robots), ``robots`` (the one ``[robot] model`` names), ``hand`` (the tool
grasp, TCP poses), ``collision`` (value types, obstacle bodies, the free hand), ``loaded`` (a robot
in a client), ``link_boxes`` (the links as oriented boxes, for checks batched over queries),
``planner`` (RRT-Connect), ``model`` (the feasibility queries), ``physical`` (the arm in a
physics world). The base-placement map is
:mod:`toolgrasp_cli.analysis.reachability`. URDF chains, FK and batched IK are in
:mod:`toolgrasp_cli.world.kinematics`.
"""

from toolgrasp_cli.world.robot.collision import ObjectBox, Reach
from toolgrasp_cli.world.robot.hand import GRIP_FROM_END, hand_from_axes, tool_in_hand_pose
from toolgrasp_cli.world.robot.model import ArmModel, HandQuery
from toolgrasp_cli.world.robot.physical import PhysicalArm
from toolgrasp_cli.world.robot.robots import hand_geometry, robot_spec
from toolgrasp_cli.world.robot.spec import RobotSpec

__all__ = [
    "GRIP_FROM_END",
    "ArmModel",
    "HandQuery",
    "ObjectBox",
    "PhysicalArm",
    "Reach",
    "RobotSpec",
    "hand_from_axes",
    "hand_geometry",
    "robot_spec",
    "tool_in_hand_pose",
]
