"""The generated PR2 URDF: joints and limits, frames, link sizes, the TCP convention, the cache."""

from __future__ import annotations

import itertools
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
from pybullet_utils.bullet_client import BulletClient

from toolgrasp_cli.world.kinematics import Chain
from toolgrasp_cli.world.pr2 import (
    PR2_ARM_JOINTS,
    PR2_FINGER_JOINTS,
    PR2_OVERLAPPING,
    PR2_PAD_LINKS,
    PR2_TCP_LINK,
    PR2_TOOL_FRAME,
    PR2_TORSO_JOINT,
    PR2Params,
    pr2_urdf_path,
    pr2_urdf_text,
    write_pr2_urdf,
)

BASE = (0.3, -0.2, 0.1)
TORSO = 0.21
LIMITS = {
    "r_shoulder_pan_joint": (-2.2854, 0.7146),
    "r_shoulder_lift_joint": (-0.5236, 1.3963),
    "r_upper_arm_roll_joint": (-3.9, 0.8),
    "r_elbow_flex_joint": (-2.3213, 0.0),
    "r_forearm_roll_joint": None,
    "r_wrist_flex_joint": (-2.18, 0.0),
    "r_wrist_roll_joint": None,
}


@pytest.fixture(scope="module")
def urdf(tmp_path_factory: pytest.TempPathFactory) -> str:
    return pr2_urdf_path(cache_dir=str(tmp_path_factory.mktemp("urdf")))


@pytest.fixture()
def robot(urdf: str) -> Iterator[tuple[BulletClient, int, dict[str, int], dict[str, int]]]:
    """The PR2 loaded with a fixed base in its own DIRECT client: (client, body, joints, links)."""
    c = BulletClient(pb.DIRECT)
    try:
        body = c.loadURDF(urdf, basePosition=list(BASE), useFixedBase=True)
        joints, links = {}, {"base_link": -1}
        for j in range(c.getNumJoints(body)):
            info = c.getJointInfo(body, j)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
        c.resetJointState(body, joints[PR2_TORSO_JOINT], TORSO)
        yield c, body, joints, links
    finally:
        c.disconnect()


def _pose(c: BulletClient, body: int, link: int) -> tuple[np.ndarray, np.ndarray]:
    ls = c.getLinkState(body, link, computeForwardKinematics=True)
    return np.asarray(ls[4]), np.asarray(c.getMatrixFromQuaternion(ls[5])).reshape(3, 3)


def _size(c: BulletClient, body: int, *links: int) -> np.ndarray:
    """World AABB size of one link, or of the union of several."""
    boxes = np.array([c.getAABB(body, j) for j in links])
    return boxes[:, 1].max(axis=0) - boxes[:, 0].min(axis=0)


def test_joints_types_and_limits(urdf: str, robot: tuple) -> None:
    c, body, joints, _ = robot
    movable = []
    for j in range(c.getNumJoints(body)):
        info = c.getJointInfo(body, j)
        if info[2] != pb.JOINT_FIXED:
            movable.append((info[1].decode(), info[2], info[8], info[9], info[10], info[11]))
    arm = [m for m in movable if m[1] == pb.JOINT_REVOLUTE]
    prismatic = [m for m in movable if m[1] == pb.JOINT_PRISMATIC]
    assert len(movable) == len(arm) + len(prismatic) == 10
    assert tuple(m[0] for m in arm) == PR2_ARM_JOINTS == tuple(LIMITS)
    kinds = {j.get("name"): j.get("type") for j in ET.parse(urdf).getroot().findall("joint")}
    for name, _, lo, hi, _, _ in arm:
        expected = LIMITS[name]
        if expected is None:
            assert kinds[name] == "continuous" and lo > hi  # PyBullet: no limit
        else:
            assert kinds[name] == "revolute" and (lo, hi) == pytest.approx(expected, abs=1e-12)
    assert [m[0] for m in prismatic] == [PR2_TORSO_JOINT, *PR2_FINGER_JOINTS]
    torso, left, right = prismatic
    assert (torso[2], torso[3]) == (0.0, pytest.approx(0.33))
    for f in (left, right):
        assert (f[2], f[3], f[4], f[5]) == (0.0, pytest.approx(0.045), 50.0, pytest.approx(0.1))
    assert c.getJointInfo(body, joints[PR2_TORSO_JOINT])[13] == (0.0, 0.0, 1.0)
    assert c.getJointInfo(body, joints[PR2_FINGER_JOINTS[0]])[13] == (0.0, 1.0, 0.0)
    assert c.getJointInfo(body, joints[PR2_FINGER_JOINTS[1]])[13] == (0.0, -1.0, 0.0)


def test_zero_configuration_tool_frame(urdf: str, robot: tuple) -> None:
    c, body, _, links = robot
    p, R = _pose(c, body, links[PR2_TOOL_FRAME])
    expected = np.add(BASE, (-0.05 + 0.1 + 0.4 + 0.321 + 0.18, -0.188, 0.739675 + TORSO))
    assert np.abs(p - expected).max() < 1e-6
    assert np.abs(R - np.eye(3)).max() < 1e-6
    # the numpy chain agrees, with the torso locked at the same height
    chain = Chain(urdf, BASE, PR2_TOOL_FRAME, {PR2_TORSO_JOINT: TORSO})
    cp, cR, _, _ = chain.fk(np.zeros((1, 7)))
    assert np.abs(cp[0] - expected).max() < 1e-12 and np.abs(cR[0] - np.eye(3)).max() < 1e-12


def test_tcp_frame_convention(robot: tuple) -> None:
    """TCP z = PR2 approach x, TCP y = closing y (left finger opens along +y), x = y cross z."""
    c, body, joints, links = robot
    rng = np.random.default_rng(0)
    for _ in range(5):
        for name in PR2_ARM_JOINTS:
            lo, hi = LIMITS[name] or (-math.pi, math.pi)
            c.resetJointState(body, joints[name], float(rng.uniform(lo, hi)))
        c.resetJointState(body, joints[PR2_FINGER_JOINTS[0]], 0.03)
        tp, tR = _pose(c, body, links[PR2_TOOL_FRAME])
        p, R = _pose(c, body, links[PR2_TCP_LINK])
        assert np.abs(p - tp).max() < 1e-6
        assert np.abs(R[:, 2] - tR[:, 0]).max() < 1e-6
        assert np.abs(R[:, 1] - tR[:, 1]).max() < 1e-6
        assert np.abs(R[:, 0] - np.cross(R[:, 1], R[:, 2])).max() < 1e-6
        fp, _ = _pose(c, body, links["r_gripper_l_finger_link"])
        palm, _ = _pose(c, body, links["r_gripper_palm_link"])
        assert np.abs(fp - palm - 0.03 * R[:, 1]).max() < 1e-6  # the left finger opens along +y


def test_link_sizes_match_published(robot: tuple) -> None:
    c, body, _, links = robot
    expect = {  # zero configuration: link axes are the world's
        "r_gripper_palm_link": (0.096, 0.101, 0.0485),
        "r_forearm_link": (0.26, 0.12, 0.12),
        "r_wrist_flex_link": (0.065, 0.043, 0.078),
        "r_upper_arm_link": (0.4, 0.12, 0.12),
        "r_elbow_flex_link": (0.1, 0.1, 0.1),
        "r_shoulder_pan_link": (0.2, 0.2, 0.4),
        PR2_PAD_LINKS[0]: (0.024, 0.018, 0.023),
    }
    for name, size in expect.items():
        assert np.abs(_size(c, body, links[name]) - size).max() < 0.01, name
    assert np.abs(_size(c, body, -1)[:2] - 0.668).max() < 0.01
    # palm front 0.106 and fingertips 0.184 past the wrist roll, 0.18 behind the tool frame
    # (2 mm: PyBullet pads the AABB of a link with a cylinder by its collision margin)
    tool, _ = _pose(c, body, links[PR2_TOOL_FRAME])
    assert c.getAABB(body, links["r_gripper_palm_link"])[1][0] == pytest.approx(
        tool[0] - 0.074, abs=2e-3
    )
    assert c.getAABB(body, links[PR2_PAD_LINKS[0]])[1][0] == pytest.approx(
        tool[0] + 0.004, abs=2e-3
    )


def test_finger_widths(robot: tuple) -> None:
    """Outer width 16.6 cm at a 7.7 cm gap; the pads' inner faces are the gap apart."""
    c, body, joints, links = robot
    fingers = [links[n] for n in ("r_gripper_l_finger_link", "r_gripper_r_finger_link")]
    pads = [links[n] for n in PR2_PAD_LINKS]
    for gap in (0.0, 0.077, 0.09):
        for j in PR2_FINGER_JOINTS:
            c.resetJointState(body, joints[j], gap / 2)
        assert _size(c, body, *fingers, *pads)[1] == pytest.approx(gap + 2 * 0.0445)
        left, right = (c.getAABB(body, j) for j in pads)
        assert left[0][1] - right[1][1] == pytest.approx(gap)
        # the knuckles stand back from the pad plane: only the pads touch a grasped object
        kl, kr = (c.getAABB(body, j) for j in fingers)
        assert kl[0][1] - kr[1][1] == pytest.approx(gap + 0.01)
    c.resetJointState(body, joints[PR2_FINGER_JOINTS[0]], 0.0385)
    c.resetJointState(body, joints[PR2_FINGER_JOINTS[1]], 0.0385)
    assert _size(c, body, *fingers, *pads)[1] == pytest.approx(0.166, abs=0.001)


def _touching(c: BulletClient, body: int, links: dict[str, int]) -> set[tuple[str, str]]:
    """Link pairs of the body whose shapes overlap by more than 0.1 mm."""
    names = {j: n for n, j in links.items() if c.getCollisionShapeData(body, j)}
    out = set()
    for a, b in itertools.combinations(sorted(names), 2):
        pts = c.getClosestPoints(body, body, 0.0, a, b)
        if any(p[8] < -1e-4 for p in pts):
            out.add((names[a], names[b]))
    return out


def test_overlaps_by_construction_are_listed(robot: tuple) -> None:
    c, body, joints, links = robot
    listed = set(PR2_OVERLAPPING) | {(b, a) for a, b in PR2_OVERLAPPING}
    for gap in (0.0, 0.05, 0.09):
        for j in PR2_FINGER_JOINTS:
            c.resetJointState(body, joints[j], gap / 2)
        assert _touching(c, body, links) <= listed


def test_elbow_and_wrist_fold_without_self_collision(robot: tuple) -> None:
    """The clevis ends let the elbow and wrist flex to about 100 deg at any roll."""
    c, body, joints, links = robot
    listed = set(PR2_OVERLAPPING) | {(b, a) for a, b in PR2_OVERLAPPING}
    for roll in np.linspace(0.0, math.pi, 5):
        for name, v in (
            ("r_forearm_roll_joint", roll),
            ("r_wrist_roll_joint", roll),
            ("r_elbow_flex_joint", -1.7),
            ("r_wrist_flex_joint", -1.7),
            ("r_shoulder_lift_joint", -0.4),
        ):
            c.resetJointState(body, joints[name], float(v))
        assert _touching(c, body, links) <= listed


def test_holds_still_under_gravity(robot: tuple) -> None:
    """Masses and inertias are plausible: held by position control, the arm stays put."""
    c, body, joints, links = robot
    c.setGravity(0, 0, -9.81)
    q0 = {"r_shoulder_lift_joint": 0.3, "r_elbow_flex_joint": -1.0, "r_wrist_flex_joint": -0.5}
    ids = [joints[n] for n in (PR2_TORSO_JOINT, *PR2_ARM_JOINTS, *PR2_FINGER_JOINTS)]
    target = [TORSO] + [q0.get(n, 0.0) for n in PR2_ARM_JOINTS] + [0.04, 0.04]
    for j, v in zip(ids, target, strict=True):
        c.resetJointState(body, j, v)
    forces = [c.getJointInfo(body, j)[10] for j in ids]
    c.setJointMotorControlArray(
        body, ids, pb.POSITION_CONTROL, targetPositions=target, forces=forces
    )
    start, _ = _pose(c, body, links[PR2_TCP_LINK])
    for _ in range(240):
        c.stepSimulation()
    end, _ = _pose(c, body, links[PR2_TCP_LINK])
    assert np.linalg.norm(end - start) < 0.01


def test_cache_and_parameters(tmp_path: Path) -> None:
    a = pr2_urdf_path(cache_dir=str(tmp_path))
    b = pr2_urdf_path(cache_dir=str(tmp_path))
    assert a == b and Path(a).read_text() == pr2_urdf_text()
    assert [p.name for p in tmp_path.iterdir()] == [Path(a).name]  # no temporary files left
    narrow = pr2_urdf_path(cache_dir=str(tmp_path), finger_travel=0.04)
    assert narrow != a and 'upper="0.04"' in Path(narrow).read_text()
    assert pr2_urdf_path(PR2Params(finger_travel=0.04), cache_dir=str(tmp_path)) == narrow
    Path(a).write_text("truncated")  # a damaged cache entry is rewritten
    assert Path(pr2_urdf_path(cache_dir=str(tmp_path))).read_text() == pr2_urdf_text()
    out = write_pr2_urdf(str(tmp_path / "sub" / "pr2.urdf"))
    assert Path(out).read_text() == pr2_urdf_text()
    with pytest.raises(TypeError):
        pr2_urdf_text(no_such_parameter=1.0)
    no_head = pr2_urdf_text(include_head=False)
    assert "head_pan_link" not in no_head and "head_pan_link" in pr2_urdf_text()


def test_pads_hold_a_box_while_the_arm_lifts(robot: tuple) -> None:
    """A 0.2 kg, 5 cm wide box squeezed between the pads (50 N) stays in the hand."""
    c, body, joints, links = robot
    for name in PR2_FINGER_JOINTS:
        c.resetJointState(body, joints[name], 0.035)
    for name in PR2_PAD_LINKS:
        c.changeDynamics(body, links[name], lateralFriction=1.5, frictionAnchor=True)
    tool, _ = _pose(c, body, links[PR2_TOOL_FRAME])
    shape = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.02, 0.025, 0.02])
    box = c.createMultiBody(0.2, shape, -1, list(tool))
    ids = [joints[n] for n in (PR2_TORSO_JOINT, *PR2_ARM_JOINTS)]
    target = [TORSO] + [0.0] * 7
    forces = [c.getJointInfo(body, j)[10] for j in ids]
    c.setJointMotorControlArray(
        body, ids, pb.POSITION_CONTROL, targetPositions=target, forces=forces
    )
    fingers = [joints[n] for n in PR2_FINGER_JOINTS]
    c.setJointMotorControlArray(
        body, fingers, pb.POSITION_CONTROL, targetPositions=[0.0, 0.0], forces=[50.0, 50.0]
    )
    for _ in range(120):  # close without gravity, then lift the arm with it
        c.stepSimulation()
    gap = sum(c.getJointState(body, j)[0] for j in fingers)
    assert gap == pytest.approx(0.05, abs=1e-3)
    c.setGravity(0, 0, -9.81)
    target[2] = -0.3  # shoulder lift up: the hand rises by about 0.27 m
    c.setJointMotorControlArray(
        body, ids, pb.POSITION_CONTROL, targetPositions=target, forces=forces,
        positionGains=[0.05] * len(ids),
    )  # fmt: skip
    for _ in range(480):
        c.stepSimulation()
    hand, _ = _pose(c, body, links[PR2_TOOL_FRAME])
    assert hand[2] - tool[2] > 0.2
    assert np.linalg.norm(np.asarray(c.getBasePositionAndOrientation(box)[0]) - hand) < 0.005
