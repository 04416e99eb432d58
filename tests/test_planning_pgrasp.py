"""``p_grasp`` (issue 'learning at scale'): the probability of a grasp under the models'
predictive distribution, from states sampled along each path, and the planner ranking by it."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from toolgrasp_cli.config import Config
from toolgrasp_cli.dataset import load_trials
from toolgrasp_cli.execution import Executor, placement_at
from toolgrasp_cli.models import ActionModel, Prediction
from toolgrasp_cli.planning import Planner


class _ScaledSpread:
    """The trained model with its predictive standard deviations scaled by ``k``, or replaced by
    ``std`` (one per output)."""

    def __init__(self, model: ActionModel, k: float, std: Any = None) -> None:
        self.model, self.k, self.std, self.actions_ = model, k, std, model.actions_

    def predict(self, action: str, states: Any) -> Prediction:
        p = self.model.predict(action, states)
        std = (
            p.effect_std * self.k
            if self.std is None
            else np.broadcast_to(self.std, p.effect_std.shape)
        )
        return dataclasses.replace(p, effect_std=std)


@pytest.fixture(scope="module")
def setup(cfg: Config, small_dataset: Path):  # type: ignore[no-untyped-def]
    model = ActionModel("et_box", 0, actions="available").fit(load_trials(small_dataset))
    with Executor(cfg, model, depth=1) as ex:
        per = ex.place(placement_at(cfg, "book", 0.10, 0.0, 0.0), 0)
        assert per.state is not None
        yield ex, model, per


def _planner(ex: Executor, model: Any, samples: int, seed: int = 0) -> Planner:
    r = ex.session
    return Planner(model, r.grasps, r.arm, r.paths, grasp_samples=samples, seed=seed)


def test_without_spread_p_grasp_is_whether_the_mean_state_has_a_grasp(setup) -> None:  # type: ignore[no-untyped-def]
    ex, model, per = setup
    tree = _planner(ex, _ScaledSpread(model, 0.0), 4).expand(per.state, per.cloud, 1)
    assert tree.nodes[0].p_grasp is None and len(tree.nodes) > 3
    for n in tree.nodes[1:]:
        assert n.p_grasp == (1.0 if n.g > 0 else 0.0)


def test_p_grasp_is_a_reproducible_share_and_falls_with_the_spread(setup) -> None:  # type: ignore[no-untyped-def]
    ex, model, per = setup
    plain = _planner(ex, model, 0).expand(per.state, per.cloud, 1)
    with pytest.raises(ValueError, match="without grasp samples"):
        plain.best("p_grasp")
    trees = []
    for _ in range(2):  # the second tree computed, not recalled from the first one's memo
        ex.session.grasps.clear_memo()
        trees.append(_planner(ex, model, 16, seed=3).expand(per.state, per.cloud, 1))
    assert [n.p_grasp for n in trees[0].nodes] == [n.p_grasp for n in trees[1].nodes]
    # k of 16 samples, times the chance that no step of the path fails
    shares = [(n.p_grasp or 0.0) / n.p_ok for n in trees[0].nodes[1:]]
    assert all(abs(s * 16 - round(s * 16)) < 1e-9 for s in shares)
    assert all(n.p_grasp is not None and n.p_grasp <= n.p_ok for n in trees[0].nodes[1:])
    pulled = next(n for n in trees[0].nodes if n.actions == ("a8",))
    assert pulled.g > 0 and pulled.p_grasp is not None and pulled.p_grasp > 0.5
    # A spread as wide as the pull (10 cm, 30 degrees) scatters the pulled book's samples, some
    # back to where it was ungraspable: fewer of them have a grasp.
    spread = [0.10, 0.03, np.radians(30.0), 0.0, 0.0, 0.0]
    wide = _planner(ex, _ScaledSpread(model, 1.0, spread), 16, seed=3).expand(
        per.state, per.cloud, 1
    )
    wide_pulled = next(n for n in wide.nodes if n.actions == ("a8",))
    assert wide_pulled.p_grasp is not None and wide_pulled.p_grasp < pulled.p_grasp
    best = trees[0].best("p_grasp")
    assert best is not None
    assert best.p_grasp == max(n.p_grasp or 0.0 for n in trees[0].nodes[1:])


def test_depth_two_samples_follow_the_sampled_first_step(setup) -> None:  # type: ignore[no-untyped-def]
    """A second step is predicted at the first step's sampled states: with no spread at the
    first step and none at the second, depth-2 shares are the mean path's graspability."""
    ex, model, per = setup
    tree = _planner(ex, _ScaledSpread(model, 0.0), 2).expand(per.state, per.cloud, 2)
    deep = [n for n in tree.nodes if n.depth == 2]
    assert deep and all(n.p_grasp == (1.0 if n.g > 0 else 0.0) for n in deep)
    noisy = _planner(ex, model, 2).expand(per.state, per.cloud, 2)
    assert all(0.0 <= (n.p_grasp or 0.0) <= 1.0 for n in noisy.nodes[1:])
    assert np.isfinite([n.p for n in noisy.nodes]).all()


@pytest.mark.parametrize(("top", "spread"), [(1, 1.0), (3, 1.0), (1, 0.0), (3, 0.0)])
def test_the_best_nodes_by_p_grasp_need_not_every_sample_graded(
    setup: Any, top: int, spread: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Branch and bound: the ``top`` best by ``p_grasp``, their order and values are those of
    the full estimate; a node left early keeps an upper bound; fewer samples are graded.
    Without spread, every node with a grasp ties at ``p_grasp`` 1 and ``u`` decides. ``g``
    is counted (the arm's stage) only at the root and where a tie decides the best: the
    best carry the full tree's counts, a node left uncounted an upper bound."""
    import toolgrasp_cli.grasping as grasping
    from toolgrasp_cli.grasping import GraspEvaluator

    ex, model, per = setup
    planner = _planner(ex, _ScaledSpread(model, spread), 16, seed=5)
    full = planner.expand(per.state, per.cloud, 2)
    graded: list[int] = []
    reached: list[int] = []
    graspable_at_many = grasping.graspable_at_many
    reached_many = GraspEvaluator.reached_many

    def counted(evaluator: Any, moves: Any, *args: Any) -> list[bool]:
        graded.append(len(moves))
        return graspable_at_many(evaluator, moves, *args)

    def reach_counted(self: GraspEvaluator, staged: Any, *args: Any) -> Any:
        reached.append(len(staged))
        return reached_many(self, staged, *args)

    monkeypatch.setattr(grasping, "graspable_at_many", counted)
    monkeypatch.setattr(GraspEvaluator, "reached_many", reach_counted)
    bounded = planner.expand(per.state, per.cloud, 2, p_grasp_top=top)
    assert all(n.p_grasp_exact and n.g_exact for n in full.nodes)
    ranked = [(n.id, n.p_grasp, n.g) for n in full.ranked("p_grasp", top)]
    assert [(n.id, n.p_grasp, n.g) for n in bounded.ranked("p_grasp", top)] == ranked
    assert all(bounded.nodes[i].p_grasp_exact and bounded.nodes[i].g_exact for i, *_ in ranked)
    left = [n for n in bounded.nodes[1:] if not n.p_grasp_exact]
    assert left and all((n.p_grasp or 0.0) >= (full.nodes[n.id].p_grasp or 0.0) for n in left)
    assert bounded.nodes[0].g == full.nodes[0].g and bounded.nodes[0].g_exact
    uncounted = [n for n in bounded.nodes if not n.g_exact]
    assert uncounted and all(n.g >= full.nodes[n.id].g for n in uncounted)
    assert all("best by p_grasp" in n.grasp_reason for n in uncounted)
    assert all(n.g == full.nodes[n.id].g for n in bounded.nodes if n.g_exact)
    assert sum(reached) < len(bounded.nodes) - len(uncounted) + 1
    if spread == 0.0:
        # the first graded (most u among the nodes with a grasp) tie at the best p_grasp and win
        # every tie: no other node needs a sample
        assert sum(graded) == 16 * top
    else:
        assert sum(graded) < 16 * (len(full.nodes) - 1) / 2


class _Counter:
    """The grasp counter's part that ``Planner._grade_samples`` uses: bounds, counted nodes,
    and counting (here: revealing each node's true ``g``)."""

    def __init__(self, nodes: list[Any], g: dict[int, int], bound: dict[int, int]) -> None:
        self.nodes, self.g, self.bound = {n.id: n for n in nodes}, g, bound
        self.counted = {i for i, b in bound.items() if b == 0}  # no grasp before the arm
        self.asked: list[int] = []

    def count(self, which: Any) -> None:
        for i in which:
            if i not in self.counted:
                self.asked.append(i)
                self.nodes[i].g = self.g[i]
                self.counted.add(i)


@pytest.mark.parametrize("top", [1, 3, 6])
def test_p_grasp_branch_and_bound_ranks_random_trees_as_grading_and_counting_all(
    top: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Synthetic trees, many ties (whole shares, ``p_ok`` 1, repeated ``p`` and ``g``): the
    ``top`` best by ``p_grasp`` (ties to ``u``, then the shorter plan, then the lower id),
    their shares and their counts are those of grading every sample and counting every ``g``,
    with ``g`` counted lazily (a counter) and with every ``g`` known; a node left uncounted
    ranks below them even at its bound."""
    import toolgrasp_cli.grasping as grasping
    from toolgrasp_cli.planning import Node, PlanTree
    from toolgrasp_cli.state import ObjectState

    K = 16
    hits_of: dict[tuple[int, int], bool] = {}

    def graspable(_evaluator: Any, moves: Any, *args: Any) -> list[bool]:
        return [hits_of[(int(m[2].x), int(m[2].y))] for m in moves]

    monkeypatch.setattr(grasping, "graspable_at_many", graspable)
    planner = object.__new__(Planner)
    planner.grasps = None  # type: ignore[assignment]
    root = ObjectState(0.2, 0.0, 0.0, 0.1, 0.05, 0.05)
    rng = np.random.default_rng(top)
    asked_fewer = 0
    for _ in range(60):
        n = int(rng.integers(top + 1, 40))
        share = rng.choice([0, 4, 8, 12, 15, 16, 16, 16], size=n)
        g = rng.choice([0, 3, 3, 10, 40], size=n)
        spec = [
            dict(
                id=i + 1,
                actions=("a1",) * int(rng.integers(1, 3)),
                p=float(rng.choice([0.5, 0.9, 0.9, 1.0])),
                p_ok=float(rng.choice([1.0, 1.0, 0.95])),
                g=int(g[i]),
                bound=int(g[i] + rng.choice([0, 0, 5, 30])) if g[i] or rng.random() < 0.5 else 0,
            )
            for i in range(n)
        ]
        samples = {}
        for i, s in enumerate(spec):
            hit = rng.permutation(np.arange(K) < share[i])
            for j in range(K):
                hits_of[(s["id"], j)] = bool(hit[j])
            samples[s["id"]] = np.array([[s["id"], j, 0.0, 0.1, 0.05, 0.05] for j in range(K)])

        def nodes(known: bool, spec: list[dict[str, Any]] = spec) -> list[Node]:
            return [
                Node(
                    s["id"],
                    0,
                    s["actions"],
                    (0.0,) * 6,
                    1.0,
                    s["p"],
                    p_ok=s["p_ok"],
                    g=s["g"] if known or s["bound"] == 0 else 0,
                )
                for s in spec
            ]

        full = nodes(True)
        planner._grade_samples(full, samples, np.zeros((1, 3)), root, None)
        want = [
            (x.id, x.p_grasp, x.g)
            for x in PlanTree([Node(0, None, (), (0,) * 6, 1, 1), *full]).ranked("p_grasp", top)
        ]
        known = nodes(True)
        planner._grade_samples(known, samples, np.zeros((1, 3)), root, top)
        lazy = nodes(False)
        counter = _Counter(
            lazy, {s["id"]: s["g"] for s in spec}, {s["id"]: s["bound"] for s in spec}
        )
        planner._grade_samples(lazy, samples, np.zeros((1, 3)), root, top, counter)  # type: ignore[arg-type]
        for x in lazy:
            if x.id not in counter.counted:
                x.g, x.g_exact = counter.bound[x.id], False
        for got in (known, lazy):
            tree = PlanTree([Node(0, None, (), (0,) * 6, 1, 1), *got])
            assert [(x.id, x.p_grasp, x.g) for x in tree.ranked("p_grasp", top)] == want
            assert all(x.g_exact and x.p_grasp_exact for x in tree.ranked("p_grasp", top))
        assert len(set(counter.asked)) == len(counter.asked)  # nothing counted twice
        asked_fewer += len(counter.asked) < sum(1 for s in spec if s["bound"])
    assert asked_fewer > 30  # most trees leave some node uncounted
