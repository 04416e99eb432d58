"""The tool and its force-limited 6-DOF gantry (measured: a single force-limited constraint
cannot separate pressing from dragging force, so pulls stall and snap; a gantry can).

The gantry is one multibody: prismatic x, y, z, then revolute yaw (z), pitch (y), roll (x), ending
in the tool shaft and its silicone tip as links. Every joint is a force-limited position servo,
except ``z`` while pressing: then it is a velocity servo whose force limit *is* the pressing force.
Joint values are the tool pose of :class:`toolgrasp_cli.geometry.ToolPose` directly.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb
from pybullet_utils.bullet_client import BulletClient

from toolgrasp_cli.config import ToolConfig
from toolgrasp_cli.geometry import ToolPose

PARK = ToolPose(-0.30, 0.0, -0.45, 0.0, 0.0, 0.0)
"""Where the tool waits between actions: in front of and below the cell, out of the camera's view."""

_AXES = (
    (pb.JOINT_PRISMATIC, (1, 0, 0)),
    (pb.JOINT_PRISMATIC, (0, 1, 0)),
    (pb.JOINT_PRISMATIC, (0, 0, 1)),
    (pb.JOINT_REVOLUTE, (0, 0, 1)),
    (pb.JOINT_REVOLUTE, (0, 1, 0)),
    (pb.JOINT_REVOLUTE, (1, 0, 0)),
)
JOINTS = list(range(6))
SHAFT_LINK = 5
TIP_LINK = 6


def tool_pose(q: np.ndarray) -> ToolPose:
    """A pose from the six gantry joint values (x, y, z, yaw, pitch, roll)."""
    x, y, z, yaw, pitch, roll = (float(v) for v in q[:6])
    return ToolPose(x, y, z, yaw, pitch, roll)


class Gantry:
    """The tool on its gantry, in one world's client."""

    def __init__(self, client: BulletClient, cfg: ToolConfig) -> None:
        self.c = client
        self.cfg = cfg
        L, W, T, tip = cfg.length, cfg.width, cfg.thickness, cfg.tip_length
        shaft_len = L - tip
        shaft_col = client.createCollisionShape(
            pb.GEOM_BOX,
            halfExtents=[shaft_len / 2, W / 2, T / 2],
            collisionFramePosition=[-tip - shaft_len / 2, 0, 0],
        )
        shaft_vis = client.createVisualShape(
            pb.GEOM_BOX,
            halfExtents=[shaft_len / 2, W / 2, T / 2],
            visualFramePosition=[-tip - shaft_len / 2, 0, 0],
            rgbaColor=[0.9, 0.3, 0.6, 1],
        )
        tip_col = client.createCollisionShape(
            pb.GEOM_BOX,
            halfExtents=[tip / 2, W / 2, T / 2],
            collisionFramePosition=[-tip / 2, 0, 0],
        )
        tip_vis = client.createVisualShape(
            pb.GEOM_BOX,
            halfExtents=[tip / 2, W / 2, T / 2],
            visualFramePosition=[-tip / 2, 0, 0],
            rgbaColor=[0.2, 0.2, 0.2, 1],
        )
        n = 7
        shaft_mass = cfg.mass * shaft_len / L
        self.body = client.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=-1,
            basePosition=[0, 0, 0],
            linkMasses=[0.05, 0.05, 0.05, 0.02, 0.02, shaft_mass, cfg.mass - shaft_mass],
            linkCollisionShapeIndices=[-1, -1, -1, -1, -1, shaft_col, tip_col],
            linkVisualShapeIndices=[-1, -1, -1, -1, -1, shaft_vis, tip_vis],
            linkPositions=[[0, 0, 0]] * n,
            linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=[[0, 0, 0]] * 5
            + [[-tip - shaft_len / 2, 0, 0], [-tip / 2, 0, 0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0, 1, 2, 3, 4, 5, 6],
            linkJointTypes=[j for j, _ in _AXES] + [pb.JOINT_FIXED],
            linkJointAxis=[a for _, a in _AXES] + [(1, 0, 0)],
        )
        client.changeDynamics(self.body, SHAFT_LINK, lateralFriction=cfg.shaft_friction)
        client.changeDynamics(
            self.body, TIP_LINK, lateralFriction=cfg.tip_friction, spinningFriction=0.01
        )
        for j in range(n):
            client.changeDynamics(
                self.body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0
            )
        self._forces = [cfg.max_force_xy, cfg.max_force_xy, cfg.max_force_z] + [cfg.max_torque] * 3
        self.teleport(PARK)

    # ------------------------------------------------------------------ state
    def joint_values(self) -> np.ndarray:
        states = self.c.getJointStates(self.body, JOINTS)
        return np.array([s[0] for s in states])

    def pose(self) -> ToolPose:
        return tool_pose(self.joint_values())

    def teleport(self, pose: ToolPose) -> None:
        """Put the tool at a pose instantly (only through free space: a path check comes first)."""
        for j, v in zip(JOINTS, pose.as_list(), strict=True):
            self.c.resetJointState(self.body, j, v, 0.0)
        self.hold(pose)

    # ------------------------------------------------------------------ control
    def hold(self, pose: ToolPose) -> None:
        """Force-limited position servo of all six joints to ``pose``."""
        self.c.setJointMotorControlArray(
            self.body,
            JOINTS,
            pb.POSITION_CONTROL,
            targetPositions=pose.as_list(),
            targetVelocities=[0.0] * 6,
            forces=self._forces,
            positionGains=[self.cfg.position_gain] * 6,
            velocityGains=[self.cfg.velocity_gain] * 6,
        )

    def press(self, pose: ToolPose, force: float, speed: float) -> None:
        """Servo x, y and the angles to ``pose`` while z descends at ``speed`` with at most
        ``force`` newtons: in contact, the tool presses with that force (plus its weight)."""
        q = pose.as_list()
        idx = [0, 1, 3, 4, 5]
        self.c.setJointMotorControlArray(
            self.body,
            idx,
            pb.POSITION_CONTROL,
            targetPositions=[q[i] for i in idx],
            targetVelocities=[0.0] * 5,
            forces=[self._forces[i] for i in idx],
            positionGains=[self.cfg.position_gain] * 5,
            velocityGains=[self.cfg.velocity_gain] * 5,
        )
        self.c.setJointMotorControl2(
            self.body, 2, pb.VELOCITY_CONTROL, targetVelocity=-speed, force=force
        )
