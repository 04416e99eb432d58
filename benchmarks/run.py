"""Run every benchmark and write their figures to one JSON file (``make bench``).

Each ``benchmarks/bench_*.py`` module exposes ``run() -> dict[str, float]``; this collects them
with the machine's facts, so figures from different machines are never compared blind.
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
        t0 = time.perf_counter()
        figures = mod.run()
        figures["bench_wall_s"] = round(time.perf_counter() - t0, 3)
        results[name] = figures
        for k, v in figures.items():
            print(f"  {k}: {v}")
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"[bench] figures written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
