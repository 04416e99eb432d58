"""Grasp evaluation speed (``g(s)``): per state without and with the arm, with the final motion
plan (``confirm``), and over a depth-2 plan tree of 111 predicted states.

Targets (issue "the paper's robot"): at most 2 ms per state; at most 0.3 s for the 111 states of
a plan tree with a cold memo (an earlier issue asked for 5 ms and 1 s).
Clouds are perceived in the simulated world (the five objects on the D1 grid, noise-free). Times
are wall clock and, where marked ``cpu``, CPU time of this process (stable when other jobs share
the cores). The plan tree's states are evaluated by ``grasps_at_many`` (the moved box given,
the arm's IK batched over the tree), as the planner does; per-state figures are reported both
with the box fitted and given. The cold tree runs twice: with the reach stage over the cores
(:data:`REACH_WORKERS` processes, as ``toolgrasp plan`` runs it) and in one process (as a worker
of a parallel run does, ``_one_process``).
Run: ``python benchmarks/run.py --only grasping`` (or ``python benchmarks/bench_grasping.py``).
"""

from __future__ import annotations

import math
import os
import statistics
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from toolgrasp_cli.config import Config
    from toolgrasp_cli.grasping import GraspEvaluator
    from toolgrasp_cli.state import ObjectState

ROOT = Path(__file__).resolve().parents[1]

REACH_WORKERS = os.cpu_count() or 1
"""Processes of the cold tree's reach stage: one a core, ``toolgrasp plan``'s default."""

Scene = tuple[str, float, float, float, np.ndarray, "ObjectState"]

# Typical effects (dx m, dy m, dtheta deg) of the ten actions (paper Fig. 6), to grow a plan tree.
EFFECTS = [
    (0.06, 0.0, 0.0),
    (0.03, 0.0, 15.0),
    (0.03, 0.0, -15.0),
    (0.01, 0.04, 10.0),
    (0.01, -0.04, -10.0),
    (0.0, 0.05, 0.0),
    (0.0, -0.05, 0.0),
    (-0.03, 0.0, 0.0),
    (-0.01, 0.05, 0.0),
    (-0.01, -0.05, 0.0),
]


def _clouds(cfg: Config, configs: list[tuple[str, float, float, float]]) -> list[Scene]:
    from toolgrasp_cli.perception import perceive
    from toolgrasp_cli.world.client import World

    out: list[Scene] = []
    with World(cfg) as w:
        for name, x, y, yaw in configs:
            w.reset()
            obj = cfg.objects[name]
            w.add_object(name, x, y, math.radians(yaw), mass=obj.mass, friction=obj.friction)
            w.settle()
            wc = cfg.world
            per = perceive(
                w.depth_buffer(), w.background, w.camera, wc.camera, wc.shelf, wc.perception
            )
            if per.state is not None:
                out.append((name, x, y, yaw, per.cloud.astype(float), per.state))
    return out


def _tree(root: ObjectState) -> list[ObjectState]:
    """Root + 10 children + 100 grandchildren, each moved by a typical action effect."""
    from toolgrasp_cli.state import ObjectState, wrap_half_turn

    def child(s: ObjectState, e: tuple[float, float, float]) -> ObjectState:
        dx, dy, dth = e
        return ObjectState(
            s.x + dx, s.y + dy, float(wrap_half_turn(s.theta + math.radians(dth))), s.h, s.w, s.d
        )

    kids = [child(root, e) for e in EFFECTS]
    return [root, *kids, *(child(k, e) for k in kids for e in EFFECTS)]


def _time_tree(
    ev: GraspEvaluator, cloud: np.ndarray, root: ObjectState, states: list[ObjectState]
) -> tuple[float, list[int]]:
    from toolgrasp_cli.grasping import grasps_at_many

    t = time.perf_counter()
    moves = [(cloud, root, None if s is root else s) for s in states]
    g = [r.count for r in grasps_at_many(ev, moves)]  # one batch, as the planner asks
    return time.perf_counter() - t, g


def run() -> dict[str, float]:
    from toolgrasp_cli.config import load_config
    from toolgrasp_cli.grasping import GraspEvaluator
    from toolgrasp_cli.world.robot import ArmModel

    cfg = load_config(ROOT / "configs")
    objs = ["crayons", "pencils", "book", "cat_food", "bath_toy"]
    grid = [(0.12, 0.0), (0.26, 0.0), (0.19, 0.07), (0.19, -0.07)]
    scenes = _clouds(cfg, [(o, x, y, yaw) for o in objs for x, y in grid for yaw in (0, 45, 90)])
    out: dict[str, float] = {"states": len(scenes)}

    # --- without the arm: per state, with the box fitted and with the box given
    ev = GraspEvaluator(cfg.world)
    for *_, c, _s in scenes:  # warm-up
        ev.evaluate(c)
    per_fit, per_given, cpu_fit, cpu_given, counts = [], [], [], [], []
    for _ in range(5):
        for _, _, _, _, c, s in scenes:
            t, u = time.perf_counter(), time.process_time()
            r = ev.evaluate(c)
            per_fit.append(time.perf_counter() - t)
            cpu_fit.append(time.process_time() - u)
            t, u = time.perf_counter(), time.process_time()
            ev.evaluate(c, state=s)
            per_given.append(time.perf_counter() - t)
            cpu_given.append(time.process_time() - u)
            counts.append(r.count)
    # wall time, and CPU time of this process (robust when other jobs share the cores)
    out["no_arm_ms_mean"] = round(1000 * statistics.mean(per_fit), 3)
    out["no_arm_ms_p95"] = round(1000 * float(np.percentile(per_fit, 95)), 3)
    out["no_arm_cpu_ms_mean"] = round(1000 * statistics.mean(cpu_fit), 3)
    out["no_arm_cpu_ms_p95"] = round(1000 * float(np.percentile(cpu_fit, 95)), 3)
    out["no_arm_state_given_ms_mean"] = round(1000 * statistics.mean(per_given), 3)
    out["no_arm_state_given_cpu_ms_mean"] = round(1000 * statistics.mean(cpu_given), 3)
    out["no_arm_state_given_cpu_ms_p95"] = round(1000 * float(np.percentile(cpu_given, 95)), 3)
    out["graspable_fraction_no_arm"] = round(float(np.mean(np.array(counts) > 0)), 3)

    # --- 111-state plan trees: the root cloud moved to every predicted state
    roots = {
        "crayons45": next(sc for sc in scenes if sc[:4] == ("crayons", 0.19, -0.07, 45)),
        "catfood90": next(sc for sc in scenes if sc[:4] == ("cat_food", 0.19, -0.07, 90)),
    }
    for tag, sc in roots.items():
        cloud, root = sc[4], sc[5]
        states = _tree(root)
        u = time.process_time()
        dt, g = _time_tree(ev, cloud, root, states)
        out[f"tree_{tag}_states"] = len(states)
        out[f"tree_{tag}_no_arm_s"] = round(dt, 3)
        out[f"tree_{tag}_no_arm_cpu_s"] = round(time.process_time() - u, 3)
        out[f"tree_{tag}_graspable_nodes"] = int(sum(x > 0 for x in g))
        # with the arm: a fresh arm model and memo (cold), then the same tree again (warm),
        # the reach stage over the cores as `toolgrasp plan` runs it; and cold in one
        # process, as a worker of a parallel run (the same answers)
        with ArmModel(cfg.world) as arm:
            eva = GraspEvaluator(cfg.world, arm, reach_workers=REACH_WORKERS)
            dt_cold, g_arm = _time_tree(eva, cloud, root, states)
            q1, h1 = eva.stats["reach_queries"], eva.stats["reach_memo_hits"]
            dt_warm, _ = _time_tree(eva, cloud, root, states)
        with ArmModel(cfg.world) as arm:
            dt_one, g_one = _time_tree(GraspEvaluator(cfg.world, arm), cloud, root, states)
        assert g_one == g_arm, "the reach stage over the cores changed a count"
        out[f"tree_{tag}_arm_cold_s"] = round(dt_cold, 3)
        out[f"tree_{tag}_arm_cold_one_process_s"] = round(dt_one, 3)
        out[f"tree_{tag}_arm_warm_s"] = round(dt_warm, 3)
        out[f"tree_{tag}_graspable_nodes_arm"] = int(sum(x > 0 for x in g_arm))
        out[f"tree_{tag}_grasps_arm"] = int(sum(g_arm))
        out[f"tree_{tag}_reach_queries"] = int(q1)
        out[f"tree_{tag}_reach_memo_hit_rate"] = round(h1 / max(q1, 1), 3)

    with ArmModel(cfg.world) as arm:
        eva = GraspEvaluator(cfg.world, arm)
        # --- with the arm: per state, cold memo (first time) and warm (second time)
        cold, warm, counts_arm = [], [], []
        for _, _, _, _, c, s in scenes:
            t = time.perf_counter()
            r = eva.evaluate(c, state=s)
            cold.append(time.perf_counter() - t)
            counts_arm.append(r.count)
        for _, _, _, _, c, s in scenes:
            t = time.perf_counter()
            eva.evaluate(c, state=s)
            warm.append(time.perf_counter() - t)
        out["arm_cold_ms_mean"] = round(1000 * statistics.mean(cold), 1)
        out["arm_cold_ms_max"] = round(1000 * max(cold), 1)
        out["arm_warm_ms_mean"] = round(1000 * statistics.mean(warm), 3)
        out["graspable_fraction_arm"] = round(float(np.mean(np.array(counts_arm) > 0)), 3)
        q0 = eva.stats["reach_queries"]
        h0 = eva.stats["reach_memo_hits"]
        out["d1_reach_memo_hit_rate"] = round(h0 / max(q0, 1), 3)
        # --- with the final motion plan: evaluate + confirm (RRT-Connect) on graspable states
        t_conf, ok = [], 0
        graspable = [sc for sc, n in zip(scenes, counts_arm, strict=True) if n > 0][:8]
        for _, _, _, _, c, s in graspable:
            t = time.perf_counter()
            r = eva.evaluate(c, state=s)
            found = eva.confirm(r, timeout=2.0)
            t_conf.append(time.perf_counter() - t)
            ok += found is not None
        out["with_plan_s_mean"] = round(statistics.mean(t_conf), 3) if t_conf else 0.0
        out["with_plan_s_max"] = round(max(t_conf), 3) if t_conf else 0.0
        out["confirmed"] = ok
        out["confirm_tried"] = len(t_conf)
    out["reach_workers"] = REACH_WORKERS
    out["target_no_arm_ms"] = 2.0
    out["target_tree_cold_s"] = 0.3
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k}: {v}")
