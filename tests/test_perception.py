"""Perception from the simulated depth image: the state of box-shaped objects within 5 mm and
3 degrees of the truth in open positions (issue 2); non-prisms' boxes against their extents."""

from __future__ import annotations

import math

import numpy as np
import pytest

from toolgrasp_cli.config import Config
from toolgrasp_cli.perception import cluster, crop_to_cell, fit_box
from toolgrasp_cli.state import wrap_half_turn
from toolgrasp_cli.world.client import World

BOXES = ["crayons", "pencils", "book"]


def _perceive_at(world: World, cfg: Config, obj: str, x: float, y: float, yaw: float, seed: int):
    world.reset()
    world.add_object(obj, x, y, yaw, mass=cfg.objects[obj].mass, friction=1.0)
    world.settle()
    per = world.perceive(np.random.default_rng(seed))
    pos, quat = world.object_pose()
    true_yaw = world.c.getEulerFromQuaternion(quat)[2]
    return per, pos, true_yaw


@pytest.mark.parametrize("obj", BOXES)
@pytest.mark.parametrize(
    ("x", "y", "yaw_deg"), [(0.15, 0.0, 0.0), (0.22, 0.04, 30.0), (0.18, -0.05, 70.0)]
)
def test_box_state_within_tolerance(
    world: World, cfg: Config, obj: str, x: float, y: float, yaw_deg: float
) -> None:
    per, pos, true_yaw = _perceive_at(world, cfg, obj, x, y, math.radians(yaw_deg), seed=1)
    s = per.state
    assert s is not None
    dx, dy, dz = cfg.objects[obj].size
    assert abs(s.x - pos[0]) < 0.005 and abs(s.y - pos[1]) < 0.005
    assert abs(s.h - dz) < 0.005
    # The first principal axis is the longer floor extent of the box.
    long_, short = (dx, dy) if dx >= dy else (dy, dx)
    axis_yaw = true_yaw if dx >= dy else true_yaw + math.pi / 2
    assert abs(s.d - long_) < 0.005 and abs(s.w - short) < 0.005
    assert abs(float(wrap_half_turn(s.theta - axis_yaw))) < math.radians(3)


@pytest.mark.parametrize(
    ("obj", "thin", "centre_tol", "yaw_tol_deg"),
    [("cat_food", (0.5, 1.05), 0.01, 3.0), ("bath_toy", (0.88, 1.12), 0.03, None)],
)
def test_non_prisms_are_seen_with_their_extents(
    world: World,
    cfg: Config,
    obj: str,
    thin: tuple[float, float],
    centre_tol: float,
    yaw_tol_deg: float | None,
) -> None:
    """The box of a non-prism spans what the camera sees of it, its front and top: as tall and
    as long (within 5 mm) as the object's extents in objects.toml. The pouch's box is thinner
    than the pouch (its back, thickest at the bottom, is hidden) and its centre is up to 1 cm
    short of the pouch's; its long axis is the pouch's. The duck's box is loose by design, each
    floor extent within about 1 cm and its centre within 3 cm; its footprint is nearly square,
    so its axis is not asserted."""
    per, pos, true_yaw = _perceive_at(world, cfg, obj, 0.18, 0.0, 0.3, seed=2)
    s = per.state
    assert s is not None
    dx, dy, dz = cfg.objects[obj].size
    long_, short = max(dx, dy), min(dx, dy)
    assert abs(s.h - dz) < 0.005
    assert abs(s.d - long_) < 0.005
    assert thin[0] * short <= s.w <= thin[1] * short
    assert math.hypot(s.x - pos[0], s.y - pos[1]) < centre_tol
    if yaw_tol_deg is not None:
        axis_yaw = true_yaw if dx >= dy else true_yaw + math.pi / 2
        assert abs(float(wrap_half_turn(s.theta - axis_yaw))) < math.radians(yaw_tol_deg)


def test_empty_cell_sees_nothing(world: World, cfg: Config) -> None:
    world.reset()
    per = world.perceive(np.random.default_rng(0))
    assert per.state is None and per.reason


def test_two_objects_give_two_clusters(cfg: Config) -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform([0.05, -0.15, 0.0], [0.10, -0.10, 0.05], size=(300, 3))
    b = rng.uniform([0.20, 0.05, 0.0], [0.25, 0.10, 0.05], size=(200, 3))
    parts = cluster(np.vstack([a, b]).astype(np.float32), cfg.world.perception)
    assert [len(p) for p in parts] == [300, 200]


def test_crop_drops_points_outside_the_cell(cfg: Config) -> None:
    pts = np.array(
        [
            [0.1, 0.0, 0.05],
            [0.1, 0.3, 0.05],
            [0.5, 0.0, 0.05],
            [0.1, 0.0, -0.01],
            [np.nan, 0.0, 0.05],
        ]
    )
    assert len(crop_to_cell(pts, cfg.world.shelf, 0.004)) == 1


def test_fit_box_recovers_a_rotated_rectangle() -> None:
    rng = np.random.default_rng(0)
    u = rng.uniform(-0.1, 0.1, 4000)
    v = rng.uniform(-0.03, 0.03, 4000)
    th = 0.4
    pts = np.stack(
        [
            0.2 + math.cos(th) * u - math.sin(th) * v,
            math.sin(th) * u + math.cos(th) * v,
            rng.uniform(0, 0.05, 4000),
        ],
        axis=1,
    )
    s = fit_box(pts)
    assert s.theta == pytest.approx(th, abs=0.01)
    assert s.d == pytest.approx(0.2, abs=0.003) and s.w == pytest.approx(0.06, abs=0.003)
    with pytest.raises(ValueError, match="N>=3"):
        fit_box(np.zeros((2, 3)))


@pytest.mark.parametrize("shape", ["rectangle", "disc", "line"])
def test_octagon_prefilter_keeps_every_extreme_point(shape: str) -> None:
    """``fit_box`` searches its yaw over the points off the extreme octagon only: every point
    that is extreme in some direction must be among them (a line keeps everything)."""
    from toolgrasp_cli.perception import _off_octagon

    rng = np.random.default_rng(7)
    if shape == "rectangle":
        pts = rng.uniform([-0.1, -0.03], [0.1, 0.03], size=(2000, 2)) @ [[0.8, 0.6], [-0.6, 0.8]]
    elif shape == "disc":
        r, a = 0.05 * np.sqrt(rng.uniform(size=2000)), rng.uniform(0, 2 * np.pi, size=2000)
        pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
    else:
        pts = np.outer(rng.uniform(-0.1, 0.1, size=300), [0.6, 0.8])
    d = np.ascontiguousarray((pts - pts.mean(axis=0)).T)
    keep = _off_octagon(d)
    angles = np.linspace(0, 2 * np.pi, 3600, endpoint=False)
    extreme = np.unique((np.column_stack([np.cos(angles), np.sin(angles)]) @ d).argmax(axis=1))
    assert keep[extreme].all()
    if shape == "line":
        assert keep.all()
    else:
        assert keep.mean() < 0.3  # it does drop the inside


@pytest.mark.parametrize(
    ("obj", "x", "y", "yaw_deg", "tool_in_view"),
    [
        ("crayons", 0.2, 0.03, 23.0, False),
        ("bath_toy", 0.2, 0.1, 90.0, False),  # the 4 mm backing card edge-on: a thin strip
        ("book", 0.075, -0.075, 5.0, False),  # flat, near the front edge and a wall
        ("cat_food", 0.3, 0.0, 60.0, False),
        ("pencils", 0.25, 0.08, -30.0, True),  # and the tool in the cell, apart from it
    ],
)
def test_window_render_equals_the_full_frame(
    world: World, cfg: Config, obj: str, x: float, y: float, yaw_deg: float, tool_in_view: bool
) -> None:
    """The window render (only the pixels where the visible bodies' bounding boxes project)
    gives the full frame's depth everywhere in the cell's window."""
    from toolgrasp_cli.geometry import ToolPose

    world.reset()
    world.add_object(obj, x, y, math.radians(yaw_deg), mass=cfg.objects[obj].mass, friction=1.0)
    world.settle()
    if tool_in_view:
        assert world.tool is not None
        world.tool.teleport(ToolPose(0.12, -0.1, 0.15, 0.4, 0.0, 0.0))
    full = np.minimum(world._render(world.c), world.background)
    frame = world.depth_buffer()
    r0, r1, c0, c1 = world.roi
    seen = full[r0:r1, c0:c1] < world.background[r0:r1, c0:c1]
    assert seen.sum() > 1000  # the object
    if tool_in_view:  # the tool's pixels too, in columns apart from the object's
        cols = np.flatnonzero(seen.any(axis=0))
        assert np.diff(cols).max() > 5
    assert np.allclose(frame, full, rtol=0, atol=1e-5)


@pytest.mark.parametrize("n_lone", [40, 400])  # few unsure points: counted directly; many: k-d tree
def test_radius_filter_matches_a_brute_force_count(n_lone: int) -> None:
    """The grid shortcut of ``remove_outliers`` keeps exactly the points with at least three
    others within 12 mm, dense and sparse parts alike."""
    from scipy.spatial.distance import cdist

    from toolgrasp_cli.perception import remove_outliers

    rng = np.random.default_rng(3)
    dense = rng.uniform([0.1, -0.05, 0.0], [0.2, 0.0, 0.1], size=(1500, 3))
    strip = rng.uniform([0.1, 0.02, 0.0], [0.3, 0.03, 0.01], size=(60, 3))  # sparse row
    lone = rng.uniform([0.0, -0.19, 0.0], [0.38, 0.19, 0.26], size=(n_lone, 3))
    pts = np.vstack([dense, strip, lone]).astype(np.float32)
    others = (cdist(pts, pts) <= 0.012).sum(axis=1) - 1
    kept = remove_outliers(pts)
    assert 0 < len(pts) - len(kept) < n_lone + 60
    np.testing.assert_array_equal(kept, pts[others >= 3])


def test_median_denoise_is_a_3x3_median_where_there_is_foreground(cfg: Config) -> None:
    from scipy.ndimage import median_filter

    from toolgrasp_cli.perception import median_denoise

    rng = np.random.default_rng(0)
    depth = rng.uniform(0.9, 1.0, size=(60, 80)).astype(np.float32)
    thr = np.full_like(depth, 0.5)
    thr[20:30, 30:50] = 2.0  # foreground there only
    out = median_denoise(depth, thr)
    ref = median_filter(depth, size=3, mode="nearest")
    np.testing.assert_array_equal(out[19:31, 29:51], ref[19:31, 29:51])  # the fg and its ring
    np.testing.assert_array_equal(out[:18], depth[:18])  # far from it: untouched


def test_a_body_added_after_a_frame_is_rendered(world: World, cfg: Config) -> None:
    """The window render remembers which links are visible; a body added later (as the grasp
    check adds the arm) must still be drawn."""
    import pybullet as pb

    world.reset()
    world.add_object("crayons", 0.25, 0.1, 0.0, mass=0.2, friction=1.0)
    world.settle()
    world.perceive()
    vis = world.c.createVisualShape(pb.GEOM_BOX, halfExtents=[0.02, 0.02, 0.02])
    world.c.createMultiBody(0.0, -1, vis, basePosition=[0.15, -0.12, 0.05])
    full = np.minimum(world._render(world.c), world.background)
    r0, r1, c0, c1 = world.roi
    assert np.allclose(world._render_window(), full[r0:r1, c0:c1], rtol=0, atol=1e-5)
    assert (full[r0:r1, c0:c1] < world.background[r0:r1, c0:c1]).any(axis=0).sum() > 60


def test_the_empty_shelf_is_rendered_on_the_first_frame_or_given(cfg: Config) -> None:
    """A world renders the empty shelf only when it first perceives (the physics-only benchmark
    never does), and a collection's driver can hand the same window to every worker."""
    from toolgrasp_cli.world.client import empty_shelf_window

    window = empty_shelf_window(cfg)
    with World(cfg) as w:
        w.reset()
        w.add_object("crayons", 0.2, 0.0, 0.0, mass=0.2, friction=1.0)
        w.settle()
        assert "perceiver" not in vars(w)  # no frame yet, nothing rendered
        own = w.perceive()
        np.testing.assert_array_equal(w.perceiver.background_window, window)
    with World(cfg, background_window=window) as w:
        assert w.perceiver.background_window is window
        w.reset()
        w.add_object("crayons", 0.2, 0.0, 0.0, mass=0.2, friction=1.0)
        w.settle()
        assert w.perceive().state == own.state
    with World(cfg, background_window=window[:-1]) as bad:
        with pytest.raises(ValueError, match="does not match roi"):
            _ = bad.perceiver


def test_box_hint_changes_nothing(world: World, cfg: Config) -> None:
    """``World.perceive`` tells the perceiver which box it rendered; the result must be that of
    searching the whole window."""
    world.reset()
    world.add_object("book", 0.15, -0.05, 0.5, mass=0.3, friction=1.0)
    world.settle()
    zbuf, box = world._render_box()
    assert box is not None and box[1] - box[0] < zbuf.shape[0] and box[3] - box[2] < zbuf.shape[1]
    hinted = world.perceiver.window(zbuf, np.random.default_rng(4), box=box)
    plain = world.perceiver.window(zbuf, np.random.default_rng(4))
    assert hinted.state == plain.state and hinted.state is not None
    np.testing.assert_array_equal(hinted.cloud, plain.cloud)


def test_noise_is_drawn_around_the_object_only(world: World, cfg: Config) -> None:
    world.reset()
    world.add_object("pencils", 0.2, 0.0, 0.3, mass=0.1, friction=1.0)
    world.settle()
    p = world.perceiver
    zb = world._render_window()
    depth = world.camera.depth_from_buffer(zb).astype(np.float32)
    seen = zb < p.background_window - 1e-6
    noisy = p.add_noise(depth, seen, np.random.default_rng(0))
    changed = noisy != depth
    assert changed[seen].mean() > 0.99  # every pixel of the object is noisy
    near = np.zeros_like(seen)
    rows, cols = np.nonzero(seen)
    for dr in range(-2, 3):
        for dc in range(-2, 3):
            near[
                np.clip(rows + dr, 0, seen.shape[0] - 1), np.clip(cols + dc, 0, seen.shape[1] - 1)
            ] = True
    assert not changed[~near].any()  # the bare shelf farther away keeps its exact depth
    sigma = (noisy - depth)[seen].std()
    assert 0.001 < sigma < 0.004  # Kinect axial noise at about 1 m
