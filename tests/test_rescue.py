"""The rescue benchmark: valid, reproducible Sobol draws; deterministic execution of an action
sequence for a (seed, configuration) whether the oracle shares prefixes or not; the planner never
rescues what the oracle cannot and its executed sequence ends as the oracle says; the outputs
have exactly the documented columns and keys with consistent counts; bad options are refused.

The planner's model is a linear model fitted to synthetic trials (tests/synthetic.py): instant,
and its a8 pulls objects forward as the simulated ones do, so the planner rescues some of them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from toolgrasp_cli.cli import app
from toolgrasp_cli.config import Config, ConfigError
from toolgrasp_cli.execution import Executor
from toolgrasp_cli.models import ActionModel, save_model
from toolgrasp_cli.rescue import (
    RescueConfiguration,
    SequenceOracle,
    _consistent,
    draw_configurations,
    evaluate_configuration,
)

from .synthetic import synthetic_trials

ROOT = Path(__file__).resolve().parents[1]

COLUMNS = [
    "object",
    "x",
    "y",
    "theta_deg",
    "start_graspable",
    "oracle_depth",
    "oracle_plan",
    "planner_plan",
    "planner_grasped",
    "planner_open_loop_grasped",
    "a8_grasped",
    "random_grasped",
]
"""rescue.csv's columns as docs/design.md documents them."""

SUMMARY = {
    "n",
    "ungraspable",
    "oracle_rescued",
    "planner_rescued",
    "planner_open_loop_rescued",
    "a8_rescued",
    "random_rescued",
    "planner_over_oracle",
    "seconds_per_configuration",
    "wall_seconds",
    "workers",
    "depth",
    "seed",
    "metric",
    "physical_grasps",
    "grasp_precision",
    "sequences_executed",
    "planner_inconsistent",
    "planner_after_failed_grasp",
    "planner_rescued_after_failed_grasp",
    "parameterized",
}
"""summary.json's keys as docs/design.md documents them (a run without ``--parameterized``)."""


@pytest.fixture(scope="module")
def model() -> ActionModel:
    return ActionModel("linear", 0).fit(synthetic_trials("d1", seed=0))


@pytest.fixture(scope="module")
def executor(cfg: Config, model: ActionModel) -> Iterator[Executor]:
    with Executor(cfg, model) as ex:
        yield ex


# --------------------------------------------------------------------------- draws
def test_draws_are_inside_the_cell_cycled_and_reproducible(cfg: Config) -> None:
    a = draw_configurations(cfg, 40, seed=3)
    assert a == draw_configurations(cfg, 40, seed=3)
    assert a[:15] == draw_configurations(cfg, 15, seed=3)  # a longer run extends a shorter one
    assert a != draw_configurations(cfg, 40, seed=4)
    objs = list(cfg.objects)
    shelf = cfg.world.shelf
    for c in a:
        assert c.object == objs[c.index % len(objs)]
        hx, hy = cfg.objects[c.object].footprint_half(math.radians(c.theta_deg))
        assert hx <= c.x <= shelf.cell_depth - hx, c
        assert abs(c.y) + hy <= shelf.cell_width / 2, c
        assert -90.0 <= c.theta_deg < 90.0
        c.placement(cfg)  # the placement check agrees (raises otherwise)
    # The draws spread over the cell rather than repeating one pose.
    books = [c for c in a if c.object == "book"]
    assert len({(c.x, c.y, c.theta_deg) for c in books}) == len(books) == 8
    assert np.ptp([c.theta_deg for c in a]) > 120
    # An object alone gets the same poses as in a run with every object.
    alone = draw_configurations(cfg, 8, seed=3, objects=["book"])
    assert [(c.x, c.y, c.theta_deg) for c in alone] == [(c.x, c.y, c.theta_deg) for c in books]
    assert draw_configurations(cfg, 8, seed=3, objects=["book", "book"]) == alone


def test_bad_draw_requests_are_refused(cfg: Config) -> None:
    with pytest.raises(ConfigError, match="unknown object 'toaster'"):
        draw_configurations(cfg, 3, 0, ["book", "toaster"])
    with pytest.raises(ConfigError, match="at least one"):
        draw_configurations(cfg, 0, 0)


# --------------------------------------------------------------------------- determinism
def test_a_sequence_has_one_outcome_shared_prefix_or_not(executor: Executor, cfg: Config) -> None:
    """The oracle's node for (a1, b), reached after other branches and a physical grasp (an arm
    loaded into the world), equals executing a1 then b from a fresh placement step by step."""
    pl = RescueConfiguration(5, "book", 0.12, 0.0, 0.0).placement(cfg)
    oracle = SequenceOracle(executor, pl, seed=7)
    pulled = oracle.node(("a8",))
    assert pulled.status == "ok" and pulled.grasps > 0, "a8 pulls the front book over the edge"
    assert oracle.grasped(("a8",)) is True, "and the physical grasp holds it"
    assert oracle.stats.grasps == 1
    first = oracle.node(("a1",))
    assert first.status == "ok" and first.grasps == 0, "a1 pushes the book deeper: no grasp"
    second = next(a for a in oracle.actions if oracle.node(("a1", a)).status == "ok")
    node = oracle.node(("a1", second))
    assert node.actions == ("a1", second)

    per = executor.place(pl, 7)
    s1 = executor.step("a1", per, 0)
    s2 = executor.step(second, s1.perception, 1)
    assert s2.status == "ok" and s2.perception.state is not None
    assert node.perception.state is not None
    assert np.array_equal(node.perception.cloud, s2.perception.cloud)
    assert np.array_equal(node.perception.state.as_array(), s2.perception.state.as_array())
    # The noise is the seed's: another seed perceives the same sequence differently.
    other = SequenceOracle(executor, pl, seed=8).node(("a1",))
    assert not np.array_equal(other.perception.cloud, first.perception.cloud)


def test_a_run_goes_on_from_where_a_failed_grasp_left_the_object(
    executor: Executor, cfg: Config
) -> None:
    """The packaged bath toy at the start of rescue configuration 204 (seed 0) has grasps, but
    the one tried does not hold: the oracle's sequences and the planner's run both go on from
    where the fingers left it (observed again), and a grasp that holds ends a sequence."""
    pl = RescueConfiguration(204, "bath_toy", 0.2682, -0.0023, -63.57).placement(cfg)
    oracle = SequenceOracle(executor, pl, seed=0)
    root = oracle.node(())
    assert root.grasps > 0 and oracle.grasped(()) is False, "this start's grasp fails"
    assert root.after_failed is not None
    snap, seen = root.after_failed
    assert snap is not None and seen.state is not None and root.perception.state is not None
    moved = np.abs(seen.state.as_array() - root.perception.state.as_array())
    assert moved.max() > 0, "the failed grasp left the object elsewhere (or saw it anew)"
    action = next(a for a in oracle.actions if oracle.node((a,)).status == "ok")
    after = oracle.node((action,))
    # The same sequence executed by hand: place, grasp (fails), go on, act.
    from toolgrasp_cli.grasp_check import execute_best_grasp

    per = executor.place(pl, 0)
    assert not execute_best_grasp(
        executor.session.world, executor.session.grasps, per.cloud
    ).success
    per = executor.after_failed_grasp(0)
    step = executor.step(action, per, 0)
    assert step.status == "ok" and step.perception.state is not None
    assert after.perception.state is not None
    assert np.array_equal(step.perception.cloud, after.perception.cloud)
    # The planner's run tries the start's grasp, then plans from where it left the object.
    run = executor.run(pl, max_steps=2, seed=0)
    assert run.failed_grasps[:1] == [0] and run.steps, run.outcome
    assert _consistent(oracle, run)
    # A grasp that holds ends a sequence: its continuations are that node.
    held = next(
        (n for n in list(oracle.nodes.values()) if n.grasps > 0 and oracle.grasped(n.actions)), None
    )
    assert held is not None, "some sequence of the run's oracle ends in a grasp that holds"
    assert oracle.node((*held.actions, "a1")) is held


def test_an_outcome_does_not_depend_on_what_the_world_ran_before(
    executor: Executor, cfg: Config
) -> None:
    """The cat-food pouch (a compound shape) pushed by a5: the same observation whether a5 is the
    oracle's first execution or comes after a1 (Bullet's restoreState does not restore the
    contact caches of compound shapes: with saved states the yaw after a5 differed by 2.5 deg
    and g went from 0 to 39 here; the world is now rebuilt around the object before each step)."""
    pl = RescueConfiguration(43, "cat_food", 0.1089, 0.0528, -29.04).placement(cfg)
    fresh = SequenceOracle(executor, pl, seed=0).node(("a5",))
    oracle = SequenceOracle(executor, pl, seed=0)
    assert oracle.node(("a1",)).status == "ok"
    after = oracle.node(("a5",))
    assert fresh.status == after.status == "ok"
    assert fresh.perception.state is not None and after.perception.state is not None
    assert np.array_equal(fresh.perception.state.as_array(), after.perception.state.as_array())
    assert fresh.grasps == after.grasps


def test_the_planner_never_beats_the_oracle(executor: Executor, cfg: Config) -> None:
    """Where the planner grasps, the oracle found a rescue no deeper than the planner's plan
    and grades the planner's own sequence the same; where the oracle finds none, the planner
    fails. Candidates in front of the cell, where a pull rescues flat objects."""
    candidates = [
        RescueConfiguration(2, "book", 0.1349, 0.0618, 58.13),
        RescueConfiguration(3, "pencils", 0.1043, 0.0592, 48.51),
        RescueConfiguration(4, "book", 0.1197, 0.0266, 10.81),
    ]
    planner_wins = 0
    for conf in candidates:
        pl = conf.placement(cfg)
        run = executor.run(pl, metric="u", replan=True, max_steps=2, seed=0)
        seq = tuple(s.action for s in run.steps)
        oracle = SequenceOracle(executor, pl, seed=0)
        depth, plan = oracle.search(2)
        if run.grasp_success:
            planner_wins += 1
            assert depth is not None and depth <= len(seq), (conf, seq, depth)
            assert oracle.grasped(seq)
        if depth is None:
            assert not run.grasp_success
        else:
            assert oracle.grasped(plan) and len(plan) == depth
        if run.grasp_success is not None:  # the planner grasped after seq: same result there
            assert oracle.grasped(seq) == run.grasp_success
        row = evaluate_configuration(executor, conf, 0, 2, verify=True)
        assert row.diagnostics["planner_consistent"] is True
        assert row.row["planner_grasped"] == bool(run.grasp_success)
        assert row.row["oracle_depth"] == ("none" if depth is None else str(depth))
        if planner_wins:
            break
    assert planner_wins, "no candidate was rescued by the planner: the test checked nothing"


# --------------------------------------------------------------------------- the command
@pytest.fixture(scope="module")
def model_file(model: ActionModel, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_model(model, tmp_path_factory.mktemp("model") / "synthetic.skops")


def _run(*args: str):  # type: ignore[no-untyped-def]
    return CliRunner().invoke(app, ["evaluate", "rescue", *args])


def test_outputs_have_the_documented_columns_and_consistent_counts(
    model_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rescue"
    res = _run(
        *("--model", str(model_file), "--n", "3", "--objects", "book", "--seed", "0"),
        *("--out-dir", str(out), "--workers", "2", "--no-progress"),
        *("--config-dir", str(ROOT / "configs")),
    )
    assert res.exit_code == 0, res.output
    df = pd.read_csv(out / "rescue.csv", keep_default_na=False, dtype={"oracle_depth": str})
    assert list(df.columns) == COLUMNS
    assert len(df) == 3 and set(df.object) == {"book"}
    s = json.loads((out / "summary.json").read_text())
    assert set(s) == SUMMARY and s["metric"] == "u"
    assert s["n"] == 3 and s["workers"] == 2 and s["depth"] == 2
    start = df.start_graspable.astype(bool)
    assert s["ungraspable"] == 3 - int(start.sum())
    # Every configuration that starts graspable or that the oracle rescues held one grasp.
    held = int(start.sum()) + int(df.oracle_depth.isin(["1", "2"]).sum())
    assert s["physical_grasps"] >= held
    if s["physical_grasps"]:
        assert 0 <= s["grasp_precision"] <= 1
        assert s["grasp_precision"] * s["physical_grasps"] >= held - 0.0005 * s["physical_grasps"]
    else:
        assert s["grasp_precision"] is None
    assert set(df.oracle_depth) <= {"0", "1", "2", "none"}
    assert ((df.oracle_depth == "0") == start).all()
    todo = df[~start]
    rescuable = todo.oracle_depth.isin(["1", "2"])
    assert s["oracle_rescued"] == int(rescuable.sum())
    for key, col in (
        ("planner_rescued", "planner_grasped"),
        ("planner_open_loop_rescued", "planner_open_loop_grasped"),
        ("a8_rescued", "a8_grasped"),
    ):
        assert s[key] == int(todo[col].astype(bool).sum())
        assert s[key] <= s["oracle_rescued"]
        assert not (todo[col].astype(bool) & ~rescuable).any()  # nothing the oracle cannot
    assert s["random_rescued"] == pytest.approx(todo.random_grasped.sum(), abs=1e-3)
    assert s["random_rescued"] <= s["oracle_rescued"]
    assert all(v in (0.0, 0.3333, 0.6667, 1.0) for v in df.random_grasped)
    if s["oracle_rescued"]:
        assert s["planner_over_oracle"] == pytest.approx(
            s["planner_rescued"] / s["oracle_rescued"], abs=1e-3
        )
    assert s["planner_inconsistent"] == 0
    assert s["seconds_per_configuration"] > 0
    # Every oracle plan has its depth's length.
    for _, r in todo[rescuable].iterrows():
        assert len(r.oracle_plan.split()) == int(r.oracle_depth)
    assert (out / "rescue.png").stat().st_size > 1000
    assert "![rescue](rescue.png)" in (out / "rescue.md").read_text()
    timings = pd.read_csv(out / "timings.csv")
    assert len(timings) == 3 and (timings.seconds > 0).all()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--objects", "book,toaster"], "unknown object 'toaster'"),
        (["--n", "0"], "--n: need at least one configuration, got 0"),
        (["--depth", "0"], "--depth: must be 1, 2 or 3"),
        (["--workers", "-1"], "Invalid value for '--workers'"),
        (["--model", "MISSING"], "not found"),
    ],
)
def test_bad_options_are_refused_in_one_line(
    args: list[str], message: str, model_file: Path, tmp_path: Path
) -> None:
    model = str(tmp_path / "none.skops") if "MISSING" in args else str(model_file)
    args = [a for a in args if a not in ("--model", "MISSING")]
    out = tmp_path / "r"
    res = _run("--model", model, "--n", "2", "--out-dir", str(out), *args)
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("error:"), res.output
    assert not out.exists()
