"""The planner on a model trained from real simulated trials: tree shape, p as a product along
the path, u = p * g, the three metrics, availability from geometry, determinism, depth 3;
execution with re-planning and its MCAP log."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from toolgrasp_cli.config import Config, ConfigError
from toolgrasp_cli.dataset import load_trials, read_metadata
from toolgrasp_cli.dataset.mcap_io import load_clouds
from toolgrasp_cli.execution import Execution, Executor, placement_at, write_execution_log
from toolgrasp_cli.models import ActionModel
from toolgrasp_cli.planning import Node, Planner, PlanTree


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


def _path(tree: PlanTree, node: Node) -> list[Node]:
    """The nodes from the root's child down to ``node``."""
    by_id = {n.id: n for n in tree.nodes}
    out = []
    while node.parent is not None:
        out.append(node)
        node = by_id[node.parent]
    return out[::-1]


def test_depth_three_finds_the_three_pulls_that_depth_two_cannot(
    executor: Executor, cfg: Config
) -> None:
    """The book lying deep in the cell (x = 0.30 m) overhangs the front edge only after three
    pulls of about 10 cm: with a1 and a8 (a tree of at most 1 + 2 + 4 + 8 nodes) depth 2 finds
    no plan, depth 3 finds a8, a8, a8. The depth-3 tree extends the depth-2 one node for node;
    each level has one child per available (node, action), each child's state is the model's
    prediction from its parent's, and p is the product of the step confidences along the path."""
    per = executor.place(placement_at(cfg, "book", 0.30, 0.0, 0.0), seed=0)
    assert per.state is not None
    r = executor.runner
    model = executor.planner.model
    planner = Planner(model, r.grasps, r.arm, r.paths, actions=("a1", "a8"))
    two = planner.expand(per.state, per.cloud, 2)
    three = planner.expand(per.state, per.cloud, 3)
    assert two.best("u") is None and all(n.g == 0 for n in two.nodes)
    assert [(n.id, n.actions, n.state, n.p, n.g) for n in three.nodes[: len(two.nodes)]] == [
        (n.id, n.actions, n.state, n.p, n.g) for n in two.nodes
    ]
    assert three.unavailable[: len(two.unavailable)] == two.unavailable
    nodes = {n.id: n for n in three.nodes}
    for d in (1, 2, 3):
        parents = [n for n in three.nodes if n.depth == d - 1]
        children = [n for n in three.nodes if n.depth == d]
        refused = [u for u in three.unavailable if nodes[u[0]].depth == d - 1]
        assert len(children) + len(refused) == 2 * len(parents) > 0
        for c in children:
            parent = nodes[c.parent]  # type: ignore[index]
            assert c.actions[:-1] == parent.actions
            pred = model.predict(c.actions[-1], np.array([parent.state]))
            assert np.allclose(c.state, pred.state[0])
            assert c.step_confidence == pytest.approx(pred.confidence[0])
            assert c.p == pytest.approx(math.prod(n.step_confidence for n in _path(three, c)))
    best = three.best("u")
    assert best is not None and best.actions == ("a8", "a8", "a8") and best.g > 0
    assert best.state[0] < per.state.x - 0.25  # three pulls, about 10 cm each


@pytest.fixture(scope="module")
def front_book(executor: Executor, cfg: Config) -> Execution:
    """The book at the very front of the cell (flat, too wide for the hand) executed with
    re-planning and the physical grasp."""
    return executor.run(placement_at(cfg, "book", 0.10, 0.0, 0.0), metric="u", replan=True, seed=0)


def test_execution_with_replanning_ends_in_a_grasp_or_says_why(
    executor: Executor, cfg: Config, front_book: Execution
) -> None:
    """The book at the front: re-planned before every step, it ends as soon as the object is
    graspable, after a8 has pulled it over the front edge, and the physical grasp holds. Deep in
    the cell no plan of two actions is predicted to make it graspable: nothing is executed and
    the outcome says so, naming the most confident partial plan."""
    run = front_book
    assert run.outcome == "grasped" and run.grasp_success is True and run.final_graspable
    assert len(run.trees) == len(run.steps) >= 1
    for step, tree in zip(run.steps, run.trees, strict=True):
        best = tree.best("u")
        assert best is not None and step.plan == list(best.actions) and step.status == "ok"
    assert run.initial_plan == run.steps[0].plan
    assert [s.grasps_after == 0 for s in run.steps] == [True] * (len(run.steps) - 1) + [False]
    last = run.steps[-1]
    assert last.action == "a8" and last.state_after is not None
    assert last.state_after["x"] < last.state["x"] - 0.05

    deep = executor.run(
        placement_at(cfg, "book", 0.30, 0.0, 0.0), metric="u", replan=True, max_steps=2, seed=0
    )
    partial = deep.trees[0].best_partial()
    assert deep.trees[0].best("u") is None and partial is not None
    assert deep.outcome == (
        "no plan is predicted to make the object graspable (most confident partial plan: "
        f"{', '.join(partial.actions)}, p={partial.p:.2f})"
    )
    assert deep.steps == [] and not deep.final_graspable and deep.grasp_success is None


def test_the_execution_log_reads_back_the_executed_steps(
    executor: Executor, cfg: Config, front_book: Execution, tmp_path: Path
) -> None:
    """``write_execution_log``: one trial record per executed step of every run, numbered in
    order, with the step's action, states and grasps, the clouds and the config; a second log
    at the same path replaces the first."""
    other = executor.run(
        placement_at(cfg, "pencils", 0.12, 0.0, 0.0), replan=False, max_steps=1, seed=2, grasp=False
    )
    runs = [front_book, other]
    steps = [s for run in runs for s in run.steps]
    assert other.steps
    path = write_execution_log(tmp_path / "logs" / "runs.mcap", cfg, runs, seed=7)
    df = load_trials(path)
    assert list(df.trial_id) == [rec.trial_id for run in runs for rec in run.records]
    assert list(df["index"]) == list(range(len(steps)))
    assert list(df.action) == [s.action for s in steps]
    assert list(df.status) == [s.status for s in steps]
    assert list(df.grasps) == [s.grasps for s in steps]
    for f in ("x", "y", "theta"):
        assert np.allclose(df[f], [s.state[f] for s in steps])
        assert np.allclose(df[f"{f}_after"], [s.state_after[f] for s in steps])  # type: ignore[index]
    assert list(df.grasps_after) == [s.grasps_after for s in steps]
    assert list(df.graspable_after) == [bool(s.grasps_after) for s in steps]
    clouds = load_clouds(path)
    for rec in front_book.records:
        before, after = clouds[rec.trial_id]
        assert np.allclose(before, rec.cloud) and np.allclose(after, rec.cloud_after)  # type: ignore[arg-type]
    meta = read_metadata(path)
    assert meta["seed"] == "7" and meta["config_digest"] == cfg.digest()
    write_execution_log(path, cfg, [other], seed=7)
    assert list(load_trials(path).trial_id) == [rec.trial_id for rec in other.records]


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
