"""Run every benchmark and write their figures to one JSON file (``make bench``).

Each ``benchmarks/bench_*.py`` module exposes ``run() -> dict[str, float]``; this collects them
with the machine's facts, so figures from different machines are never compared blind. Each
benchmark's figures carry ``reference``: the seconds of three fixed workloads timed just before it
ran (:func:`reference`), which tell how fast the machine was then.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import json
import os
import platform
import sys
import time
import timeit
from collections.abc import Callable
from pathlib import Path

HERE = Path(__file__).resolve().parent
LIBRARIES = ("numpy", "scipy", "scikit-learn", "pybullet", "pandas", "joblib", "ompl")
"""The installed versions recorded with the figures: a fresh install may bring other ones, and
figures (and results) of different versions are not compared blind either."""


def _versions() -> dict[str, str]:
    out = {}
    for name in LIBRARIES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def reference(repeats: int = 3) -> dict[str, float]:
    """Seconds (best of ``repeats``) of three fixed workloads of the kinds the benchmarks spend
    their time on: the interpreter (a loop of 5 million additions), numpy on small arrays (10,000
    stacked 4 x 4 products of 200, as the arm's IK does) and PyBullet's collision queries (20,000
    ``getClosestPoints`` between two boxes, DIRECT mode).

    Why: the shared 2-core machines of this project run the same code 1.3-2.5 times slower from
    one session to the next (and within one), and a figure is only comparable with one
    measured where these took about as long. They are not used to scale any figure.
    """
    import numpy as np
    import pybullet as pb

    def best(work: Callable[[], object]) -> float:
        return round(min(timeit.repeat(work, number=1, repeat=repeats)), 4)

    def loop() -> int:
        total = 0
        for i in range(5_000_000):
            total += i
        return total

    a = np.random.default_rng(0).random((200, 4, 4))

    def small_arrays() -> None:
        for _ in range(10_000):
            a @ a

    cid = pb.connect(pb.DIRECT)
    try:
        shape = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=[0.05, 0.05, 0.05], physicsClientId=cid
        )
        one = pb.createMultiBody(0, shape, basePosition=[0, 0, 0], physicsClientId=cid)
        two = pb.createMultiBody(0, shape, basePosition=[0.12, 0, 0], physicsClientId=cid)

        def queries() -> None:
            for _ in range(20_000):
                pb.getClosestPoints(one, two, 0.05, physicsClientId=cid)

        return {"python_s": best(loop), "numpy_s": best(small_arrays), "pybullet_s": best(queries)}
    finally:
        pb.disconnect(cid)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=HERE / "results.json")
    ap.add_argument(
        "--only", default="", help="comma-separated benchmark names (collect, grasping, ...)"
    )
    args = ap.parse_args()
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    results: dict[str, object] = {
        "machine": {
            "cpus": os.cpu_count(),
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "libraries": _versions(),
        },
        "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    previous = json.loads(args.out.read_text()) if args.out.exists() else {}
    for path in sorted(HERE.glob("bench_*.py")):
        name = path.stem.removeprefix("bench_")
        if only and name not in only:
            if name in previous:
                results[name] = previous[name]
            continue
        spec = importlib.util.spec_from_file_location(path.stem, path)
        assert spec and spec.loader
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        print(f"[bench] {name} ...", flush=True)
        ref = reference()
        t0 = time.perf_counter()
        figures = mod.run()
        figures["bench_wall_s"] = round(time.perf_counter() - t0, 3)
        figures["reference"] = ref
        results[name] = figures
        for k, v in figures.items():
            print(f"  {k}: {v}")
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"[bench] figures written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
