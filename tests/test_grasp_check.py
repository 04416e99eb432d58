"""The physical grasp check (``grasp_check.execute_best_grasp``): the arm executes the best
motion-planned grasp in the physics world and the result is whether the object rose with it."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from toolgrasp_cli.config import Config
from toolgrasp_cli.grasp_check import execute_best_grasp
from toolgrasp_cli.grasping import GraspEvaluator
from toolgrasp_cli.perception import Perception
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
