"""The robot in a physics client, to execute a grasp for real (close, lift, check)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pybullet as pb

from toolgrasp_cli.config import WorldConfig
from toolgrasp_cli.geometry import Pose
from toolgrasp_cli.world.bullet import Client
from toolgrasp_cli.world.kinematics import Chain
from toolgrasp_cli.world.robot.loaded import Joints, LoadedArm
from toolgrasp_cli.world.robot.robots import robot_spec


class PhysicalArm:
    """The configured robot in a *physics* client (the lead's ``World``), to execute a grasp.

    Joints are driven by position control with high gains and the URDF's effort limits; locked
    joints (the PR2's torso) are held at their value; the parallel fingers (prismatic, half the
    opening each) by force-limited position control, with the pads' friction
    (``grasping.finger_friction``) and a friction anchor. Every motion method steps
    the client itself (``stepSimulation``), at the client's time step. Load it only when a grasp
    is executed: the arm is a real body in that world (it collides, and the camera sees it).
    """

    def __init__(self, client: Client, world: WorldConfig) -> None:
        self.c = client
        self.world = world
        self.spec = robot_spec(world)
        self._arm = LoadedArm(client, self.spec, world.robot.base_position)
        self._kin = Chain(
            self.spec.urdf, world.robot.base_position, self.spec.tcp_link, self.spec.locked
        )
        self.body = self._arm.body
        # The finger links and what is fixed to them (the PR2's fingertip pads).
        pads = set(self._arm.finger_joints)
        for j in range(client.getNumJoints(self.body)):
            info = client.getJointInfo(self.body, j)
            if info[2] == pb.JOINT_FIXED and info[16] in pads:
                pads.add(j)
        for j in sorted(pads):
            client.changeDynamics(
                self.body,
                j,
                lateralFriction=world.grasping.finger_friction,
                spinningFriction=0.01,
                rollingFriction=0.0,
                frictionAnchor=True,
            )
        # Locked joints (the PR2's torso) are held where the spec puts them; a motor setting
        # stays until changed, so once is enough.
        for j, v in self._arm.locked.items():
            client.setJointMotorControl2(
                self.body, j, pb.POSITION_CONTROL, targetPosition=v, force=5000.0
            )
        self._finger_target = world.robot.gripper_max_opening / 2
        self._finger_force = 20.0
        self._q_target: tuple[float, ...] = self.spec.home
        self.set_joints(self.spec.home, opening=world.robot.gripper_max_opening)

    # ------------------------------------------------------------------ state
    def set_joints(self, q: Joints, *, opening: float | None = None) -> None:
        """Teleport the arm (and fingers) to ``q`` and hold it there (no stepping)."""
        self._arm.set_arm(q)
        if opening is not None:
            self._arm.set_fingers(opening)
            self._finger_target = self._arm.finger_value(opening)
        self._command(q)

    def joints(self) -> tuple[float, ...]:
        """Current 7 arm joint values."""
        return self._arm.arm_q()

    def width(self) -> float:
        """Current finger opening (m): the sum of the two finger joints."""
        return float(sum(self._arm.finger_q()))

    def tcp_pose(self) -> Pose:
        """Current TCP pose (the frame documented in the module docstring)."""
        return self._arm.tcp()

    # ------------------------------------------------------------------ motion
    def _command(self, q: Joints) -> None:
        self._q_target = tuple(float(v) for v in q)
        self.c.setJointMotorControlArray(
            self.body,
            self._arm.arm_joints,
            pb.POSITION_CONTROL,
            targetPositions=list(self._q_target),
            targetVelocities=[0.0] * len(self._q_target),
            forces=list(self._arm.effort),
            positionGains=[0.3] * len(self._q_target),
            velocityGains=[1.0] * len(self._q_target),
        )
        for j in self._arm.finger_joints:
            self.c.setJointMotorControl2(
                self.body,
                j,
                pb.POSITION_CONTROL,
                targetPosition=self._finger_target,
                force=self._finger_force,
                positionGain=0.3,
                velocityGain=1.0,
                maxVelocity=0.1,
            )

    def _step(self, n: int) -> None:
        for _ in range(n):
            self.c.stepSimulation()

    def follow(
        self,
        path: Sequence[Sequence[float]],
        *,
        steps_per_segment: int = 30,
        max_joint_speed: float = 1.0,
    ) -> None:
        """Drive through a joint path, interpolating each segment linearly in joint space.

        A segment takes at least ``steps_per_segment`` steps, more if a joint would move faster
        than ``max_joint_speed`` (rad/s); then the arm settles on the last waypoint.
        """
        if not path:
            return
        dt = float(self.c.getPhysicsEngineParameters()["fixedTimeStep"])
        prev = np.asarray(self._q_target)
        for waypoint in path:
            q = np.asarray(waypoint, dtype=float)
            slow = math.ceil(float(np.abs(q - prev).max()) / (max_joint_speed * dt))
            n = max(1, steps_per_segment, slow)
            for k in range(1, n + 1):
                self._command(prev + (q - prev) * (k / n))
                self._step(1)
            prev = q
        self.settle()

    def settle(self, max_steps: int = 120, tol: float = 1e-3) -> None:
        """Step until the arm is within ``tol`` rad of its target (at most ``max_steps``)."""
        target = np.asarray(self._q_target)
        for _ in range(max_steps):
            if np.abs(np.asarray(self._arm.arm_q()) - target).max() < tol:
                return
            self._step(1)

    def open_gripper(self, width: float, *, max_steps: int = 240) -> None:
        """Open (or close without force) the fingers to ``width`` (m)."""
        self._finger_target = self._arm.finger_value(width)
        self._finger_force = 20.0
        self._command(self._q_target)
        for _ in range(max_steps):
            if abs(self.width() - 2 * self._finger_target) < 5e-4:
                break
            self._step(1)

    def close_gripper(self, force: float = 20.0, *, max_steps: int = 360) -> float:
        """Close the fingers with at most ``force`` N each until they stop; the final width (m)."""
        self._finger_target = 0.0
        self._finger_force = float(force)
        self._command(self._q_target)
        still = 0
        last = self.width()
        for _ in range(max_steps):
            self._step(1)
            w = self.width()
            still = still + 1 if abs(w - last) < 2e-5 else 0
            last = w
            if still >= 10:
                break
        return self.width()

    def lift(self, dz: float, *, step: float = 0.005, steps_per_waypoint: int = 8) -> None:
        """Move the TCP straight up by ``dz`` (m), keeping its orientation (IK every ``step``)."""
        start = self.tcp_pose()
        n = max(1, math.ceil(abs(dz) / step))
        q = np.asarray(self._q_target)
        for k in range(1, n + 1):
            target = Pose.from_matrix(start.p + np.array([0.0, 0.0, dz * k / n]), start.R)
            qs, _, _ = self._kin.ik(target.p, target.R, q[None])
            q = self._kin.nearest(qs[0], q)
            for _ in range(steps_per_waypoint):
                self._command(q)
                self._step(1)
        self.settle()
