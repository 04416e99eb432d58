"""Pictures of the world: the RGB render shows the object where it projects and leaves the depth
pipeline's view unchanged, the posed robot appears and really holds the tool, the strip writer
lays out one panel per frame with its mark, and the executor's frame hook sees every step."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

from toolgrasp_cli.actions import ToolPathBuilder
from toolgrasp_cli.analysis.figures import StripRow, write_strip
from toolgrasp_cli.analysis.render import OBLIQUE, View, held_tool_at_contact, pose_arm, render_rgb
from toolgrasp_cli.config import Config
from toolgrasp_cli.world.client import World

SMALL = View(OBLIQUE.eye, OBLIQUE.target, OBLIQUE.fov_deg, 320, 240)


def _project(view: View, p: tuple[float, float, float]) -> tuple[int, int]:
    """Pixel (row, column) of a shelf-frame point in ``view`` (OpenGL look-at and perspective)."""
    eye, tgt = np.asarray(view.eye), np.asarray(view.target)
    f = (tgt - eye) / np.linalg.norm(tgt - eye)
    s = np.cross(f, view.up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    d = np.asarray(p) - eye
    x, y, z = d @ s, d @ u, d @ f
    t = 1.0 / np.tan(np.radians(view.fov_deg) / 2)
    aspect = view.width / view.height
    col = (x * t / aspect / z + 1) / 2 * view.width
    row = (1 - y * t / z) / 2 * view.height
    return int(row), int(col)


@pytest.fixture(scope="module")
def crayon_world(cfg: Config) -> Iterator[World]:
    with World(cfg) as w:
        w.reset()
        yield w


def test_render_shows_the_object_where_it_projects_and_hides_the_shelf_again(
    crayon_world: World,
) -> None:
    w = crayon_world
    w.reset()
    empty = render_rgb(w, SMALL)
    assert empty.shape == (240, 320, 3) and empty.dtype == np.uint8
    zbuf_empty = w.depth_buffer()
    o = w.cfg.objects["crayons"]
    w.add_object("crayons", 0.15, 0.0, 0.0, mass=o.mass, friction=o.friction)
    full = render_rgb(w, SMALL)
    changed = np.abs(full.astype(int) - empty.astype(int)).sum(axis=2) > 30
    r, c = _project(SMALL, (0.15, 0.0, o.size[2] / 2))
    assert changed[r - 3 : r + 4, c - 3 : c + 4].all()  # the object's centre
    assert not changed[:20, :20].any() and not changed[-20:, -20:].any()  # far from it
    assert 50 < changed.sum() < 0.2 * changed.size
    # The boards are visible in RGB (the picture is not the bare background) ...
    rgb = empty.astype(int)
    wood = (
        (rgb[..., 0] > rgb[..., 1]) & (rgb[..., 1] > rgb[..., 2]) & (rgb[..., 0] - rgb[..., 2] > 25)
    )
    assert wood.mean() > 0.4
    # ... and invisible again for the depth camera, whose composition relies on it.
    for bid in w.shelf_ids:
        assert w.c.getVisualShapeData(bid)[0][7][3] == 0.0
    w.c.removeBody(w.obj.body)  # type: ignore[union-attr]
    w.obj = None
    assert np.array_equal(w.depth_buffer(), zbuf_empty)


def test_posed_robot_appears_and_holds_the_tool(cfg: Config, crayon_world: World) -> None:
    from toolgrasp_cli.world.robot import ArmModel

    w = crayon_world
    w.reset()
    o = cfg.objects["crayons"]
    w.add_object("crayons", 0.10, 0.0, 0.0, mass=o.mass, friction=o.friction)
    w.settle()
    per = w.perceive(None, 0)
    assert per.state is not None
    paths = ToolPathBuilder(cfg.world, cfg.actions.params)
    with ArmModel(cfg.world, tool_margin=cfg.actions.params.clearance) as arm:
        held = held_tool_at_contact(w, arm, paths, "a1", per.state)
        assert not isinstance(held, str), held
        before = render_rgb(w, SMALL)
        robot = pose_arm(w, held)
        after = render_rgb(w, SMALL)
        # The hand holds the tool where the tool body is: the TCP is the tool's grasp frame.
        want = arm.hand_for_tool(held.pose)
        assert np.linalg.norm(robot.tcp_pose().p - want.p) < 0.006
    changed = np.abs(after.astype(int) - before.astype(int)).sum(axis=2) > 30
    assert changed.mean() > 0.03  # the arm fills a visible part of the picture
    # The tool touches the object at the pose shown (first contact, not inside it).
    assert w.tool is not None and w.obj is not None
    pts = w.c.getClosestPoints(w.tool.body, w.obj.body, 0.01)
    assert pts and min(p[8] for p in pts) > -0.002


def _runs(mask: np.ndarray) -> int:
    """Number of runs of True in a 1-D mask."""
    m = np.concatenate([[False], mask, [False]]).astype(int)
    return int((np.diff(m) == 1).sum())


def test_strip_has_one_panel_per_frame_and_a_mark_per_grasp(tmp_path: Path) -> None:
    blue = np.zeros((90, 120, 3), np.uint8)
    blue[..., 2] = 255
    rows = [
        StripRow("open-loop", [("start", blue), ("a8", blue), ("a6", blue), ("grasp", blue)], True),
        StripRow("re-plan", [("start", blue), ("a8", blue)], False),
    ]
    path = write_strip(tmp_path / "s.png", rows, title="t1")
    img = (plt.imread(path)[..., :3] * 255).astype(int)
    is_blue = (img[..., 2] > 200) & (img[..., 0] < 60) & (img[..., 1] < 60)
    bands = np.flatnonzero(np.diff(np.concatenate([[0], is_blue.any(axis=1), [0]])))
    assert len(bands) == 4  # two rows of panels
    (a0, a1), (b0, b1) = bands[:2], bands[2:]
    assert _runs(is_blue[(a0 + a1) // 2]) == 4
    assert _runs(is_blue[(b0 + b1) // 2]) == 2
    green = (img[..., 1] > 120) & (img[..., 0] < 80) & (img[..., 2] < 100)
    red = (img[..., 0] > 180) & (img[..., 1] < 60) & (img[..., 2] < 60)
    assert green[a0:a1].sum() > 20 and not green[b0:b1].any()  # the check where it held
    assert red[b0:b1].sum() > 20 and not red[a0:a1].any()  # the cross where it did not


def test_executor_calls_the_frame_hook_at_every_step_without_changing_the_run(
    cfg: Config,
) -> None:
    from toolgrasp_cli.execution import Executor, placement_at
    from toolgrasp_cli.models import ActionModel

    from .synthetic import synthetic_trials

    model = ActionModel("linear", 0).fit(synthetic_trials("d1", objects=["book"]))
    labels: list[str] = []
    pl = placement_at(cfg, "book", 0.10, 0.0, 0.0)
    with Executor(cfg, model, depth=1) as ex:
        seen = ex.run(pl, max_steps=1, on_frame=lambda label, world: labels.append(label))
        plain = ex.run(pl, max_steps=1)
    assert seen.to_dict() == plain.to_dict()
    executed = [s.action for s in seen.steps if s.status == "ok"]
    grasp = ["grasp"] if seen.grasp_success is not None else []
    assert labels == ["start", *executed, *grasp]


def test_report_shows_the_world_figure_only_when_it_exists(tmp_path: Path) -> None:
    from toolgrasp_cli.analysis.report import write_report

    with pytest.raises(FileNotFoundError, match="no analysis results"):
        write_report(tmp_path)  # nothing to report: refused, not a report of empty tables
    assert not (tmp_path / "REPORT.md").exists()
    (tmp_path / "dataset").mkdir()
    (tmp_path / "dataset" / "dataset.md").write_text("the dataset's figures\n")
    text = write_report(tmp_path).read_text()
    assert "world/world.png" not in text and "## Where and why" in text
    (tmp_path / "world").mkdir()
    plt.imsave(tmp_path / "world" / "world.png", np.zeros((4, 4, 3), np.uint8))
    text = write_report(tmp_path).read_text()
    assert "![the world](world/world.png)" in text
    assert text.index("world/world.png") < text.index("## Where and why")


def test_planning_report_links_this_runs_strips_in_test_order(tmp_path: Path) -> None:
    import pandas as pd

    from toolgrasp_cli.analysis.planning import _report_md

    (tmp_path / "strips").mkdir()
    for name in ("t10", "t2", "t1"):
        plt.imsave(tmp_path / "strips" / f"{name}.png", np.zeros((4, 4, 3), np.uint8))
    result = {
        "d2_without_one_step_plan": 1,
        "d2_two_step_plans_with_grasp": [3, 5],
        "success_open-loop": 1,
        "success_re-plan": 2,
    }
    table = pd.DataFrame({"test": ["t1"], "plan_u": ["a8"]})
    rows = [{"test": "t1", "mode": "open-loop", "grasp_success": True}]
    text = _report_md(result, table, table, rows, (), tmp_path)
    assert "strips/" not in text  # strips left by another run are not this run's
    text = _report_md({**result, "strips_s": 1.0}, table, table, rows, (), tmp_path)
    links = [ln for ln in text.splitlines() if ln.startswith("![t")]
    assert links == [f"![{t}](strips/{t}.png)" for t in ("t1", "t2", "t10")]
