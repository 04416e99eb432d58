"""The arm model: reachability of tool paths and grasps, planning, and a physical grasp."""

from __future__ import annotations

import itertools
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb
import pytest

from toolgrasp_cli.config import WorldConfig, load_config
from toolgrasp_cli.geometry import Pose, ToolPose
from toolgrasp_cli.state import ObjectState
from toolgrasp_cli.world.bullet import connect_direct
from toolgrasp_cli.world.kinematics import IKRequest, SegmentRequest
from toolgrasp_cli.world.robot import (
    GRIP_FROM_END,
    ArmModel,
    HandQuery,
    ObjectBox,
    PhysicalArm,
    Reach,
    hand_from_axes,
    hand_geometry,
    tool_in_hand_pose,
)
from toolgrasp_cli.world.robot.collision import pose_keys
from toolgrasp_cli.world.robot.model import IK_SEED_STAGES, _CheckRequest

PITCH = math.radians(30.0)
EDGE = math.pi / 2
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


PANDA = {"model": "panda", "base_position": (-0.42, 0.0, -0.40)}
"""The Panda at the base placement chosen with its reachability map."""


def robot_world(model: str) -> WorldConfig:
    """The shipped world with the given robot (the PR2 is the shipped default)."""
    world = load_config(CONFIGS).world
    if model == "pr2":
        return world
    return world.model_copy(update={"robot": world.robot.model_copy(update=PANDA)})


@pytest.fixture(scope="module", params=["pr2", "panda"])
def world(request: pytest.FixtureRequest) -> WorldConfig:
    return robot_world(request.param)


@pytest.fixture(scope="module")
def arm(world: WorldConfig) -> Iterator[ArmModel]:
    with ArmModel(world) as model:
        yield model


@pytest.fixture(scope="module", params=["width", "thickness"])
def tool_arm(
    world: WorldConfig, arm: ArmModel, request: pytest.FixtureRequest
) -> Iterator[ArmModel]:
    """The arm holding the tool, with either handle grasp (the configured one is ``arm``)."""
    if request.param == arm.tool_grip:
        yield arm
    else:
        with ArmModel(world, tool_grip=request.param) as model:
            yield model


def front_grasp(x: float, y: float, z: float) -> Pose:
    """TCP pose of a horizontal front grasp (approach +x, fingers closing along y)."""
    return hand_from_axes([x, y, z], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])


# --------------------------------------------------------------------------- frames
@pytest.mark.parametrize("grip", ["width", "thickness"])
def test_tool_grasp_transform(grip: str, world: WorldConfig) -> None:
    tp = ToolPose(0.2, 0.0, 0.08, 0.3, PITCH, EDGE)
    R_tool = tp.rotation()
    hand = tp.pose().compose(tool_in_hand_pose(world.tool.length, grip).inverse())
    # Approach along the tool axis, fingers closing across its width or thickness.
    assert np.allclose(hand.R[:, 2], R_tool[:, 0])
    across = R_tool[:, 1] if grip == "width" else R_tool[:, 2]
    assert abs(abs(hand.R[:, 1] @ across) - 1.0) < 1e-9
    # The TCP sits on the axis, GRIP_FROM_END from the rear end.
    rear = tp.tip - R_tool[:, 0] * world.tool.length
    assert np.linalg.norm(hand.p - (rear + R_tool[:, 0] * GRIP_FROM_END)) < 1e-9


def test_arm_uses_the_configured_grip(arm: ArmModel, world: WorldConfig) -> None:
    tp = ToolPose(0.2, 0.0, 0.08, 0.3, PITCH, EDGE)
    expected = tool_in_hand_pose(world.tool.length, world.robot.tool_grip)
    assert np.allclose(arm.tool_in_hand.R, expected.R)
    back = arm.hand_for_tool(tp).compose(arm.tool_in_hand)
    assert np.allclose(back.p, tp.tip) and np.allclose(back.R, tp.rotation())


def test_object_box_from_state() -> None:
    box = ObjectBox.from_state(ObjectState(0.2, -0.05, 0.3, 0.08, 0.04, 0.12))
    assert box.center == pytest.approx((0.2, -0.05, 0.04))
    assert box.half == pytest.approx((0.06, 0.02, 0.04))
    inside = box.contains(
        np.array(
            [
                [0.2, -0.05, 0.04],
                [0.2 + 0.055 * math.cos(0.3), -0.05 + 0.055 * math.sin(0.3), 0.01],
                [0.2, 0.0, 0.04],
            ]
        )
    )
    assert inside.tolist() == [True, True, False]


def test_hand_geometry_contains_the_links(arm: ArmModel) -> None:
    """The boxes of hand_geometry enclose the hand's collision shapes at any arm pose."""
    model = arm._arm
    q = np.array([0.3, -0.4, 0.2, -2.2, 0.5, 2.0, -0.7])
    q = np.clip(q, arm._kin.lower, arm._kin.upper)
    opening = 0.05
    model.set_config(q, opening)
    boxes = {name: (c, h) for name, c, h in hand_geometry(arm.world, opening)}
    assert {"palm", "finger_left", "finger_right", "flange"} <= set(boxes)
    for link in arm.spec.hand_links:
        for local in _link_points(model, link):
            inside = [np.all(np.abs(local - c) <= h + 1e-6) for c, h in boxes.values()]
            assert any(inside), (link, local)


def _link_points(model: object, link: str) -> list[np.ndarray]:
    """Points of a hand link's collision shapes (mesh vertices or box corners), in the TCP frame."""
    from toolgrasp_cli.world.robot.panda_spec import panda_mesh_vertices

    j = model.link_id(link)  # type: ignore[attr-defined]
    body, cid = model.body, model.cid  # type: ignore[attr-defined]
    tcp = model.tcp()  # type: ignore[attr-defined]
    ls = pb.getLinkState(body, j, computeForwardKinematics=True, physicsClientId=cid)
    R = np.asarray(pb.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
    if not link.startswith("panda"):  # box shapes are given in the link's inertial frame
        R = np.asarray(pb.getMatrixFromQuaternion(ls[1])).reshape(3, 3)
        origin = np.asarray(ls[0])
    else:
        origin = np.asarray(ls[4])
    out = []
    mesh = {"panda_hand": "hand", "panda_leftfinger": "finger", "panda_rightfinger": "finger"}
    if link.startswith("panda"):
        v = panda_mesh_vertices(mesh.get(link, "link7"))
        if link == "panda_rightfinger":
            v = v * [-1.0, -1.0, 1.0]  # URDF: the right finger's mesh is turned by pi about z
        out.append(v)
    else:
        # PyBullet turns a URDF cylinder into a mesh (dimensions = its scale): its size comes
        # from the URDF, its frame (in the link's inertial frame) from PyBullet.
        root = ET.parse(model.spec.urdf).getroot()  # type: ignore[attr-defined]
        el = next(e for e in root.findall("link") if e.get("name") == link)
        geoms = [c.find("geometry")[0] for c in el.findall("collision")]  # type: ignore[index]
        shapes = pb.getCollisionShapeData(body, j, physicsClientId=cid)
        assert len(shapes) == len(geoms)
        for shape, geom in zip(shapes, geoms, strict=True):
            if geom.tag == "cylinder":  # along the shape's z
                r, h = float(geom.get("radius", "0")), float(geom.get("length", "0"))
                half = np.array([r, r, h / 2])
            else:  # box: full extents
                half = np.asarray(shape[3]) / 2
            Rs = np.asarray(pb.getMatrixFromQuaternion(shape[6])).reshape(3, 3)
            corners = np.array(list(itertools.product((-1, 1), repeat=3))) * half
            out.append(corners @ Rs.T + np.asarray(shape[5]))
    return [((v @ R.T + origin) - tcp.p) @ tcp.R for v in out]


# --------------------------------------------------------------------------- tool paths
@pytest.mark.parametrize("roll", [0.0, EDGE])
def test_tool_pose_in_the_middle_is_reachable(tool_arm: ArmModel, roll: float) -> None:
    tp = ToolPose(0.18, 0.0, 0.03, 0.0, PITCH, roll)
    r = tool_arm.reach_tool_path([tp])
    assert r.ok, r.reason
    assert r.reason == "" and len(r.joints) == 1
    tcp = tool_arm.tcp_pose(r.joints[0])
    target = tool_arm.hand_for_tool(tp)
    assert np.linalg.norm(tcp.p - target.p) < 0.005
    assert np.allclose(tcp.R, target.R, atol=0.05)


def test_tool_pose_in_a_wall_or_below_the_floor_is_refused(tool_arm: ArmModel) -> None:
    r = tool_arm.reach_tool_path([ToolPose(0.2, 0.20, 0.1, 0.0, PITCH, EDGE)])
    assert not r.ok and "wall_left" in r.reason and r.reason.startswith("pose 0")
    r = tool_arm.reach_tool_path([ToolPose(0.2, 0.0, -0.01, 0.0, PITCH, EDGE)])
    assert not r.ok and "floor" in r.reason


def test_tool_segment_through_a_side_wall_is_refused(tool_arm: ArmModel) -> None:
    # Both ends are clear of the shelf (the second is in the neighbouring cell), the move is not.
    a = ToolPose(0.18, 0.0, 0.03, 0.0, PITCH, EDGE)
    b = ToolPose(0.18, 0.40, 0.03, 0.0, PITCH, EDGE)
    assert tool_arm._tool_free(b.pose(), []) == ""
    r = tool_arm.reach_tool_path([a, b])
    assert not r.ok
    assert r.reason.startswith("segment 0-1: tool hits wall_left"), r.reason
    assert len(r.joints) == 1


def test_object_box_blocks_the_tool_unless_contact(tool_arm: ArmModel) -> None:
    box = ObjectBox((0.2, 0.0, 0.04), 0.0, (0.05, 0.04, 0.04))
    inside = ToolPose(0.16, 0.0, 0.03, 0.0, PITCH, EDGE)
    r = tool_arm.reach_tool_path([inside], box)
    assert not r.ok and r.reason == "pose 0: tool hits object"
    touching = ToolPose(0.16, 0.0, 0.03, 0.0, PITCH, EDGE, contact=True)
    assert tool_arm.reach_tool_path([touching], box).ok
    # A non-contact move straight through the box is refused by the sweep ...
    start = ToolPose(0.08, 0.0, 0.03, 0.0, PITCH, EDGE)
    through = ToolPose(0.30, 0.0, 0.03, 0.0, PITCH, EDGE)
    r = tool_arm.reach_tool_path([start, through], box)
    assert not r.ok and r.reason.startswith("segment 0-1: tool hits object")
    # ... but a push into the box face, ending in a contact pose, is fine.
    r = tool_arm.reach_tool_path([start, touching, start], box)
    assert r.ok, r.reason
    assert len(r.joints) == 3


def test_reach_tool_path_is_deterministic(arm: ArmModel, world: WorldConfig) -> None:
    path = [
        ToolPose(0.06, 0.05, 0.03, 0.2, PITCH, EDGE),
        ToolPose(0.12, 0.05, 0.03, 0.2, PITCH, EDGE, contact=True),
        ToolPose(0.06, 0.05, 0.03, 0.2, PITCH, EDGE),
    ]
    first = arm.reach_tool_path(path)
    arm.reach_tool_path([ToolPose(0.25, -0.1, 0.1, -0.4, PITCH, 0.0)])  # something in between
    assert arm.reach_tool_path(path) == first
    with ArmModel(world) as other:
        assert other.reach_tool_path(path) == first


def test_reach_tool_paths_answer_as_one_by_one(tool_arm: ArmModel) -> None:
    """The batched check (every action at every node of a plan level at once) gives each path
    the answer it gets alone, each against its own object box: a push into one box is not
    blocked by another path's box standing in its way."""
    box = ObjectBox((0.2, 0.0, 0.04), 0.0, (0.05, 0.04, 0.04))
    start = ToolPose(0.08, 0.0, 0.03, 0.0, PITCH, EDGE)
    touching = ToolPose(0.16, 0.0, 0.03, 0.0, PITCH, EDGE, contact=True)
    through = ToolPose(0.30, 0.0, 0.03, 0.0, PITCH, EDGE)
    far = ObjectBox((0.3, 0.1, 0.04), 0.0, (0.03, 0.03, 0.04))
    paths: list[tuple[list[ToolPose], ObjectBox | None]] = [
        ([start, touching, start], box),
        ([start, through], box),
        ([start, through], far),  # the first path's box is not this one's obstacle
        ([ToolPose(0.2, 0.20, 0.1, 0.0, PITCH, EDGE)], None),
        ([ToolPose(0.06, 0.05, 0.03, 0.2, PITCH, EDGE)], None),
    ]
    batch = tool_arm.reach_tool_paths(paths)
    assert batch == [tool_arm.reach_tool_path(p, b) for p, b in paths]
    assert [r.ok for r in batch] == [True, False, True, False, True]


# --------------------------------------------------------------------------- grasps
def test_the_pr2_pulls_the_tall_pouch_from_a_low_hover() -> None:
    """The cat-food pouch (19 cm) standing square 17 cm deep: every top pull is available for
    the PR2 with the shipped hover (1.5 cm above the top) and the tool at its 10 degree pitch;
    with a 3 cm hover the hand above the tool meets the 26 cm ceiling at the first pose, and
    only a levelled tool (the pull's fit) keeps it under."""
    from toolgrasp_cli.actions import ToolPathBuilder, plan_tool_path

    cfg = load_config(CONFIGS)
    s = ObjectState(0.17, 0.0, 0.0, 0.19, 0.14, 0.04)
    pitch = math.radians(cfg.actions.params.pull_pitch_deg)
    with ArmModel(cfg.world) as pr2:
        for hover, fit, ok in (
            (cfg.actions.params.hover, 0.0, True),
            (0.03, 0.0, False),
            (0.03, cfg.actions.params.fit_pitch_step_deg, True),
        ):
            paths = ToolPathBuilder(
                cfg.world,
                cfg.actions.params.model_copy(update={"hover": hover, "fit_pitch_step_deg": fit}),
            )
            for a in ("a8", "a9", "a10"):
                path, reach = plan_tool_path(paths, pr2, a, s)
                assert reach.ok is ok, (hover, a, reach.reason)
                assert ok or (reach.reason.startswith("pose 0:") and "ceiling" in reach.reason)
                levelled = all(p.pitch < pitch - 1e-9 for p in path)
                assert levelled is (hover == 0.03 and fit > 0), (hover, a, [p.pitch for p in path])


def test_a_pull_against_the_left_wall_presses_nearer_the_middle() -> None:
    """D2's bath toy against the left wall: a8 at the top's centre puts a finger of the hand
    above the flat tool into the wall; the pull's fit presses 1 cm nearer the cell's middle
    (its pitch fits do not help: they lower the hand, not move it), which clears it."""
    from toolgrasp_cli.actions import ToolPathBuilder, plan_tool_path
    from toolgrasp_cli.analysis.reachability import nominal_states

    cfg = load_config(CONFIGS)
    s = next(s for sp, s in nominal_states(cfg, "d2") if sp.object == "bath_toy")
    assert s.y > 0.1  # against the left wall
    fitted = ToolPathBuilder(cfg.world, cfg.actions.params)
    unshifted = ToolPathBuilder(
        cfg.world, cfg.actions.params.model_copy(update={"fit_shift_step": 0.0})
    )
    with ArmModel(cfg.world, tool_margin=cfg.actions.params.clearance) as pr2:
        blocked = plan_tool_path(unshifted, pr2, "a8", s)[1]
        path, reach = plan_tool_path(fitted, pr2, "a8", s)
    assert not blocked.ok and "wall_left" in blocked.reason
    assert reach.ok, reach.reason
    nominal = fitted.path("a8", s)
    for p0, p1 in zip(nominal, path, strict=True):
        assert math.hypot(p1.x - p0.x, p1.y - p0.y) == pytest.approx(0.01)
        assert p1.y < p0.y and (p1.z, p1.pitch) == (p0.z, p0.pitch)


def test_front_grasp_in_the_middle_is_reachable(arm: ArmModel) -> None:
    pre = front_grasp(0.04, 0.0, 0.06)
    r = arm.reach_hand(front_grasp(0.12, 0.0, 0.06), opening=0.06, approach=[pre])
    assert r.ok, r.reason
    assert len(r.joints) == 2


APPROACHES = {
    "pr2": ([0.18, 0.0, 0.07], [0.15, 0.0, 0.07]),
    "panda": ([0.12, 0.0, 0.06], [0.04, 0.0, 0.06]),
}
"""A front grasp each robot reaches, with the fingers closing along -y, and its pre-grasp."""


def test_a_grasps_approach_runs_straight(arm: ArmModel, world: WorldConfig) -> None:
    """Pre-grasp to grasp is a straight line in joint space, so the pre-grasp's solution must
    lie where that line keeps the TCP on the straight approach. The PR2's grasp is 3 cm in:
    the batched IK's first free pre-grasp solution lies in another family (3.2 rad away on a
    joint), and the PR2 swung through it until the approach was tested; it now takes one near
    the grasp's (the straight test refuses the other, and so does the collision check on the
    way; with both switched off this fails). The Panda does not reach that grasp; it is held
    to the same on an ordinary one in the middle of the cell."""
    grasp, back = APPROACHES[world.robot.model]
    h = hand_from_axes(grasp, [1.0, 0.0, 0.0], [0.0, -1.0, 0.0])
    pre = hand_from_axes(back, [1.0, 0.0, 0.0], [0.0, -1.0, 0.0])
    r = arm.reach_hand(h, opening=0.08, approach=[pre])
    assert r.ok, r.reason
    ((off, turn),) = arm._kin.segment_deviations([SegmentRequest([r.joints[1]], r.joints[0])])
    assert off[0] <= world.robot.approach_deviation
    assert math.degrees(turn[0]) <= world.robot.approach_turn_deg
    assert np.abs(np.subtract(r.joints[1], r.joints[0])).max() < 1.0


def test_a_pregrasp_only_another_ik_family_reaches_is_refused() -> None:
    """The same for a grasp turned 16 degrees, 9 cm in: every pre-grasp solution the IK checks
    strays from the straight approach by more than the centimetre allowed (the nearest, from
    the grasp's own solution, by 14 mm; the batched IK's others, in other families, by 4-47
    cm), and the reason says so."""
    a, c = np.array([0.96, -0.28, 0.0]), np.array([-0.28, -0.96, 0.0])
    a, c = a / np.linalg.norm(a), c / np.linalg.norm(c)
    p = np.array([0.19, 0.0, 0.07])
    with ArmModel(robot_world("pr2")) as arm:
        r = arm.reach_hand(
            hand_from_axes(p, a, c), opening=0.08, approach=[hand_from_axes(p - 0.09 * a, a, c)]
        )
    assert not r.ok and len(r.joints) == 1
    assert r.reason.startswith("approach 0: the straight joint path strays ")
    off_mm = int(r.reason.split("strays ")[1].split(" mm")[0])
    assert off_mm > 1000 * robot_world("pr2").robot.approach_deviation


def test_the_fallback_ik_solves_its_seeds_a_stage_at_a_time() -> None:
    """The batched IK after a failed fast IK solves its seeds in stages (``IK_SEED_STAGES``):
    the grasp of the test above, whose fast solution puts the forearm on the floor, takes a free
    solution of the first stage (two nominal poses; the fast IK's own seed, DLS alone from
    the nominal grasp pose, is not solved again) and solves no other seed; its pre-grasp,
    whose solutions all stray from the straight approach, goes on to the second stage and
    stops there, its four solutions checked (``max_checks``), where the fixed seeds are 17."""
    a, c = np.array([0.96, -0.28, 0.0]), np.array([-0.28, -0.96, 0.0])
    a, c = a / np.linalg.norm(a), c / np.linalg.norm(c)
    p = np.array([0.19, 0.0, 0.07])
    grasp, pre = hand_from_axes(p, a, c), hand_from_axes(p - 0.09 * a, a, c)
    with ArmModel(robot_world("pr2")) as arm:
        assert len(arm._fixed_seeds) == 17 and IK_SEED_STAGES == (2, 8)
        solve = arm._kin.ik_groups
        rows: list[list[int]] = []
        seeds: list[np.ndarray] = []

        def counted(requests: list[IKRequest], **kw: float) -> list[tuple[Any, Any, Any]]:
            rows.append([len(np.atleast_2d(r.seeds)) for r in requests])
            seeds.extend(np.atleast_2d(r.seeds) for r in requests)
            return solve(requests, **kw)

        arm._kin.ik_groups = counted  # type: ignore[method-assign,assignment]
        r = arm.reach_hand(grasp, opening=0.08)
        assert r.ok, r.reason
        assert rows == [[1], [2]]
        ready = np.asarray(arm.spec.ready_grasp)
        assert np.array_equal(seeds[0], ready[None])  # the fast IK's seed, not solved again
        assert not np.all(seeds[1] == ready, axis=1).any()
        others = arm._fixed_seeds[~np.all(arm._fixed_seeds == ready, axis=1)]
        assert np.array_equal(seeds[1], others[:2])  # the first two fixed seeds
        rows.clear()
        arm.clear_cache()
        r = arm.reach_hand(grasp, opening=0.08, approach=[pre])
        assert not r.ok and r.reason.startswith("approach 0: the straight joint path strays ")
        assert rows == [[1], [2], [1], [2], [6]]


@pytest.mark.parametrize(
    ("grasp", "hit"),
    [((0.29, 0.0, 0.12), "floor"), ((0.28, -0.1, 0.10), "wall_right")],
)
def test_a_grasp_whose_approach_sweeps_the_forearm_through_the_shelf_is_refused(
    grasp: tuple[float, float, float], hit: str
) -> None:
    """Deep front grasps of the PR2 whose grasp and pre-grasp (9 cm back) are each reachable
    and free: on the straight joint-space line between them the forearm dips into the floor or
    swings into the right wall, so the grasp is refused, and the reason says where."""
    x, y, z = grasp
    hand, pre = front_grasp(x, y, z), front_grasp(x - 0.09, y, z)
    with ArmModel(robot_world("pr2")) as arm:
        assert arm.reach_hand(hand, opening=0.08).ok
        assert arm.reach_hand(pre, opening=0.08).ok
        r = arm.reach_hand(hand, opening=0.08, approach=[pre])
    assert not r.ok and len(r.joints) == 1
    assert r.reason == f"approach 0: on the way to the grasp, link r_forearm_link hits {hit}"


def test_grasp_at_the_back_wall_behind_the_object_is_not(arm: ArmModel) -> None:
    obj = ObjectBox((0.2, 0.0, 0.06), 0.0, (0.03, 0.06, 0.06))
    r = arm.reach_hand(front_grasp(0.35, 0.0, 0.06), opening=0.06, obstacles=[obj])
    assert not r.ok
    assert r.reason.startswith("grasp: ")
    assert isinstance(r, Reach) and r.joints == ()


def test_a_grasp_beyond_the_pr2s_reach_is_refused_before_any_ik(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The back of the cell straight ahead is a centimetre past the PR2's arm: the bound says so
    and the IK is never asked (a pose just in front of it is still solved by the IK)."""
    with ArmModel(robot_world("pr2")) as arm:
        asked: list[int] = []
        ik_groups = arm._kin.ik_groups
        monkeypatch.setattr(
            arm._kin,
            "ik_groups",
            lambda reqs, **kw: asked.append(len(reqs)) or ik_groups(reqs, **kw),
        )
        r = arm.reach_hand(front_grasp(0.35, 0.0, 0.06), opening=0.06)
        assert not r.ok and r.reason.startswith("grasp: out of reach by ") and asked == []
        near = arm.reach_hand(front_grasp(0.30, 0.0, 0.12), opening=0.06)
        assert asked and "out of reach" not in near.reason


def test_reach_hand_is_cached_and_order_independent(arm: ArmModel, world: WorldConfig) -> None:
    a, b = front_grasp(0.10, 0.05, 0.08), front_grasp(0.14, -0.05, 0.10)
    ra = arm.reach_hand(a, opening=0.05)
    hits = arm.stats["hand_cache_hits"]
    assert arm.reach_hand(a, opening=0.05) is ra
    assert arm.stats["hand_cache_hits"] == hits + 1
    with ArmModel(world) as other:
        rb = other.reach_hand(b, opening=0.05)
        assert other.reach_hand(a, opening=0.05) == ra
    assert arm.reach_hand(b, opening=0.05) == rb


def test_reach_hands_answers_as_reach_hand_one_by_one(arm: ArmModel, world: WorldConfig) -> None:
    """The batched query gives each pose the answer (reason and joints) a fresh model gives it
    alone, shares answers between repeated poses, and fills the same memo."""
    poses = [
        front_grasp(x, y, z)
        for x, y, z in [(0.12, 0.0, 0.06), (0.30, 0.1, 0.12), (0.05, -0.15, 0.2), (0.6, 0.0, 0.1)]
    ]
    queries = [
        HandQuery(h, 0.06, (Pose.from_matrix(h.p - np.array([0.08, 0.0, 0.0]), h.R),))
        for h in poses
    ]
    queries.append(queries[0])
    obj = (ObjectBox((0.2, 0.0, 0.06), 0.0, (0.03, 0.06, 0.06)),)
    with ArmModel(world) as batched:
        replies = batched.reach_hands(queries, obj)
        assert batched.stats == {"hand_queries": 5, "hand_cache_hits": 1}
        assert replies[4] is replies[0]
        for q, r in zip(queries, replies, strict=True):
            with ArmModel(world) as alone:
                assert (
                    alone.reach_hand(q.hand, opening=q.opening, approach=q.approach, obstacles=obj)
                    == r
                )
            assert (
                batched.reach_hand(q.hand, opening=q.opening, approach=q.approach, obstacles=obj)
                is r
            )
    assert {r.ok for r in replies} == {True, False}


# --------------------------------------------------------------------------- planning
def test_home_is_free_and_outside_the_cell(arm: ArmModel) -> None:
    assert arm.is_free(arm.home()) == ""
    model = arm._arm
    model.set_config(arm.home(), 0.08)
    front = max(
        pb.getAABB(model.body, j, physicsClientId=model.cid)[1][0] for j in model.collision_links
    )
    assert front < 0.0


def test_plan_to_a_grasp_is_collision_free_and_deterministic(arm: ArmModel) -> None:
    # High under the ceiling, approach turned 34 deg: the straight joint-space motion from home
    # sweeps the hand through the ceiling board, so the planner has to search.
    app = np.array([math.cos(0.6), -math.sin(0.6), 0.0])
    r = arm.reach_hand(hand_from_axes([0.12, 0.0, 0.2], app, [-app[1], app[0], 0.0]), opening=0.06)
    assert r.ok, r.reason
    goal = np.asarray(r.joints[0])
    home = np.asarray(arm.home())
    assert "ceiling" in arm._motion_reason(home, goal, 0.06, [], 0.01)
    box = ObjectBox((0.3, 0.1, 0.05), 0.0, (0.03, 0.03, 0.05))  # an object the path must avoid
    path = arm.plan_to(goal, opening=0.06, seed=3, obstacles=[box], timeout=5.0)
    assert path is not None and len(path) >= 3
    assert path[0] == pytest.approx(arm.home()) and path[-1] == pytest.approx(goal)
    for a, b in itertools.pairwise(path):
        n = max(1, math.ceil(np.abs(np.subtract(b, a)).max() / 0.01))
        for k in range(n + 1):
            q = np.asarray(a) + (np.asarray(b) - np.asarray(a)) * (k / n)
            assert arm.is_free(q, opening=0.06, obstacles=[box]) == ""
    assert arm.plan_to(goal, opening=0.06, seed=3, obstacles=[box], timeout=5.0) == path


def test_motion_plans_are_bounded_by_checks_not_by_the_clock() -> None:
    """RRT-Connect's budget is a number of validity checks: a slow checker (a busy machine)
    finds the same path as a fast one, and a search without a way through stops after its
    budget, however long that took."""
    import time

    from toolgrasp_cli.world.robot.planner import rrt_connect

    def wall(q: np.ndarray) -> bool:  # a wall across the square with a gap at the top
        return not (abs(q[0]) < 0.1 and q[1] < 0.8)

    def slow(q: np.ndarray) -> bool:
        time.sleep(2e-5)
        return wall(q)

    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    start, goal = np.array([-0.9, -0.9]), np.array([0.9, -0.9])
    kw = {"seed": 4, "resolution": 0.02}
    fast_path, fast_spent = rrt_connect(wall, start, goal, lo, hi, max_checks=50_000, **kw)
    slow_path, slow_spent = rrt_connect(slow, start, goal, lo, hi, max_checks=50_000, **kw)
    assert fast_path is not None and len(fast_path) >= 3
    assert slow_path == fast_path and slow_spent == fast_spent < 50_000

    def closed(q: np.ndarray) -> bool:  # the wall without its gap: no path
        return not abs(q[0]) < 0.1

    none, spent = rrt_connect(closed, start, goal, lo, hi, max_checks=3_000, **kw)
    assert none is None and 3_000 <= spent < 3_100


def test_plan_to_refuses_a_colliding_goal(arm: ArmModel) -> None:
    # The hand 1 cm deep in the cell's floor board: an IK solution, but in collision.
    hand = front_grasp(0.15, 0.0, -0.01)
    qs, pe, _ = arm._kin.ik(hand.p, hand.R, np.asarray(arm.spec.seeds))
    q = qs[int(np.argmin(pe))]
    assert pe.min() < 0.005
    assert "hits" in arm.is_free(q)
    assert arm.plan_to(q, timeout=0.5) is None


# --------------------------------------------------------------------------- physics
def test_physical_arm_grasps_and_lifts_a_box(arm: ArmModel, world: WorldConfig) -> None:
    c = connect_direct()
    try:
        c.setGravity(0.0, 0.0, -9.81)
        c.setTimeStep(world.sim.timestep)
        c.setPhysicsEngineParameter(numSolverIterations=world.sim.solver_iterations)
        floor = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.2, 0.3, 0.01])
        c.createMultiBody(0.0, floor, -1, [0.2, 0.0, -0.01])
        shape = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.02, 0.02, 0.04])
        box = c.createMultiBody(0.2, shape, -1, [0.12, 0.0, 0.04])
        c.changeDynamics(box, -1, lateralFriction=1.0)
        for _ in range(30):
            c.stepSimulation()

        grasp = arm.reach_hand(
            front_grasp(0.12, 0.0, 0.06),
            opening=0.07,
            approach=[front_grasp(0.04, 0.0, 0.06)],
        )
        assert grasp.ok, grasp.reason
        q_grasp, q_pre = grasp.joints
        path = arm.plan_to(q_pre, opening=0.08)
        assert path is not None

        robot = PhysicalArm(c, world)
        robot.set_joints(arm.home(), opening=0.08)
        robot.follow(path, steps_per_segment=120)
        assert np.linalg.norm(robot.tcp_pose().p - [0.04, 0.0, 0.06]) < 0.01
        robot.open_gripper(0.07)
        robot.follow([q_grasp], steps_per_segment=120)
        width = robot.close_gripper(20.0)
        assert 0.035 < width < 0.045  # the fingers stopped on the 4 cm box

        z_box, z_tcp = c.getBasePositionAndOrientation(box)[0][2], robot.tcp_pose().p[2]
        robot.lift(0.05)
        for _ in range(60):
            c.stepSimulation()
        assert robot.tcp_pose().p[2] - z_tcp == pytest.approx(0.05, abs=0.005)
        assert c.getBasePositionAndOrientation(box)[0][2] - z_box == pytest.approx(0.05, abs=0.005)
    finally:
        c.disconnect()


def test_nominal_states_of_the_grids_are_the_grids_poses() -> None:
    """The states the base placement was chosen on: every trial of D1 and D2, the box's first
    axis its longer side, D2's objects against the left wall."""
    from toolgrasp_cli.analysis.reachability import nominal_states

    cfg = load_config(CONFIGS)
    d1, d2 = nominal_states(cfg, "d1"), nominal_states(cfg, "d2")
    assert len(d1) == 600 and len(d2) == 100
    for _, s in d1 + d2:
        assert s.d >= s.w > 0 and s.h > 0
        assert -math.pi / 2 < s.theta <= math.pi / 2
    for sp, s in d2:
        _, hy = cfg.objects[sp.object].footprint_half(sp.yaw)
        assert s.y + hy == pytest.approx(cfg.world.shelf.cell_width / 2 - sp.wall_gap)


def _random_rotations(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return [np.asarray(pb.getMatrixFromQuaternion(list(v))).reshape(3, 3) for v in q]


def _exhaustive_first_hit(cid: int, body: int, others: list, margin: float) -> str:
    """The answer without any bound: the exact query against every obstacle, in order."""
    for bid, name, *_ in others:
        if pb.getClosestPoints(body, bid, margin, physicsClientId=cid):
            return name
    return ""


def test_bounded_hand_and_tool_checks_answer_as_exhaustive_queries(arm: ArmModel) -> None:
    """The hand's and the tool's collision checks skip PyBullet where a bounding box proves
    them clear; on random poses all over the cell (walls, floor, ceiling, the front) and an
    object box, they name the same first contact as exact queries against everything."""
    rng = np.random.default_rng(7)
    hand, cid = arm._free_hand, arm._cid
    box = arm._place_box(ObjectBox((0.2, 0.05, 0.05), 0.4, (0.06, 0.03, 0.05)), "object")
    others = [*arm._shelf_aabb, box]
    lo, hi = np.array([-0.1, -0.25, -0.05]), np.array([0.45, 0.25, 0.32])
    answers = {"hand": [], "tool": []}
    try:
        for R in _random_rotations(rng, 300):
            pose = Pose.from_matrix(rng.uniform(lo, hi), R)
            opening = float(rng.uniform(0.0, 0.08))
            got = hand.check(pose, opening, others, arm.margin)
            hand.place(pose, opening)
            want = ""
            for bid, part in hand.parts:
                name = _exhaustive_first_hit(cid, bid, others, arm.margin)
                if name:
                    want = f"link {part.link} hits {name}"
                    break
            assert got == want, (pose, opening)
            answers["hand"].append(got)
            got = arm._tool_free(pose, [box])
            arm._place_tool(pose)
            name = _exhaustive_first_hit(cid, arm._tool, others, arm.tool_margin)
            assert got == (f"tool hits {name}" if name else ""), pose
            answers["tool"].append(got)
    finally:
        arm._park_boxes()
    for kind, got in answers.items():  # the poses test both answers, and more than one wall
        assert 0.1 < np.mean([a == "" for a in got]) < 0.9, kind
        assert len({a.rsplit(" ", 1)[-1] for a in got if a}) >= 4, kind
    # the hand at many poses in one call: the same answers as one by one
    poses = [Pose.from_matrix(rng.uniform(lo, hi), R) for R in _random_rotations(rng, 200)]
    try:
        many = hand.check_many(poses, 0.06, others, arm.margin)
        assert many == [hand.check(pose, 0.06, others, arm.margin) for pose in poses]
        assert 0.1 < np.mean([a == "" for a in many]) < 0.9
    finally:
        arm._park_boxes()


def test_arm_check_names_the_first_obstacle_a_query_of_the_whole_arm_finds(arm: ArmModel) -> None:
    """The arm's check queries only the (link, obstacle) pairs whose boxes come within the
    margin; on random configurations it names the same obstacle and link as querying the whole
    arm against each obstacle in order (where no self-collision comes first)."""
    rng = np.random.default_rng(8)
    box = arm._place_box(ObjectBox((0.2, 0.05, 0.05), 0.4, (0.06, 0.03, 0.05)), "object")
    others = [*arm._shelf_aabb, box]
    body, cid, names = arm._arm.body, arm._cid, arm._names
    q = arm._kin.random_q(rng, 400)  # within the joint limits, many reaching into the cell
    got = []
    try:
        for qk in q:
            why = arm._check_arm(qk, 0.06, None, [box])
            if why.startswith("self-collision"):
                continue
            want = ""
            for bid, name, *_ in others:
                pts = pb.getClosestPoints(body, bid, arm.margin, physicsClientId=cid)
                if pts:
                    want = f"link {names[min(pts, key=lambda c: c[8])[3]]} hits {name}"
                    break
            assert why == want, qk
            got.append(why)
    finally:
        arm._park_boxes()
    assert len(got) > 100 and 0.1 < np.mean([g == "" for g in got]) < 0.9
    assert len({g.rsplit(" ", 1)[-1] for g in got if g}) >= 3


def test_a_tool_sweep_names_the_first_contact_of_its_poses_one_by_one(arm: ArmModel) -> None:
    """The sweep bounds all its intermediate poses at once and queries only those near an
    obstacle: on random gantry moves through the cell it names the same first contact, at the
    same fraction, as checking every intermediate pose in order."""
    from toolgrasp_cli.world.robot.hand import lerp_tool

    rng = np.random.default_rng(9)
    box = arm._place_box(ObjectBox((0.2, 0.05, 0.05), 0.4, (0.06, 0.03, 0.05)), "object")
    lo = np.array([-0.05, -0.2, 0.0, -1.0, -0.6, -1.6])
    hi = np.array([0.4, 0.2, 0.28, 1.0, 0.6, 1.6])
    got = []
    try:
        for _ in range(150):
            a, b = (ToolPose(*map(float, rng.uniform(lo, hi))) for _ in range(2))
            dist = float(np.linalg.norm(b.tip - a.tip))
            turn = max(abs(b.yaw - a.yaw), abs(b.pitch - a.pitch), abs(b.roll - a.roll))
            n = max(1, math.ceil(dist / 0.01), math.ceil(turn / math.radians(2.0)))
            want = ""
            for k in range(1, n):
                why = arm._tool_free(lerp_tool(a, b, k / n).pose(), [box])
                if why:
                    want = f"{why} at {100 * k / n:.0f}%"
                    break
            assert arm._sweep_tool(a, b, [box]) == want, (a, b)
            got.append(want)
    finally:
        arm._park_boxes()
    assert 0.1 < np.mean([g == "" for g in got]) < 0.9
    assert len({g.split(" at ")[0] for g in got if g}) >= 4  # walls, floor, ceiling, the box


def test_the_arm_check_asks_pybullet_again_only_for_the_links_that_move(arm: ArmModel) -> None:
    """The boxes of the links no arm or finger joint moves are kept from the start: at random
    configurations and openings every box is the one PyBullet gives for the whole arm, and
    some are kept (the PR2's base, torso and head; the Panda's base), none of the hand's."""
    rng = np.random.default_rng(0)
    for q in rng.uniform(arm._kin.lower, arm._kin.upper, size=(20, arm._kin.n)):
        for opening in (0.0, 0.08):
            arm._arm.set_config(q, opening)
            assert np.array_equal(arm._link_aabbs(), arm._all_link_aabbs())
    kept = {
        arm._names[j] for j, m in zip(arm._arm.collision_links, arm._moving, strict=True) if not m
    }
    assert kept and not kept & arm.spec.hand_links


def test_the_link_boxes_place_every_shape_where_its_chain_frame_puts_it(arm: ArmModel) -> None:
    """:meth:`LinkBoxes.place` places the shapes of each chain frame by one product for all
    rows (from ``_MANY_ROWS`` rows on); each shape's box is where the frame's own 4 x 4
    product puts it (the base's shapes fixed), to rounding, at random configurations and three
    openings, for a few rows and for many."""
    lb = arm._link_boxes
    if lb is None:  # the Panda's links are meshes
        return
    rng = np.random.default_rng(5)
    q = arm._kin.random_q(rng, 50)
    T = arm._kin.frames(q)
    for opening, rows in itertools.product((0.0, 0.04, 0.09), (3, 50)):
        tail = lb._tail(opening)
        want = np.stack(
            [
                np.broadcast_to(arm._kin.base @ tail[s], T[:, 0].shape)
                if d < 0
                else T[:, d] @ tail[s]
                for s, d in enumerate(lb._dof)
            ],
            axis=1,
        )
        c, R, ext = lb.place(q[:rows], opening)
        want = want[:rows]
        assert np.allclose(c, want[..., :3, 3], rtol=0, atol=1e-12)
        assert np.allclose(R, want[..., :3, :3], rtol=0, atol=1e-12)
        assert np.allclose(
            ext, (np.abs(want[..., :3, :3]) @ lb.half[:, :, None])[..., 0], atol=1e-12
        )
    assert len(lb._groups) >= 5 and (lb._dof < 0).any()


def test_the_link_boxes_call_far_only_what_pybullet_finds_far(arm: ArmModel) -> None:
    """The PR2's links as oriented boxes let the arm check skip PyBullet where they prove every
    pair far. On random configurations and openings, with an object box: each (link, board)
    pair they call far has no point within the margin in PyBullet, each self pair they call far
    does not touch, and the check names the same contact with them as without. They call most
    pairs far and leave real contacts to PyBullet. The Panda's links are meshes: it has no link
    boxes, and PyBullet's boxes pick its pairs."""
    if arm.spec.name == "panda":
        assert arm._link_boxes is None
        return
    rng = np.random.default_rng(9)
    box = arm._place_box(ObjectBox((0.2, 0.05, 0.05), 0.4, (0.06, 0.03, 0.05)), "object")
    others = [*arm._shelf_aabb, box]
    body, cid, links = arm._arm.body, arm._cid, arm._arm.collision_links
    q = arm._kin.random_q(rng, 240)  # within the joint limits, many reaching into the cell
    openings = [0.0, 0.05, 0.09] * (len(q) // 3)
    far = contacts = touching = hits = 0
    try:  # one request a configuration, as the rounds of a batched query ask them
        near = arm._near_many(
            [_CheckRequest(qk[None], o, [box]) for qk, o in zip(q, openings, strict=True)]
        )
        for qk, opening, nk in zip(q, openings, near, strict=True):
            assert nk is not None
            boards, pairs, busy = nk[0][0], nk[1][0], nk[2][0]
            assert busy == (boards.any() or pairs.any())  # the batch's flag is the row's own
            arm._arm.set_config(qk, opening)
            for k, j in enumerate(links):
                for o, (bid, *_) in enumerate(others):
                    hit = bool(pb.getClosestPoints(body, bid, arm.margin, j, physicsClientId=cid))
                    assert boards[k, o] or not hit, (qk, opening, arm._names[j], others[o][1])
                    far += not boards[k, o]
                    contacts += hit
            for k, (la, lb) in enumerate(arm._self_pairs):
                touch = bool(pb.getClosestPoints(body, body, 0.0, la, lb, physicsClientId=cid))
                assert pairs[k] or not touch, (qk, arm._names[la], arm._names[lb])
                touching += touch
            why = arm._check_arm(qk, opening, None, [box], near=(boards, pairs, busy))
            assert why == arm._check_arm(qk, opening, None, [box]), qk
            hits += bool(why)
    finally:
        arm._park_boxes()
    assert far > 0.8 * len(q) * len(links) * len(others)
    assert contacts > 50 and touching > 0 and 0.1 < hits / len(q) < 0.9


def test_reach_answers_and_plans_are_the_same_without_the_link_boxes() -> None:
    """The PR2's batched reach queries and motion planner ask the link boxes in rounds beside
    each other; switched off, PyBullet's boxes pick every pair. Both give every grasp of the
    cell the same answer, joints and reasons included, and the same planned path. (The Panda
    has no link boxes: both would run the same code.)"""
    world = robot_world("pr2")
    rng = np.random.default_rng(11)
    obj = (ObjectBox((0.2, 0.0, 0.06), 0.3, (0.03, 0.06, 0.06)),)
    queries = []
    for x, y, z, turn in rng.uniform([0.02, -0.17, 0.01, -0.9], [0.36, 0.17, 0.24, 0.9], (60, 4)):
        app = np.array([math.cos(turn), math.sin(turn), 0.0])
        h = hand_from_axes([x, y, z], app, [-app[1], app[0], 0.0])
        queries.append(HandQuery(h, 0.06, (Pose.from_matrix(h.p - 0.08 * app, h.R),)))
    with ArmModel(world) as boxed, ArmModel(world) as plain:
        plain._link_boxes = None
        replies = boxed.reach_hands(queries, obj)
        assert replies == plain.reach_hands(queries, obj)
        goal = next(r.joints[0] for r in replies if r.ok)
        assert boxed.plan_to(goal, opening=0.06, seed=3, obstacles=list(obj)) == plain.plan_to(
            goal, opening=0.06, seed=3, obstacles=list(obj)
        )
    reasons = {r.reason.split(":")[0] for r in replies}
    assert {r.ok for r in replies} == {True, False} and len(reasons) >= 3, reasons


def _key_by_round(pose: Pose) -> tuple[int, ...]:
    """A pose's key number by number with Python's ``round``, as it was computed one pose at a
    time before :func:`pose_keys`."""
    p = tuple(round(v / 0.002) for v in pose.position)
    return p + tuple(round(v / 0.01) for row in pose.rotation for v in row)


def test_poses_keyed_together_get_the_keys_of_one_by_one() -> None:
    """:func:`pose_keys` (one numpy pass) gives each pose the key ``round`` gives it one number
    at a time: also for halves of the quantum, which both round to even (0.001 m is half of
    2 mm, 0.005 half of 0.01), and for negative zeros and values far from the cell."""
    rng = np.random.default_rng(21)
    poses = [Pose.from_matrix(rng.uniform(-0.5, 0.5, 3), R) for R in _random_rotations(rng, 300)]
    halves = [(0.001, 0.003, -0.005), (-0.001, 0.0, -0.0), (2.001, -7.003, 0.009)]
    R_half = ((0.005, -0.015, 0.0), (-0.0, 0.025, -0.035), (1.0, 0.5, -0.5))
    poses += [Pose(p, R_half) for p in halves]
    keys = pose_keys(poses)
    assert keys == [_key_by_round(p) for p in poses]
    assert keys[-3][:3] == (0, 2, -2) and keys[-3][3:6] == (0, -2, 0)  # to even, both ways
    assert all(type(v) is int for v in keys[0]) and pose_keys([]) == []
