"""The planner's ``g`` by branch and bound (``Planner.expand(u_top=k)``): the ``k`` best plans
by ``u`` as with every node counted, without the arm's stage at the nodes that cannot be
among them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from toolgrasp_cli.config import Config
from toolgrasp_cli.dataset import load_trials
from toolgrasp_cli.execution import Executor, placement_at
from toolgrasp_cli.grasping import GraspEvaluator
from toolgrasp_cli.models import ActionModel
from toolgrasp_cli.planning import Planner

PLACES = {
    # the pencil box at the front: its three best plans are not the three of highest bound
    "pencils": ("pencils", 0.12, 0.0, 0.0),
    # the duck standing at the front: graspable as it stands (the root has grasps)
    "bath_toy": ("bath_toy", 0.12, 0.0, 0.0),
}


@pytest.fixture(scope="module")
def setup(cfg: Config, small_dataset: Path):  # type: ignore[no-untyped-def]
    model = ActionModel("et_box", 0, actions="available").fit(load_trials(small_dataset))
    with Executor(cfg, model, depth=2) as ex:
        seen = {}
        for name, (obj, x, y, yaw) in PLACES.items():
            per = ex.place(placement_at(cfg, obj, x, y, yaw), 0)
            assert per.state is not None
            r = ex.session
            planner = Planner(model, r.grasps, r.arm, r.paths, grasp_samples=0)
            seen[name] = (planner, per, planner.expand(per.state, per.cloud, 2))
        yield seen


@pytest.mark.parametrize("top", [1, 3])
@pytest.mark.parametrize("place", list(PLACES))
def test_the_best_plans_by_u_need_not_every_node_counted(
    setup: Any, place: str, top: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The ``top`` best by ``u``, their order and their counts are those of counting every
    node; the root is counted; a node left out keeps an upper bound of its count and is never
    asked of the arm; a last-level pair left unexpanded could not have ranked among them. The
    nodes are matched by plan: the last level's predictions come in another batch, so ids and
    the last bits of ``p`` may differ."""
    planner, per, full = setup[place]
    asked: list[int] = []
    reached_many = GraspEvaluator.reached_many

    def counted(self: GraspEvaluator, staged: Any, *args: Any) -> Any:
        asked.append(len(staged))
        return reached_many(self, staged, *args)

    monkeypatch.setattr(GraspEvaluator, "reached_many", counted)
    bounded = planner.expand(per.state, per.cloud, 2, u_top=top)
    best = [(n.actions, n.g) for n in full.ranked("u", top)]
    assert len(best) == top
    assert [(n.actions, n.g) for n in bounded.ranked("u", top)] == best
    assert [n.u for n in bounded.ranked("u", top)] == pytest.approx(
        [n.u for n in full.ranked("u", top)], rel=1e-9
    )
    assert all(n.g_exact for n in bounded.ranked("u", top))
    assert bounded.nodes[0].g == full.nodes[0].g and bounded.nodes[0].g_exact
    by_plan = {n.actions: n for n in full.nodes}
    assert all(n.actions in by_plan for n in bounded.nodes)
    left = [n for n in bounded.nodes if not n.g_exact]
    assert all(n.g >= by_plan[n.actions].g for n in left)
    assert all("cannot rank" in n.grasp_reason for n in left)
    exact = [n for n in bounded.nodes if n.g_exact]
    assert all(n.g == by_plan[n.actions].g for n in exact)
    assert sum(asked) <= len(exact)  # a node left out is never asked of the arm
    # the unexpanded pairs: nodes of the full tree that the bounded one never made
    made = {n.actions for n in bounded.nodes}
    missing = [n for n in full.nodes if n.actions not in made]
    assert bounded.pruned >= len(missing) and len(left) + len(missing) > 0
    kth = full.ranked("u", top)[-1].u
    assert all(n.u < kth for n in missing)
