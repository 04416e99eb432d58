"""The rescue benchmark's driver and report (``toolgrasp evaluate rescue``): draws the
configurations, runs them in parallel worker processes (each with its own world and model), and
writes ``rescue.csv``, ``timings.csv``, ``summary.json``, ``rescue.png`` and ``rescue.md``.

The science (draws, oracle, baselines, one configuration) lives in :mod:`toolgrasp_cli.rescue`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

from toolgrasp_cli.analysis.markdown import markdown_table
from toolgrasp_cli.config import ConfigError, load_config
from toolgrasp_cli.execution import check_model_actions, check_model_parameters
from toolgrasp_cli.planning import Metric
from toolgrasp_cli.progress import task_chunks, worker_count
from toolgrasp_cli.rescue import (
    PARAM_COLUMNS,
    RANDOM_SEEDS,
    RESCUE_COLUMNS,
    ConfigurationResult,
    RescueConfiguration,
    draw_configurations,
    run_chunk,
)

SUMMARY_KEYS = (
    "n",
    "ungraspable",
    "oracle_rescued",
    "planner_rescued",
    "planner_open_loop_rescued",
    "a8_rescued",
    "random_rescued",
    "planner_over_oracle",
    "seconds_per_configuration",
    "wall_seconds",
    "workers",
    "depth",
    "seed",
    "metric",
    "physical_grasps",
    "grasp_precision",
    "sequences_executed",
    "planner_inconsistent",
    "planner_after_failed_grasp",
    "planner_rescued_after_failed_grasp",
    "parameterized",
)
"""The keys of ``summary.json`` (docs/design.md, "Rescue benchmark", says what each means); a
parameterized run adds :data:`PARAM_SUMMARY_KEYS`."""
PARAM_SUMMARY_KEYS = (
    "param_planner_rescued",
    "param_planner_open_loop_rescued",
    "param_over_oracle",
    "param_beyond_oracle",
    "param_missed_fixed",
    "both_rescued",
    "fixed_steps_mean",
    "param_steps_mean",
)

CATEGORIES = (
    ("start graspable", "#4c9f70"),
    ("rescued by the planner", "#3b75af"),
    ("rescuable only by the oracle", "#f2a541"),
    ("unrescuable", "#c44e52"),
)


def prepare_rescue(
    model_path: Path,
    *,
    n: int,
    seed: int = 0,
    objects: Sequence[str] = (),
    depth: int = 2,
    config_dir: Path = Path("configs"),
    parameterized: bool = False,
) -> list[RescueConfiguration]:
    """Check everything (config, options, model file and its actions) before any simulation and
    draw the configurations; raises :class:`ConfigError` (or the model's errors), one line."""
    from toolgrasp_cli.predictor import load_predictor

    if not 1 <= depth <= 3:
        raise ConfigError(f"--depth: must be 1, 2 or 3 (the oracle executes 10^depth), not {depth}")
    cfg = load_config(config_dir)
    confs = draw_configurations(cfg, n, seed, objects)
    model = load_predictor(model_path)
    try:
        check_model_actions(cfg, model)
    except ConfigError as e:
        raise ConfigError(f"{model_path}: {e}") from None
    if parameterized:
        check_model_parameters(model, str(model_path))
    return confs


def run_rescue(
    model_path: Path,
    out_dir: Path,
    confs: Sequence[RescueConfiguration],
    *,
    seed: int = 0,
    depth: int = 2,
    workers: int | None = None,
    config_dir: Path = Path("configs"),
    verify: bool = True,
    metric: Metric = "u",
    parameterized: bool = False,
    on_progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run the benchmark on the configurations :func:`prepare_rescue` drew (each worker
    process builds its own world and loads its own model) and write the outputs to
    ``out_dir``; returns the summary. ``parameterized``: the parameterized planner runs beside
    the fixed-action one (the same model at its nominal parameters)."""
    from joblib import Parallel, delayed, parallel_config

    n_workers = max(1, min(worker_count(workers), len(confs)))
    tasks = [
        delayed(run_chunk)(config_dir, model_path, c, seed, depth, verify, metric, parameterized)
        for c in task_chunks(confs, n_workers)
    ]
    t0 = time.perf_counter()
    results: list[ConfigurationResult] = []
    with parallel_config(backend="loky", n_jobs=n_workers):
        if n_workers == 1:  # in this process: simplest to debug
            it: Iterable[list[ConfigurationResult]] = (f(*a, **k) for f, a, k in tasks)
        else:
            it = Parallel(return_as="generator_unordered")(tasks)
        for chunk in it:
            results.extend(chunk)
            if on_progress:
                on_progress(len(results), len(confs))
    wall = time.perf_counter() - t0
    results.sort(key=lambda r: int(r.diagnostics["index"]))
    return write_outputs(
        results, out_dir, wall_s=wall, workers=n_workers, depth=depth, seed=seed, metric=metric
    )


def _rescuing_depths(depth: int) -> list[str]:
    """The ``oracle_depth`` values of a start the oracle rescues with at most ``depth`` steps."""
    return [str(d) for d in range(1, depth + 1)]


def parameterized_summary(df: pd.DataFrame, depth: int) -> dict[str, Any]:
    """What a parameterized run adds to the summary: the parameterized planner's rescues
    (re-planning, open loop), its share of the fixed-action oracle's, the rescues beyond that
    oracle, and the mean plan length of the fixed and the parameterized planner over the
    configurations both rescued."""
    todo = df[~df.start_graspable.astype(bool)]
    oracle_ok = todo.oracle_depth.isin(_rescuing_depths(depth))
    fixed = todo.planner_grasped.astype(bool)
    param = todo.param_planner_grasped.astype(bool)
    both = todo[fixed & param]

    def steps(col: str) -> float | None:
        n = both[col].fillna("").astype(str).map(lambda t: len(t.split()))
        return round(float(n.mean()), 3) if len(n) else None

    oracle = int(oracle_ok.sum())
    return {
        "param_planner_rescued": int(param.sum()),
        "param_planner_open_loop_rescued": int(
            todo.param_planner_open_loop_grasped.astype(bool).sum()
        ),
        "param_over_oracle": round(int(param.sum()) / oracle, 3) if oracle else None,
        "param_beyond_oracle": int((param & ~oracle_ok).sum()),
        "param_missed_fixed": int((fixed & ~param).sum()),
        "both_rescued": len(both),
        "fixed_steps_mean": steps("planner_plan"),
        "param_steps_mean": steps("param_planner_plan"),
    }


def summarize(
    df: pd.DataFrame,
    diag: pd.DataFrame,
    *,
    wall_s: float,
    workers: int,
    depth: int,
    seed: int,
) -> dict[str, Any]:
    """The summary's numbers; "rescued" counts only configurations that started ungraspable."""
    todo = df[~df.start_graspable.astype(bool)]
    oracle = int(todo.oracle_depth.isin(_rescuing_depths(depth)).sum())
    planner = int(todo.planner_grasped.astype(bool).sum())
    attempted = int(diag.get("physical_grasps", pd.Series(dtype=int)).sum())
    held = int(diag.get("physical_grasps_held", pd.Series(dtype=int)).sum())
    consistent = diag["planner_consistent"] if "planner_consistent" in diag else None
    failed = diag.get("planner_failed_grasps", pd.Series(0, index=diag.index)).fillna(0) > 0
    went_on = failed.to_numpy() & ~df.start_graspable.astype(bool).to_numpy()
    return {
        "n": len(df),
        "ungraspable": len(todo),
        "oracle_rescued": oracle,
        "planner_rescued": planner,
        "planner_open_loop_rescued": int(todo.planner_open_loop_grasped.astype(bool).sum()),
        "a8_rescued": int(todo.a8_grasped.astype(bool).sum()),
        "random_rescued": round(float(todo.random_grasped.astype(float).sum()), 3),
        "planner_over_oracle": round(planner / oracle, 3) if oracle else None,
        "seconds_per_configuration": round(float(diag.seconds.mean()), 3),
        "wall_seconds": round(wall_s, 1),
        "workers": workers,
        "depth": depth,
        "seed": seed,
        "physical_grasps": attempted,
        "grasp_precision": round(held / attempted, 3) if attempted else None,
        "sequences_executed": int(diag.get("sequences_executed", pd.Series(dtype=int)).sum()),
        "planner_inconsistent": (
            None if consistent is None else int((~consistent.dropna().astype(bool)).sum())
        ),
        "planner_after_failed_grasp": int(went_on.sum()),
        "planner_rescued_after_failed_grasp": int(
            (went_on & df.planner_grasped.astype(bool).to_numpy()).sum()
        ),
    }


def categories(df: pd.DataFrame) -> pd.DataFrame:
    """Per object, how many configurations fall in each of :data:`CATEGORIES` (a partition:
    the planner never rescues what the oracle cannot)."""
    start = df.start_graspable.astype(bool)
    planner = ~start & df.planner_grasped.astype(bool)
    oracle_only = ~start & ~planner & ~df.oracle_depth.isin(["none", "0"])
    cat = pd.Series("unrescuable", index=df.index)
    cat[start] = "start graspable"
    cat[planner] = "rescued by the planner"
    cat[oracle_only] = "rescuable only by the oracle"
    table = pd.crosstab(df.object, cat).reindex(columns=[c for c, _ in CATEGORIES], fill_value=0)
    return table.reindex(list(dict.fromkeys(df.object)))


def _figure(table: pd.DataFrame, path: Path, summary: dict[str, Any]) -> None:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    bottom = pd.Series(0, index=table.index)
    for name, colour in CATEGORIES:
        ax.bar(table.index, table[name], bottom=bottom, label=name, color=colour)
        bottom = bottom + table[name]
    ax.set_ylabel("configurations")
    ax.set_title(
        f"Rescue benchmark: {summary['n']} drawn configurations, depth {summary['depth']} "
        f"(planner {summary['planner_rescued']} of the oracle's {summary['oracle_rescued']})",
        fontsize=10,
    )
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=4, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _markdown(summary: dict[str, Any], table: pd.DataFrame, df: pd.DataFrame) -> str:
    s = summary
    ratio = "n/a" if s["planner_over_oracle"] is None else f"{s['planner_over_oracle']:.0%}"
    rows = [
        ("configurations drawn", s["n"]),
        ("starting ungraspable (no physical grasp from the start)", s["ungraspable"]),
        (
            f"rescuable by the oracle (some sequence of <= {s['depth']} actions)",
            s["oracle_rescued"],
        ),
        ("rescued by the planner, re-planning", s["planner_rescued"]),
        ("rescued by the planner, open loop", s["planner_open_loop_rescued"]),
        (f"rescued by always a8 (up to {s['depth']} times)", s["a8_rescued"]),
        (
            f"rescued by one random available action (mean of {RANDOM_SEEDS} seeds)",
            round(s["random_rescued"], 1),
        ),
        ("planner / oracle", ratio),
        *(
            [
                ("rescued by the parameterized planner, re-planning", s["param_planner_rescued"]),
                (
                    "rescued by the parameterized planner, open loop",
                    s["param_planner_open_loop_rescued"],
                ),
                (
                    "parameterized planner / fixed-action oracle",
                    "n/a" if s["param_over_oracle"] is None else f"{s['param_over_oracle']:.0%}",
                ),
                (
                    "rescued by the parameterized planner where no fixed plan can",
                    s["param_beyond_oracle"],
                ),
                (
                    "rescued by the fixed planner, not by the parameterized one",
                    s["param_missed_fixed"],
                ),
                (
                    f"mean steps, fixed / parameterized (the {s['both_rescued']} both rescued)",
                    f"{s['fixed_steps_mean']} / {s['param_steps_mean']}",
                ),
            ]
            if s.get("parameterized")
            else []
        ),
        (
            "planner runs disagreeing with the oracle on their own sequence",
            s["planner_inconsistent"],
        ),
        (
            "planner runs that went on after a grasp that did not hold (of them rescued)",
            f"{s['planner_after_failed_grasp']} ({s['planner_rescued_after_failed_grasp']})",
        ),
        ("seconds per configuration (one worker)", s["seconds_per_configuration"]),
        (f"wall time, {s['workers']} workers (s)", s["wall_seconds"]),
    ]
    summary_md = markdown_table([(k, str(v)) for k, v in rows], ["quantity", "value"]) + "\n"
    depths = df.oracle_depth.value_counts().reindex(["0", "1", "2", "3", "none"]).dropna()
    depth_md = ", ".join(f"{k}: {int(v)}" for k, v in depths.items())
    return (
        "# Rescue benchmark: the planner against a simulation oracle\n\n"
        "Configurations no grid contains (a scrambled Sobol sequence over each object's free "
        "footprint in the cell). The oracle executes every sequence of up to "
        f"{s['depth']} actions in simulation from the same seed and grades it by a physical "
        "grasp; the planner (u = p g, re-planning and open loop) and the baselines get the "
        "same step budget and are graded the same way. Every run, and every sequence of the "
        "oracle, grasps at each state it reaches with g > 0; a grasp that does not hold leaves "
        "the object where the fingers put it, and the run goes on from there with the actions "
        "it has left. Rescued counts only configurations that started ungraspable.\n\n"
        + summary_md
        + f"\nSmallest rescuing depth found by the oracle: {depth_md}.\n\n"
        "![rescue](rescue.png)\n\n" + markdown_table(table.reset_index()) + "\n"
    )


def action_use(df: pd.DataFrame) -> pd.DataFrame:
    """Per action, how often it is a step of the plans that rescued a configuration: the fixed
    planner's and the parameterized planner's (which actions gained from their parameters)."""
    from toolgrasp_cli.planning import parse_step

    todo = df[~df.start_graspable.astype(bool)]
    counts: dict[str, dict[str, int]] = {}
    for col, won, name in (
        ("planner_plan", "planner_grasped", "fixed planner"),
        ("param_planner_plan", "param_planner_grasped", "parameterized planner"),
    ):
        for plan in todo[todo[won].astype(bool)][col].astype(str):
            for word in plan.split():
                a = parse_step(word)[0]
                counts.setdefault(a, {}).setdefault(name, 0)
                counts[a][name] += 1
    table = pd.DataFrame(counts).T.reindex(columns=["fixed planner", "parameterized planner"])
    table = table.fillna(0).astype(int)
    table = table.loc[sorted(table.index, key=lambda a: int(a.removeprefix("a")))]
    return table.rename_axis("action").reset_index()


def write_outputs(
    results: Sequence[ConfigurationResult],
    out_dir: Path,
    *,
    wall_s: float,
    workers: int,
    depth: int,
    seed: int,
    metric: str = "u",
) -> dict[str, Any]:
    """Write the CSVs, the summary, the figure and the markdown; returns the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    parameterized = bool(results) and PARAM_COLUMNS[0] in results[0].row
    columns = [*RESCUE_COLUMNS, *(PARAM_COLUMNS if parameterized else ())]
    df = pd.DataFrame([r.row for r in results], columns=columns)
    diag = pd.DataFrame([r.diagnostics for r in results])
    df.to_csv(out_dir / "rescue.csv", index=False)
    diag.to_csv(out_dir / "timings.csv", index=False)
    summary = summarize(df, diag, wall_s=wall_s, workers=workers, depth=depth, seed=seed)
    summary["metric"] = metric
    summary["parameterized"] = parameterized
    if parameterized:
        summary |= parameterized_summary(df, depth)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    table = categories(df)
    _figure(table, out_dir / "rescue.png", summary)
    text = _markdown(summary, table, df)
    if parameterized:
        todo = df[~df.start_graspable.astype(bool)]
        per_object = pd.DataFrame(
            {
                "ungraspable": todo.groupby("object", sort=False).size(),
                "fixed-action oracle": todo.oracle_depth.isin(_rescuing_depths(depth))
                .groupby(todo.object, sort=False)
                .sum(),
                "fixed planner": todo.planner_grasped.astype(bool)
                .groupby(todo.object, sort=False)
                .sum(),
                "parameterized planner": todo.param_planner_grasped.astype(bool)
                .groupby(todo.object, sort=False)
                .sum(),
            }
        )
        text += (
            "\nRescued per object (the figure's categories are the fixed planner's):\n\n"
            + markdown_table(per_object.rename_axis("object").reset_index())
            + "\n\nSteps of the rescuing plans, per action (which actions gained from "
            "choosing their parameters):\n\n" + markdown_table(action_use(df)) + "\n"
        )
    (out_dir / "rescue.md").write_text(text)
    return summary
