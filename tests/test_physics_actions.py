"""Physics: the ten actions move an object in the open the way the paper's Fig. 6 says."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from toolgrasp_cli.actions import ACTIONS, ToolPathBuilder
from toolgrasp_cli.config import Config
from toolgrasp_cli.state import ObjectState, state_difference
from toolgrasp_cli.world.client import World


def _perceive(world: World, cfg: Config) -> ObjectState:
    per = world.perceive()
    assert per.state is not None, per.reason
    return per.state


def _effect(
    world: World, cfg: Config, obj: str, action: str, yaw_deg: float = 0.0, x: float = 0.18
) -> tuple[np.ndarray, World]:
    world.reset()
    world.add_object(obj, x, 0.0, math.radians(yaw_deg), mass=cfg.objects[obj].mass, friction=1.0)
    world.settle()
    s = _perceive(world, cfg)
    path = ToolPathBuilder(cfg.world, cfg.actions.params).path(action, s)
    world.run_tool_path(path, press_force=cfg.actions.params.press_force)
    world.settle()
    return state_difference(_perceive(world, cfg).as_array(), s.as_array()), world


def test_every_action_has_a_path(cfg: Config) -> None:
    b = ToolPathBuilder(cfg.world, cfg.actions.params)
    s = ObjectState(0.18, 0.0, 0.0, 0.015, 0.21, 0.13)
    for a in ACTIONS:
        path = b.path(a, s)
        assert len(path) >= 3 and any(p.contact for p in path), a
    with pytest.raises(KeyError, match="a11"):
        b.path("a11", s)


@pytest.mark.parametrize(
    ("action", "dim", "sign"),
    [
        ("a1", 0, +1),
        ("a2", 0, +1),
        ("a3", 0, +1),
        ("a8", 0, -1),
        ("a2", 2, +1),
        ("a3", 2, -1),
        ("a4", 1, -1),
        ("a5", 1, +1),
        ("a6", 1, -1),
        ("a7", 1, +1),
        ("a9", 1, -1),
        ("a10", 1, +1),
    ],
)
def test_effect_signs_on_the_book(
    world: World, cfg: Config, action: str, dim: int, sign: int
) -> None:
    """Fig. 6: a1-a3 push away (+x), a8 pulls forward (-x), a2/a3 turn oppositely, the pairs
    a4/a5, a6/a7, a9/a10 move in opposite y directions."""
    e, _ = _effect(world, cfg, "book", action)
    threshold = math.radians(3) if dim == 2 else 0.015
    assert sign * e[dim] > threshold, f"{action}: effect {e} on dim {dim}"


def test_pull_works_through_friction(world: World, cfg: Config) -> None:
    """The pulled book follows the tool smoothly (no snap: speed near the tool's), by about the
    tool's drag, with a shallow tool contact (friction, not penetration)."""
    e, w = _effect(world, cfg, "book", "a8")
    speed, depth = w.monitor.max_speed, w.monitor.max_penetration  # (reset starts a new monitor)
    world.reset()  # the drag the path asked for, on the same start
    world.add_object("book", 0.18, 0.0, 0.0, mass=cfg.objects["book"].mass, friction=1.0)
    world.settle()
    path = ToolPathBuilder(cfg.world, cfg.actions.params).path("a8", _perceive(world, cfg))
    drag = path[1].x - path[2].x
    assert drag > cfg.actions.params.pull_distance  # the flat book is dragged to the edge
    assert -e[0] == pytest.approx(drag, rel=0.25)
    # the book moved with the tool: as fast as it, and no faster than a snap would throw it
    assert 0.5 * cfg.world.tool.speed < speed < 2.5 * cfg.world.tool.speed
    assert 0.0 < depth < 0.005  # the tool touched it, shallowly


@pytest.mark.parametrize(("action", "sign"), [("a9", -1), ("a10", +1)])
def test_side_pull_tips_the_standing_crayon_box_over_towards_the_pull(
    world: World, cfg: Config, action: str, sign: int
) -> None:
    """A top side pull across the standing crayon box's thin side (paper Sec. III-F): the box
    tips over the way it is pulled and lies on its 12 x 14.5 cm face, 3.8 cm high, its long
    side (its former height) across the shelf; its centre moves the pull's way by more than the
    pull (the fall adds half its height) and not in depth. (The same outcome for every mass
    and friction of its variation ranges, and at 16 or 18 cm deep.)"""
    e, w = _effect(world, cfg, "crayons", action, yaw_deg=90.0)
    s = _perceive(w, cfg)
    thin, face_w, height = cfg.objects["crayons"].size
    assert sign * e[1] > cfg.actions.params.side_pull_distance, e
    assert abs(e[0]) < 0.01
    assert s.h == pytest.approx(thin, abs=0.005) and e[3] < -0.1
    assert s.d == pytest.approx(height, abs=0.005) and s.w == pytest.approx(face_w, abs=0.005)
    assert abs(math.cos(s.theta)) < math.sin(math.radians(5))  # the long side along y


def test_a_physics_blowup_marks_the_trial_invalid(cfg: Config) -> None:
    """A tool driven at 3 m/s with a strong gantry rams into the crayon box: the monitor sees the
    tool sink into it and the trial is kept as invalid, with the reason and its timings. (The
    config is built directly: ``load_config`` refuses a tool that moves 25 mm a step.)"""
    from toolgrasp_cli.collect import plan_trials
    from toolgrasp_cli.trials import TrialRunner

    _, grid, _, specs = plan_trials("d1", Path(__file__).resolve().parents[1] / "configs")
    spec = next(s for s in specs if s.object == "crayons" and s.action == "a1")
    tool = cfg.world.tool.model_copy(update={"speed": 3.0, "max_force_xy": 500.0})
    fast = cfg.model_copy(update={"world": cfg.world.model_copy(update={"tool": tool})})
    with TrialRunner(fast, grid, grasp_labels=False) as runner:
        rec = runner.run(spec, 0)
    assert rec.status == "invalid"
    assert rec.reason.startswith("during the action: penetration"), rec.reason
    assert rec.state is not None and rec.state_after is None
    # the blow-up happened in the action, after simulated time had passed, and that stage's
    # time is kept (the stages are laps of one clock, so they add up to the total)
    assert rec.timings["act"] > 0.0 and rec.timings["sim_time"] > 0.0
    stages = sum(v for k, v in rec.timings.items() if k not in ("total", "sim_time"))
    assert stages == pytest.approx(rec.timings["total"], abs=5e-4)
