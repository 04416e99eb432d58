"""The numpy URDF chain: FK against PyBullet's, IK convergence, locked joints and bad input."""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data
import pytest
from pybullet_utils.bullet_client import BulletClient

from toolgrasp_cli.geometry import rot_z
from toolgrasp_cli.world import kinematics
from toolgrasp_cli.world.kinematics import Chain, IKRequest, SegmentRequest
from toolgrasp_cli.world.pr2 import PR2_ARM_JOINTS, PR2_TCP_LINK, PR2_TORSO_JOINT, pr2_urdf_path

PANDA = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
PANDA_BASE = (-0.42, 0.0, -0.40)
PR2_BASE = (-0.9, 0.1, -0.7)
TORSO = 0.17


@pytest.fixture(scope="module")
def pr2(tmp_path_factory: pytest.TempPathFactory) -> str:
    return pr2_urdf_path(cache_dir=str(tmp_path_factory.mktemp("urdf")))


@pytest.fixture()
def client() -> Iterator[BulletClient]:
    c = BulletClient(pb.DIRECT)
    try:
        yield c
    finally:
        c.disconnect()


def _joint_index(c: BulletClient, body: int) -> tuple[dict[str, int], dict[str, int]]:
    """Joint and link indices of a loaded body, by name."""
    joints, links = {}, {}
    for j in range(c.getNumJoints(body)):
        info = c.getJointInfo(body, j)
        joints[info[1].decode()] = j
        links[info[12].decode()] = j
    return joints, links


def _bullet_pose(
    c: BulletClient, body: int, joints: list[int], q: np.ndarray, link: int
) -> tuple[np.ndarray, np.ndarray]:
    for j, v in zip(joints, q, strict=True):
        c.resetJointState(body, j, float(v))
    ls = c.getLinkState(body, link, computeForwardKinematics=True)
    return np.asarray(ls[4]), np.asarray(c.getMatrixFromQuaternion(ls[5])).reshape(3, 3)


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Rotation angle between two rotations, accurate near zero (unlike arccos of the trace)."""
    d = Ra.T @ Rb
    return float(
        math.atan2(
            np.linalg.norm([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / 2,
            (np.trace(d) - 1) / 2,
        )
    )


def _check_fk_against_bullet(
    c: BulletClient,
    urdf: str,
    chain: Chain,
    q: np.ndarray,
    base_quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
    preset: dict[str, float] | None = None,
) -> None:
    body = c.loadURDF(
        urdf, basePosition=list(chain.base[:3, 3]), baseOrientation=base_quat, useFixedBase=True
    )
    joints, links = _joint_index(c, body)
    for name, v in (preset or {}).items():
        c.resetJointState(body, joints[name], v)
    p, R, axes, pts = chain.fk(q)
    ids = [joints[n] for n in chain.names]
    for k in range(q.shape[0]):
        bp, bR = _bullet_pose(c, body, ids, q[k], links[chain.tip])
        assert np.abs(p[k] - bp).max() < 1e-6
        assert _angle(R[k], bR) < 1e-6
        for i, j in enumerate(ids):  # a joint's frame is its child link's URDF frame
            ls = c.getLinkState(body, j, computeForwardKinematics=True)
            jR = np.asarray(c.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
            axis = jR @ np.asarray(c.getJointInfo(body, j)[13])
            assert np.abs(axes[k, i] - axis).max() < 1e-6
            slide = q[k, i] * axis if chain.kinds[i] == "prismatic" else 0.0
            assert np.abs(pts[k, i] - (np.asarray(ls[4]) - slide)).max() < 1e-6


def test_fk_matches_pybullet_panda(client: BulletClient) -> None:
    yaw = 0.3
    chain = Chain(PANDA, PANDA_BASE, "panda_grasptarget", base_rotation=rot_z(yaw))
    assert chain.n == 7 and chain.names[0] == "panda_joint1"
    q = chain.random_q(np.random.default_rng(1), 20)
    quat = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    _check_fk_against_bullet(client, PANDA, chain, q, quat)


def test_fk_matches_pybullet_pr2(client: BulletClient, pr2: str) -> None:
    chain = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO})
    assert chain.names == PR2_ARM_JOINTS
    assert list(chain.continuous) == [False] * 4 + [True, False, True]
    q = chain.random_q(np.random.default_rng(2), 20)
    q[:, chain.continuous] *= 2.0  # FK takes continuous joints beyond [-pi, pi]
    _check_fk_against_bullet(client, pr2, chain, q, preset={PR2_TORSO_JOINT: TORSO})


def _aligned_urdf() -> str:
    """Revolute joints about coordinate axes of unturned frames, one about -y and one about -x,
    offsets along one axis or several: the chain :meth:`Chain.fk` computes column by column."""
    joints = [
        ("1 0 0", "0.1 0 0.2"),
        ("0 -1 0", "0 0.15 0"),
        ("0 0 1", "0.3 -0.05 0.02"),
        ("-1 0 0", "0 0 0"),
        ("0 1 0", "0.2 0 0"),
    ]
    out = ['<robot name="aligned">', '<link name="l0"/>']
    for i, (axis, xyz) in enumerate(joints, start=1):
        out.append(
            f'<link name="l{i}"><inertial><mass value="0.5"/>'
            '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>'
        )
        out.append(
            f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/>'
            f'<origin xyz="{xyz}" rpy="0 0 0"/><axis xyz="{axis}"/>'
            '<limit lower="-3" upper="3" effort="1" velocity="1"/></joint>'
        )
    out.append("</robot>")
    return "\n".join(out)


def test_fk_of_coordinate_axes_column_by_column_is_the_general_fk(
    client: BulletClient, tmp_path: Path, pr2: str
) -> None:
    """The PR2's arm and a chain with negative axes take the column-by-column FK, which gives
    the general one's (4 x 4 products) answers to rounding and PyBullet's; the Panda (turned
    joint frames) and a chain of random axes take the general one."""
    path = tmp_path / "aligned.urdf"
    path.write_text(_aligned_urdf())
    rng = np.random.default_rng(5)
    for urdf, tip, locked in (
        (str(path), "l5", {}),
        (pr2, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO}),
    ):
        chain = Chain(urdf, PR2_BASE, tip, locked, base_rotation=rot_z(0.4))
        assert chain._aligned is not None, urdf
        q = 2.0 * chain.random_q(rng, 50)  # beyond the limits too: FK takes any value
        general = Chain(urdf, PR2_BASE, tip, locked, base_rotation=rot_z(0.4))
        general._aligned = None
        for got, want in zip(chain.fk(q), general.fk(q), strict=True):
            assert got.shape == want.shape and np.abs(got - want).max() < 1e-12
    quat = (0.0, 0.0, math.sin(0.2), math.cos(0.2))
    chain = Chain(str(path), PR2_BASE, "l5", base_rotation=rot_z(0.4))
    _check_fk_against_bullet(client, str(path), chain, chain.random_q(rng, 10), quat)
    assert Chain(PANDA, PANDA_BASE, "panda_grasptarget")._aligned is None
    random = tmp_path / "random.urdf"
    random.write_text(_random_urdf(np.random.default_rng(3)))
    assert Chain(str(random), (0.1, -0.2, 0.3), "l9")._aligned is None


def test_fk_of_a_few_rows_on_floats_is_the_same_bits_as_of_many(tmp_path: Path, pr2: str) -> None:
    """Up to ``_FEW_ROWS`` rows the column-by-column FK runs on Python floats: the two loops
    fill the same bits from the same sines and cosines, and a row's FK is the same alone, in a
    few rows and in many (a request's IK answer does not depend on its batch)."""
    path = tmp_path / "aligned.urdf"
    path.write_text(_aligned_urdf())
    rng = np.random.default_rng(11)
    for urdf, tip, locked in (
        (str(path), "l5", {}),
        (pr2, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO}),
    ):
        chain = Chain(urdf, PR2_BASE, tip, locked, base_rotation=rot_z(0.4))
        q = 2.0 * chain.random_q(rng, 40)
        s = np.sin(q.T) * chain._aligned_sign[:, None]
        c = np.cos(q.T)
        filled = []
        for turn in (chain._turn_rows, chain._turn_columns):
            out = [np.empty((3, 3, 40)), np.empty((3, 40))]
            out += [np.empty((chain.n, 3, 40)), np.empty((chain.n, 3, 40))]
            turn(s, c, *out)
            filled.append(out)
        for a, b in zip(*filled, strict=True):
            np.testing.assert_array_equal(a, b)
        many = chain.fk(q)
        assert len(q) > kinematics._FEW_ROWS
        for rows in (slice(0, 1), slice(5, 7), slice(10, 10 + kinematics._FEW_ROWS)):
            for got, want in zip(chain.fk(q[rows]), many, strict=True):
                np.testing.assert_array_equal(got, want[rows])


def _random_urdf(rng: np.random.Generator) -> str:
    """A chain of every supported joint type with random unit axes and rpy origins."""
    kinds = ["revolute", "fixed", "prismatic", "continuous", "revolute", "fixed", "prismatic"]
    kinds += ["revolute", "revolute"]
    out = ['<robot name="random">', '<link name="l0"/>']
    for i, kind in enumerate(kinds, start=1):
        xyz = " ".join(f"{v:.6f}" for v in rng.uniform(-0.3, 0.3, 3))
        rpy = " ".join(f"{v:.6f}" for v in rng.uniform(-math.pi, math.pi, 3))
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        axis = " ".join(f"{v:.12f}" for v in a)
        lim = '<limit lower="-0.3" upper="0.4" effort="1" velocity="1"/>'
        if kind == "revolute":
            lim = '<limit lower="-2.5" upper="2.0" effort="1" velocity="1"/>'
        out.append(
            f'<link name="l{i}"><inertial><mass value="0.5"/>'
            '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>'
        )
        out.append(
            f'<joint name="j{i}" type="{kind}"><parent link="l{i - 1}"/><child link="l{i}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>{lim}</joint>'
        )
    out.append("</robot>")
    return "\n".join(out)


def test_fk_any_axis_matches_pybullet(client: BulletClient, tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    path = tmp_path / "random.urdf"
    path.write_text(_random_urdf(rng))
    chain = Chain(str(path), (0.1, -0.2, 0.3), "l9")
    kinds = ("revolute", "prismatic", "continuous", "revolute", "prismatic", "revolute")
    assert chain.kinds == (*kinds, "revolute")
    q = chain.random_q(rng, 20)
    _check_fk_against_bullet(client, str(path), chain, q)
    # every link frame on the chain as well
    body = client.loadURDF(str(path), basePosition=[0.1, -0.2, 0.3], useFixedBase=True)
    joints, links = _joint_index(client, body)
    frames = chain.link_transforms(q[:3])
    assert list(frames) == [f"l{i}" for i in range(10)]
    for k in range(3):
        for name in chain.names:
            client.resetJointState(body, joints[name], float(q[k, chain.names.index(name)]))
        for name, T in frames.items():
            if name == "l0":
                assert np.allclose(T[k, :3, 3], [0.1, -0.2, 0.3])
                continue
            ls = client.getLinkState(body, links[name], computeForwardKinematics=True)
            assert np.abs(T[k, :3, 3] - ls[4]).max() < 1e-6
            bR = np.asarray(client.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
            assert _angle(T[k, :3, :3], bR) < 1e-6
    assert np.allclose(chain.tip_transform(q[:3]), frames["l9"])
    pose = chain.tip_pose(q[1])
    assert np.allclose(pose.p, frames["l9"][1, :3, 3]) and np.allclose(
        pose.R, frames["l9"][1, :3, :3]
    )


def _arm_chain(robot: str, pr2: str) -> Chain:
    """The Panda's or the PR2's arm (torso locked) from the base to the TCP."""
    if robot == "panda":
        return Chain(PANDA, PANDA_BASE, "panda_grasptarget")
    return Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO})


@pytest.mark.parametrize("robot", ["panda", "pr2"])
def test_ik_reaches_random_reachable_targets(robot: str, pr2: str) -> None:
    chain = _arm_chain(robot, pr2)
    rng = np.random.default_rng(4)
    goals = chain.random_q(rng, 15)
    # keep targets off the limits a little, where random targets are still reachable
    goals = chain.lower + 0.05 + (chain.upper - chain.lower - 0.1) * rng.uniform(size=goals.shape)
    p, R, _, _ = chain.fk(goals)
    for k in range(len(goals)):
        seeds = chain.random_q(rng, 25)
        q, pos, rot = chain.ik(p[k], R[k], seeds)
        best = int(np.argmin(pos + 0.1 * rot))
        assert pos[best] < 1e-3 and rot[best] < math.radians(0.5), (k, pos[best], rot[best])
        assert np.all(q >= chain.lower - 1e-12) and np.all(q <= chain.upper + 1e-12)
        p2 = chain.fk(q[best : best + 1])[0]
        assert np.linalg.norm(p2[0] - p[k]) == pytest.approx(pos[best])


def test_ik_batched_targets_and_prismatic_dof(tmp_path: Path) -> None:
    """Per-seed targets, and a free prismatic joint the IK moves along its axis."""
    path = tmp_path / "random.urdf"
    path.write_text(_random_urdf(np.random.default_rng(5)))
    chain = Chain(str(path), (0.0, 0.0, 0.0), "l9")
    rng = np.random.default_rng(6)
    goals = chain.random_q(rng, 4)
    p, R, _, _ = chain.fk(goals)
    _, pos, rot = chain.ik(p, R, goals + rng.normal(scale=0.05, size=goals.shape))
    assert pos.max() < 1e-3 and rot.max() < math.radians(0.5)
    # Seeds off the goals in the prismatic joints alone (by 0.1 m, within the limits): the IK
    # reaches the targets by sliding them back most of the way.
    slide = chain.prismatic
    assert slide.sum() == 2
    seeds = goals.copy()
    seeds[:, slide] = np.clip(goals[:, slide] + 0.1, chain.lower[slide], chain.upper[slide])
    seeds[:, slide] = np.where(
        seeds[:, slide] - goals[:, slide] < 0.05, goals[:, slide] - 0.1, seeds[:, slide]
    )
    q, pos, rot = chain.ik(p, R, seeds)
    assert pos.max() < 1e-3 and rot.max() < math.radians(0.5)
    off = np.abs(seeds[:, slide] - goals[:, slide])
    assert (off > 0.05).all() and (np.abs(q[:, slide] - goals[:, slide]) < 0.5 * off).all()


def test_ik_groups_answer_each_request_as_ik_alone(pr2: str) -> None:
    """One batch of independent requests (one seed or many, different step budgets, reachable
    and unreachable targets) gives every request exactly what ik() gives it alone: the arm's
    reachability answers must not depend on what else was asked in the same batch."""
    chain = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO})
    rng = np.random.default_rng(8)
    p, R, _, _ = chain.fk(chain.random_q(rng, 24))
    p[::5] += 2.0  # out of reach: these run to their step budget
    requests = [
        IKRequest(p[k], R[k], chain.random_q(rng, 1 if k % 3 else 12), (40, 80, 7)[k % 3])
        for k in range(len(p))
    ]
    alone = [chain.ik(r.p_target, r.R_target, r.seeds, iters=r.iters) for r in requests]
    batch = chain.ik_groups(requests)
    assert len(batch) == len(requests)
    for a, b in zip(alone, batch, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    converged = [bool(a[1].min() < 1e-4) for a in alone]
    assert any(converged) and not all(converged)
    assert chain.ik_groups([]) == []


def test_a_converged_seed_waits_for_its_request_and_stops_it_after_thirty_steps(pr2: str) -> None:
    """A seed that converges early is no longer computed (it would only repeat a zero step),
    yet it still counts: its request stops after 30 steps, so the other seeds end where 30
    steps of their own take them, and the early seed where it ended alone, bit for bit."""
    chain = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO})
    rng = np.random.default_rng(11)
    goal = chain.random_q(rng, 1)
    p, R, _, _ = chain.fk(goal)
    easy = chain.clamp(goal[0] + 0.02)
    hard = []
    for q in chain.random_q(rng, 40):
        _, pe, _ = chain.ik(p[0], R[0], q[None], iters=30)
        if pe[0] > 1e-3:  # not converged in 30 steps from here
            hard.append(q)
    assert len(hard) >= 3
    seeds = np.vstack([easy[None], *hard[:3]])
    q, pe, _ = chain.ik(p[0], R[0], seeds, iters=80)
    q_easy, pe_easy, _ = chain.ik(p[0], R[0], easy[None], iters=80)
    assert pe_easy[0] < 1e-4
    np.testing.assert_array_equal(q[0], q_easy[0])
    q_hard, _, _ = chain.ik(p[0], R[0], np.vstack(hard[:3]), iters=30)
    np.testing.assert_array_equal(q[1:], q_hard)


def _turned(R: np.ndarray, angle: float, rng: np.random.Generator) -> np.ndarray:
    """``R`` turned by ``angle`` about a random axis."""
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return (np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K) @ R


@pytest.mark.parametrize("robot", ["panda", "pr2"])
def test_beyond_reach_never_refuses_a_pose_the_ik_may_accept(robot: str, pr2: str) -> None:
    """The bound is sound: a pose the joints reach, moved by just under the IK's acceptance
    tolerances, is never called out of reach."""
    chain = _arm_chain(robot, pr2)
    rng = np.random.default_rng(11)
    q = chain.random_q(rng, 3000)
    # many with the elbow (the fourth joint of both) as straight as it goes: the far edge
    q[:1000, 3] = np.clip(0.0, chain.lower[3], chain.upper[3])
    p, R, _, _ = chain.fk(q)
    pos_tol, rot_tol = 0.005, math.radians(3.0)
    for k in range(len(q)):
        d = rng.normal(size=3)
        pk = p[k] + 0.999 * pos_tol * d / np.linalg.norm(d)
        assert chain.beyond_reach(pk, _turned(R[k], 0.999 * rot_tol, rng), pos_tol, rot_tol) == 0


def test_poses_beyond_reach_defeat_the_ik(pr2: str) -> None:
    """Every pose of a box around the arm that the bound calls out of reach is one no IK seed
    reaches either (many of them within 5 cm of the edge)."""
    chain = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO})
    rng = np.random.default_rng(12)
    R = chain.fk(chain.random_q(rng, 300))[1]
    p = rng.uniform([-0.7, -0.6, -0.6], [0.5, 0.6, 0.6], size=(300, 3))
    far = np.array([chain.beyond_reach(p[k], R[k], 0.005, math.radians(3.0)) for k in range(300)])
    out = np.flatnonzero(far > 0)
    assert 30 < len(out) < 270 and (far[out] < 0.05).sum() >= 5  # near the edge too
    # all at once (two chunks of the batched bound), the same answers as one by one
    p2, R2 = np.concatenate([p, p]), np.concatenate([R, R])
    assert np.array_equal(chain.beyond_reach_many(p2, R2, 0.005, math.radians(3.0)), [*far, *far])
    for k in out:
        _, pos, rot = chain.ik(p[k], R[k], chain.random_q(rng, 30), iters=200)
        ok = (pos < 0.005) & (rot < math.radians(3.0))
        assert not ok.any(), (k, far[k], pos.min())


def test_segment_deviation_is_the_tips_sagitta_and_turn(pr2: str) -> None:
    """On a straight joint line the tip strays from its chord by what geometry says: a turn of
    the shoulder pan by phi moves it on a circle about the pan's axis (the largest offset, at
    the middle point, is the sagitta r (1 - cos(phi / 2))); a turn of the wrist roll, whose axis
    runs through the TCP, turns the hand without moving it. The turn is measured from the end
    ``q_to``, so it is largest at the inner point nearest ``q_from``: 0.9 of the whole."""
    chain = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO})
    q = np.array([-0.4, 0.3, -1.0, -1.2, 0.5, -0.8, 0.3])
    pan, roll = q.copy(), q.copy()
    pan[0] += 0.6
    roll[6] += 1.0
    tip, _, axes, pts = chain.fk(q[None])
    v = tip[0] - pts[0, 0]
    r = float(np.linalg.norm(v - (v @ axes[0, 0]) * axes[0, 0]))
    (off_pan, turn_pan), (off_roll, turn_roll), (off_0, turn_0) = chain.segment_deviations(
        [SegmentRequest(pan[None], q), SegmentRequest(roll[None], q), SegmentRequest(q[None], q)]
    )
    assert off_pan[0] == pytest.approx(r * (1 - math.cos(0.3)), rel=1e-9) and r > 0.3
    assert turn_pan[0] == pytest.approx(0.9 * 0.6, rel=1e-6)
    assert off_roll[0] < 1e-9 and turn_roll[0] == pytest.approx(0.9, rel=1e-6)
    assert off_0[0] == 0.0 and turn_0[0] < 1e-6


def test_segment_deviations_answer_each_request_as_alone(pr2: str) -> None:
    chain = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO})
    rng = np.random.default_rng(11)
    requests = [
        SegmentRequest(chain.random_q(rng, k), chain.random_q(rng, 1)[0]) for k in (1, 3, 1, 17)
    ]
    batch = chain.segment_deviations(requests)
    for r, b in zip(requests, batch, strict=True):
        for x, y in zip(chain.segment_deviations([r])[0], b, strict=True):
            np.testing.assert_array_equal(x, y)
    assert [len(b[0]) for b in batch] == [1, 3, 1, 17] and chain.segment_deviations([]) == []


def test_the_bound_is_the_root_of_the_smallest_squared_distance_to_the_bit(pr2: str) -> None:
    """:meth:`Chain.beyond_reach_many` sums the squares coordinate by coordinate and roots the
    smallest only: the same bits as the root of every distance, reduced (the formula it
    replaced), over poses near and far (some 40 % of them beyond reach)."""
    chain = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO})
    rng = np.random.default_rng(13)
    R = chain.fk(chain.random_q(rng, 700))[1]
    p = rng.uniform([-0.9, -0.9, -0.8], [0.7, 0.9, 0.8], size=(700, 3))
    pos_tol, rot_tol = 0.005, math.radians(3.0)
    assert chain._reach is not None
    second, c, spacing, length, c_norm = chain._reach
    w = p + R @ c
    d = np.sqrt(((second[None] - w[:, None]) ** 2).sum(axis=2)).min(axis=1)
    want = np.maximum(0.0, d - spacing - length - pos_tol - rot_tol * c_norm)
    got = chain.beyond_reach_many(p, R, pos_tol, rot_tol)
    assert got.view(np.int64).tolist() == want.view(np.int64).tolist()
    assert 0.2 < (got > 0).mean() < 0.8


def test_nearest_of_one_vector_is_the_batch_answer_to_the_bit(pr2: str) -> None:
    """:meth:`Chain.nearest` turns a single joint vector's continuous joints on Python floats;
    it gives the bits of the batch path, also many turns away and at a half turn."""
    chain = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO})
    rng = np.random.default_rng(14)
    q = rng.uniform(-20.0, 20.0, size=(500, chain.n))
    ref = rng.uniform(-20.0, 20.0, size=(500, chain.n))
    ref[:50] = q[:50] - math.pi  # exactly half a turn apart
    ref[50:100] = q[50:100]  # no turn at all
    for k in range(len(q)):
        one = chain.nearest(q[k], ref[k])
        batch = chain.nearest(q[k : k + 1], ref[k : k + 1])[0]
        assert one.view(np.int64).tolist() == batch.view(np.int64).tolist(), k
        assert np.all(np.abs(one - ref[k])[chain.continuous] <= math.pi + 1e-12)
        assert np.array_equal(one[~chain.continuous], q[k][~chain.continuous])


def test_continuous_joints_wrap_in_ik(pr2: str) -> None:
    chain = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: TORSO})
    assert chain.lower[4] == -math.pi and chain.upper[4] == math.pi
    q = chain.clamp([[0, 0, 0, -1, 3 * math.pi / 2, -1, -7.0]])
    assert q[0, 4] == pytest.approx(-math.pi / 2) and q[0, 6] == pytest.approx(-7 + 2 * math.pi)
    goal = np.array([[-0.5, 0.3, -1.0, -1.0, math.pi - 0.05, -1.0, 0.5]])
    p, R, _, _ = chain.fk(goal)
    seed = goal.copy()
    seed[0, 4] = -math.pi + 0.1  # across the wrap from the goal
    _, pos, rot = chain.ik(p[0], R[0], seed)
    assert pos[0] < 1e-4 and rot[0] < 1e-3


def test_locked_torso_moves_tip_straight_up(pr2: str) -> None:
    q = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: 0.0}).random_q(
        np.random.default_rng(7), 5
    )
    low = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: 0.0}).fk(q)
    high = Chain(pr2, PR2_BASE, PR2_TCP_LINK, {PR2_TORSO_JOINT: 0.23}).fk(q)
    assert np.abs(high[0] - low[0] - [0.0, 0.0, 0.23]).max() < 1e-12
    assert np.abs(high[1] - low[1]).max() < 1e-12
    assert np.abs(high[2] - low[2]).max() < 1e-12
    # unlocked, the torso is the first DOF (prismatic along z)
    free = Chain(pr2, PR2_BASE, PR2_TCP_LINK)
    assert free.n == 8 and free.names[0] == PR2_TORSO_JOINT and free.kinds[0] == "prismatic"
    assert (free.lower[0], free.upper[0]) == (0.0, 0.33)
    _, _, axes, _ = free.fk(np.zeros((1, 8)))
    assert np.allclose(axes[0, 0], [0.0, 0.0, 1.0])


def _write(tmp_path: Path, joints: str) -> str:
    path = tmp_path / "bad.urdf"
    path.write_text(
        f'<robot name="bad"><link name="a"/><link name="b"/><link name="c"/>{joints}</robot>'
    )
    return str(path)


_OK = (
    '<joint name="j1" type="revolute"><parent link="a"/><child link="b"/>'
    '<axis xyz="0 0 1"/><limit lower="-1" upper="1"/></joint>'
)


@pytest.mark.parametrize(
    ("second", "tip", "locked", "match"),
    [
        ('<joint name="jf" type="floating"><parent link="b"/><child link="c"/></joint>', "c", {},
         "joint 'jf' has unsupported type 'floating'"),
        ('<joint name="jp" type="planar"><parent link="b"/><child link="c"/></joint>', "c", {},
         "joint 'jp' has unsupported type 'planar'"),
        ("", "nowhere", {}, "tip link 'nowhere' is not a link"),
        ('<joint name="j2" type="prismatic"><parent link="b"/><child link="c"/></joint>', "c", {},
         "prismatic joint 'j2' has no lower/upper limit"),
        ('<joint name="j2" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 0 0"/>'
         '<limit lower="0" upper="1"/></joint>', "c", {}, "joint 'j2' has a zero axis"),
        ("", "b", {"j9": 0.0}, "locked joint 'j9' is not between root and tip"),
        ("", "b", {"j1": 2.0}, "locked joint 'j1' value 2.0 is outside"),
        ("", "b", {"j1": 0.5}, "no movable joint between the root and 'b'"),
    ],
)  # fmt: skip
def test_bad_urdf_raises_value_error(
    tmp_path: Path, second: str, tip: str, locked: dict[str, float], match: str
) -> None:
    with pytest.raises(ValueError, match=match) as err:
        Chain(_write(tmp_path, _OK + second), (0, 0, 0), tip, locked)
    assert "\n" not in str(err.value)


def test_unreadable_urdf_raises_value_error(tmp_path: Path) -> None:
    path = tmp_path / "broken.urdf"
    path.write_text("<robot><link name='a'>")
    with pytest.raises(ValueError, match="cannot read URDF"):
        Chain(str(path), (0, 0, 0), "a")
    with pytest.raises(ValueError, match="cannot read URDF"):
        Chain(str(tmp_path / "missing.urdf"), (0, 0, 0), "a")
