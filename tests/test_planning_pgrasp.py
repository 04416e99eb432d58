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
    trees = [_planner(ex, model, 16, seed=3).expand(per.state, per.cloud, 1) for _ in range(2)]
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
    Without spread, every node with a grasp ties at ``p_grasp`` 1 and ``u`` decides."""
    import toolgrasp_cli.grasping as grasping

    ex, model, per = setup
    planner = _planner(ex, _ScaledSpread(model, spread), 16, seed=5)
    full = planner.expand(per.state, per.cloud, 2)
    graded: list[int] = []
    graspable_at_many = grasping.graspable_at_many

    def counted(evaluator: Any, moves: Any, *args: Any) -> list[bool]:
        graded.append(len(moves))
        return graspable_at_many(evaluator, moves, *args)

    monkeypatch.setattr(grasping, "graspable_at_many", counted)
    bounded = planner.expand(per.state, per.cloud, 2, p_grasp_top=top)
    assert all(n.p_grasp_exact for n in full.nodes)
    ranked = [(n.id, n.p_grasp) for n in full.ranked("p_grasp", top)]
    assert ranked and [(n.id, n.p_grasp) for n in bounded.ranked("p_grasp", top)] == ranked
    assert all(bounded.nodes[i].p_grasp_exact for i, _ in ranked)
    left = [n for n in bounded.nodes[1:] if not n.p_grasp_exact]
    assert left and all((n.p_grasp or 0.0) >= (full.nodes[n.id].p_grasp or 0.0) for n in left)
    if spread == 0.0:
        # the first graded (most u among the nodes with a grasp) tie at the best p_grasp and win
        # every tie: no other node needs a sample
        assert sum(graded) == 16 * top
    else:
        assert sum(graded) < 16 * (len(full.nodes) - 1) / 2
