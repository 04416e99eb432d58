"""Joint and link bookkeeping of one robot loaded in a PyBullet client (model and physical arm)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from toolgrasp_cli.geometry import Pose
from toolgrasp_cli.world.bullet import Client
from toolgrasp_cli.world.robot.spec import RobotSpec

Joints = Sequence[float] | NDArray[np.float64]


class LoadedArm:
    """The robot of a spec in one client: joint indices by name, fixed base, locked joints set.

    Joint values are written with ``resetJointState*`` (no stepping): the kinematic model places
    the arm; the physical arm (``physical.py``) drives it with motors on top of this.
    """

    def __init__(self, c: Client, spec: RobotSpec, base_position: Sequence[float]) -> None:
        self.c = c
        self.spec = spec
        self.cid: int = c.client_id
        self.body: int = c.loadURDF(
            spec.urdf,
            basePosition=[float(v) for v in base_position],
            baseOrientation=[0.0, 0.0, 0.0, 1.0],
            useFixedBase=True,
        )
        self.link_names: dict[int, str] = {-1: c.getBodyInfo(self.body)[0].decode()}
        joint_index: dict[str, int] = {}
        movable: list[int] = []
        for j in range(c.getNumJoints(self.body)):
            info = c.getJointInfo(self.body, j)
            self.link_names[j] = info[12].decode()
            joint_index[info[1].decode()] = j
            if info[2] != pb.JOINT_FIXED:
                movable.append(j)
        missing = [
            n for n in (*spec.arm_joints, *spec.finger_joints, *spec.locked) if n not in joint_index
        ]
        if missing:
            raise ValueError(f"{spec.urdf}: no joint {', '.join(missing)}")
        self.arm_joints = [joint_index[n] for n in spec.arm_joints]
        self.finger_joints = [joint_index[n] for n in spec.finger_joints]
        self.locked = {joint_index[n]: float(v) for n, v in spec.locked.items()}
        info = [c.getJointInfo(self.body, j) for j in self.arm_joints]
        self.lower = np.array([i[8] if i[8] < i[9] else -np.pi for i in info])
        self.upper = np.array([i[9] if i[8] < i[9] else np.pi for i in info])
        self.effort = np.array([i[10] for i in info])
        self.tcp_link = self.link_id(spec.tcp_link)
        self.movable = self.arm_joints + self.finger_joints
        # Where each arm joint sits among PyBullet's IK outputs (one per non-fixed joint).
        self.ik_index = [movable.index(j) for j in self.arm_joints]
        self.collision_links = [j for j in self.link_names if c.getCollisionShapeData(self.body, j)]
        for j, v in self.locked.items():
            c.resetJointState(self.body, j, v, 0.0)

    def link_id(self, name: str) -> int:
        for j, n in self.link_names.items():
            if n == name:
                return j
        raise ValueError(f"{self.spec.urdf}: no link {name!r}")

    def finger_value(self, opening: float) -> float:
        """Each finger joint's value (m) for an opening (m), within the fingers' travel."""
        return min(max(float(opening), 0.0), self.spec.max_opening) / 2  # np.clip: slow on a float

    def set_arm(self, q: Joints) -> None:
        pb.resetJointStatesMultiDof(
            self.body, self.arm_joints, [[float(v)] for v in q], physicsClientId=self.cid
        )

    def set_config(self, q: Joints, opening: float) -> None:
        """Arm joints and finger opening in one call."""
        half = [self.finger_value(opening)]
        values = q.tolist() if isinstance(q, np.ndarray) else [float(v) for v in q]
        pb.resetJointStatesMultiDof(
            self.body,
            self.movable,
            [[v] for v in values] + [half] * len(self.finger_joints),
            physicsClientId=self.cid,
        )

    def set_fingers(self, opening: float) -> None:
        half = self.finger_value(opening)
        for j in self.finger_joints:
            pb.resetJointState(self.body, j, half, 0.0, physicsClientId=self.cid)

    def arm_q(self) -> tuple[float, ...]:
        states = pb.getJointStates(self.body, self.arm_joints, physicsClientId=self.cid)
        return tuple(float(s[0]) for s in states)

    def finger_q(self) -> tuple[float, ...]:
        states = pb.getJointStates(self.body, self.finger_joints, physicsClientId=self.cid)
        return tuple(float(s[0]) for s in states)

    def tcp(self) -> Pose:
        ls = pb.getLinkState(
            self.body, self.tcp_link, computeForwardKinematics=True, physicsClientId=self.cid
        )
        R = np.asarray(pb.getMatrixFromQuaternion(ls[5]), dtype=float).reshape(3, 3)
        return Pose.from_matrix(ls[4], R)

    def ik_step(self, target: Pose, iters: int) -> NDArray[np.float64]:
        """PyBullet's DLS IK from the current joint state; the arm joints, clamped to limits.

        Only for robots without locked joints: PyBullet's IK moves every non-fixed joint.
        """
        sol = pb.calculateInverseKinematics(
            self.body,
            self.tcp_link,
            targetPosition=list(target.position),
            targetOrientation=list(target.quat),
            maxNumIterations=iters,
            residualThreshold=1e-5,
            physicsClientId=self.cid,
        )
        return np.clip(np.asarray(sol)[self.ik_index], self.lower, self.upper)
