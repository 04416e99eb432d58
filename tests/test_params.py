"""Parameterized actions: their ranges in the config, the tool paths and physics at drawn
parameters, the sampled grid and its records, models on (s, theta_a), the planner that chooses
parameters, and ``evaluate rescue --parameterized``."""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from toolgrasp_cli.actions import ToolPathBuilder
from toolgrasp_cli.cli import app
from toolgrasp_cli.config import Config, ConfigError, load_config, load_grid
from toolgrasp_cli.dataset.table import load_trials
from toolgrasp_cli.execution import Executor, placement_at
from toolgrasp_cli.models import ActionModel, ModelError, save_model
from toolgrasp_cli.planning import parse_step, step_text
from toolgrasp_cli.predictor import load_predictor
from toolgrasp_cli.sampling import sobol_parameters
from toolgrasp_cli.state import ObjectState, state_difference
from toolgrasp_cli.trials import expand_grid
from toolgrasp_cli.world.client import World

from .synthetic import synthetic_trials, with_parameters

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


# --------------------------------------------------------------------------- config
def _configs_with(tmp_path: Path, old: str, new: str) -> Path:
    cdir = tmp_path / "configs"
    shutil.copytree(CONFIGS, cdir)
    text = (cdir / "actions.toml").read_text()
    assert old in text
    (cdir / "actions.toml").write_text(text.replace(old, new))
    return cdir


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "pull_distance = { lo = 0.03, hi = 0.25 }",
            "pull_distance = { lo = 0.03, hi = 0.08 }",
            r"parameters.a8.pull_distance: the range \[0.03, 0.08\] must .* hold the nominal",
        ),
        (
            "[parameters.a9]\nside_pull_distance",
            "[parameters.a9]\npush_height = { lo = 0.01, hi = 0.05 }\nside_pull_distance",
            "parameters.a9.push_height: a9 does not read 'push_height'",
        ),
        ("[parameters.a10]", "[parameters.a11]", "parameters.a11: unknown action"),
    ],
)
def test_bad_parameter_ranges_are_refused(tmp_path: Path, old: str, new: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config(_configs_with(tmp_path, old, new))


def test_ranges_do_not_change_the_config_digest(tmp_path: Path, cfg: Config) -> None:
    """Fixed-action datasets stay valid: the ranges change none of their trials."""
    wider = load_config(
        _configs_with(
            tmp_path,
            "pull_distance = { lo = 0.03, hi = 0.25 }",
            "pull_distance = { lo = 0.02, hi = 0.28 }",
        )
    )
    assert wider.actions.parameters["a8"]["pull_distance"].hi == 0.28
    assert wider.digest() == cfg.digest()
    assert cfg.actions.nominal("a8") == (cfg.actions.params.pull_distance, 0.02)


def test_push_yaw_changes_the_digest_only_away_from_zero(tmp_path: Path, cfg: Config) -> None:
    """Datasets recorded before push_yaw existed keep their digest at its nominal 0, the value
    that builds their paths; a turned nominal tool is another world."""
    straight = load_config(_configs_with(tmp_path / "a", "push_yaw = 0.0\n", ""))
    assert straight.actions.params.push_yaw == 0.0
    assert straight.digest() == cfg.digest()
    turned = load_config(_configs_with(tmp_path / "b", "push_yaw = 0.0\n", "push_yaw = 0.1\n"))
    assert turned.digest() != cfg.digest()


# --------------------------------------------------------------------------- paths and physics
def test_a_fixed_top_pull_drags_a_flat_box_to_overhang_the_front_edge(cfg: Config) -> None:
    """A fixed a8 drags a flat box until its front is ``pull_overhang`` over the edge (at most
    its share of the box's depth, at most ``max_pull_distance``), never less than
    ``pull_distance``; a standing box, a chosen drag, or ``pull_overhang = 0``: the drag as
    given."""
    p = cfg.actions.params
    b = ToolPathBuilder(cfg.world, p)

    def drag(
        s: ObjectState, params: dict[str, float] | None = None, bb: ToolPathBuilder = b
    ) -> float:
        path = bb.path("a8", s, params)
        return float(path[1].x - path[2].x)

    for x in (0.20, 0.24, 0.26):  # the book, 13 cm deep: its front at x - 0.065
        assert drag(ObjectState(x, 0.0, 0.0, 0.015, 0.21, 0.13)) == pytest.approx(
            x - 0.065 + p.pull_overhang
        )
    turned = ObjectState(0.20, 0.0, math.radians(30), 0.015, 0.21, 0.13)
    half_x = math.cos(math.radians(30)) * 0.065 + math.sin(math.radians(30)) * 0.105
    assert drag(turned) == pytest.approx(0.20 - half_x + p.pull_overhang)  # along shelf x
    thin = ObjectState(0.20, 0.0, math.pi / 2, 0.018, 0.05, 0.195)  # the pencils, 5 cm deep
    assert drag(thin) == pytest.approx(0.20 - 0.025 + p.pull_overhang_fraction * 0.05)
    assert drag(ObjectState(0.36, 0.0, 0.0, 0.015, 0.21, 0.13)) == p.max_pull_distance
    assert drag(ObjectState(0.08, 0.0, 0.0, 0.015, 0.21, 0.13)) == p.pull_distance
    standing = ObjectState(0.24, 0.0, 0.0, 0.145, 0.12, 0.038)  # the crayon box
    assert drag(standing) == pytest.approx(p.pull_distance)
    book = ObjectState(0.24, 0.0, 0.0, 0.015, 0.21, 0.13)
    assert drag(book, {"pull_distance": 0.05}) == pytest.approx(0.05)
    off = ToolPathBuilder(cfg.world, p.model_copy(update={"pull_overhang": 0.0}))
    assert drag(book, bb=off) == pytest.approx(p.pull_distance)


def test_a_path_at_drawn_parameters_moves_the_tool_that_far(cfg: Config) -> None:
    b = ToolPathBuilder(cfg.world, cfg.actions.params)
    s = ObjectState(0.18, 0.0, 0.0, 0.015, 0.21, 0.13)
    nominal = b.path("a8", s)
    assert b.path("a8", s, {}) == nominal
    drag = {}
    for dist in (0.04, 0.15):
        p = b.path("a8", s, {"pull_distance": dist})
        drag[dist] = p[1].x - p[2].x
        assert drag[dist] == pytest.approx(dist, abs=1e-9)
    tall = ObjectState(0.18, 0.0, 0.0, 0.145, 0.038, 0.12)
    lo, hi = (b.path("a1", tall, {"push_height": h})[0].z for h in (0.02, 0.045))
    assert hi - lo == pytest.approx(0.025)
    # On the 15 mm book both heights give the lowest tip the floor allows (the height is capped
    # at a fraction of the box's, and kept clear of the floor).
    assert len({b.path("a1", s, {"push_height": h})[0].z for h in (0.012, 0.05)}) == 1
    with pytest.raises(KeyError, match="a1 does not read parameter"):
        b.path("a1", s, {"pull_distance": 0.1})


def test_push_yaw_swings_the_tool_about_its_tip(cfg: Config) -> None:
    """The tip's path stays on the box's axes; only the tool's yaw turns, by push_yaw."""
    b = ToolPathBuilder(cfg.world, cfg.actions.params)
    s = ObjectState(0.20, -0.12, 0.7, 0.13, 0.08, 0.10)
    for a in ("a1", "a3", "a4", "a7"):
        nominal = b.path(a, s)
        assert b.path(a, s, {"push_yaw": 0.0}) == nominal
        turned = b.path(a, s, {"push_yaw": -0.6})
        for p0, p1 in zip(nominal, turned, strict=True):
            assert (p1.x, p1.y, p1.z) == pytest.approx((p0.x, p0.y, p0.z), abs=1e-12)
            assert p1.yaw - p0.yaw == pytest.approx(-0.6)
    with pytest.raises(KeyError, match="a8 does not read parameter"):
        b.path("a8", s, {"push_yaw": 0.1})


def test_push_yaw_frees_a_push_the_side_wall_blocks(cfg: Config) -> None:
    """A box turned 40 degrees near the right wall: a6's tool, along the box's axis, meets the
    wall; turned straight into the shelf it fits (the arm's check on the whole path). A chosen
    ``push_yaw`` is kept as chosen: no fit turns it."""
    from toolgrasp_cli.actions import plan_tool_path
    from toolgrasp_cli.world.robot import ArmModel

    unfitted = cfg.actions.params.model_copy(update={"fit_yaw_step_deg": 0.0})
    b = ToolPathBuilder(cfg.world, unfitted)
    s = ObjectState(0.238, -0.126, 0.709, 0.134, 0.078, 0.098)  # rescue config 14 (bath toy)
    with ArmModel(cfg.world) as arm:
        blocked = plan_tool_path(b, arm, "a6", s)[1]
        freed = plan_tool_path(b, arm, "a6", s, {"push_yaw": -0.75})[1]
        kept = plan_tool_path(
            ToolPathBuilder(cfg.world, cfg.actions.params), arm, "a6", s, {"push_yaw": 0.0}
        )[1]
    assert not blocked.ok
    assert freed.ok, freed.reason
    assert not kept.ok and kept.reason == blocked.reason


def test_a_blocked_push_is_fitted_by_turning_its_tool_as_little_as_it_must(cfg: Config) -> None:
    """The same blocked a6 with the shipped fit: its tool turns from the box's axis towards the
    shelf's in 10 degree steps until the arm's check passes; the tip's path is the nominal one,
    and the first step that frees the path is the one taken."""
    from toolgrasp_cli.actions import plan_tool_path
    from toolgrasp_cli.state import ActionFrame
    from toolgrasp_cli.world.robot import ArmModel

    b = ToolPathBuilder(cfg.world, cfg.actions.params)
    unfitted = ToolPathBuilder(
        cfg.world, cfg.actions.params.model_copy(update={"fit_yaw_step_deg": 0.0})
    )
    s = ObjectState(0.238, -0.126, 0.709, 0.134, 0.078, 0.098)
    box_yaw = ActionFrame.from_state(s).yaw
    fits = b.fits("a6", s)
    yaws = [f[0].yaw for f in fits]
    assert yaws[0] == pytest.approx(box_yaw - math.radians(10))
    assert all(abs(y) < abs(box_yaw) for y in yaws)
    assert min(yaws) == pytest.approx(box_yaw - math.radians(10) * len(yaws))
    assert min(yaws) >= -math.radians(20) - 1e-9
    with ArmModel(cfg.world) as arm:
        path, reach = plan_tool_path(b, arm, "a6", s)
        ok = [plan_tool_path(unfitted, arm, "a6", s, {"push_yaw": y - box_yaw})[1].ok for y in yaws]
    assert reach.ok, reach.reason
    assert path == fits[ok.index(True)]
    nominal = b.path("a6", s)
    for p0, p1 in zip(nominal, path, strict=True):
        assert (p1.x, p1.y, p1.z) == pytest.approx((p0.x, p0.y, p0.z), abs=1e-12)
    assert b.fits("a6", s, {"push_yaw": 0.1}) == []
    assert unfitted.fits("a6", s) == []


def test_a_turned_tool_still_pushes_the_box_into_the_shelf(world: World, cfg: Config) -> None:
    """Real physics: a front push with the tool turned 0.6 rad moves the crayon box deeper,
    about as far as the straight one."""
    moved = {}
    for yaw in (0.0, 0.6):
        world.reset()
        o = cfg.objects["crayons"]
        world.add_object("crayons", 0.12, 0.0, 0.0, mass=o.mass, friction=o.friction)
        world.settle()
        before = world.perceive().state
        assert before is not None
        path = ToolPathBuilder(cfg.world, cfg.actions.params).path("a1", before, {"push_yaw": yaw})
        world.run_tool_path(path, press_force=cfg.actions.params.press_force)
        world.settle()
        after = world.perceive().state
        assert after is not None
        moved[yaw] = state_difference(after.as_array(), before.as_array())[0]
    assert moved[0.0] > 0.02
    assert moved[0.6] > 0.02
    assert moved[0.6] == pytest.approx(moved[0.0], abs=0.03)


def test_a_fitted_side_push_still_moves_the_box_its_way(world: World, cfg: Config) -> None:
    """Real physics: the crayon box turned 45 degrees at the front, pushed on its right side
    (a7): its tool along the box's axis would put the hand into the left wall, so the fit
    turns it towards the shelf's axis, and the box still moves to the left (+y)."""
    from toolgrasp_cli.actions import plan_tool_path
    from toolgrasp_cli.state import ActionFrame
    from toolgrasp_cli.world.robot import ArmModel

    o = cfg.objects["crayons"]
    world.reset()
    world.add_object("crayons", 0.10, 0.0, math.pi / 4, mass=o.mass, friction=o.friction)
    world.settle()
    before = world.perceive().state
    assert before is not None
    b = ToolPathBuilder(cfg.world, cfg.actions.params)
    with ArmModel(cfg.world, tool_margin=cfg.actions.params.clearance) as arm:
        path, reach = plan_tool_path(b, arm, "a7", before)
    assert reach.ok, reach.reason
    box_yaw = ActionFrame.from_state(before).yaw
    assert abs(box_yaw) > math.radians(35)
    assert abs(path[0].yaw) < abs(box_yaw) - math.radians(5)  # turned towards the shelf's axis
    world.run_tool_path(path, press_force=cfg.actions.params.press_force)
    world.settle()
    after = world.perceive().state
    assert after is not None
    assert state_difference(after.as_array(), before.as_array())[1] > 0.015


def test_a_front_side_push_turns_a_square_box_past_what_a_grasp_needs(
    world: World, cfg: Config
) -> None:
    """Real physics: the crayon box standing square to the shelf (its 12 cm face to the robot,
    wider than the 8 cm opening) needs its long axis turned 45 degrees or more for a grasp.
    A front side push of 6 cm turns it about 30 degrees and leaves it ungraspable; the nominal
    12 cm (``front_side_push_distance``) turns it past 45 and it has grasps (counted by the
    evaluator without the arm; the arm's stage is D1's business)."""
    from toolgrasp_cli.grasping import GraspEvaluator
    from toolgrasp_cli.state import wrap_half_turn

    o = cfg.objects["crayons"]
    grasps = GraspEvaluator(cfg.world)
    out = {}
    for dist in (0.06, cfg.actions.params.front_side_push_distance):
        world.reset()
        world.add_object("crayons", 0.17, 0.0, 0.0, mass=o.mass, friction=o.friction)
        world.settle()
        before = world.perceive()
        assert before.state is not None and grasps.evaluate(before.cloud).count == 0
        path = ToolPathBuilder(cfg.world, cfg.actions.params).path(
            "a3", before.state, {"front_side_push_distance": dist}
        )
        world.run_tool_path(path, press_force=cfg.actions.params.press_force)
        world.settle()
        after = world.perceive()
        assert after.state is not None
        turn = float(wrap_half_turn(after.state.theta - before.state.theta))  # the long axis
        out[dist] = (abs(math.degrees(turn)), grasps.evaluate(after.cloud).count)
    assert cfg.actions.params.front_side_push_distance == 0.12
    assert 20 < out[0.06][0] < 40 and out[0.06][1] == 0
    assert out[0.12][0] > 45 and out[0.12][1] > 0


def test_a_longer_pull_pulls_the_book_further(world: World, cfg: Config) -> None:
    """Real physics: the book follows the tool by about the drawn pull distance."""
    moved = {}
    for dist in (0.05, 0.14):
        world.reset()
        world.add_object("book", 0.20, 0.0, 0.0, mass=cfg.objects["book"].mass, friction=1.0)
        world.settle()
        before = world.perceive().state
        assert before is not None
        path = ToolPathBuilder(cfg.world, cfg.actions.params).path(
            "a8", before, {"pull_distance": dist}
        )
        world.run_tool_path(path, press_force=cfg.actions.params.press_force)
        world.settle()
        after = world.perceive().state
        assert after is not None
        moved[dist] = -state_difference(after.as_array(), before.as_array())[0]
    assert moved[0.05] == pytest.approx(0.05, rel=0.3)
    assert moved[0.14] == pytest.approx(0.14, rel=0.3)


# --------------------------------------------------------------------------- sampled grids
def test_drawn_parameters_cover_their_ranges_and_are_reproducible(cfg: Config) -> None:
    a = sobol_parameters(cfg, "book", "a2", 64, seed=3)
    assert a == sobol_parameters(cfg, "book", "a2", 64, seed=3)
    assert a != sobol_parameters(cfg, "book", "a2", 64, seed=4)
    assert a != sobol_parameters(cfg, "crayons", "a2", 64, seed=3)
    ranges = cfg.actions.parameters["a2"]
    for name, r in ranges.items():
        v = np.array([p[name] for p in a])
        assert r.lo <= v.min() and v.max() <= r.hi
        # Low discrepancy: every quarter of the range holds some of the 64 draws.
        assert len(set(np.floor((v - r.lo) / (r.hi - r.lo) * 4).clip(0, 3))) == 4, name
    assert sobol_parameters(cfg, "book", "a1", 3, seed=0)[0].keys() == (
        ranges.keys() - {"side_inset", "front_side_push_distance"}
    ) | {"push_distance"}


def test_a_parameterized_grid_gives_every_trial_its_parameters(cfg: Config) -> None:
    grid = load_grid("r10k-params", cfg, CONFIGS)
    specs = expand_grid(grid, cfg)
    assert len(specs) == 10_000
    for s in specs[:40]:
        assert dict(s.params).keys() == cfg.actions.parameters[s.action].keys()
    assert all(not s.params for s in expand_grid(load_grid("r10k", cfg, CONFIGS), cfg)[:40])


@pytest.fixture(scope="module")
def collected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two book poses x (a1, a8) with drawn parameters, simulated."""
    from toolgrasp_cli.collect import collect

    folder = tmp_path_factory.mktemp("params")
    grid = folder / "tiny.toml"
    text = (CONFIGS / "datasets" / "r10k-params.toml").read_text()
    text = text.replace('name = "r10k-params"', 'name = "tiny-params"')
    text = text.replace("configurations = 200", "configurations = 2")
    text = text.replace(
        'actions = ["a1", "a2", "a3", "a4", "a5", "a6", "a7", "a8", "a9", "a10"]',
        'actions = ["a1", "a8"]',
    )
    grid.write_text(text)
    out = folder / "tiny.mcap"
    collect(str(grid), out, config_dir=CONFIGS, workers=1, objects=["book"])
    return out


def test_collected_trials_store_their_parameters(collected: Path, cfg: Config) -> None:
    from toolgrasp_cli.dataset import load_trials

    df = load_trials(collected)
    assert len(df) == 4
    a8 = df[df.action == "a8"]
    assert a8["param_pull_distance"].notna().all() and a8["param_push_distance"].isna().all()
    lo, hi = (
        cfg.actions.parameters["a8"]["pull_distance"].lo,
        cfg.actions.parameters["a8"]["pull_distance"].hi,
    )
    assert a8["param_pull_distance"].between(lo, hi).all()
    # The executed path is the one at the drawn parameters.
    from toolgrasp_cli.dataset.mcap_io import read_records

    for rec in read_records(collected).records:
        if rec.action == "a8" and rec.tool_path:
            (x1, y1), (x2, y2) = rec.tool_path[1][:2], rec.tool_path[2][:2]
            drag = math.hypot(x2 - x1, y2 - y1)  # along the box's -x, at its yaw
            assert drag == pytest.approx(rec.params["pull_distance"], abs=1e-6)


def test_resuming_with_other_ranges_is_refused(collected: Path, tmp_path: Path) -> None:
    from toolgrasp_cli.collect import collect

    cdir = _configs_with(
        tmp_path,
        "pull_distance = { lo = 0.03, hi = 0.25 }",
        "pull_distance = { lo = 0.03, hi = 0.12 }",
    )
    grid = collected.parent / "tiny.toml"
    with pytest.raises(ConfigError, match="was collected with action parameters"):
        collect(str(grid), collected, config_dir=cdir, workers=1, objects=["book"])


# --------------------------------------------------------------------------- models
@pytest.fixture(scope="module")
def param_table(cfg: Config) -> pd.DataFrame:
    base = synthetic_trials("d1", seed=0, repeats=3)
    return with_parameters(base, cfg.actions.parameters, seed=0)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def param_model(param_table: pd.DataFrame) -> ActionModel:
    return ActionModel("et_box", 0, n_estimators=30).fit(param_table)


def test_a_parameterized_model_learns_what_the_parameter_does(
    param_model: ActionModel, cfg: Config
) -> None:
    assert param_model.params_["a8"] == ("pull_contact_offset", "pull_distance")
    # a parameterized action's splits choose among all its inputs (ActionModel.split_share)
    (forest,) = param_model.models_["a8"]["regressors"]
    assert {e.max_features_ for e in forest.estimators_} == {6 + 2}
    assert param_model.graspability_ is not None
    s = np.tile([0.2, 0.0, 0.0, 0.015, 0.21, 0.13], (1, 1))
    short = param_model.predict("a8", s, [0.02, 0.04]).effect[0, 0]
    long = param_model.predict("a8", s, [0.02, 0.15]).effect[0, 0]
    assert long < short < 0  # a longer pull: a larger move towards the robot
    with pytest.raises(ModelError, match="takes 2 parameters"):
        param_model.predict("a8", s)
    with pytest.raises(ModelError, match=r"shape \(2,\) or \(1, 2\)"):
        param_model.predict("a8", s, [0.1])
    p = param_model.graspable_probability(s)
    assert p.shape == (1,) and 0 <= p[0] <= 1


def test_a_fixed_and_a_parameterized_table_do_not_mix(
    param_table: pd.DataFrame,
) -> None:
    mixed = pd.concat([param_table, synthetic_trials("d2", seed=0)], ignore_index=True)
    with pytest.raises(ModelError, match="mixed with a fixed-action one"):
        ActionModel("et_box", 0, n_estimators=5).fit(mixed)


def test_the_model_file_keeps_parameters_and_graspability(
    param_model: ActionModel, tmp_path: Path
) -> None:
    path = save_model(param_model, tmp_path / "p.skops")
    pred = load_predictor(path)
    assert pred.params_ == param_model.params_  # type: ignore[attr-defined]
    s = np.array([[0.2, 0.05, 0.3, 0.015, 0.21, 0.13], [0.12, -0.05, 0.0, 0.145, 0.038, 0.12]])
    th = np.array([[0.0, 0.06], [0.03, 0.12]])
    assert np.array_equal(pred.predict("a8", s, th).state, param_model.predict("a8", s, th).state)
    assert np.array_equal(
        pred.graspable_probability(s),  # type: ignore[attr-defined]
        param_model.graspable_probability(s),
    )


def test_the_model_learns_where_a_tool_path_is_unavailable(
    param_table: pd.DataFrame, tmp_path: Path
) -> None:
    """Long pulls of a box deep in the cell marked unavailable (the arm cannot follow the pull
    to its end): the learned probability is high for a long pull there and low for a short
    one, the model file gives the same numbers, and an action that takes no parameters has
    none to learn (0)."""
    t = param_table.copy()
    far = (t["action"] == "a8") & (t["param_pull_distance"] > 0.15) & (t["x"] > 0.15)
    assert far.sum() >= 10
    t.loc[far, "status"] = "unavailable"
    for c in [c for c in t.columns if c.endswith("_after") and t[c].dtype.kind == "f"]:
        t.loc[far, c] = np.nan
    model = ActionModel("et_box", 0, n_estimators=10).fit(t)
    deep = t.loc[far].iloc[0][["x", "y", "theta", "h", "w", "d"]].to_numpy(dtype=float)
    th = np.array([[0.02, 0.22], [0.02, 0.05]])
    p = model.unavailable_probability("a8", np.vstack([deep, deep]), th)
    assert p[0] > 0.6 and p[1] < 0.2, p
    loaded = load_predictor(save_model(model, tmp_path / "u.skops"))
    np.testing.assert_array_equal(
        loaded.unavailable_probability("a8", np.vstack([deep, deep]), th),  # type: ignore[attr-defined]
        p,
    )
    fixed = ActionModel("et_box", 0, n_estimators=5).fit(synthetic_trials("d1", seed=0))
    assert fixed.unavailability_ == {}
    assert fixed.unavailable_probability("a8", deep).tolist() == [0.0]


# --------------------------------------------------------------------------- planning
def test_plan_steps_read_back() -> None:
    for word in (
        "a8",
        "a8[pull_contact_offset=0.0268,pull_distance=0.1323]",
        "a10[side_pull_distance=-0.0005]",
    ):
        assert step_text(*parse_step(word)) == word
    with pytest.raises(ValueError, match="malformed"):
        parse_step("a8[pull_distance]")


@pytest.fixture(scope="module")
def param_executor(cfg: Config, param_model: ActionModel) -> Iterator[Executor]:
    with Executor(cfg, param_model, parameterized=True, candidates=16) as ex:
        yield ex


def test_the_parameterized_planner_chooses_values_in_range(
    param_executor: Executor, cfg: Config
) -> None:
    pl = placement_at(cfg, "book", 0.12, 0.0, 0.0)  # a long pull makes it overhang
    tree, _ = param_executor.plan(pl, parameterized=True)
    children = [n for n in tree.nodes if n.depth > 0]
    assert children
    for n in children:
        for a, th in n.steps:
            ranges = cfg.actions.parameters[a]
            assert th.keys() == ranges.keys(), (a, th)
            for name, v in th.items():
                assert ranges[name].lo - 1e-9 <= v <= ranges[name].hi + 1e-9

    # Not every chosen vector is the nominal one: the candidates were ranked.
    def nominal(a: str) -> dict[str, float]:
        return dict(zip(cfg.actions.free_parameters(a), cfg.actions.nominal(a), strict=True))

    assert any(th != nominal(a) for n in children for a, th in n.steps)
    fixed, _ = param_executor.plan(pl, parameterized=False)
    assert all(not th for n in fixed.nodes[1:] for _, th in n.steps)
    js = json.loads(tree.to_json())
    assert any(node["params"] for node in js["nodes"][1:])


def test_candidates_likely_unavailable_are_checked_last(
    param_executor: Executor, cfg: Config, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Where the model says every a8 candidate but one has an unreachable tool path, that one
    is ranked first and becomes the child (its path is available there), though it is not the
    one chosen without the model's word and the others are as likely to leave the box
    graspable."""
    planner = param_executor.planner_for(True)
    cand = planner._candidates["a8"][1]
    pl = placement_at(cfg, "book", 0.2, 0.0, 0.0)
    tree, _ = param_executor.plan(pl, parameterized=True)
    root = np.asarray(tree.nodes[0].state)
    first = next(n for n in tree.nodes if n.actions == ("a8",)).params
    keep = next(
        j
        for j in range(len(cand))
        if (planner._params("a8", j),) != first
        and planner.available("a8", root, planner._params("a8", j))[0]
    )

    def unavailable(action: str, states: np.ndarray, theta: np.ndarray) -> np.ndarray:
        if action != "a8":
            return np.zeros(len(states))
        return np.where(np.all(np.isclose(theta, cand[keep]), axis=1), 0.0, 0.99)

    monkeypatch.setattr(planner.model, "unavailable_probability", unavailable, raising=False)
    monkeypatch.setattr(planner.model, "graspable_probability", lambda s: np.full(len(s), 0.5))
    tree, _ = param_executor.plan(pl, parameterized=True)
    a8 = next(n for n in tree.nodes if n.actions == ("a8",))
    assert a8.params == (planner._params("a8", keep),)


def test_the_fixed_planner_asks_a_parameterized_model_at_the_fixed_actions_own_drag(
    param_executor: Executor, cfg: Config
) -> None:
    """A fixed a8 drags the flat book 24 cm deep farther than the nominal ``pull_distance`` (to
    the front edge): the fixed planner predicts it with the parameterized model at the drag the
    path will use, not at the nominal value."""
    pl = placement_at(cfg, "book", 0.24, 0.0, 0.0)
    tree, _ = param_executor.plan(pl, parameterized=False)
    root = np.array([tree.nodes[0].state])
    a8 = next(n for n in tree.nodes if n.actions == ("a8",))
    drag = param_executor.session.paths.fixed_values("a8", ObjectState.from_array(root[0]))
    assert drag["pull_distance"] > cfg.actions.params.pull_distance + 0.05
    model = param_executor.planner.model
    offset = cfg.actions.params.pull_contact_offset
    at_drag = model.predict("a8", root, [offset, drag["pull_distance"]])
    at_nominal = model.predict("a8", root, [offset, cfg.actions.params.pull_distance])
    assert a8.step_confidence == pytest.approx(float(at_drag.confidence[0]))
    # the node is the prediction at the drag (kept inside the walls), far from the nominal one
    assert abs(a8.state[0] - at_drag.state[0, 0]) < 0.005
    assert abs(at_drag.state[0, 0] - at_nominal.state[0, 0]) > 0.015
    assert param_executor.session.paths.fixed_values("a1", ObjectState.from_array(root[0])) == {}


def test_parameterized_planning_needs_a_parameterized_model(cfg: Config) -> None:
    fixed = ActionModel("linear", 0).fit(synthetic_trials("d1", seed=0))
    with pytest.raises(ConfigError, match="takes no action parameters"):
        Executor(cfg, fixed, parameterized=True)


# --------------------------------------------------------------------------- rescue
def test_rescue_runs_both_planners_and_says_what_each_did(
    param_model: ActionModel, tmp_path: Path
) -> None:
    path = save_model(param_model, tmp_path / "p.skops")
    out = tmp_path / "rescue"
    res = CliRunner().invoke(
        app,
        [
            "evaluate", "rescue", "--model", str(path), "--n", "2", "--objects", "book",
            "--out-dir", str(out), "--workers", "1", "--no-progress", "--parameterized",
            "--seed", "3", "--config-dir", str(CONFIGS),
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    df = pd.read_csv(out / "rescue.csv", keep_default_na=False)
    assert list(df.columns[-3:]) == [
        "param_planner_plan",
        "param_planner_grasped",
        "param_planner_open_loop_grasped",
    ]
    s = json.loads((out / "summary.json").read_text())
    assert s["parameterized"] is True and s["planner_inconsistent"] == 0
    todo = df[~df.start_graspable.astype(bool)]
    # (seed 3 draws a book that the parameterized planner rescues: a pull at chosen values)
    assert s["param_planner_rescued"] == int(todo.param_planner_grasped.astype(bool).sum()) > 0
    assert (todo.param_planner_plan != "").any()
    for plan in todo.param_planner_plan:
        for word in str(plan).split():
            action, th = parse_step(word)
            assert action in param_model.actions_ and th  # every step carries its values
    assert "parameterized planner" in (out / "rescue.md").read_text()


def test_rescue_parameterized_refuses_a_fixed_model(tmp_path: Path) -> None:
    fixed = save_model(
        ActionModel("linear", 0).fit(synthetic_trials("d1", seed=0)), tmp_path / "f.skops"
    )
    res = CliRunner().invoke(
        app,
        [
            "evaluate",
            "rescue",
            "--model",
            str(fixed),
            "--parameterized",
            "--config-dir",
            str(CONFIGS),
        ],
    )
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "takes no action parameters" in lines[0], res.output


def test_evaluate_plans_parameterized_executes_the_chosen_values(
    param_model: ActionModel, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``evaluate plans --parameterized`` (on D2's t1 alone): every planned step beyond the
    root carries its parameters, within the configured ranges; the executed steps are logged
    with the values they ran at; the report says which planner made the plans."""
    from toolgrasp_cli.analysis import planning as analysis

    cfg = load_config(CONFIGS)
    first = analysis.d2_placements(cfg, CONFIGS)[:1]
    monkeypatch.setattr(analysis, "d2_placements", lambda cfg, config_dir: first)
    path = save_model(param_model, tmp_path / "p.skops")
    out = tmp_path / "plans"
    res = CliRunner().invoke(
        app,
        [
            "evaluate", "plans", "--model", str(path), "--parameterized", "--no-strips",
            "--out-dir", str(out), "--workers", "1", "--no-progress",
            "--config-dir", str(CONFIGS),
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert json.loads((out / "planning.json").read_text())["parameterized"] is True
    nodes = json.loads((out / "tree_t1.json").read_text())["nodes"]
    assert len(nodes) > 1
    for node in nodes[1:]:
        for a, th in zip(node["actions"], node["params"], strict=True):
            ranges = cfg.actions.parameters[a]
            assert th.keys() == ranges.keys(), (a, th)
            assert all(ranges[k].lo - 1e-9 <= v <= ranges[k].hi + 1e-9 for k, v in th.items())
    fig13 = pd.read_csv(out / "fig13_execution.csv", keep_default_na=False)
    assert list(fig13["mode"]) == ["open-loop", "re-plan"]
    steps = [w for plan in fig13.initial_plan if plan != "(none)" for w in plan.split(", ")]
    assert steps and all(parse_step(w)[1] for w in steps)  # each step with its values
    log = load_trials(out / "executions.mcap")
    executed = [a for e in fig13.executed if e != "(none)" for a in e.split(", ")]
    assert list(log.action) == executed
    for _, row in log.iterrows():  # each logged step at values within its action's ranges
        ranges = cfg.actions.parameters[row.action]
        for k, r in ranges.items():
            assert r.lo - 1e-9 <= row[f"param_{k}"] <= r.hi + 1e-9, (row.action, k)
    assert "parameterized planner" in (out / "planning.md").read_text()


@pytest.mark.parametrize(
    "command",
    [("evaluate", "plans", "--out-dir", "{out}"), ("plan", "--config", "d2:crayons:0")],
)
def test_parameterized_planning_refuses_a_fixed_model_by_its_file(
    tmp_path: Path, command: tuple[str, ...]
) -> None:
    """``plan`` and ``evaluate plans`` with ``--parameterized`` refuse a fixed-action model in
    one line that names the file, before planning or writing anything."""
    fixed = save_model(
        ActionModel("linear", 0).fit(synthetic_trials("d1", seed=0)), tmp_path / "f.skops"
    )
    out = tmp_path / "plans"
    args = [a.format(out=out) for a in command]
    res = CliRunner().invoke(
        app, [*args, "--model", str(fixed), "--parameterized", "--config-dir", str(CONFIGS)]
    )
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and f"{fixed} takes no action parameters" in lines[0], res.output
    assert not out.exists()  # refused before anything was planned or written


def test_cross_validation_predicts_each_trial_at_its_own_parameters(
    param_table: pd.DataFrame,
) -> None:
    from toolgrasp_cli.crossval import cross_validated_predictions, leave_one_object_out

    small = param_table[param_table.object.isin(["book", "pencils", "crayons"])]
    cv = cross_validated_predictions("et_box", leave_one_object_out(small))
    a8 = cv[cv.action == "a8"]
    assert len(a8) and a8["predicted"].all() and a8["pe_x"].notna().all()
    # The longer pulls are predicted to move the object further towards the robot.
    pulls = small[small.status == "ok"].set_index("trial_id")["param_pull_distance"]
    d = pulls.reindex(a8["trial_id"]).to_numpy()
    assert np.corrcoef(d, a8["pe_x"].to_numpy())[0, 1] < -0.3


def test_evaluate_parameters_reports_a_parameterized_dataset_and_refuses_a_fixed_one(
    collected: Path, tmp_path: Path
) -> None:
    out = tmp_path / "params"
    res = CliRunner().invoke(app, ["evaluate", "parameters", str(collected), "--out-dir", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "parameters.png").stat().st_size > 1000
    assert "Spearman" in (out / "parameters.md").read_text()
    # Two trials an action are too few for a correlation: the table has its columns, no rows.
    table = pd.read_csv(out / "parameters.csv")
    assert table.empty and list(table.columns[-3:]) == ["rho_dx", "rho_dy", "rho_dtheta"]

    from toolgrasp_cli.analysis.params import correlations, effects_with_parameters
    from toolgrasp_cli.dataset.mcap_io import DatasetError

    fixed = synthetic_trials("d1", seed=0)
    with pytest.raises(DatasetError, match="no action parameters"):
        effects_with_parameters(fixed)
    table = correlations(effects_with_parameters(with_parameters(fixed, _ranges())))
    a8 = table[(table.action == "a8") & (table.parameter == "pull_distance")].iloc[0]
    assert a8.rho_dx < -0.3  # a longer pull: a larger move towards the robot


def _ranges():  # type: ignore[no-untyped-def]
    return load_config(CONFIGS).actions.parameters
