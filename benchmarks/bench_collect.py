"""Collection throughput on D1 (issue 2): the collection vs the same trials without camera and
logging.

Three kinds of run of the same 600 trials on the same workers:

- ``physics``: build, settle, the availability check (arm kinematics) and the action, as the
  full run decided it; no camera, no perception, no grasp labels, no logging.
- ``dynamics``: ``toolgrasp collect`` without grasp labels, so physics plus perception (two
  rendered, noisy depth frames each) plus logging to MCAP; the issue's target is on its ratio
  to ``physics``.
- ``full``: ``toolgrasp collect`` as ``make reproduce`` runs it, with the grasp labels of both
  states (issue 3); its ratio is reported beside.

Targets: D1 collected in under 90 s on 2 cores; perception and logging at most 25 % over physics.

Both the wall-clock ratio (throughputs, as the issue states it) and the CPU-seconds ratio (all
processes: driver and workers) are reported. On a shared virtual machine a pair of wall-clock
runs varies by several percent either way; CPU seconds measure the cost itself. The runs come
in pairs, in alternating order; ``overhead_ratio`` is the ratio of the median times (of the
throughputs), ``overhead_ratio_pair_median`` the median of the pairs' ratios, and every pair's
ratio is listed.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


REPEATS = 7
"""Runs of ``dynamics`` and ``physics`` each, interleaved; medians are reported, and every pair's
ratio (one pair's ratio varied from 1.13 to 1.33 on this shared machine within one benchmark)."""


def _cpu_seconds() -> dict[int, float]:
    """User + system CPU seconds of this process and each of its (worker) processes, by pid."""
    import psutil

    me = psutil.Process()
    t = me.cpu_times()
    out = {me.pid: t.user + t.system}
    for child in me.children(recursive=True):
        try:
            c = child.cpu_times()
        except psutil.NoSuchProcess:
            continue
        out[child.pid] = c.user + c.system
    return out


def _cpu_since(before: dict[int, float]) -> float:
    """CPU seconds spent since ``before`` by this process and its workers (new ones from 0)."""
    return sum(v - before.get(pid, 0.0) for pid, v in _cpu_seconds().items())


def run() -> dict[str, object]:
    import statistics

    from joblib import Parallel, delayed

    from toolgrasp_cli.collect import collect, default_chunk_size, plan_trials
    from toolgrasp_cli.dataset import load_trials
    from toolgrasp_cli.trials import chunks, run_chunk_physics

    workers = min(2, os.cpu_count() or 1)
    configs = ROOT / "configs"
    cfg, grid, _, specs = plan_trials("d1", configs)
    size = default_chunk_size(len(specs), workers)  # the same tasks as the collection's
    dyn, phys, dyn_cpu, phys_cpu = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "d1.mcap"
        t0 = time.perf_counter()
        res = collect("d1", out, config_dir=configs, workers=workers, seed=0)
        full_s = time.perf_counter() - t0
        df = load_trials(out)
        size_mb = out.stat().st_size / 1e6
        acted = dict(zip(df["trial_id"], df["status"] != "unavailable", strict=True))
        tasks = [
            delayed(run_chunk_physics)(cfg, grid, c, 0, [acted[s.trial_id] for s in c])
            for c in chunks(specs, size)
        ]
        sim_s = 0.0

        def dynamics(k: int) -> None:
            out2 = Path(tmp) / f"d1-dynamics-{k}.mcap"
            cpu, t0 = _cpu_seconds(), time.perf_counter()
            collect("d1", out2, config_dir=configs, workers=workers, seed=0, grasp_labels=False)
            dyn.append(time.perf_counter() - t0)
            dyn_cpu.append(_cpu_since(cpu))

        def physics() -> None:
            nonlocal sim_s
            cpu, t1 = _cpu_seconds(), time.perf_counter()
            sim_s = sum(Parallel(n_jobs=workers)(tasks))
            phys.append(time.perf_counter() - t1)
            phys_cpu.append(_cpu_since(cpu))

        for k in range(REPEATS):  # pairs in alternating order: a drift favours neither run
            if k % 2 == 0:
                dynamics(k)
                physics()
            else:
                physics()
                dynamics(k)
    n = res.ran
    dyn_s, physics_s = statistics.median(dyn), statistics.median(phys)
    ratios = [d / p for d, p in zip(dyn, phys, strict=True)]
    cpu_ratios = [d / p for d, p in zip(dyn_cpu, phys_cpu, strict=True)]
    return {
        "workers": workers,
        "d1_trials": n,
        "d1_collect_s": round(full_s, 2),
        "d1_trials_per_s": round(n / full_s, 2),
        "d1_collect_no_grasp_labels_s": round(dyn_s, 2),
        "physics_only_s": round(physics_s, 2),
        "physics_only_trials_per_s": round(n / physics_s, 2),
        "overhead_ratio": round(dyn_s / physics_s, 3),
        "overhead_ratio_pair_median": round(statistics.median(ratios), 3),
        "overhead_ratio_min": round(min(ratios), 3),
        "overhead_ratio_max": round(max(ratios), 3),
        "overhead_ratio_with_grasp_labels": round(full_s / physics_s, 3),
        "d1_collect_no_grasp_labels_cpu_s": round(statistics.median(dyn_cpu), 2),
        "physics_only_cpu_s": round(statistics.median(phys_cpu), 2),
        "overhead_cpu_ratio": round(statistics.median(dyn_cpu) / statistics.median(phys_cpu), 3),
        "overhead_cpu_ratio_pair_median": round(statistics.median(cpu_ratios), 3),
        "overhead_cpu_ratio_min": round(min(cpu_ratios), 3),
        "overhead_cpu_ratio_max": round(max(cpu_ratios), 3),
        "overhead_ratio_runs": [round(r, 3) for r in ratios],
        "overhead_cpu_ratio_runs": [round(r, 3) for r in cpu_ratios],
        "repeats": REPEATS,
        "simulated_s": round(sim_s, 1),
        "dataset_mb": round(size_mb, 1),
        "target_collect_s": 90.0,
        "target_overhead_ratio": 1.25,
    }
