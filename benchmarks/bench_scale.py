"""Learning at scale: training on r10k, predictions with uncertainty, and ``p_grasp`` trees.

Targets (issue 'learning at scale', 2 cores): the chosen kind trains on r10k in at most 60 s;
111 predictions with uncertainty in at most 5 ms; ``p_grasp`` of a 111-node tree in at most
0.5 s (measured warm, the memo of the arm's answers filled by the same tree before, and cold,
the first tree of a fresh executor; as the planner ranks by it, and with every node's
estimate; warm also in CPU time, the best of three). Uses ``datasets/r10k.mcap`` (``make
scale`` collects it; 10,000 trials take too long to collect inside a benchmark, so without it
the training figures are skipped) and ``datasets/d1.mcap`` for the trees' start states.

Run alone: ``python benchmarks/bench_scale.py`` (or ``make bench``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def run() -> dict[str, float]:
    from toolgrasp_cli.dataset import load_trials
    from toolgrasp_cli.models import ActionModel, effects_from_frame

    out: dict[str, float] = {}
    path = ROOT / "datasets" / "r10k.mcap"
    if not path.is_file():
        return {"skipped_no_r10k": 1.0}
    df = load_trials(path)
    out["trials"] = float(len(df))
    models = {}
    for kind in ("et_box", "linear", "gp"):
        t0 = time.perf_counter()
        models[kind] = ActionModel(kind, 0, actions="available", n_jobs=2).fit(df)
        out[f"{kind}_train_s"] = round(time.perf_counter() - t0, 2)
    ok = df[df["status"] == "ok"]
    states, _ = effects_from_frame(ok)
    batch = states[np.random.default_rng(0).integers(len(states), size=111)]
    for kind, m in models.items():

        def tree_of_predictions(m: ActionModel = m) -> None:  # a depth-2 tree: 1 + 10 per action
            for a in m.actions_:
                m.predict(a, batch[: 1 + 10 * (a != m.actions_[0])])

        tree_of_predictions()  # warm: the first pass pages the model's arrays in
        best = float("inf")
        for _ in range(50):
            t0 = time.perf_counter()
            tree_of_predictions()
            best = min(best, time.perf_counter() - t0)
        out[f"{kind}_111_predictions_ms"] = round(best * 1e3, 3)
    out |= _p_grasp_trees(models["et_box"])
    return out


def _p_grasp_trees(model: object) -> dict[str, float]:
    """Depth-2 trees with and without ``p_grasp`` (16 samples a node) on three D1 starts: the
    first ``p_grasp`` tree of a fresh executor (cold: what one ``toolgrasp plan --metric
    p_grasp`` pays), then each tree again with the memo warm. ``p_grasp`` trees as the planner
    expands them (every sample graded only where it decides the best node, ``p_grasp_top=1``)
    and with every node's estimate (``full``)."""
    from toolgrasp_cli.config import load_config
    from toolgrasp_cli.execution import Executor, placement_at

    cfg = load_config(ROOT / "configs")
    starts = [
        ("book", 0.10, 0.0, 0.0),
        ("crayons", 0.24, 0.0, 45.0),
        ("cat_food", 0.17, 0.06, 90.0),
    ]
    runs: dict[str, list[float]] = {"plain": [], "best": [], "full": [], "cold": []}
    cpu: dict[str, list[float]] = {"plain": [], "best": []}
    nodes: list[int] = []
    for obj, x, y, th in starts:
        with Executor(cfg, model, depth=2) as ex:  # type: ignore[arg-type]
            per = ex.place(placement_at(cfg, obj, x, y, th), 0)
            assert per.state is not None
            t0 = time.perf_counter()
            ex.planner.expand(per.state, per.cloud, 2, grasp_samples=16, p_grasp_top=1)
            runs["cold"].append(time.perf_counter() - t0)
            for samples, top, into in ((0, None, "plain"), (16, 1, "best"), (16, None, "full")):
                ex.planner.expand(per.state, per.cloud, 2, grasp_samples=samples)  # warm memo
                t0 = time.perf_counter()
                tree = ex.planner.expand(
                    per.state, per.cloud, 2, grasp_samples=samples, p_grasp_top=top
                )
                runs[into].append(time.perf_counter() - t0)
            # CPU time, the best of three warm trees, plain and p_grasp alternated: steadier
            # than wall time where other jobs, or the host, take the cores for a while
            best_cpu = {"plain": np.inf, "best": np.inf}
            for _ in range(3):
                for samples, top, into in ((0, None, "plain"), (16, 1, "best")):
                    c0 = time.process_time()
                    ex.planner.expand(
                        per.state, per.cloud, 2, grasp_samples=samples, p_grasp_top=top
                    )
                    best_cpu[into] = min(best_cpu[into], time.process_time() - c0)
            for into, v in best_cpu.items():
                cpu[into].append(float(v))
            nodes.append(len(tree.nodes))
    plain, best, full = runs["plain"], runs["best"], runs["full"]
    cpu_extra = [b - a for a, b in zip(cpu["plain"], cpu["best"], strict=True)]
    return {
        "tree_warm_cpu_s_max": round(max(cpu["plain"]), 3),
        "tree_p_grasp_16_warm_cpu_s_max": round(max(cpu["best"]), 3),
        "p_grasp_extra_cpu_s_max": round(max(cpu_extra), 3),
        "tree_nodes_mean": float(np.mean(nodes)),
        "tree_warm_s_max": round(max(plain), 3),
        "tree_p_grasp_16_warm_s_max": round(max(best), 3),
        "tree_p_grasp_16_cold_s_max": round(max(runs["cold"]), 3),
        "tree_p_grasp_16_cold_s_median": round(float(np.median(runs["cold"])), 3),
        "p_grasp_extra_s_max": round(max(b - a for a, b in zip(plain, best, strict=True)), 3),
        "tree_p_grasp_16_full_warm_s_max": round(max(full), 3),
        "p_grasp_full_extra_s_max": round(max(b - a for a, b in zip(plain, full, strict=True)), 3),
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
