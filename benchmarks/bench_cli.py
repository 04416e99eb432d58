"""Latency of ``toolgrasp plan`` as a user waits for it: the whole process, start-up included.

Depth 2, without ``--execute``, for the README's two examples. Each run is a fresh process
(``python -m toolgrasp_cli.cli plan ...``, the code of this checkout); the figures are the median
wall time of the process, the tree's own time as the command prints it, and their difference
(imports, config, model load, world, perception). Target (issue 14): 2 s for the process. The
model is the GP trained on D1 (``models/gp-d1.skops`` from ``make reproduce``, trained here from
``datasets/d1.mcap`` into a temporary folder if missing).
"""

from __future__ import annotations

import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNS = 5
CASES = {
    "book": ["--object", "book", "--x", "0.12", "--y", "0.0", "--theta-deg", "20"],
    "crayons_d2_0": ["--config", "d2:crayons:0"],
}


def _toolgrasp(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "toolgrasp_cli.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        check=True,
    )


def _model(tmp: Path) -> Path:
    path = ROOT / "models" / "gp-d1.skops"
    if path.is_file():
        return path
    out = tmp / "gp-d1.skops"
    _toolgrasp("train", str(ROOT / "datasets" / "d1.mcap"), "--kind", "gp", "--out", str(out))
    return out


def run() -> dict[str, float]:
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        model = _model(Path(tmp))
        for name, args in CASES.items():
            cmd = ["plan", "--model", str(model), *args]
            _toolgrasp(*cmd)  # warm-up: the OS file cache, compiled bytecode
            walls, trees = [], []
            for _ in range(RUNS):
                t0 = time.perf_counter()
                res = _toolgrasp(*cmd)
                walls.append(time.perf_counter() - t0)
                found = re.search(r"nodes, g\(now\)=\d+, ([\d.]+) s", res.stdout)
                trees.append(float(found.group(1)) if found else float("nan"))
            out[f"plan_{name}_wall_s_median"] = round(statistics.median(walls), 3)
            out[f"plan_{name}_wall_s_max"] = round(max(walls), 3)
            out[f"plan_{name}_tree_s_median"] = round(statistics.median(trees), 3)
            out[f"plan_{name}_startup_s_median"] = round(
                statistics.median(w - t for w, t in zip(walls, trees, strict=True)), 3
            )
    out["target_wall_s"] = 2.0
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k}: {v}")
