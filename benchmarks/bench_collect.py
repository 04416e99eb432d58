"""Collection throughput on D1 (issue 2): the whole pipeline vs the same trials' physics alone.

Targets: D1 (600 trials) in under 90 s on 2 cores; perception, grasp labels and logging at most
25 % over physics alone.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run() -> dict[str, float]:
    from joblib import Parallel, delayed

    from toolgrasp_cli.collect import collect, plan_trials
    from toolgrasp_cli.dataset import load_trials
    from toolgrasp_cli.trials import chunks, run_chunk_physics

    workers = min(2, os.cpu_count() or 1)
    configs = ROOT / "configs"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "d1.mcap"
        t0 = time.perf_counter()
        res = collect("d1", out, config_dir=configs, workers=workers, seed=0)
        full_s = time.perf_counter() - t0
        df = load_trials(out)
        size_mb = out.stat().st_size / 1e6
    acted = dict(zip(df["trial_id"], df["status"] != "unavailable", strict=True))
    cfg, grid, _, specs = plan_trials("d1", configs)
    size = max(1, len(specs) // (workers * 6))
    tasks = [
        delayed(run_chunk_physics)(cfg, grid, c, 0, [acted[s.trial_id] for s in c])
        for c in chunks(specs, size)
    ]
    t1 = time.perf_counter()
    sim_s = sum(Parallel(n_jobs=workers)(tasks))
    physics_s = time.perf_counter() - t1
    n = res.ran
    return {
        "workers": workers,
        "d1_trials": n,
        "d1_collect_s": round(full_s, 2),
        "d1_trials_per_s": round(n / full_s, 2),
        "physics_only_s": round(physics_s, 2),
        "physics_only_trials_per_s": round(n / physics_s, 2),
        "overhead_ratio": round(full_s / physics_s, 3),
        "simulated_s": round(sim_s, 1),
        "dataset_mb": round(size_mb, 1),
        "target_collect_s": 90.0,
        "target_overhead_ratio": 1.25,
    }
