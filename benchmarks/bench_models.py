"""Action-model training and prediction times on a D1-sized set (600 trials, 10 actions).

Targets (2 cores): GP training on D1 under 10 s; 111 predictions with confidences (the planner's
depth-2 tree: 1 root state x 10 actions, then 10 children x 10 actions) under 20 ms. Uses
``datasets/d1.mcap`` (``make reproduce`` collects it), collecting D1 into a temporary file first
when it is missing or unreadable.

Run alone: ``python benchmarks/bench_models.py`` (or ``make bench``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def _d1() -> pd.DataFrame:
    import tempfile

    from toolgrasp_cli.collect import collect
    from toolgrasp_cli.dataset import load_trials
    from toolgrasp_cli.dataset.mcap_io import DatasetError

    path = ROOT / "datasets" / "d1.mcap"
    if path.is_file():
        try:
            return load_trials(path)
        except DatasetError:
            pass
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "d1.mcap"
        collect("d1", out, config_dir=ROOT / "configs", workers=2)
        return load_trials(out)


def _best_of(fn: Callable[[], object], repeat: int) -> float:
    """Best wall time of ``repeat`` calls (seconds): the least disturbed by other processes.

    Training times are best of two: on a shared 2-core machine a single GP fit of D1 was measured
    anywhere from 3.6 s to 47 s depending on what else ran.
    """
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run() -> dict[str, float]:
    from toolgrasp_cli.models import ActionModel, effects_from_frame

    df = _d1()
    ok = df[df["status"] == "ok"]
    states, _ = effects_from_frame(ok)
    rng = np.random.default_rng(0)
    root = states[rng.integers(len(states), size=1)]
    children = states[rng.integers(len(states), size=10)]
    batch = states[rng.integers(len(states), size=111)]
    out: dict[str, float] = {"trials": float(len(df))}
    out["ok_trials"] = float(len(ok))
    for kind in ("gp", "linear", "et_box"):
        model = ActionModel(kind, 0)
        out[f"{kind}_train_s"] = round(_best_of(partial(model.fit, df), 2), 3)
        acts = model.actions_

        def tree(m: ActionModel = model, acts: tuple[str, ...] = acts) -> None:
            for a in acts:
                m.predict(a, root)
            for a in acts:
                m.predict(a, children)

        def one(m: ActionModel = model) -> None:
            m.predict("a1", batch)

        def ten(m: ActionModel = model, acts: tuple[str, ...] = acts) -> None:
            for a in acts:
                m.predict(a, batch)

        out[f"{kind}_plan_tree_110_ms"] = round(1e3 * _best_of(tree, 20), 2)
        out[f"{kind}_predict_111_one_action_ms"] = round(1e3 * _best_of(one, 20), 2)
        out[f"{kind}_predict_111_ten_actions_ms"] = round(1e3 * _best_of(ten, 10), 2)
    two = ActionModel("gp", 0, n_jobs=2)
    out["gp_train_2_jobs_s"] = round(_best_of(partial(two.fit, df), 2), 3)
    out["target_gp_train_s"] = 10.0
    out["target_predict_111_ms"] = 20.0
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
