"""Learning at scale: grasp-prediction accuracy and rescue success against the training-set size.

Models of one kind are trained on growing prefixes of a random-configuration dataset (the first
``m`` sampled poses of every object, all their trials: a Sobol prefix is itself spread over the
cell), and each is judged as the full-size model is: grasp-prediction accuracy on a held-out
random-configuration dataset next to the 'no change' baseline, and ``evaluate rescue`` on the
benchmark's configurations (which no sampled grid contains).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from toolgrasp_cli.config import ConfigError
from toolgrasp_cli.progress import worker_count

__all__ = ["learning_curve", "prefix_by_size"]


def prefix_by_size(df: pd.DataFrame, size: int) -> pd.DataFrame:
    """The trials of the first poses of every object (by their ``position`` index) such that
    the total is the smallest at least ``size`` (all of ``df`` when it is smaller)."""
    if size >= len(df):
        return df
    objects = df["object"].astype(str)
    n_objects = objects.nunique()
    positions = df["position"].to_numpy()
    per_pose = len(df) / max(1, len(df.groupby(["object", "position"])))
    m = max(1, math.ceil(size / (per_pose * n_objects)))
    while True:
        sub = df[positions < m]
        if len(sub) >= size or len(sub) == len(df):
            return sub
        m += 1


def learning_curve(
    train: pd.DataFrame,
    sizes: Sequence[int],
    out_dir: Path,
    *,
    kind: str,
    seed: int,
    accuracy_of: Callable[[pd.DataFrame], dict[str, Any]],
    rescue_of: Callable[[Path], dict[str, Any]] | None,
    train_paths: Sequence[Path] = (),
) -> dict[str, Any]:
    """For each prefix size of ``train``: ``accuracy_of(train_prefix)`` (a summary row of
    grasp-prediction accuracy on the held-out data, from a ``kind`` model it trains) and, unless
    ``rescue_of`` is None, ``rescue_of(model_path)`` (a rescue summary) with a ``kind`` model
    trained here and saved under ``out_dir/models`` (the rescue workers load it from a file).
    Writes ``learning_curve.csv``, ``.json``, ``.md`` and ``.png``."""
    from toolgrasp_cli.models import ActionModel, save_model

    if not sizes or any(n < 1 for n in sizes):
        raise ConfigError(f"--sizes: need positive training-set sizes, got {list(sizes)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in sorted(set(sizes)):
        sub = prefix_by_size(train, n)
        acc = accuracy_of(sub)
        row: dict[str, Any] = {
            "size": n,
            "trials": len(sub),
            "test_trials": int(acc["n"]),
            "accuracy": acc["accuracy"],
            "baseline": acc["baseline_same_as_before"],
            "precision": acc["precision"],
            "recall": acc["recall"],
        }
        if rescue_of is not None:
            (out_dir / "models").mkdir(exist_ok=True)
            path = save_model(
                ActionModel(kind, seed, actions="available").fit(sub),
                out_dir / "models" / f"{kind}-{len(sub)}.skops",
                dataset_paths=train_paths,
                extra={"training_prefix_trials": len(sub)},
            )
            r = rescue_of(path)
            row |= {
                "ungraspable": r["ungraspable"],
                "oracle_rescued": r["oracle_rescued"],
                "planner_rescued": r["planner_rescued"],
                "planner_open_loop_rescued": r["planner_open_loop_rescued"],
                "a8_rescued": r["a8_rescued"],
                "planner_over_oracle": r["planner_over_oracle"],
            }
        rows.append(row)
    table = pd.DataFrame(rows)
    table.to_csv(out_dir / "learning_curve.csv", index=False)
    result = {"kind": kind, "seed": seed, "rows": rows}
    (out_dir / "learning_curve.json").write_text(json.dumps(result, indent=1, default=float))
    _figure(table, out_dir / "learning_curve.png", kind)
    (out_dir / "learning_curve.md").write_text(_markdown(table, kind))
    return result


def _figure(table: pd.DataFrame, path: Path, kind: str) -> None:
    has_rescue = "planner_over_oracle" in table
    fig, axes = plt.subplots(1, 2 if has_rescue else 1, figsize=(10 if has_rescue else 5, 3.6))
    ax0 = np.atleast_1d(axes)[0]
    x = table["trials"].to_numpy()
    ax0.plot(x, 100 * table["accuracy"], "o-", label=f"{kind}")
    ax0.plot(x, 100 * table["baseline"], "k--", lw=1, label="no change")
    ax0.set_xscale("log")
    ax0.set_xlabel("training trials")
    ax0.set_ylabel("grasp-prediction accuracy, held out (%)")
    ax0.legend(fontsize=8)
    if has_rescue:
        ax1 = np.atleast_1d(axes)[1]
        share = table["planner_over_oracle"].astype(float).to_numpy()
        ax1.plot(x, 100 * share, "o-", label="planner / oracle (re-planning)")
        ol = table["planner_open_loop_rescued"] / table["oracle_rescued"].replace(0, np.nan)
        ax1.plot(x, 100 * ol, "s-", label="open loop / oracle")
        a8 = table["a8_rescued"] / table["oracle_rescued"].replace(0, np.nan)
        ax1.plot(x, 100 * a8, "k--", lw=1, label="always a8 / oracle")
        ax1.set_xscale("log")
        ax1.set_ylim(0, 105)
        ax1.set_xlabel("training trials")
        ax1.set_ylabel("rescued, share of the oracle's (%)")
        ax1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _markdown(table: pd.DataFrame, kind: str) -> str:
    lines = [
        f"# Learning curve ({kind})\n",
        "Models trained on the first poses of every object of the random-configuration "
        "dataset; accuracy on the held-out random configurations, rescue on the benchmark's "
        "(`evaluate rescue`).\n",
        "![learning curve](learning_curve.png)\n",
        table.to_markdown(index=False, floatfmt=".3f"),
    ]
    return "\n".join(lines) + "\n"


def run_learning_curve(
    train_paths: Sequence[Path],
    test_paths: Sequence[Path],
    out_dir: Path,
    *,
    sizes: Sequence[int],
    kind: str,
    seed: int = 0,
    rescue_n: int = 0,
    workers: int | None = None,
    config_dir: Path = Path("configs"),
) -> dict[str, Any]:
    """CLI entry: load the datasets and clouds, build the grasp evaluator with the arm, and run
    :func:`learning_curve` (``rescue_n`` configurations of ``evaluate rescue`` per size; 0:
    accuracy only)."""
    from toolgrasp_cli.analysis.accuracy import accuracy_row, cloud_grasp_predictor
    from toolgrasp_cli.analysis.rescue import prepare_rescue, run_rescue
    from toolgrasp_cli.config import load_config
    from toolgrasp_cli.dataset import load_trials
    from toolgrasp_cli.dataset.table import load_trials_and_clouds, require_grasp_labels
    from toolgrasp_cli.grasping import GraspEvaluator
    from toolgrasp_cli.world.robot import ArmModel

    cfg = load_config(config_dir)
    train = load_trials(list(train_paths))
    test, clouds = load_trials_and_clouds(list(test_paths))
    require_grasp_labels(test, ", ".join(map(str, test_paths)), "evaluate learning-curve")

    def rescue_of(path: Path) -> dict[str, Any]:
        confs = prepare_rescue(path, n=rescue_n, seed=seed, config_dir=config_dir)
        return run_rescue(
            path,
            out_dir / f"rescue-{path.stem}",
            confs,
            seed=seed,
            workers=workers,
            config_dir=config_dir,
        )

    with ArmModel(cfg.world) as arm:
        grader = GraspEvaluator(cfg.world, arm)
        predict = cloud_grasp_predictor(grader, clouds, worker_count(workers))
        return learning_curve(
            train,
            sizes,
            out_dir,
            kind=kind,
            seed=seed,
            accuracy_of=lambda sub: accuracy_row(
                sub, test, kind, predict, seed, n_jobs=-1 if workers is None else workers
            ),
            rescue_of=rescue_of if rescue_n > 0 else None,
            train_paths=train_paths,
        )
