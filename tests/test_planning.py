"""The planner on a model trained from real simulated trials: tree shape, p as a product along
the path, u = p * g, the three metrics, availability from geometry, determinism, depth 3;
execution with re-planning and its MCAP log; the planning report (Table II, Figs. 12, 13) and
REPORT.md's planning rows."""

from __future__ import annotations

import json
import math
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from toolgrasp_cli.analysis.planning import PAPER_TABLE2, run_planning_report
from toolgrasp_cli.analysis.report import write_report
from toolgrasp_cli.config import Config, ConfigError, load_config
from toolgrasp_cli.dataset import load_trials, read_metadata
from toolgrasp_cli.dataset.mcap_io import DatasetWriter, finalize, load_clouds
from toolgrasp_cli.execution import (
    Execution,
    Executor,
    Placement,
    placement_at,
    write_execution_log,
)
from toolgrasp_cli.grasping import CellWalls
from toolgrasp_cli.models import ActionModel
from toolgrasp_cli.planning import Node, Planner, PlanTree

from .tables import has_row

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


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
        # a step's p: its confidence times the chance the action does not fail in the physics
        assert n.p == pytest.approx(parent.p * n.step_confidence * (1 - n.step_failure))
        assert n.p_ok == pytest.approx(parent.p_ok * (1 - n.step_failure))
        assert 0 < n.step_confidence <= 1 and 0 <= n.step_failure <= 1
        assert n.u == pytest.approx(n.p * n.g)
    for metric in ("u", "g", "p"):
        best = tree.best(metric)  # type: ignore[arg-type]
        if best is not None:
            cands = [n for n in tree.nodes if n.depth and n.g > 0]
            key = {"u": lambda n: n.u, "g": lambda n: n.g, "p": lambda n: n.p}[metric]
            assert key(best) == max(key(n) for n in cands)
    # Unavailable actions were skipped for a reason given by the geometric check.
    assert all(reason for _, _, reason in tree.unavailable)
    # The small dataset's a8 once pulled the crayon box off the front: the model knows a8 can
    # fail, and the a8 node carries that probability at the root's state.
    model = executor.planner.model
    a8 = next(n for n in tree.nodes if n.actions == ("a8",))
    fail = model.failure_probability("a8", tree.nodes[0].state)[0]  # type: ignore[attr-defined]
    assert 0 < a8.step_failure == fail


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
    """The same seed perceives the same start and grows the same tree, node for node, with the
    memo of the grasp evaluator and the arm emptied in between (so that the second tree is
    computed, not recalled); another seed perceives another start."""
    pl = placement_at(cfg, "pencils", 0.14, 0.03, 20.0)
    t1, _ = executor.plan(pl, seed=5)
    executor.session.grasps.clear_memo()
    t2, _ = executor.plan(pl, seed=5)

    def fields(t: PlanTree) -> list[tuple[object, ...]]:
        return [(n.actions, n.state, n.p, n.g, n.grasp_reason) for n in t.nodes]

    assert fields(t1) == fields(t2) and t1.unavailable == t2.unavailable
    other, _ = executor.plan(pl, seed=6)
    assert other.nodes[0].state != t1.nodes[0].state


def test_batched_checks_build_the_tree_one_by_one_checks_build(
    executor: Executor, cfg: Config, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The planner checks a level's availability and evaluates the whole tree's g in batches;
    with every check and every g asked one at a time the tree is the same, node for node,
    reasons for unavailable actions included."""
    from toolgrasp_cli import grasping

    pl = placement_at(cfg, "crayons", 0.19, -0.07, 45.0)
    batched, _ = executor.plan(pl, seed=2)
    batch_available = Planner.available_many
    batch_evaluate = grasping.GraspEvaluator.evaluate_many
    with monkeypatch.context() as m:
        m.setattr(
            Planner,
            "available_many",
            lambda self, qs: [batch_available(self, [q])[0] for q in qs],
        )
        m.setattr(
            grasping.GraspEvaluator,
            "evaluate_many",
            lambda self, clouds, obstacles=(): [
                batch_evaluate(self, [c], obstacles)[0] for c in clouds
            ],
        )
        executor.session.grasps.clear_memo()
        alone, _ = executor.plan(pl, seed=2)
    fields = [(n.id, n.parent, n.actions, n.state, n.p, n.g, n.grasp_reason) for n in batched.nodes]
    assert fields == [
        (n.id, n.parent, n.actions, n.state, n.p, n.g, n.grasp_reason) for n in alone.nodes
    ]
    assert batched.unavailable == alone.unavailable and batched.unavailable
    assert any(n.g > 0 for n in batched.nodes)


def _path(tree: PlanTree, node: Node) -> list[Node]:
    """The nodes from the root's child down to ``node``."""
    by_id = {n.id: n for n in tree.nodes}
    out = []
    while node.parent is not None:
        out.append(node)
        node = by_id[node.parent]
    return out[::-1]


def test_depth_two_finds_the_two_pulls_that_depth_one_cannot_and_depth_three_extends_it(
    executor: Executor, cfg: Config
) -> None:
    """The book lying deep in the cell (x = 0.30 m) is predicted to overhang the front edge only
    after two pulls: with a1 and a8 (a tree of at most 1 + 2 + 4 + 8 nodes) depth 1 finds no
    plan, depth 2 finds a8, a8. The depth-3 tree extends the depth-2 one node for node; each
    level has one child per available (node, action), each child's state is the model's
    prediction from its parent's (kept inside the cell's walls: a1 pushes this book against the
    back wall), and p is the product along the path of the step confidences, each discounted by
    the chance that the action fails."""
    per = executor.place(placement_at(cfg, "book", 0.30, 0.0, 0.0), seed=0)
    assert per.state is not None
    r = executor.session
    model = executor.planner.model
    planner = Planner(model, r.grasps, r.arm, r.paths, actions=("a1", "a8"))
    one = planner.expand(per.state, per.cloud, 1)
    two = planner.expand(per.state, per.cloud, 2)
    three = planner.expand(per.state, per.cloud, 3)
    assert one.best("u") is None and all(n.g == 0 for n in one.nodes)
    pulled = two.best("u")
    assert pulled is not None and pulled.actions == ("a8", "a8") and pulled.g > 0
    assert [(n.id, n.actions, n.state, n.p, n.g) for n in three.nodes[: len(two.nodes)]] == [
        (n.id, n.actions, n.state, n.p, n.g) for n in two.nodes
    ]
    assert three.unavailable[: len(two.unavailable)] == two.unavailable
    walls = CellWalls(per.cloud, per.state, cfg.world.shelf)
    back = [n for n in three.nodes if n.actions == ("a1",)]
    assert (
        back
        and back[0].state[0] < model.predict("a1", np.array([per.state.as_array()])).state[0, 0]
    )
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
            assert np.allclose(c.state, walls.project(pred.state)[0])
            assert c.step_confidence == pytest.approx(pred.confidence[0])
            fail = model.failure_probability(c.actions[-1], np.array([parent.state]))  # type: ignore[attr-defined]
            assert c.step_failure == pytest.approx(fail[0])
            path = _path(three, c)
            assert c.p == pytest.approx(
                math.prod(n.step_confidence * (1 - n.step_failure) for n in path)
            )
    assert three.best("u") is not None and any(n.g > 0 for n in three.nodes if n.depth == 3)
    assert pulled.state[0] < per.state.x - 0.2  # two pulls, the first to the drag's limit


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
    the cell no plan of one action is predicted to make it graspable: nothing is executed and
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
        placement_at(cfg, "book", 0.30, 0.0, 0.0), metric="u", replan=True, max_steps=1, seed=0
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
        placement_at(cfg, "crayons", 0.12, 0.0, 0.0), replan=False, max_steps=1, seed=2, grasp=False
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
    # anything but an earlier log is kept: a dataset (it records its grid), another program's
    # file, a name without .mcap
    data = tmp_path / "d.mcap"
    meta = {**read_metadata(path), "grid": "name = 'd'"}
    meta.pop("kind")
    with DatasetWriter(data, metadata=meta) as w:
        w.write(other.records[0])
    finalize(data)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not mcap")
    for target, message in ((data, "not an execution log"), (junk, "not an execution log"),
                            (tmp_path / "runs.log", "ends in .mcap")):  # fmt: skip
        before = target.read_bytes() if target.exists() else None
        with pytest.raises(ConfigError, match=message):
            write_execution_log(target, cfg, [other], seed=7)
        assert (target.read_bytes() if target.exists() else None) == before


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


# --------------------------------------------------------------------------- the planning report
@pytest.fixture(scope="module")
def two_actions(
    small_dataset: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Path, Executor]]:
    """A world with a1 and a8 enabled (its grids too) and a GP of those two actions on the small
    dataset: trees of at most 7 nodes, so the ten D2 configurations plan in a few seconds."""
    cdir = tmp_path_factory.mktemp("two_actions") / "configs"
    shutil.copytree(CONFIGS, cdir)
    for f in (cdir / "actions.toml", cdir / "datasets" / "d1.toml", cdir / "datasets" / "d2.toml"):
        text = f.read_text()
        f.write_text(
            re.sub(r"^(enabled|actions) = \[.*\]$", r'\1 = ["a1", "a8"]', text, flags=re.M)
        )
    model = ActionModel("gp", 0, actions=["a1", "a8"]).fit(load_trials(small_dataset))
    with Executor(load_config(cdir), model) as ex:
        yield cdir, ex


@pytest.fixture(scope="module")
def planning_report(
    two_actions: tuple[Path, Executor], tmp_path_factory: pytest.TempPathFactory
) -> tuple[dict[str, Any], Path]:
    """Table II and Fig. 12 on the ten D2 configurations (no execution), and the two-step
    recovery of two D1 configurations (the crayon box and the pencil box 24 cm deep, square to
    the shelf), written into ``<reports>/planning``."""
    cdir, ex = two_actions
    out = tmp_path_factory.mktemp("reports") / "planning"
    res = run_planning_report(
        ex, cdir, out, seed=0, d1_unrescuable=[("crayons", 3), ("pencils", 3)], execute=False
    )
    return res, out


def test_planning_report_tables_are_the_plan_trees(
    planning_report: tuple[dict[str, Any], Path],
) -> None:
    """Table II's plans are each tree's best node by u, g and p (from the trees written beside
    it), Fig. 12's counts are the trees' nodes by depth, the summary counts the tables, and the
    D1 recovery counts the predicted two-step plans with a grasp: the model (a GP of a1 and a8
    on 180 trials) predicts one for the crayon box (two pulls, which bring it to the front) and
    none for the pencil box."""
    res, out = planning_report
    table2 = pd.read_csv(out / "table2_plans.csv")
    fig12 = pd.read_csv(out / "fig12_plans.csv")
    objects = ("crayons", "pencils", "book", "cat_food", "bath_toy")
    assert list(table2.test) == list(fig12.test) == [f"t{i}" for i in range(1, 11)]
    assert list(table2.configuration) == [f"d2:{o}:{i}" for o in objects for i in (0, 1)]
    for row, f12 in zip(table2.itertuples(), fig12.itertuples(), strict=True):
        nodes = json.loads((out / f"tree_{row.test}.json").read_text())["nodes"]
        cands = [n for n in nodes if n["depth"] > 0 and n["g"] > 0]
        for m in ("u", "g", "p"):
            best = max(cands, key=lambda n: (n[m], -n["depth"], -n["id"]), default=None)
            assert getattr(row, f"plan_{m}") == (", ".join(best["actions"]) if best else "(none)")
        assert (row.paper_u, row.paper_g, row.paper_p) == PAPER_TABLE2[str(row.test)]
        assert row.g_now == f12.g_now == nodes[0]["g"]
        for d in (1, 2):
            assert getattr(f12, f"nodes_d{d}") == sum(n["depth"] == d for n in nodes)
            gs = [n["g"] for n in cands if n["depth"] == d]
            assert getattr(f12, f"plans_with_grasp_d{d}") == len(gs)
            mean_g = getattr(f12, f"mean_g_d{d}")
            assert mean_g == pytest.approx(np.mean(gs), abs=0.005) if gs else math.isnan(mean_g)
    assert res == json.loads((out / "planning.json").read_text())
    assert res["d2_without_one_step_plan"] == int((fig12.plans_with_grasp_d1 == 0).sum())
    assert res["d2_two_step_plans_with_grasp"] == list(fig12.plans_with_grasp_d2)
    assert res["d2_initially_graspable"] == int((table2.g_now > 0).sum())
    rec = pd.read_csv(out / "d1_two_step_recovery.csv")
    assert list(rec.configuration) == ["d1:crayons:3", "d1:pencils:3"]
    assert list(rec.recovered) == [True, False] and list(rec.best_u) == ["a8, a8", "(none)"]
    assert rec.two_step_plans_with_grasp[0] > 0 and rec.two_step_plans_with_grasp[1] == 0
    assert res["d1_unrescuable"] == 2 and res["d1_recovered"] == 1
    md = (out / "planning.md").read_text()
    n = res["d2_without_one_step_plan"]
    assert has_row(
        md, "D2 configurations without a one-step plan with a grasp", "3 of 10", f"{n} of 10"
    )
    assert has_row(md, "18 of 18", f"{res['d1_recovered']} of 2")
    for r in table2.itertuples():
        assert has_row(md, *map(str, (r.test, r.configuration, r.g_now, r.plan_u, r.plan_g)))
    assert "## Fig. 13" not in md and not (out / "executions.mcap").exists()


def test_report_md_carries_the_planning_numbers(
    planning_report: tuple[dict[str, Any], Path],
) -> None:
    """REPORT.md's headline rows take their numbers from planning.json, its Planning section is
    planning.md with the figure links re-rooted; analyses that did not run say so."""
    res, out = planning_report
    text = write_report(out.parent).read_text()
    head = text[: text.index("## Where and why")]  # the sections repeat some of its rows
    two = res["d2_two_step_plans_with_grasp"]
    for row in (
        (
            "D2 configurations without a one-step plan with a grasp",
            "3 of 10",
            f"{res['d2_without_one_step_plan']} of 10",
        ),
        (
            "D2 two-step plans with a predicted grasp",
            "10 to 30 of 100",
            f"{min(two)} to {max(two)}",
        ),
        (
            "D1 unrescuable configurations recovered by two-step plans",
            "18 of 18",
            f"{res['d1_recovered']} of 2",
        ),
    ):
        assert has_row(head, *row), row
    for line in (
        "## Planning (Sec. IV-C, Table II, Figs. 12, 13)\n\nFrom [`planning/planning.md`]",
        "![Fig. 12](planning/fig12_plans.png)",
        "(not produced: `dataset/dataset.md` is missing)",
        "(not produced: `rescue/rescue.md` is missing)",
    ):
        assert line in text, line
    assert "executed u-plans" not in head  # nothing was executed
    assert "# Planning (paper" not in text  # the sub-report's own title is dropped


def test_planning_report_rows_take_each_metrics_plan_and_mark_only_held_grasps() -> None:
    """A Table II row has the plan of each metric (here u, g and p each pick another node) and
    Fig. 12's means over the nodes predicted graspable; a Fig. 13 row is checked only where the
    executed grasp held (graspable at the end is not enough)."""
    from toolgrasp_cli.analysis.planning import _exec_row, _tree_row

    s = (0.1, 0.0, 0.0, 0.02, 0.05, 0.2)
    tree = PlanTree(
        [
            Node(0, None, (), s, 1.0, 1.0, g=0),
            Node(1, 0, ("a1",), s, 0.2, 0.2, g=10),  # the most grasps (u 2.0)
            Node(2, 0, ("a8",), s, 0.9, 0.9, g=2),  # the most confident (u 1.8)
            Node(3, 2, ("a8", "a1"), s, 0.5, 0.45, g=5),  # the highest u, 2.25
            Node(4, 2, ("a8", "a8"), s, 0.5, 0.45, g=0),
        ],
        timings={"total_s": 0.5},
    )
    row = _tree_row("t5", Placement("book", 0.1, 0.0, 0.0, "d2:book:0"), tree)
    assert (row["plan_u"], row["plan_g"], row["plan_p"]) == ("a8, a1", "a1", "a8")
    assert (row["nodes_d1"], row["plans_with_grasp_d1"], row["mean_g_d1"]) == (2, 2, 6.0)
    assert row["mean_p_d1"] == pytest.approx(0.55)
    assert (row["nodes_d2"], row["plans_with_grasp_d2"], row["mean_g_d2"]) == (2, 1, 5.0)
    failed = Execution("l", "u", False, 0, ["a8"], final_graspable=True, grasp_success=False)
    held = Execution("l", "u", True, 0, ["a8"], final_graspable=True, grasp_success=True)
    none = Execution("l", "u", True, 0, outcome="no plan")
    rows = [_exec_row("t5", r) for r in (failed, held, none)]
    assert [(r["mode"], r["mark"]) for r in rows] == [
        ("open-loop", "✗"),
        ("re-plan", "✓"),
        ("re-plan", "✗"),
    ]
    assert rows[0]["initial_plan"] == "a8" and rows[2]["executed"] == "(none)"


def test_planning_report_over_worker_processes_is_the_same(
    two_actions: tuple[Path, Executor],
    planning_report: tuple[dict[str, Any], Path],
    tmp_path: Path,
) -> None:
    """Shared out over two worker processes, each with its own world and its own copy of the
    model loaded from its file, the report is the one planned in this process (each
    configuration is a function of its placement and the seed): the same summary, tables and
    trees, but for the plan times."""
    from toolgrasp_cli.analysis.planning import ExecutorSpec
    from toolgrasp_cli.models import save_model

    cdir, ex = two_actions
    res, out = planning_report
    model_path = save_model(ex.planner.model, tmp_path / "m.skops")  # type: ignore[arg-type]
    par_out = tmp_path / "planning"
    par = run_planning_report(
        ExecutorSpec(cdir, model_path),
        cdir,
        par_out,
        seed=0,
        d1_unrescuable=[("crayons", 3), ("pencils", 3)],
        execute=False,
        workers=2,
    )
    assert par == res
    for name in ("table2_plans.csv", "d1_two_step_recovery.csv"):
        assert (par_out / name).read_text() == (out / name).read_text()
    # the floats to rounding: the workers predict with the model file's arrays, this
    # process with the fitted GP itself (the predictor's own tests bound the difference)
    fig12 = pd.read_csv(out / "fig12_plans.csv").drop(columns="plan_time_s")
    pd.testing.assert_frame_equal(
        pd.read_csv(par_out / "fig12_plans.csv").drop(columns="plan_time_s"), fig12
    )
    for i in range(1, 11):
        nodes = json.loads((out / f"tree_t{i}.json").read_text())["nodes"]
        again = json.loads((par_out / f"tree_t{i}.json").read_text())["nodes"]
        assert [n["actions"] for n in again] == [n["actions"] for n in nodes]
        for a, b in zip(again, nodes, strict=True):
            assert (a["g"], a["grasp_reason"]) == (b["g"], b["grasp_reason"])
            assert a["state"] == pytest.approx(b["state"], rel=1e-9, abs=1e-12)
            assert (a["p"], a["u"]) == pytest.approx((b["p"], b["u"]), rel=1e-9, abs=1e-12)


def test_planning_report_executes_the_u_plans_and_logs_them(
    two_actions: tuple[Path, Executor], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With execution (on the first two D2 configurations): Fig. 13 has an open-loop and a
    re-planning row per configuration, its marks are the grasps' results, the summary counts the
    grasps that held, and the MCAP log has a record per executed step."""
    from toolgrasp_cli.analysis import planning as analysis

    cdir, ex = two_actions
    first = analysis.d2_placements(ex.cfg, cdir)[:2]
    monkeypatch.setattr(analysis, "d2_placements", lambda cfg, config_dir: first)
    out = tmp_path / "planning"
    res = run_planning_report(ex, cdir, out, seed=0, execute=True)
    fig13 = pd.read_csv(out / "fig13_execution.csv", keep_default_na=False)
    assert list(zip(fig13.test, fig13["mode"], strict=True)) == [
        ("t1", "open-loop"),
        ("t1", "re-plan"),
        ("t2", "open-loop"),
        ("t2", "re-plan"),
    ]
    held = fig13.grasp_success.astype(str) == "True"
    assert (fig13.mark == np.where(held, "✓", "✗")).all()
    assert (held <= (fig13.graspable_at_end.astype(str) == "True")).all()
    for mode in ("open-loop", "re-plan"):
        assert res[f"success_{mode}"] == int(held[fig13["mode"] == mode].sum())
    assert res["success_open-loop"] + res["success_re-plan"] >= 1
    executed = [a for e in fig13.executed if e != "(none)" for a in e.split(", ")]
    assert list(load_trials(out / "executions.mcap").action) == executed
    md = (out / "planning.md").read_text()
    assert "## Fig. 13" in md
    assert has_row(
        md,
        "u-plans that ended in a successful grasp, open-loop",
        "8 of 10",
        f"{res['success_open-loop']} of 10",
    )
