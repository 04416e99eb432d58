"""The physical grasp check (``grasp_check.execute_best_grasp``): the arm executes the best
motion-planned grasp in the physics world and the result is whether the object rose with it."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from toolgrasp_cli.actions import ToolPathBuilder
from toolgrasp_cli.config import ActionParams, Config
from toolgrasp_cli.grasp_check import execute_best_grasp
from toolgrasp_cli.grasping import GraspEvaluator
from toolgrasp_cli.perception import Perception
from toolgrasp_cli.state import ActionFrame
from toolgrasp_cli.world.client import World
from toolgrasp_cli.world.robot import ArmModel


@pytest.fixture(scope="module")
def ev(cfg: Config) -> Iterator[GraspEvaluator]:
    with ArmModel(cfg.world) as arm:
        yield GraspEvaluator(cfg.world, arm)


def _book_at(world: World, cfg: Config, x: float) -> Perception:
    world.reset()
    world.add_object("book", x, 0.0, 0.0, mass=cfg.objects["book"].mass, friction=1.0)
    world.settle()
    per = world.perceive()
    assert per.state is not None
    return per


def test_the_grasp_of_the_overhanging_book_lifts_it(
    world: World, cfg: Config, ev: GraspEvaluator
) -> None:
    """The book 5 cm over the front edge has edge grasps; the arm takes the best, and the book
    rises with the gripper by about the 5 cm lift. The outcome's lift is the object's rise."""
    per = _book_at(world, cfg, 0.015)
    z0 = float(world.object_pose()[0][2])
    out = execute_best_grasp(world, ev, per.cloud)
    rise = float(world.object_pose()[0][2]) - z0
    assert out.success and out.reason == ""
    lift = cfg.world.grasping.check_lift  # the shipped config's 5 cm
    assert out.lift == pytest.approx(rise, abs=1e-3) and out.lift > 0.6 * lift
    assert rise < lift + 0.005


def test_the_grasp_check_lifts_by_the_configured_height(cfg: Config, ev: GraspEvaluator) -> None:
    """With ``[grasping] check_lift`` at 3 cm instead of the shipped 5, the overhanging book
    rises by about 3 cm, and the outcome's lift says so."""
    grasping = cfg.world.grasping.model_copy(update={"check_lift": 0.03})
    low = cfg.model_copy(update={"world": cfg.world.model_copy(update={"grasping": grasping})})
    with World(low) as w:
        per = _book_at(w, low, 0.015)
        out = execute_best_grasp(w, ev, per.cloud)
    assert out.success and 0.6 * 0.03 < out.lift < 0.03 + 0.005


def test_one_fixed_top_pull_makes_the_deep_book_graspable(
    world: World, cfg: Config, ev: GraspEvaluator
) -> None:
    """Paper Fig. 11(a): the book 20 cm deep has no grasp; one fixed a8 drags it until it
    overhangs the front edge by about ``pull_overhang``, and the arm's grasp of that edge lifts
    it. The same pull at the nominal ``pull_distance`` (the rule off) leaves it on the shelf,
    still ungraspable."""
    p = cfg.actions.params

    def pulled(params: ActionParams) -> tuple[float, Perception]:
        per = _book_at(world, cfg, 0.20)
        assert per.state is not None and not ev.evaluate(per.cloud).graspable
        path = ToolPathBuilder(cfg.world, params).path("a8", per.state)
        world.run_tool_path(path, press_force=p.press_force)
        world.settle()
        after = world.perceive()
        assert after.state is not None
        f = ActionFrame.from_state(after.state)
        half_x = math.cos(f.yaw) * f.ext_x / 2 + abs(math.sin(f.yaw)) * f.ext_y / 2
        return f.x - half_x, after

    front_off, after_off = pulled(p.model_copy(update={"pull_overhang": 0.0}))
    assert front_off > 0.0 and not ev.evaluate(after_off.cloud).graspable
    front, after = pulled(p)
    assert front == pytest.approx(-p.pull_overhang, abs=0.015)
    assert ev.evaluate(after.cloud).graspable
    assert execute_best_grasp(world, ev, after.cloud).success


def test_the_pads_hold_the_duck_that_smoother_pads_let_slip(
    cfg: Config, ev: GraspEvaluator
) -> None:
    """The packaged duck turned 55 degrees: the best grasp closes on the front of its ball,
    whose surface faces the hand, so the squeeze pushes it out between the jaws. With pads of
    friction 1.5 it slips and stays on the shelf; the shipped rubber pads lift it."""
    shipped = cfg.world.grasping.finger_friction
    risen = {}
    for mu in (1.5, shipped):
        grasping = cfg.world.grasping.model_copy(update={"finger_friction": mu})
        c = cfg.model_copy(update={"world": cfg.world.model_copy(update={"grasping": grasping})})
        with World(c) as w:
            w.reset()
            w.add_object("bath_toy", 0.202, -0.017, math.radians(55.09), mass=0.09, friction=1.0)
            w.settle()
            per = w.perceive()
            assert ev.evaluate(per.cloud).graspable
            out = execute_best_grasp(w, ev, per.cloud)
            risen[mu] = (out.success, out.lift)
    assert risen[1.5][0] is False and risen[1.5][1] < 0.01
    assert risen[shipped][0] is True


def test_an_ungraspable_object_is_not_touched(
    world: World, cfg: Config, ev: GraspEvaluator
) -> None:
    """The book deep in the cell has no grasp: nothing is executed, the reason is the
    evaluator's, and the book has not moved."""
    per = _book_at(world, cfg, 0.20)
    before = world.object_pose()
    out = execute_best_grasp(world, ev, per.cloud)
    assert not out.success and out.lift == 0.0
    assert out.reason == f"not graspable: {ev.evaluate(per.cloud).reason}"
    assert out.reason == "not graspable: no candidate fits between the fingers"
    assert np.array_equal(world.object_pose()[0], before[0])


def test_a_grasp_where_the_object_is_not_closes_on_nothing(
    world: World, cfg: Config, ev: GraspEvaluator
) -> None:
    """A cloud seen with the book over the edge, executed after the book was put back deep in
    the cell: the fingers close at the front edge on nothing, and the check says so."""
    stale = _book_at(world, cfg, 0.015).cloud
    _book_at(world, cfg, 0.20)
    z0 = float(world.object_pose()[0][2])
    out = execute_best_grasp(world, ev, stale)
    assert not out.success and out.reason == "the fingers closed on nothing"
    assert abs(float(world.object_pose()[0][2]) - z0) < 0.002


def test_a_grasp_g_counted_at_its_quantised_pose_is_executed_there(
    world: World, cfg: Config, ev: GraspEvaluator
) -> None:
    """The cat-food pouch standing near the left wall, turned 156 degrees: g counts grasps,
    asked at quantised poses, but at the exact poses of the five best the forearm meets the
    right wall on the way in. The arm executes the solution g counted, and the pouch rises
    (before, the grasp failed for want of a motion plan)."""
    world.reset()
    world.add_object(
        "cat_food", 0.2, 0.115, math.radians(156.0), mass=cfg.objects["cat_food"].mass, friction=1.0
    )
    world.settle()
    per = world.perceive()
    res = ev.evaluate(per.cloud)
    assert res.graspable
    reach, arm = ev._reach, ev.arm
    assert reach is not None and arm is not None
    exact = [
        arm.reach_hand(pose, opening=reach.opening, approach=[pre], obstacles=res.obstacles)
        for g in res.grasps[: cfg.world.grasping.confirm_max]
        for pose, pre in reach._twins(g)
    ]
    assert not any(r.ok for r in exact)  # what makes this pose the case: none reached exactly
    assert any("hits wall_right" in r.reason for r in exact)
    out = execute_best_grasp(world, ev, per.cloud)
    assert out.success and out.lift > 0.6 * cfg.world.grasping.check_lift
