"""Planning time at depth 2 and depth 3, grasp evaluation of every node included (issues 5 and 10).

Targets (issue "the paper's robot"): at the maximum, depth 2 at most 0.5 s and depth 3 at most
3 s (an earlier issue asked for 1 s and 10 s). Measured twice: the full tree, every node's
``g`` counted (``depth*_plan_s``, as before 2026-12-17), and the plan as the executor finds
it, ``g`` counted only where it decides the best node (``depth*_best_plan_s``, ``u_top=1``).
The model is the GP trained on D1 (``models/gp-d1.skops`` from ``make reproduce``, trained
here from ``datasets/d1.mcap`` if missing).
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from toolgrasp_cli.models import ActionModel

ROOT = Path(__file__).resolve().parents[1]

CASES = [("book", 0.12, 0.0, 0.0), ("crayons", 0.15, 0.05, 0.0), ("pencils", 0.20, -0.04, 30.0)]


def _model() -> ActionModel:
    from toolgrasp_cli.models import ActionModel, load_model

    path = ROOT / "models" / "gp-d1.skops"
    if path.is_file():
        return load_model(path)
    from toolgrasp_cli.dataset import load_trials

    return ActionModel("gp", 0, actions="available", n_jobs=-1).fit(
        load_trials(ROOT / "datasets" / "d1.mcap")
    )


def run() -> dict[str, float]:
    from toolgrasp_cli.config import load_config
    from toolgrasp_cli.execution import Executor, placement_at

    cfg = load_config(ROOT / "configs")
    out: dict[str, float] = {}
    # "plan": every node's g counted (the tree `--tree-json` writes and the analyses read);
    # "best_plan": as the executor plans, g counted only where it decides the best node
    # (`u_top=1`). Each in its own executor, its memo warmed the same way.
    for mode, top in (("plan", None), ("best_plan", 1)):
        with Executor(cfg, _model()) as ex:
            for depth in (2, 3):
                ex.depth = depth
                times, nodes, grasp_s = [], [], []
                for obj, x, y, th in CASES:
                    pl = placement_at(cfg, obj, x, y, th)
                    ex.plan(pl, seed=0, u_top=top)  # warm the reachability memo, as in use
                    tree, _ = ex.plan(pl, seed=1, u_top=top)
                    times.append(tree.timings["total_s"])  # expansion from the perceived state
                    nodes.append(len(tree.nodes))
                    grasp_s.append(tree.timings["grasp_s"])
                out[f"depth{depth}_{mode}_s_median"] = round(statistics.median(times), 3)
                out[f"depth{depth}_{mode}_s_max"] = round(max(times), 3)
                if mode == "plan":
                    out[f"depth{depth}_nodes_mean"] = round(statistics.mean(nodes), 1)
                out[f"depth{depth}_{mode}_grasp_eval_s_median"] = round(
                    statistics.median(grasp_s), 3
                )
    out["target_depth2_s"] = 0.5
    out["target_depth3_s"] = 3.0
    return out
