"""Parameterized planning: trees whose actions' parameters are chosen, at depth 1 and 2.

Targets (issue 'parameterized tool actions', 2 cores): depth 1 in at most 0.5 s and depth 2 in
at most 3 s per configuration. Uses ``models/et_box-r10k-params.skops`` (``make params`` trains
it; without it the figures are skipped) on the first 15 configurations of the rescue benchmark
(seed 0, three per object): each start is placed and perceived, then expanded at depth 1 and 2
with the grasp evaluator's memo cleared before each tree (a new configuration's cost), and at
depth 2 once more with the memo warm. The fixed-action tree of the same model is timed beside.

Run alone: ``python benchmarks/bench_params.py`` (or ``make bench``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def run() -> dict[str, float]:
    from threadpoolctl import threadpool_limits

    from toolgrasp_cli.config import load_config
    from toolgrasp_cli.execution import Executor
    from toolgrasp_cli.predictor import load_predictor
    from toolgrasp_cli.rescue import draw_configurations

    path = ROOT / "models" / "et_box-r10k-params.skops"
    if not path.is_file():
        return {"skipped_no_model": 1.0}
    cfg = load_config(ROOT / "configs")
    t0 = time.perf_counter()
    model = load_predictor(path)
    out: dict[str, float] = {"model_load_s": round(time.perf_counter() - t0, 2)}
    times: dict[str, list[float]] = {"fixed_d2": [], "param_d1": [], "param_d2": [], "warm_d2": []}
    nodes: list[int] = []
    with threadpool_limits(1), Executor(cfg, model, depth=2, parameterized=True) as ex:
        assert ex.param_planner is not None
        for conf in draw_configurations(cfg, 15, 0):
            per = ex.place(conf.placement(cfg), 0)
            if per.state is None:
                continue
            for key, planner, depth in (
                ("fixed_d2", ex.planner, 2),
                ("param_d1", ex.param_planner, 1),
                ("param_d2", ex.param_planner, 2),
            ):
                ex.session.grasps.clear_memo()
                t1 = time.perf_counter()
                tree = planner.expand(per.state, per.cloud, depth)
                times[key].append(time.perf_counter() - t1)
            nodes.append(len(tree.nodes))
            t1 = time.perf_counter()
            ex.param_planner.expand(per.state, per.cloud, 2)
            times["warm_d2"].append(time.perf_counter() - t1)
    for key, v in times.items():
        out[f"{key}_s_median"] = round(float(np.median(v)), 3)
        out[f"{key}_s_max"] = round(float(np.max(v)), 3)
    out["configurations"] = float(len(nodes))
    out["param_d2_nodes_mean"] = round(float(np.mean(nodes)), 1)
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
