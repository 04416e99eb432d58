"""The reachability map used to choose the robot's base placement, and arm timings.

``python -m toolgrasp_cli.analysis.reachability [configs]`` prints them and the
availability of D1's and D2's tool paths at the configured placement.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from toolgrasp_cli.config import Config, WorldConfig
from toolgrasp_cli.geometry import ToolPose
from toolgrasp_cli.state import ObjectState, wrap_half_turn
from toolgrasp_cli.world.robot.hand import hand_from_axes
from toolgrasp_cli.world.robot.model import ArmModel

if TYPE_CHECKING:
    from toolgrasp_cli.trials import TrialSpec


def reachability_map(world: WorldConfig, *, fine: bool = True) -> dict[str, tuple[int, ...]]:
    """Count reachable poses over the cell grid used to choose the base placement.

    Tool tips at pitch ``tool_pitch_deg``: x in [0.02, 0.34], y in [-0.15, 0.15], z in [0.01,
    0.20], yaw in [-45, 45] deg, roll 0 ("flat") or pi/2 ("edge"); front grasps (approach +x,
    either finger orientation, opening 6 cm): x in [0, 0.2], y in [-0.1, 0.1], z in [0.01, 0.15].
    Per family: ``(poses, tool clear of the shelf, hand clear of the shelf, reachable)``; the
    first two filters do not depend on the base, the last does.
    """
    pitch = math.radians(world.robot.tool_pitch_deg)
    n = (9, 7, 6, 5) if fine else (5, 5, 4, 3)
    xs, ys = np.linspace(0.02, 0.34, n[0]), np.linspace(-0.15, 0.15, n[1])
    zs, yaws = np.linspace(0.01, 0.20, n[2]), np.radians(np.linspace(-45, 45, n[3]))
    out: dict[str, list[int]] = {"flat": [0] * 4, "edge": [0] * 4, "grasp": [0] * 4}
    with ArmModel(world) as arm:
        for x, y, z, yaw, roll in itertools.product(xs, ys, zs, yaws, (0.0, math.pi / 2)):
            tp = ToolPose(float(x), float(y), float(z), float(yaw), pitch, roll)
            c = out["edge" if roll else "flat"]
            c[0] += 1
            if arm._tool_free(tp.pose(), []):
                continue
            c[1] += 1
            hand = arm.hand_for_tool(tp)
            if arm._free_hand.check(hand, arm._tool_opening, arm._shelf_aabb, arm.margin):
                continue
            c[2] += 1
            c[3] += arm.reach_tool_path([tp]).ok
        g = out["grasp"]
        for x, y, z in itertools.product(
            np.linspace(0.0, 0.2, 5),
            np.linspace(-0.1, 0.1, 5 if fine else 3),
            np.linspace(0.01, 0.15, 8),
        ):
            hands = [hand_from_axes([x, y, z], [1, 0, 0], [0, s, 0]) for s in (1.0, -1.0)]
            g[0] += 1
            g[1] += 1  # grasps have no tool
            clear = [
                h for h in hands if not arm._free_hand.check(h, 0.06, arm._shelf_aabb, arm.margin)
            ]
            g[2] += bool(clear)
            g[3] += any(arm.reach_hand(h, opening=0.06).ok for h in clear)
        arm._park_boxes()
    return {k: tuple(v) for k, v in out.items()}


def nominal_states(cfg: Config, grid_name: str) -> list[tuple[TrialSpec, ObjectState]]:
    """Every trial of a grid with the nominal state of its object (no variation): the box of
    the object's size at the grid's pose, its first axis the longer horizontal side."""
    from toolgrasp_cli.config import load_grid
    from toolgrasp_cli.trials import expand_grid

    out = []
    half_w = cfg.world.shelf.cell_width / 2
    for sp in expand_grid(load_grid(grid_name, cfg), cfg):
        o = cfg.objects[sp.object]
        sx, sy, sz = o.size
        y = sp.y
        if isinstance(y, str):  # against a wall
            _, hy = o.footprint_half(sp.yaw)
            y = (half_w - hy - sp.wall_gap) * (1.0 if y == "left" else -1.0)
        th, d, w = (sp.yaw, sx, sy) if sx >= sy else (sp.yaw + math.pi / 2, sy, sx)
        out.append((sp, ObjectState(sp.x, float(y), float(wrap_half_turn(th)), sz, w, d)))
    return out


def placement_availability(cfg: Config, grids: Sequence[str] = ("d1", "d2")) -> dict[str, Any]:
    """How many of the grids' tool paths the configured robot can follow, on nominal states.

    Geometry only (``plan_tool_path``: IK and collisions at the key poses, the tool swept
    between them), a few seconds for D1 and D2: the measure the PR2's base placement and torso
    height were chosen by (docs/design.md, "Robot"). Returns per grid the available count and
    the total, and the most common reasons (pose index stripped).
    """
    from collections import Counter

    from toolgrasp_cli.actions import ToolPathBuilder, plan_tool_path

    paths = ToolPathBuilder(cfg.world, cfg.actions.params)
    out: dict[str, Any] = {}
    why: Counter[str] = Counter()
    with ArmModel(cfg.world, tool_margin=cfg.actions.params.clearance) as arm:
        for g in grids:
            ok = n = 0
            for sp, s in nominal_states(cfg, g):
                _, r = plan_tool_path(paths, arm, sp.action, s)
                n += 1
                ok += r.ok
                if not r.ok:
                    why[r.reason.split(": ", 1)[-1]] += 1
            out[g] = (ok, n)
    out["reasons"] = why.most_common(6)
    return out


def _main() -> None:  # pragma: no cover - a measurement, run by hand
    """``python -m toolgrasp_cli.analysis.reachability [configs]``: timings and the reachability map."""
    import statistics
    import sys

    from toolgrasp_cli.config import load_config

    world = load_config(sys.argv[1] if len(sys.argv) > 1 else "configs").world
    pitch = math.radians(world.robot.tool_pitch_deg)
    with ArmModel(world) as arm:
        per_pose = []
        for k in range(40):
            y, x = -0.08 + 0.004 * k, 0.05 + 0.003 * k
            path = [
                ToolPose(x, y, 0.03, 0.1, pitch, math.pi / 2),
                ToolPose(x + 0.08, y, 0.03, 0.1, pitch, math.pi / 2, contact=True),
                ToolPose(x, y, 0.03, 0.1, pitch, math.pi / 2),
                ToolPose(x, y, 0.09, 0.1, pitch, 0.0),
            ]
            t = time.perf_counter()
            arm.reach_tool_path(path)
            per_pose.append((time.perf_counter() - t) / len(path) * 1e3)
        uncached, cached = [], []
        for k in range(100):
            h = hand_from_axes(
                [0.02 + 0.0017 * k, 0.1 * math.sin(k), 0.05 + 0.0008 * k], [1, 0, 0], [0, 1, 0]
            )
            pre = hand_from_axes(h.p - [0.08, 0, 0], [1, 0, 0], [0, 1, 0])
            t = time.perf_counter()
            arm.reach_hand(h, opening=0.06, approach=[pre])
            uncached.append((time.perf_counter() - t) * 1e3)
            t = time.perf_counter()
            arm.reach_hand(h, opening=0.06, approach=[pre])
            cached.append((time.perf_counter() - t) * 1e3)
        plans = []
        for k in range(12):
            r = arm.reach_hand(
                hand_from_axes([0.1 + 0.008 * k, 0.06 * math.cos(k), 0.12], [1, 0, 0], [0, 1, 0]),
                opening=0.06,
            )
            if r.ok:
                t = time.perf_counter()
                arm.plan_to(r.joints[0], opening=0.06, seed=k)
                plans.append(time.perf_counter() - t)
    med = statistics.median
    print(f"reach_tool_path: median {med(per_pose):.2f} ms per pose (max {max(per_pose):.2f})")
    print(f"reach_hand: uncached median {med(uncached):.2f} ms, cached median {med(cached):.4f} ms")
    print(f"plan_to: median {med(plans):.3f} s, max {max(plans):.3f} s over {len(plans)} goals")
    for g, v in placement_availability(
        load_config(sys.argv[1] if len(sys.argv) > 1 else "configs")
    ).items():
        print(f"{g}: {v}" if g == "reasons" else f"{g}: {v[0]} of {v[1]} tool paths available")
    for name, (n, tool_ok, hand_ok, ok) in reachability_map(world).items():
        print(
            f"{name}: {ok}/{n} reachable; clear of the shelf: tool {tool_ok}, tool+hand {hand_ok}"
        )


if __name__ == "__main__":  # pragma: no cover
    _main()
