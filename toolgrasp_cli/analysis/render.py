"""RGB pictures of a :class:`~toolgrasp_cli.world.client.World` for the report (the paper's
Figs. 1, 3 and 13): PyBullet's tiny renderer, offscreen, in the world's own client.

The world builds its shelf boards invisible (alpha 0: the depth camera composes them from a
pre-rendered buffer, see ``World._render_background``). An RGB render gives the boards (and
the room floor) a colour for the one ``getCameraImage`` call and restores their exact previous
colour afterwards, so what the depth pipeline sees is unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from toolgrasp_cli.actions import ToolPathBuilder, plan_tool_path
from toolgrasp_cli.geometry import ToolPose
from toolgrasp_cli.state import ObjectState
from toolgrasp_cli.world.client import World
from toolgrasp_cli.world.robot import ArmModel, ObjectBox, PhysicalArm
from toolgrasp_cli.world.robot.hand import lerp_tool


@dataclass(frozen=True)
class View:
    """A camera for RGB pictures: eye and target (m, shelf frame), vertical field of view."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_deg: float = 45.0
    width: int = 640
    height: int = 480
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    near: float = 0.05
    far: float = 8.0


OBLIQUE = View(eye=(-0.80, 0.85, 0.58), target=(0.14, 0.0, 0.06), fov_deg=30.0)
"""Front-left-above the cell, left of the robot's head (which hides the cell from further right):
the cell's inside, the object, the tool and the arm reaching in are all in view."""

FRONT_RIGHT = View(eye=(-0.90, -0.45, 0.65), target=(0.15, 0.02, 0.08), fov_deg=30.0)
"""Front-right-above the cell: sees along the left wall, where the D2 objects stand (the left wall
hides them from :data:`OBLIQUE`), with the PR2's arm coming in from the left."""

BOARD_RGBA = (0.86, 0.80, 0.70, 1.0)
"""Shelf boards in RGB pictures: light wood, apart from the objects' orange, green and yellow."""
BACK_RGBA = (0.68, 0.62, 0.54, 1.0)
"""The back panel, darker so the cell's depth reads."""
GROUND_RGBA = (0.55, 0.56, 0.58, 1.0)


def render_rgb(world: World, view: View = OBLIQUE) -> NDArray[np.uint8]:
    """An (H, W, 3) uint8 picture of ``world`` from ``view``: tiny renderer, lights on, no
    shadows; the shelf is shown in :data:`BOARD_RGBA` for this frame only (module docstring)."""
    c = world.c
    saved: list[tuple[int, list[float]]] = []
    try:
        for bid, name in world.shelf_ids.items():
            data = c.getVisualShapeData(bid)
            if not data:
                continue
            saved.append((bid, list(data[0][7])))
            shown = GROUND_RGBA if name == "ground" else BACK_RGBA if name == "back" else BOARD_RGBA
            c.changeVisualShape(bid, -1, rgbaColor=list(shown))
        vm = c.computeViewMatrix(list(view.eye), list(view.target), list(view.up))
        pm = c.computeProjectionMatrixFOV(
            view.fov_deg, view.width / view.height, view.near, view.far
        )
        img = c.getCameraImage(
            view.width,
            view.height,
            vm,
            pm,
            renderer=pb.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=[-0.6, 0.5, 1.0],
            lightAmbientCoeff=0.55,
            lightDiffuseCoeff=0.5,
            lightSpecularCoeff=0.05,
            flags=pb.ER_NO_SEGMENTATION_MASK,
        )
    finally:
        for bid, rgba in saved:
            c.changeVisualShape(bid, -1, rgbaColor=rgba)
    rgba_img = np.asarray(img[2], dtype=np.uint8).reshape(view.height, view.width, 4)
    return np.ascontiguousarray(rgba_img[:, :, :3])


# ---------------------------------------------------------------------- the robot holding the tool
@dataclass(frozen=True)
class HeldTool:
    """The arm's joint solution holding the tool at ``pose`` (where it first touches the box)."""

    action: str
    pose: ToolPose
    joints: tuple[float, ...]


def _first_contact(world: World, a: ToolPose, b: ToolPose, iters: int = 14) -> ToolPose:
    """The pose along the gantry move ``a -> b`` where the tool first touches the object (by
    bisection on ``getClosestPoints`` in the world); ``b`` if it never does."""
    assert world.tool is not None and world.obj is not None
    tool, obj, c = world.tool, world.obj.body, world.c

    def touching(t: float) -> bool:
        tool.teleport(lerp_tool(a, b, t))
        return bool(c.getClosestPoints(tool.body, obj, 0.001))

    if not touching(1.0):
        return b
    lo, hi = 0.0, 1.0
    for _ in range(iters):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if touching(mid) else (mid, hi)
    return replace(lerp_tool(a, b, hi), contact=True, press=b.press)


def held_tool_at_contact(
    world: World, arm: ArmModel, paths: ToolPathBuilder, action: str, state: ObjectState
) -> HeldTool | str:
    """Where the arm holds the tool when it first touches the object in ``action`` on ``state``
    (the perceived box): the action's tool path (unavailable: the reason is returned), the pose
    on its way into the first contact waypoint where the tool meets the real object, and the
    arm model's joint solution for that pose, seeded along the path (none: the reason)."""
    path, reach = plan_tool_path(paths, arm, action, state)
    if not reach.ok:
        return f"{action} unavailable: {reach.reason}"
    k = next(i for i, p in enumerate(path) if p.contact)
    touch = _first_contact(world, path[k - 1], path[k])
    assert world.tool is not None
    world.tool.teleport(touch)
    r = arm.reach_tool_path([*path[:k], touch], ObjectBox.from_state(state))
    if not r.ok:
        return f"{action}: no arm solution at the first contact: {r.reason}"
    return HeldTool(action, touch, r.joints[-1])


def pose_arm(world: World, held: HeldTool) -> PhysicalArm:
    """Load the robot into ``world``'s client, posed at ``held`` with its fingers closed on the
    tool, and put the tool body there (nothing is stepped: a picture, not a simulation)."""
    wc = world.cfg.world
    arm = PhysicalArm(world.c, wc)
    opening = wc.tool.width if wc.robot.tool_grip == "width" else wc.tool.thickness
    arm.set_joints(held.joints, opening=opening)
    assert world.tool is not None
    world.tool.teleport(held.pose)
    return arm


def to_png(path: str, image: NDArray[np.uint8]) -> None:
    """Save an (H, W, 3) image as a PNG (matplotlib, no extra dependency)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(path, image)


def stack(images: Sequence[NDArray[np.uint8]]) -> NDArray[np.uint8]:
    """Images side by side (same height), for quick composites in tests and scripts."""
    return np.concatenate(list(images), axis=1)
