"""The planner on a model trained from real simulated trials: tree shape, p as a product along
the path, u = p * g, the three metrics, availability from geometry, determinism, depth 3."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from toolgrasp_cli.config import Config, ConfigError
from toolgrasp_cli.dataset import load_trials
from toolgrasp_cli.execution import Executor, placement_at
from toolgrasp_cli.models import ActionModel


@pytest.fixture(scope="module")
def executor(cfg: Config, small_dataset: Path):  # type: ignore[no-untyped-def]
    model = ActionModel("gp", 0, actions="available").fit(load_trials(small_dataset))
    with Executor(cfg, model) as ex:
        yield ex


def test_tree_structure_and_utilities(executor: Executor, cfg: Config) -> None:
    pl = placement_at(cfg, "book", 0.12, 0.0, 0.0)
    tree, _ = executor.plan(pl, seed=1)
    nodes = {n.id: n for n in tree.nodes}
    assert tree.nodes[0].depth == 0 and tree.nodes[0].p == 1.0
    assert 1 < len(tree.nodes) <= 111
    assert (
        sum(1 for n in tree.nodes if n.depth == 1) + len([u for u in tree.unavailable if u[0] == 0])
        == 10
    )
    for n in tree.nodes[1:]:
        parent = nodes[n.parent]  # type: ignore[index]
        assert n.actions[:-1] == parent.actions
        assert n.p == pytest.approx(parent.p * n.step_confidence)
        assert 0 < n.step_confidence <= 1
        assert n.u == pytest.approx(n.p * n.g)
    for metric in ("u", "g", "p"):
        best = tree.best(metric)  # type: ignore[arg-type]
        if best is not None:
            cands = [n for n in tree.nodes if n.depth and n.g > 0]
            key = {"u": lambda n: n.u, "g": lambda n: n.g, "p": lambda n: n.p}[metric]
            assert key(best) == max(key(n) for n in cands)
    # Unavailable actions were skipped for a reason given by the geometric check.
    assert all(reason for _, _, reason in tree.unavailable)


def test_pulling_the_book_forward_is_predicted_to_make_it_graspable(
    executor: Executor, cfg: Config
) -> None:
    """The book lying at the front of the cell is not graspable; the model learned that a8
    pulls it forward, and the moved cloud overhanging the edge has grasps (paper Fig. 11a)."""
    tree, _ = executor.plan(placement_at(cfg, "book", 0.10, 0.0, 0.0), seed=0)
    assert tree.nodes[0].g == 0
    pulled = [n for n in tree.nodes if n.actions == ("a8",)]
    assert pulled and pulled[0].g > 0
    assert pulled[0].state[0] < tree.nodes[0].state[0] - 0.05  # predicted 5+ cm forward
    assert tree.best("u") is not None


def test_same_seed_same_plan(executor: Executor, cfg: Config) -> None:
    pl = placement_at(cfg, "pencils", 0.14, 0.03, 20.0)
    t1, _ = executor.plan(pl, seed=5)
    t2, _ = executor.plan(pl, seed=5)
    assert [(n.actions, n.g) for n in t1.nodes] == [(n.actions, n.g) for n in t2.nodes]
    assert np.allclose([n.p for n in t1.nodes], [n.p for n in t2.nodes])


def test_depth_three_runs(executor: Executor, cfg: Config) -> None:
    executor.depth = 3
    try:
        tree, _ = executor.plan(placement_at(cfg, "crayons", 0.15, 0.0, 0.0), seed=0)
    finally:
        executor.depth = 2
    assert max(n.depth for n in tree.nodes) == 3 and len(tree.nodes) <= 1111


def test_execution_with_replanning_ends_in_a_grasp_or_says_why(
    executor: Executor, cfg: Config
) -> None:
    run = executor.run(placement_at(cfg, "book", 0.10, 0.0, 0.0), metric="u", replan=True, seed=0)
    assert run.outcome
    assert run.steps and run.steps[0].action in run.initial_plan
    if run.final_graspable:
        assert run.grasp_success is not None


def test_a_placement_outside_the_cell_is_refused(cfg: Config) -> None:
    with pytest.raises(ConfigError, match="outside the cell"):
        placement_at(cfg, "book", 0.40, 0.0, 0.0)
    with pytest.raises(ConfigError, match="unknown object 'toaster'"):
        placement_at(cfg, "toaster", 0.2, 0.0, 0.0)
    assert math.isfinite(placement_at(cfg, "book", 0.2, 0.0, 0.0).yaw)


def test_same_seed_same_execution(executor: Executor, cfg: Config) -> None:
    pl = placement_at(cfg, "pencils", 0.12, 0.0, 0.0)
    a = executor.run(pl, metric="u", replan=False, seed=2, grasp=False)
    b = executor.run(pl, metric="u", replan=False, seed=2, grasp=False)
    assert a.outcome == b.outcome
    assert [(s.action, s.state_after) for s in a.steps] == [
        (s.action, s.state_after) for s in b.steps
    ]
