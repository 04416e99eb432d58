"""Grasp evaluator (paper Sec. III-D, Fig. 11): the phenomena the shelf must show, robustness,
determinism, the geometry helpers, moving clouds, and (slow) the arm and the rendered world.

Clouds are built as a camera in front of and above the shelf sees a box: its top and the vertical
faces turned towards the camera, sampled at the perception's 4 mm voxel.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from toolgrasp_cli.config import Config, WorldConfig
from toolgrasp_cli.grasping import (
    FAMILIES,
    CellWalls,
    GraspEvaluator,
    GraspParams,
    GraspResult,
    grasps_at,
    move_cloud,
    moved_state,
)
from toolgrasp_cli.grasping.cloud import clean_cloud
from toolgrasp_cli.grasping.grasp import Grasp, tcp_frame
from toolgrasp_cli.grasping.swept import prism_hits, time_of_impact
from toolgrasp_cli.perception import fit_box, voxel_downsample
from toolgrasp_cli.state import ObjectState, wrap_half_turn
from toolgrasp_cli.world.robot import ObjectBox

CAMERA = np.array([-0.75, 0.0, 0.52])
VOXEL = 0.004

# (d along the yaw axis, w across, h) of the paper's objects in the poses used here
CRAYONS = (0.12, 0.038, 0.145)  # standing; at yaw 0 its narrow 3.8 cm side faces the robot
BOOK = (0.13, 0.21, 0.015)  # lying flat
PENCILS = (0.195, 0.05, 0.018)  # lying flat, long side along the yaw axis


def box_cloud(
    x: float, y: float, yaw_deg: float, dims: tuple[float, float, float], spacing: float = VOXEL
) -> np.ndarray:
    """Top face and camera-facing vertical faces of a box standing on the cell floor."""
    d, w, h = dims
    yaw = math.radians(yaw_deg)
    u = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    v = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    z = np.array([0.0, 0.0, 1.0])
    ctr = np.array([x, y, 0.0])

    def grid(a: np.ndarray, b: np.ndarray, la: float, lb: float) -> np.ndarray:
        na, nb = int(np.ceil(la / spacing)) + 1, int(np.ceil(lb / spacing)) + 1
        A, B = np.meshgrid(np.linspace(-la / 2, la / 2, na), np.linspace(-lb / 2, lb / 2, nb))
        return A.reshape(-1, 1) * a + B.reshape(-1, 1) * b

    faces = [ctr + h * z + grid(u, v, d, w)]
    for n, a, la, off in ((u, v, w, d / 2), (-u, v, w, d / 2), (v, u, d, w / 2), (-v, u, d, w / 2)):
        fc = ctr + off * n + h / 2 * z
        if n @ (CAMERA - fc) > 1e-6 and n[0] < -1e-6:
            faces.append(fc + grid(a, z, la, h))
    pts = np.concatenate(faces)
    pts = pts[pts[:, 2] > 0.004]  # perception crops 4 mm above the floor
    return voxel_downsample(pts, VOXEL).astype(float)


@pytest.fixture(scope="module")
def ev() -> GraspEvaluator:
    return GraspEvaluator(WorldConfig())


def hand_boxes_world(ev: GraspEvaluator, pose) -> list[tuple[np.ndarray, np.ndarray]]:
    """World AABBs of the hand parts at a grasp pose."""
    out = []
    for c, h in zip(ev.hand.centres, ev.hand.halves, strict=True):
        ctr = pose.p + pose.R @ c
        ext = np.abs(pose.R) @ h
        out.append((ctr - ext, ctr + ext))
    return out


# --------------------------------------------------------------------------- phenomena
def test_crayons_narrow_side_graspable_wide_side_not(ev: GraspEvaluator) -> None:
    narrow = ev.evaluate(box_cloud(0.15, 0.0, 0.0, CRAYONS))
    wide = ev.evaluate(box_cloud(0.15, 0.0, 90.0, CRAYONS))
    assert narrow.graspable and narrow.count >= 10
    assert all(g.family == "front" for g in narrow.grasps)
    assert all(abs(g.width - 0.038) < 0.006 for g in narrow.grasps)
    assert all(g.n_points >= ev.min_points for g in narrow.grasps)
    # fingers never below the floor, hand horizontal, approach into the shelf
    for g in narrow.grasps:
        assert g.pose.p[2] - ev.hand.finger_hx > ev.params.shelf_clearance
        assert g.pose.R[0, 2] > 0.99
    assert not wide.graspable
    assert "collide" in wide.reason  # side approaches: the Panda's wrist meets the walls


def test_book_deep_not_graspable_overhanging_is(ev: GraspEvaluator) -> None:
    deep = ev.evaluate(box_cloud(0.20, 0.0, 0.0, BOOK))
    assert not deep.graspable
    assert deep.reason == "no candidate fits between the fingers"
    over = ev.evaluate(box_cloud(0.015, 0.0, 0.0, BOOK))  # front edge 5 cm past the shelf
    assert over.graspable
    assert {g.family for g in over.grasps} == {"edge"}
    for g in over.grasps:
        assert g.pose.R[2, 1] > 0.99  # fingers close vertically
        tip_x = g.pose.p[0] + ev.hand.tip * g.pose.R[0, 2]
        assert tip_x < 0.0  # the lower finger stays in front of the floor board
        assert g.width < 0.03


def test_wall_removes_the_grasps_that_would_hit_it(ev: GraspEvaluator) -> None:
    mid = ev.evaluate(box_cloud(0.15, 0.0, 0.0, CRAYONS))
    y_wall = -0.19 + CRAYONS[1] / 2 + 0.002
    wall = ev.evaluate(box_cloud(0.15, y_wall, 0.0, CRAYONS))
    assert mid.count > 0 and wall.count < mid.count
    assert "wall_right" in wall.reason
    # the PR2 fingers span 16.9 cm at the 8 cm opening: with the box's middle 10 cm from the
    # cell's middle their outer face is 18.45 cm out (the wall is at 19, less the 5 mm
    # clearance), at 12 cm they would be in the wall
    assert ev.evaluate(box_cloud(0.15, 0.10, 0.0, CRAYONS)).count == mid.count
    assert ev.evaluate(box_cloud(0.15, 0.12, 0.0, CRAYONS)).count == 0
    # no surviving grasp puts a hand box into a side wall inside the cell
    for g in mid.grasps:
        for lo, hi in hand_boxes_world(ev, g.pose):
            if hi[0] > 0.0:
                assert lo[1] > -0.19 and hi[1] < 0.19


def test_flat_pencils_deep_in_the_cell_only_from_above_or_by_their_front_end(
    ev: GraspEvaluator,
) -> None:
    """A 1.8 cm box lying deep in the cell: no horizontal grasp puts the 4.85 cm palm into the
    cell (it would hit the floor); the slim PR2 wrist fits under the 26 cm ceiling from above."""
    deep = ev.evaluate(box_cloud(0.15, 0.0, 0.0, PENCILS))
    assert deep.family_counts["overhead"] > 0
    for g in deep.grasps:
        boxes = hand_boxes_world(ev, g.pose)
        assert max(hi[2] for _, hi in boxes) < 0.26 - ev.params.shelf_clearance  # under the ceiling
        if g.family == "front":
            _, palm_hi = boxes[0]
            assert palm_hi[0] < 0.0  # the palm stays in front of the shelf, the fingers reach in
            assert g.pose.p[2] - ev.hand.finger_hx > ev.params.shelf_clearance


def test_overhanging_pencils_get_edge_and_front_grasps(ev: GraspEvaluator) -> None:
    r = ev.evaluate(box_cloud(0.05, 0.0, 0.0, PENCILS))  # 4.75 cm past the front edge
    assert {"front", "edge"} <= {g.family for g in r.grasps}
    inside = ev.evaluate(box_cloud(0.15, 0.0, 0.0, PENCILS))
    assert "edge" not in {g.family for g in inside.grasps}  # nothing overhangs


def test_obstacle_next_to_the_object_blocks_grasps(ev: GraspEvaluator) -> None:
    cloud = box_cloud(0.15, 0.0, 0.0, CRAYONS)
    free = ev.evaluate(cloud)
    beside = ObjectBox((0.05, 0.06, 0.07), 0.0, (0.03, 0.02, 0.07))  # where the palm passes
    blocked = ev.evaluate(cloud, [beside])
    assert blocked.count < free.count
    assert blocked.obstacles == (beside,)
    far = ObjectBox((0.30, 0.15, 0.05), 0.0, (0.02, 0.02, 0.05))
    assert ev.evaluate(cloud, [far]).count == free.count


def test_states_checked_together_get_each_its_own_answer(ev: GraspEvaluator) -> None:
    """Environment.check_many (a tree's states, or p_grasp's samples, as one batch) gives each
    state what it gives that state alone: front, edge, side and overhead candidates,
    walls, an obstacle, and each state's own box tested on its own way out only."""
    scenes = [
        box_cloud(0.15, 0.0, 0.0, CRAYONS),
        box_cloud(0.15, 0.12, 60.0, CRAYONS),  # by the left wall, turned: side grasps
        box_cloud(0.05, 0.0, 0.0, PENCILS),  # overhangs the front edge
        box_cloud(0.15, 0.0, 0.0, PENCILS),  # deep and flat: from above only
        box_cloud(0.2, -0.05, 60.0, BOOK),
    ]
    beside = (ObjectBox((0.05, 0.06, 0.07), 0.0, (0.03, 0.02, 0.07)),)
    for obstacles in ((), beside):
        staged = []
        for c in scenes:
            first = ev._cloud_stages(c, obstacles, fit_box(c))
            if not isinstance(first, GraspResult):  # (the flat book: no candidate fits)
                staged.append(first[:3])
        assert len(staged) >= 4
        together = ev.environment.check_many(staged, obstacles)
        alone = [ev.environment.check_many([st], obstacles)[0] for st in staged]
        families = {o.family for _, orients, _ in staged for o in orients}
        assert {"front", "edge", "side", "overhead"} <= families
        for (k1, h1), (k2, h2) in zip(together, alone, strict=True):
            assert np.array_equal(k1, k2)
            assert h1 == h2
        assert any(0 < k.sum() < len(k) for k, _ in together)  # some kept, some blocked
        assert any(h for _, h in together)


def test_a_rigid_copy_takes_its_box_fixed_rays_from_the_memo(monkeypatch) -> None:
    """A cloud moved to a predicted state (slid, turned, tipped) is a rigid copy of the
    perceived one: the orientations fixed to its box see the same points in their frame, so
    their cloud stage is memoised across copies, with the results of evaluating every copy
    afresh (grasps to rounding); a copy the crop cut (out over the front edge) is evaluated
    afresh."""
    import toolgrasp_cli.grasping.cloud as cloud_mod
    from toolgrasp_cli.grasping.predicted import _moved_clouds

    world = WorldConfig()
    cloud = box_cloud(0.15, 0.0, 5.0, CRAYONS)
    s = fit_box(cloud)
    moves = [(cloud, s, None)]
    # (turned less than 10 degrees from the shelf's axis, the box's axes are the only
    # horizontal approaches: no approach along +x, fixed to the shelf, whose points move)
    for x, y, th in ((0.2, 0.05, 0.05), (0.1, -0.06, -0.15), (0.25, 0.0, -0.1), (0.12, 0.1, 0.0)):
        moves.append((cloud, s, ObjectState(x, y, s.theta + th, s.h, s.w, s.d)))
    moves.append((cloud, s, ObjectState(0.2, 0.0, s.theta + 0.1, s.w, s.h, s.d)))  # tipped
    moves.append((cloud, s, ObjectState(0.22, 0.02, s.theta, s.w, s.h, s.d)))  # tipped again
    moves.append((cloud, s, ObjectState(-0.12, 0.0, s.theta, s.h, s.w, s.d)))  # cut by the crop
    items = list(_moved_clouds(GraspEvaluator(world), moves, [], lambda i, why: None))
    assert len(items) == len(moves)
    calls = []
    rays = cloud_mod._orientation_rays

    def counted(*a: object) -> object:
        calls.append(1)
        return rays(*a)  # type: ignore[arg-type]

    monkeypatch.setattr(cloud_mod, "_orientation_rays", counted)
    memo = GraspEvaluator(world).evaluate_many(items[:-1])
    n_memo = len(calls)
    calls.clear()
    fresh = GraspEvaluator(world).evaluate_many([(c, st) for c, st, _ in items[:-1]])
    assert n_memo <= len(calls) / 3  # the memo answered
    for a, b in zip(memo, fresh, strict=True):
        assert (a.count, a.reason, a.family_counts) == (b.count, b.reason, b.family_counts)
        for ga, gb in zip(a.grasps, b.grasps, strict=True):
            assert ga.family == gb.family and ga.n_points == gb.n_points
            assert np.allclose(ga.pose.p, gb.pose.p, atol=1e-12)
            assert np.allclose(ga.pose.R, gb.pose.R, atol=1e-12)
    assert sum(r.count > 0 for r in memo) >= 4
    # the copy out over the front edge lost points to the crop: no memo for it
    ev = GraspEvaluator(world)
    ev.evaluate_many(items[-1:])
    assert not ev._rays  # (were it a whole copy, its box-fixed rays would be memoised)
    assert ev.evaluate_many(items[-1:]) == GraspEvaluator(world).evaluate_many([items[-1][:2]])


# --------------------------------------------------------------------------- robustness
@pytest.mark.parametrize(
    ("cloud", "reason"),
    [
        (np.zeros((0, 3)), "empty cloud"),
        ([], "empty cloud"),
        (np.full((5, 3), np.nan), "empty cloud (5 non-finite dropped)"),
        (np.array([[0.1, 0.0, 0.05]] * 4), "only 4 points"),
        (np.array([[0.1, 0.0, 0.05], [np.inf, 0, 0], [0.1, 0.01, 0.05]]), "only 2 points"),
        (np.array([[1.5, 0.0, 0.05]] * 40), "no points inside the cell (40 outside"),
        (np.zeros((10, 2)), "cloud must be (N, 3)"),
        ("not a cloud", "cloud is not numeric"),
    ],
)
def test_bad_clouds_give_a_reason_not_an_exception(
    ev: GraspEvaluator, cloud: object, reason: str
) -> None:
    r = ev.evaluate(cloud)  # type: ignore[arg-type]
    assert not r.graspable and r.count == 0
    assert r.reason.startswith(reason)


def test_noisy_clouds_are_cleaned(ev: GraspEvaluator) -> None:
    """Non-finite points and points outside the cell (beyond the back, beside a wall, under the
    floor, over the ceiling) are dropped before the box is fitted: what is evaluated is exactly
    the clean cloud, so its box and its grasps are the clean cloud's. With sensor noise on the
    object's points as well, the box stays within 2 mm of the noise-free one."""
    cloud = box_cloud(0.15, 0.0, 0.0, CRAYONS)
    junk = np.array(
        [
            [np.nan, 0.0, 0.0],
            [0.1, np.inf, 0.1],
            [2.0, 0.0, 0.1],
            [0.15, 0.5, 0.05],
            [0.15, 0.0, -0.05],
            [0.15, 0.0, 0.5],
        ]
    )
    dirty = np.concatenate([junk[:3], cloud, junk[3:]])
    pts, why = clean_cloud(
        dirty,
        ev.world.shelf,
        min_points=ev.min_points,
        max_points=ev.params.max_points,
        voxel=ev._voxel,
    )
    assert why == "" and np.array_equal(pts, cloud)
    clean, got = ev.evaluate(cloud), ev.evaluate(dirty)
    assert clean.count > 0 and clean.object_box is not None
    assert got.object_box == clean.object_box
    assert [g.to_dict() for g in got.grasps] == [g.to_dict() for g in clean.grasps]
    noisy = cloud + np.random.default_rng(0).normal(0.0, 0.0015, cloud.shape)
    box = ev.evaluate(np.concatenate([junk, noisy])).object_box
    assert box is not None and abs(box.yaw - clean.object_box.yaw) < math.radians(1)
    assert np.allclose(box.center, clean.object_box.center, atol=0.002)
    assert np.allclose(box.half, clean.object_box.half, atol=0.002)
    # A degenerate cloud, a line of points 1 cm above the floor, is too low for any grasp.
    line = np.linspace([0.1, 0.0, 0.01], [0.2, 0.0, 0.01], 60)
    assert ev.evaluate(line).reason == "no candidate fits between the fingers"


def test_small_turns_and_noise_do_not_change_the_count_much(ev: GraspEvaluator) -> None:
    """Nearly parallel approaches are one family (no doubling when a box turns by a degree)."""
    base = ev.evaluate(box_cloud(0.15, 0.0, 0.0, CRAYONS)).count
    for yaw in (2.0, -3.0):
        assert abs(ev.evaluate(box_cloud(0.15, 0.0, yaw, CRAYONS)).count - base) <= 0.3 * base
    noisy = box_cloud(0.15, 0.0, 0.0, CRAYONS)
    noisy = noisy + np.random.default_rng(0).normal(0.0, 0.0015, noisy.shape)
    assert abs(ev.evaluate(noisy).count - base) <= 0.3 * base


def test_deterministic(ev: GraspEvaluator) -> None:
    cloud = box_cloud(0.17, 0.02, 20.0, CRAYONS)
    a, b = ev.evaluate(cloud), ev.evaluate(cloud.copy())
    assert [g.to_dict() for g in a.grasps] == [g.to_dict() for g in b.grasps]
    c = GraspEvaluator(WorldConfig()).evaluate(cloud)
    assert [g.to_dict() for g in a.grasps] == [g.to_dict() for g in c.grasps]
    shuffled = cloud[np.random.default_rng(3).permutation(len(cloud))]
    assert ev.evaluate(shuffled).count == a.count


def test_result_counts_and_order(ev: GraspEvaluator) -> None:
    r = ev.evaluate(box_cloud(0.15, 0.0, 0.0, CRAYONS))
    assert r.n_candidates >= r.n_cloud_ok >= r.n_collision_free >= r.count > 0
    scores = [g.score for g in r.grasps]
    assert scores == sorted(scores, reverse=True)
    assert sum(r.family_counts.values()) == r.count
    assert set(r.family_counts) == set(FAMILIES)


def test_grasp_to_dict_is_json(ev: GraspEvaluator) -> None:
    g = ev.evaluate(box_cloud(0.15, 0.0, 0.0, CRAYONS)).grasps[0]
    d = json.loads(json.dumps(g.to_dict()))
    assert set(d) >= {"position", "quat", "family", "width", "n_points"}
    assert len(d["position"]) == 3 and len(d["quat"]) == 4
    assert abs(np.linalg.norm(d["quat"]) - 1.0) < 1e-9


def test_params() -> None:
    with pytest.raises(ValueError, match="slide_step"):
        GraspParams(slide_step=0.0)
    with pytest.raises(ValueError, match="keep_depths"):
        GraspParams(keep_depths=0)
    assert GraspEvaluator(WorldConfig()).min_points == 16  # 2.5 cm^2 at 4 mm voxels
    assert GraspEvaluator(WorldConfig(), params=GraspParams(min_points=7)).min_points == 7
    coarse = WorldConfig(perception={"voxel": 0.008})  # type: ignore[arg-type]
    assert GraspEvaluator(coarse).min_points == 4


def test_neighbour_test_only_removes(ev: GraspEvaluator) -> None:
    """A wider neighbour shift turns some grasps away and adds none."""
    cloud = box_cloud(0.15, 0.0, 0.0, CRAYONS)
    strict = GraspEvaluator(WorldConfig(), params=GraspParams(neighbour_shift=0.02))
    kept, plain = strict.evaluate(cloud), ev.evaluate(cloud)
    assert 0 < kept.count < plain.count

    def key(g: Grasp) -> str:
        return json.dumps(g.to_dict(), sort_keys=True)

    assert {key(g) for g in kept.grasps} <= {key(g) for g in plain.grasps}


def test_known_state_skips_the_fit_with_the_same_answer(
    ev: GraspEvaluator, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Given the box, the evaluator does not fit one (the fit would raise here) and finds the
    grasps it finds when it fits the same box itself."""
    from toolgrasp_cli.grasping import evaluator

    cloud = box_cloud(0.16, -0.02, 10.0, CRAYONS)
    a = ev.evaluate(cloud)
    state = fit_box(cloud)

    def no_fit(*args: object, **kw: object) -> None:
        raise AssertionError("the box was fitted although it was given")

    monkeypatch.setattr(evaluator, "fit_box", no_fit)
    b = ev.evaluate(cloud, state=state)
    assert a.count > 0 and [g.to_dict() for g in a.grasps] == [g.to_dict() for g in b.grasps]


# --------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("family", ["front", "side", "overhead", "edge"])
@pytest.mark.parametrize("yaw", [0.0, 0.7, -1.3])
def test_frames_are_rotations(family: str, yaw: float) -> None:
    R = tcp_frame(family, yaw)
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    vertical = {"front": 0, "side": 0, "overhead": 2, "edge": 1}[family]
    assert np.isclose(abs(R[2, vertical]), 1.0)


def _lp_overlap(t: int, c, e1, e2, h, v, o, f1, f2, q) -> bool:
    """Exact reference: is there a point of the swept box inside the static box? (an LP)"""
    from scipy.optimize import linprog

    M = np.column_stack(
        [[*e1[t] * h[t, 0], 0.0], [*e2[t] * h[t, 1], 0.0], [0.0, 0.0, h[t, 2]], v[t]]
    )
    F = np.array([[*f1[t], 0.0], [*f2[t], 0.0], [0.0, 0.0, 1.0]])
    A, b0 = F @ M, F @ (c[t] - o[t])
    res = linprog(
        np.zeros(4),
        A_ub=np.vstack([A, -A]),
        b_ub=np.concatenate([q[t] - b0, q[t] + b0]),
        bounds=[(-1, 1)] * 3 + [(0, 1)],
    )
    return bool(res.status == 0)


def test_prism_sweep_test_is_exact() -> None:
    """The swept-prism separating-axis test against a linear program, random cases."""
    rng = np.random.default_rng(0)
    T = 300
    c = rng.uniform(-0.1, 0.1, (T, 3))
    a1 = rng.uniform(-np.pi, np.pi, T)
    e1 = np.stack([np.cos(a1), np.sin(a1)], 1)
    e2 = np.stack([-np.sin(a1), np.cos(a1)], 1)
    h = rng.uniform(0.01, 0.06, (T, 3))
    vertical = rng.random(T) < 0.3
    v = rng.uniform(-0.15, 0.15, (T, 3))
    v[vertical, :2] = 0.0
    v[~vertical, 2] = 0.0
    o = rng.uniform(-0.1, 0.1, (T, 3))
    a2 = rng.uniform(-np.pi, np.pi, T)
    f1 = np.stack([np.cos(a2), np.sin(a2)], 1)
    f2 = np.stack([-np.sin(a2), np.cos(a2)], 1)
    q = rng.uniform(0.01, 0.06, (T, 3))
    got = prism_hits(c, e1, e2, h[:, 0], h[:, 1], h[:, 2], v, o, f1, f2, q)
    args = (c, e1, e2, h, v, o, f1, f2, q)
    for t in range(T):
        assert got[t] == _lp_overlap(t, *args), t
    assert 0.2 < got.mean() < 0.8  # the cases are not trivial


def test_time_of_impact_agrees_with_the_sweep_test() -> None:
    """Straight approaches: a sweep from t0 to t1 hits a box iff the first impact is <= t1."""
    rng = np.random.default_rng(1)
    T = 2000
    c = rng.uniform(-0.1, 0.1, (T, 3))
    ang = rng.uniform(-np.pi, np.pi, (3, T))
    e1 = np.stack([np.cos(ang[0]), np.sin(ang[0])], 1)
    e2 = np.stack([-np.sin(ang[0]), np.cos(ang[0])], 1)
    f1 = np.stack([np.cos(ang[1]), np.sin(ang[1])], 1)
    f2 = np.stack([-np.sin(ang[1]), np.cos(ang[1])], 1)
    a = np.stack([np.cos(ang[2]), np.sin(ang[2]), np.zeros(T)], 1)
    a[: T // 10] = [1.0, 0.0, 0.0]  # axis-aligned cases (degenerate axes)
    e1[: T // 10], e2[: T // 10] = [1.0, 0.0], [0.0, 1.0]
    f1[: T // 10], f2[: T // 10] = [1.0, 0.0], [0.0, 1.0]
    h = rng.uniform(0.01, 0.05, (T, 3))
    o = rng.uniform(-0.1, 0.1, (T, 3))
    q = rng.uniform(0.01, 0.05, (T, 3))
    t0 = rng.uniform(-0.2, 0.0, T)
    t1 = rng.uniform(0.0, 0.2, T)
    t_in = time_of_impact(c, a, e1, e2, h[:, 0], h[:, 1], h[:, 2], o, f1, f2, q, t0)
    start = c + t0[:, None] * a
    swept = prism_hits(
        start, e1, e2, h[:, 0], h[:, 1], h[:, 2], (t1 - t0)[:, None] * a, o, f1, f2, q
    )
    assert np.array_equal(t_in <= t1, swept)
    assert 0.1 < swept.mean() < 0.9


# --------------------------------------------------------------------------- moving clouds
def test_move_cloud_rigid() -> None:
    cloud = box_cloud(0.15, 0.0, 10.0, CRAYONS)
    s = fit_box(cloud)
    s2 = ObjectState(0.22, 0.05, float(wrap_half_turn(s.theta + 0.5)), s.h, s.w, s.d)
    moved = move_cloud(cloud, s, s2)
    f = fit_box(moved)
    assert abs(f.x - s2.x) < 0.003 and abs(f.y - s2.y) < 0.003
    assert abs(float(wrap_half_turn(f.theta - s2.theta))) < math.radians(2)
    assert np.allclose(moved[:, 2], cloud[:, 2])
    assert np.allclose(move_cloud(cloud, s, s), cloud)
    ms = moved_state(s, s2)
    assert ms.x == s2.x and ms.h == s.h
    assert abs(float(wrap_half_turn(ms.theta - s2.theta))) < 1e-9
    # a half-turn prediction is a small turn: the front face stays in front
    s3 = ObjectState(s.x, s.y, float(wrap_half_turn(s.theta + math.pi - 0.1)), s.h, s.w, s.d)
    m3 = move_cloud(cloud, s, s3)
    assert abs(m3[:, 0].min() - cloud[:, 0].min()) < 0.02


def test_predicted_extents_are_those_of_a_rigid_box() -> None:
    """A regressor predicts each extent on its own; the object keeps its three extents, in
    another order once tipped: a slide keeps the perceived ones, a tip onto a side orders them
    so, a thickness below zero (the D1 GP on the cat-food pouch at the left wall, a9) is the
    pouch's own, a tie keeps the perceived order, and a prediction that is not one stays not
    one."""
    from toolgrasp_cli.grasping import CellWalls
    from toolgrasp_cli.grasping.predicted import rigid_extents

    pouch = (0.19, 0.028, 0.142)  # h, w, d standing
    got = rigid_extents(
        pouch,
        [
            (0.2, 0.03, 0.15),  # slid
            (0.162, -0.001, 0.139),  # the GP's a9 at the wall
            (0.045, 0.143, 0.192),  # fallen onto its side, as a9 leaves it
            (0.1, 0.1, 0.1),  # no extent nearer one order than another
            (np.nan, 0.03, 0.15),
        ],
    )
    np.testing.assert_array_equal(got[:2], [pouch, pouch])
    np.testing.assert_array_equal(got[2], (0.028, 0.142, 0.19))
    np.testing.assert_array_equal(got[3], pouch)
    assert np.isnan(got[4]).all()
    # the planner's and the accuracy analysis' states go through the walls' projection: a
    # standing crayon box predicted 60 % thicker and a fifth shorter (which used to re-shape
    # the cloud) keeps its extents; one predicted 1 mm tall has fallen onto its broad side
    cloud = box_cloud(0.15, 0.0, 0.0, CRAYONS)
    s = fit_box(cloud)
    walls = CellWalls(cloud, s, WorldConfig().shelf)
    out = walls.project(
        [
            [0.15, 0.0, s.theta, s.h * 0.9, s.w * 1.6, s.d * 0.8],
            [0.15, 0.0, s.theta, -0.001, s.d, s.h],
        ]
    )
    np.testing.assert_array_equal(out[0, 3:], (s.h, s.w, s.d))
    np.testing.assert_array_equal(out[1, 3:], (s.w, s.d, s.h))


def test_move_cloud_reshapes_when_tipped() -> None:
    cloud = box_cloud(0.15, 0.0, 0.0, CRAYONS)  # standing: 12 x 3.8 x 14.5
    s = fit_box(cloud)
    lying = ObjectState(0.20, 0.0, s.theta, 0.038, 0.145, 0.12)  # tipped onto its side
    moved = move_cloud(cloud, s, lying)
    f = fit_box(moved)
    assert abs(f.h - 0.038) < 0.006
    assert np.allclose(sorted([f.w, f.d]), [0.12, 0.145], atol=0.01)  # fit_box: d the longer
    # the stretched top keeps about the perception's density
    top = moved[moved[:, 2] > 0.034]
    assert len(top) > 0.6 * (0.12 * 0.145) / VOXEL**2
    st = moved_state(s, lying)
    assert (st.h, st.w, st.d) == (lying.h, lying.w, lying.d)
    assert move_cloud(np.zeros((0, 3)), s, lying).shape == (0, 3)


def test_moved_cloud_is_evaluated_like_the_object_there(ev: GraspEvaluator) -> None:
    """A wall-side crayon box predicted in the middle of the cell becomes graspable (Fig. 11b)."""
    y_wall = -0.19 + CRAYONS[1] / 2 + 0.002
    cloud = box_cloud(0.15, y_wall, 0.0, CRAYONS)
    s = fit_box(cloud)
    assert ev.evaluate(cloud).count == 0
    s2 = ObjectState(0.15, 0.0, s.theta, s.h, s.w, s.d)
    moved = move_cloud(cloud, s, s2)
    r = ev.evaluate(moved, state=moved_state(s, s2))
    assert r.graspable
    assert r.count == pytest.approx(ev.evaluate(box_cloud(0.15, 0.0, 0.0, CRAYONS)).count, abs=6)


def test_a_state_predicted_into_a_wall_is_moved_back_to_it(cfg: Config) -> None:
    """The moved cloud's outermost point stops at the wall (the side walls and the back; the
    front is open); a state inside the cell, or overhanging the front edge, is kept."""
    shelf = cfg.world.shelf
    cloud = box_cloud(0.15, 0.10, 30.0, CRAYONS)
    s = fit_box(cloud)
    walls = CellWalls(cloud, s, shelf)
    turned = float(wrap_half_turn(s.theta + 0.3))
    into_left = ObjectState(0.15, 0.20, turned, s.h, s.w, s.d)
    into_back = ObjectState(0.40, -0.05, s.theta, s.h, s.w, s.d)
    inside = ObjectState(0.20, 0.0, turned, s.h, s.w, s.d)
    overhang = ObjectState(-0.03, 0.0, s.theta, s.h, s.w, s.d)
    out = walls.project(np.array([x.as_array() for x in (into_left, into_back, inside, overhang)]))
    left = move_cloud(cloud, s, ObjectState.from_array(out[0]))
    assert left[:, 1].max() == pytest.approx(shelf.cell_width / 2, abs=1e-9)
    assert out[0][0] == into_left.x and out[0][2:].tolist() == into_left.as_array()[2:].tolist()
    back = move_cloud(cloud, s, ObjectState.from_array(out[1]))
    assert back[:, 0].max() == pytest.approx(shelf.cell_depth, abs=1e-9)
    assert out[1][1] == into_back.y
    assert out[2].tolist() == inside.as_array().tolist()
    assert out[3].tolist() == overhang.as_array().tolist()
    # the hull holds the outermost points: the same answer from a fraction of them
    hull = CellWalls(cloud, s, shelf, hull=True)
    assert len(hull.rel) < len(cloud) / 10
    assert np.array_equal(hull.project(out), walls.project(out))
    assert np.allclose(walls.project(out), out, atol=1e-12)  # once at the wall, it stays


def test_g_of_a_state_inside_the_wall_is_g_at_the_wall(ev: GraspEvaluator) -> None:
    """Without the walls, a crayon box predicted 3 cm into the right wall would lose the points
    the crop to the cell drops and be judged on a thinner cloud; with them it is the box that
    stands against the wall."""
    cloud = box_cloud(0.15, -0.10, 0.0, CRAYONS)
    s = fit_box(cloud)
    walls = CellWalls(cloud, s, ev.world.shelf)
    deep = ObjectState(0.15, -0.19 + CRAYONS[1] / 2 - 0.03, s.theta, s.h, s.w, s.d)
    at_wall = ObjectState.from_array(walls.project(deep.as_array())[0])
    assert at_wall.y == pytest.approx(-0.19 + CRAYONS[1] / 2, abs=0.003)
    a, b = grasps_at(ev, cloud, s, deep), grasps_at(ev, cloud, s, at_wall)
    assert a.count == b.count and a.reason == b.reason
    cut = move_cloud(cloud, s, deep)
    assert (np.abs(cut[:, 1]) >= 0.19).mean() > 0.5  # most of it would have been dropped


# --------------------------------------------------------------------------- with the arm
@pytest.mark.slow
def test_with_arm_reachability_and_confirm() -> None:
    from toolgrasp_cli.world.robot import ArmModel

    world = WorldConfig()
    with ArmModel(world) as arm:
        ev = GraspEvaluator(world, arm)
        r = ev.evaluate(box_cloud(0.12, 0.0, 0.0, CRAYONS))
        assert r.graspable, r.reason
        assert r.count <= r.n_collision_free
        again = ev.evaluate(box_cloud(0.12, 0.0, 0.0, CRAYONS))
        assert again.count == r.count and ev.stats["reach_memo_hits"] > 0
        found = ev.plan(r, timeout=3.0)
        assert found is not None
        g, path = found
        assert g in r.grasps and len(path) >= 2
        # planned in the first pass: the retry's budget changes nothing
        assert ev.plan(r, timeout=3.0, retry_timeout=0.0) == found
        assert ev.confirm(ev.evaluate(np.zeros((0, 3)))) is None


@pytest.mark.slow
def test_a_box_reaching_the_hand_at_home_is_no_obstacle_of_the_transit() -> None:
    """A standing crayon box turned 30 degrees with its centre 1 cm outside the cell's front:
    its fitted box reaches the fingers of the arm at home, so with the box as an obstacle no
    transit could start; the grasp is planned without it (as when the pre-grasp is inside)."""
    from toolgrasp_cli.world.robot import ArmModel

    world = WorldConfig()
    with ArmModel(world) as arm:
        ev = GraspEvaluator(world, arm)
        r = ev.evaluate(box_cloud(-0.01, 0.0, 30.0, CRAYONS))
        assert r.graspable and r.object_box is not None, r.reason
        assert "hits obstacle" in arm.is_free(arm.home(), obstacles=(r.object_box,))
        found = ev.plan(r, timeout=2.0)
        assert found is not None
        g, path = found
        assert g in r.grasps and path[0] == tuple(arm.home())
        # the same transit with the box as an obstacle starts in collision: no plan
        assert arm.plan_to(path[-2], obstacles=(r.object_box,), timeout=2.0) is None
        assert arm.plan_to(path[-2], timeout=2.0) is not None


@pytest.mark.slow
def test_a_grasp_behind_a_narrow_way_in_is_planned_by_the_retry() -> None:
    """A box of the cat-food pouch's size standing on its side by the left wall, as the pouch
    stands in D2's t7 after a3 a10 a5: the arm reaches its side grasps, but no straight
    joint-space transit from home is free. With no search budget in the first pass (the
    straight motions only) nothing is found; the retry, with a budget, plans one of its grasps
    on a path clear of the box."""
    from toolgrasp_cli.world.robot import ArmModel

    world = WorldConfig()
    with ArmModel(world) as arm:
        ev = GraspEvaluator(world, arm)
        r = ev.evaluate(box_cloud(0.16, 0.125, 72.0, (0.138, 0.027, 0.19)))
        assert r.graspable and r.object_box is not None, r.reason
        assert ev.plan(r, timeout=0.0, retry_timeout=0.0) is None
        found = ev.plan(r, timeout=0.0, retry_timeout=8.0)
        assert found is not None
        g, path = found
        assert g in r.grasps and len(path) >= 4  # home, a detour, the pre-grasp, the grasp
        for a, b in itertools.pairwise(path[:-1]):  # the transit, clear of the pouch's box
            n = max(1, math.ceil(np.abs(np.subtract(b, a)).max() / 0.01))
            for k in range(n + 1):
                q = np.asarray(a) + (np.asarray(b) - np.asarray(a)) * (k / n)
                assert arm.is_free(q, obstacles=(*r.obstacles, r.object_box)) == ""


# --------------------------------------------------------------------------- rendered world
@pytest.mark.slow
def test_rendered_clouds(cfg: Config, world: object) -> None:
    """The same phenomena on clouds perceived in the simulated world (crayons, book)."""
    from toolgrasp_cli.perception import perceive
    from toolgrasp_cli.world.client import World

    assert isinstance(world, World)
    w = world
    ev = GraspEvaluator(cfg.world)

    def g(obj: str, x: float, y: float, yaw_deg: float) -> int:
        w.reset()
        w.add_object(obj, x, y, math.radians(yaw_deg), mass=0.2, friction=1.0)
        w.settle()
        wc = cfg.world
        per = perceive(w.depth_buffer(), w.background, w.camera, wc.camera, wc.shelf, wc.perception)
        return ev.evaluate(per.cloud).count

    # configs/objects.toml: crayons' 3.8 cm along x at yaw 0 (wide face to the robot)
    assert g("crayons", 0.15, 0.0, 90.0) > 0
    assert g("crayons", 0.15, 0.0, 0.0) == 0
    assert g("book", 0.20, 0.0, 0.0) == 0
    assert g("book", 0.015, 0.0, 0.0) > 0


def test_grasps_at_a_predicted_state_are_those_of_the_object_moved_there(
    ev: GraspEvaluator,
) -> None:
    """g of a predicted state (the planner's, the accuracy analysis'): the book lying at the front
    of the cell has no grasp; moved 10 cm towards the robot (25 voxels, so the points stay on the
    voxel grid) it overhangs the edge, and its moved cloud has exactly the grasps of a cloud
    seen there."""
    book = (0.13, 0.21, 0.015)
    here, there = (
        ObjectState(0.10, 0.0, 0.0, 0.015, 0.21, 0.13),
        ObjectState(0.0, 0.0, 0.0, 0.015, 0.21, 0.13),
    )
    cloud = box_cloud(0.10, 0.0, 0.0, book)
    assert grasps_at(ev, cloud, here).count == ev.evaluate(cloud, state=here).count == 0
    moved = grasps_at(ev, cloud, here, there)
    seen = ev.evaluate(box_cloud(0.0, 0.0, 0.0, book), state=there)
    assert moved.count == seen.count > 0
    assert {g.family for g in moved.grasps} == {"edge"}


@pytest.mark.slow
def test_a_batch_of_states_is_evaluated_as_one_by_one() -> None:
    """grasps_at_many (the planner's one call for a whole tree) gives each move the result a
    fresh evaluator gives it alone, grasps and reasons alike: states that fail before the arm
    (no cloud, an implausible prediction, walls), states whose grasps the arm thins out, and a
    state asked twice."""
    from toolgrasp_cli.grasping import grasps_at_many
    from toolgrasp_cli.world.robot import ArmModel

    world = WorldConfig()
    cloud = box_cloud(0.15, 0.0, 0.0, CRAYONS)
    s = fit_box(cloud)

    def at(x: float, y: float, d: float = s.d) -> ObjectState:
        return ObjectState(x, y, s.theta, s.h, s.w, d)

    moves = [
        (cloud, s, None),
        (cloud, s, at(0.05, 0.0)),
        (cloud, s, at(0.2, 0.06)),
        (cloud, s, at(0.2, 0.14)),  # against the left wall
        (cloud, s, at(3.0, 0.0)),  # implausible: beyond the cell
        (np.zeros((0, 3)), s, None),
        (cloud, s, at(0.05, 0.0)),
    ]
    with ArmModel(world) as arm:
        batch = grasps_at_many(GraspEvaluator(world, arm), moves)
    alone = []
    for m in moves:
        with ArmModel(world) as arm:
            alone.append(grasps_at(GraspEvaluator(world, arm), *m))
    assert batch == alone
    assert [r.graspable for r in batch] == [True, True, True, False, False, False, True]
    assert any(0 < r.count < r.n_collision_free for r in batch)  # the arm's stage did work
    assert batch[4].reason.startswith("predicted state") and batch[5].reason == "empty cloud"


@pytest.mark.slow
def test_asking_only_whether_a_state_has_a_grasp_answers_as_counting_them() -> None:
    """graspable_at_many (p_grasp's samples, the accuracy analysis) asks the arm a state's
    poses in rounds until one is reachable; on states all over the cell (some graspable from
    the first pose, some only past it, some not at all, some failing before the arm) it gives
    ``graspable`` of the full count, with a fraction of the reach queries."""
    from toolgrasp_cli.grasping import GraspResult, graspable_at_many, grasps_at_many
    from toolgrasp_cli.grasping.predicted import _moved_clouds
    from toolgrasp_cli.world.robot import ArmModel

    world = WorldConfig()
    cloud = box_cloud(0.15, 0.0, 0.0, CRAYONS)
    s = fit_box(cloud)
    moves = [(cloud, s, None), (cloud, s, ObjectState(0.1, 0.0, s.theta, s.h, s.w, -1.0))]
    for x in (0.04, 0.12, 0.2, 0.3):
        for y in (-0.14, -0.05, 0.05, 0.14):
            for th in (0.0, 0.6, 1.2):
                moves.append((cloud, s, ObjectState(x, y, th, s.h, s.w, s.d)))
    with ArmModel(world) as arm:
        full = GraspEvaluator(world, arm)
        counted = grasps_at_many(full, moves)
        # the states whose first pose the arm refuses although a later one is reachable
        reach = full._reach
        assert reach is not None
        where: list[int] = []
        staged = full._before_reach_many(
            [(c, st) for c, st, _ in _moved_clouds(full, moves, where, lambda i, why: None)], ()
        )
        ranked = [x[0] for x in staged if not isinstance(x, GraspResult)]
        late = [
            g
            for g in ranked
            if not reach._memo[reach._asked(g)[0]].ok and reach.any_many([g], ())[0]
        ]
    with ArmModel(world) as arm:
        quick = GraspEvaluator(world, arm)
        asked = graspable_at_many(quick, moves)
    assert asked == [r.graspable for r in counted]
    assert 0.2 < np.mean(asked) < 0.8
    assert late  # the later rounds were needed, and found a grasp
    assert quick.stats["reach_queries"] < full.stats["reach_queries"] / 2


def test_the_poses_a_state_asks_come_the_same_without_its_grasps() -> None:
    """Reachability.asked_of (p_grasp's samples: only the grasps it asks are built) gives the
    quantised poses, in the order, that _asked gives of the ranked grasps: one a ray, its
    deepest, when reach_per_ray, else one a grasp, of the first max_reach_checks."""
    from toolgrasp_cli.grasping.predicted import _moved_clouds
    from toolgrasp_cli.grasping.ranking import Ranked, ranked_grasps
    from toolgrasp_cli.grasping.reach import Reachability

    world = WorldConfig()
    moves = []
    for dims, yaw in ((CRAYONS, 0.0), (CRAYONS, 60.0), (PENCILS, 0.0), (BOOK, 30.0)):
        cloud = box_cloud(0.15, 0.0, yaw, dims)
        s = fit_box(cloud)
        for x, y, th in ((0.05, 0.0, 0.0), (0.15, 0.08, 0.4), (0.25, -0.06, -0.3)):
            moves.append((cloud, s, ObjectState(x, y, s.theta + th, s.h, s.w, s.d)))
    n_asked = 0
    for update in ({}, {"reach_per_ray": False}, {"max_reach_checks": 5}):
        ev = GraspEvaluator(world, params=world.grasping.model_copy(update=update))
        reach = Reachability(None, ev.params, ev.opening)  # type: ignore[arg-type]
        items = list(_moved_clouds(ev, moves, [], lambda i, why: None))
        for c in ev._checked_many(items, ()):
            if isinstance(c, GraspResult):
                continue
            cand, orients, _, _, keep = c
            want = reach._asked(ranked_grasps(cand, orients, keep, ev.min_points))
            asked = reach.asked_of(Ranked.of(cand, orients, keep, ev.min_points))
            assert len(asked) == len(want)
            assert asked[:2] == want[:2]  # (the first poses made alone, as any_asked reads)
            assert len(asked._keys) == min(2, len(want))  # type: ignore[attr-defined]
            assert list(asked) == want
            n_asked += len(want)
    assert n_asked > 100


@pytest.mark.slow
def test_the_reach_stage_over_two_processes_answers_as_one(monkeypatch) -> None:
    """reach_workers=2: a batch's new poses are dealt to this process and a forked copy of it.
    The results and the memo, its order too, are those of one process, and this process's
    arm computed only its share."""
    from toolgrasp_cli import forked
    from toolgrasp_cli.grasping import grasps_at_many, reach
    from toolgrasp_cli.world.robot import ArmModel

    if not forked.CAN_FORK:
        pytest.skip("forks on Linux only")
    monkeypatch.setattr(reach, "REACH_SPLIT_MIN", 4)  # a small batch splits too
    world = WorldConfig()
    cloud = box_cloud(0.15, 0.0, 0.0, CRAYONS)
    s = fit_box(cloud)
    states = [
        ObjectState(s.x + dx, s.y + dy, s.theta + dt, s.h, s.w, s.d)
        for dx in (0.0, -0.03)
        for dy in (-0.04, 0.0, 0.05)
        for dt in (0.0, 0.4)
    ]
    runs = {}
    for workers in (1, 2):
        with ArmModel(world) as arm:
            ev = GraspEvaluator(world, arm, reach_workers=workers)
            res = grasps_at_many(ev, [(cloud, s, t) for t in states])
            runs[workers] = (res, list(ev.reach_memo.items()), arm.stats["hand_queries"])
    (one, memo_one, asked_one), (two, memo_two, asked_two) = runs[1], runs[2]
    assert [r.grasps for r in one] == [r.grasps for r in two]
    assert [r.reason for r in one] == [r.reason for r in two]
    assert sum(r.count for r in one) > 0
    assert memo_one == memo_two and len(memo_one) > 8
    assert {r.ok for _, r in memo_one} == {True, False}  # reached poses and refused ones
    assert asked_two < asked_one  # the child's share was not asked of this process's arm


def test_a_cleared_memo_is_cold_for_the_arm_too() -> None:
    """clear_memo (a benchmark's cold start) forgets the arm's own hand queries as well: the
    same state is answered the same, every pose computed again."""
    from toolgrasp_cli.world.robot import ArmModel

    world = WorldConfig()
    cloud = box_cloud(0.15, 0.0, 0.0, CRAYONS)
    with ArmModel(world) as arm:
        ev = GraspEvaluator(world, arm)
        first = ev.evaluate(cloud)
        asked = arm.stats["hand_queries"] - arm.stats["hand_cache_hits"]
        assert first.count > 0 and asked > 0
        ev.evaluate(cloud)  # warm: the reachability memo answers, the arm is not asked
        assert arm.stats["hand_queries"] - arm.stats["hand_cache_hits"] == asked
        ev.clear_memo()
        again = ev.evaluate(cloud)
        assert again.grasps == first.grasps
        assert arm.stats["hand_queries"] - arm.stats["hand_cache_hits"] == 2 * asked
