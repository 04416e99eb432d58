"""The paper's planning analyses (Sec. IV-C): Table II, Figs. 12 and 13, and the D1 configurations
that no single action makes graspable, recovered by two-step plans.

Everything here runs the real pipeline: the object is placed in the simulated shelf, perceived,
the plan tree expanded with the trained model and the grasp evaluator, and (for Fig. 13) the
chosen plan executed in physics, open-loop and with re-planning, ending with a physical grasp.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from toolgrasp_cli.analysis import paper as P
from toolgrasp_cli.analysis.markdown import markdown_table
from toolgrasp_cli.config import Config, load_grid
from toolgrasp_cli.execution import Execution, Executor, Placement, placement_from_grid
from toolgrasp_cli.planning import PAPER_METRICS, PlanTree
from toolgrasp_cli.progress import ProgressHook, step_counter, task_chunks

PAPER_TABLE2 = {
    "t1": ("a6", "a4", "a6"),
    "t2": ("a10, a4", "a10, a4", "a10, a6"),
    "t3": ("a8", "a8", "a8"),
    "t4": ("a8, a8", "a8, a8", "a8, a6"),
    "t5": ("a8", "a8", "a8"),
    "t6": ("a8, a8", "a8, a8", "a8, a8"),
    "t7": ("a6", "a6", "a6, a4"),
    "t8": ("a3, a6", "a3, a4", "a3, a6"),
    "t9": ("a6", "a4", "a6"),
    "t10": ("a3, a6", "a6", "a3, a6"),
}
"""Paper Table II: plans chosen by u, g and p for its ten D2 test configurations."""


def _write(df: pd.DataFrame, out: Path, stem: str) -> None:
    df.to_csv(out / f"{stem}.csv", index=False)
    (out / f"{stem}.md").write_text(markdown_table(df) + "\n")


def unrescuable_configurations(
    d1_path: Path, cfg: Config, config_dir: Path
) -> list[tuple[str, int]]:
    """D1 configurations (object, index) that start ungraspable and that no executed action made
    graspable (paper Sec. IV-C: 18 such configurations, Fig. 5b red)."""
    from toolgrasp_cli.dataset.table import load_trials, require_grasp_labels

    df = load_trials(d1_path)
    if "dataset" in df.columns:
        grids = sorted(set(df["dataset"].astype(str)))
        df = df[df["dataset"] == "d1"]
    if len(df) == 0:
        from toolgrasp_cli.dataset.mcap_io import DatasetError

        raise DatasetError(
            f"--d1 {d1_path}: holds no trials of grid d1"
            + (f" (it holds {', '.join(grids)})" if "dataset" in df.columns and grids else "")
        )
    require_grasp_labels(df, str(d1_path), "the D1 two-step recovery")
    grid = load_grid("d1", cfg, config_dir)
    out: list[tuple[str, int]] = []
    for (obj, pos, ori), g in df.groupby(["object", "position", "orientation"], sort=False):
        start = g["graspable"].dropna().astype(bool)
        if len(start) and start.mean() > 0.5:
            continue
        ok = g[g["status"] == "ok"]
        if ok["graspable_after"].fillna(False).astype(bool).any():
            continue
        n_ori = len(grid.layout_of(str(obj)).orientations_deg)
        out.append((str(obj), int(str(pos)) * n_ori + int(str(ori))))
    return out


def d2_placements(cfg: Config, config_dir: Path) -> list[Placement]:
    """The ten D2 test configurations t1..t10 (objects in grid order, two orientations each)."""
    grid = load_grid("d2", cfg, config_dir)
    out: list[Placement] = []
    for obj in grid.objects:
        lay = grid.layout_of(obj)
        for i in range(len(lay.positions) * len(lay.orientations_deg)):
            out.append(placement_from_grid(cfg, grid, obj, i))
    return out


def _tree_row(name: str, pl: Placement, tree: PlanTree) -> dict[str, Any]:
    row: dict[str, Any] = {"test": name, "configuration": pl.label, "g_now": tree.nodes[0].g}
    for m in PAPER_METRICS:
        best = tree.best(m)
        row[f"plan_{m}"] = ", ".join(best.actions) if best else "(none)"
    for d in (1, 2):
        row[f"plans_with_grasp_d{d}"] = tree.count_with_grasp(d)
        row[f"nodes_d{d}"] = sum(1 for n in tree.nodes if n.depth == d)
        row[f"mean_g_d{d}"] = round(tree.mean("g", d), 2)
        row[f"mean_p_d{d}"] = round(tree.mean("p", d), 3)
    row["plan_time_s"] = round(tree.timings["total_s"], 2)
    return row


def _fig12(df: pd.DataFrame, path: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    x = np.arange(len(df))
    for ax, (key, label) in zip(
        axes,
        [
            ("plans_with_grasp", "plans with >= 1 predicted grasp"),
            ("mean_g", "mean predicted grasps g(s_t)"),
            ("mean_p", "mean confidence p(s_t)"),
        ],
        strict=True,
    ):
        ax.bar(x - 0.2, df[f"{key}_d1"].fillna(0), 0.4, label="one action")
        ax.bar(x + 0.2, df[f"{key}_d2"].fillna(0), 0.4, label="two actions")
        ax.set_xticks(x, df["test"])
        ax.set_title(label)
    axes[0].legend()
    fig.suptitle("Fig. 12: plans for the D2 test configurations (plans with a predicted grasp)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _exec_row(name: str, run: Execution) -> dict[str, Any]:
    return {
        "test": name,
        "mode": "re-plan" if run.replan else "open-loop",
        "initial_plan": ", ".join(run.initial_plan) or "(none)",
        "executed": ", ".join(s.action for s in run.steps) or "(none)",
        "graspable_at_end": run.final_graspable,
        "grasp_success": run.grasp_success,
        "mark": "✓" if run.grasp_success else "✗",
        "outcome": run.outcome,
    }


@dataclass(frozen=True)
class ExecutorSpec:
    """What a worker process needs to build an :class:`Executor` of its own: the config folder,
    the model file, and whether it plans with the actions' parameters."""

    config_dir: Path
    model_path: Path
    parameterized: bool = False

    def build(self) -> Executor:
        from toolgrasp_cli.config import load_config
        from toolgrasp_cli.predictor import load_predictor

        return Executor(
            load_config(self.config_dir),
            load_predictor(self.model_path),
            parameterized=self.parameterized,
        )


@dataclass
class _D2Result:
    """One D2 configuration: its Table II / Fig. 12 row, and its executions (Fig. 13)."""

    row: dict[str, Any]
    exec_rows: list[dict[str, Any]] = field(default_factory=list)
    runs: list[Execution] = field(default_factory=list)
    strip_s: float = 0.0


Item = tuple[str, str, Placement]
"""A configuration to plan: ``("d2", test name, placement)`` or ``("d1", object, placement)``."""


def _d2_item(
    executor: Executor,
    name: str,
    pl: Placement,
    out_dir: Path,
    seed: int,
    execute: bool,
    strips: bool,
) -> _D2Result:
    """Plan one D2 configuration (its tree written to ``tree_<name>.json``) and, with
    ``execute``, run its u-plan open loop and with re-planning (``strips``: drawn into
    ``strips/<name>.png``)."""
    tree, _ = executor.plan(pl, seed=seed)
    tree.to_json(out_dir / f"tree_{name}.json")
    res = _D2Result(_tree_row(name, pl, tree))
    if not execute:
        return res
    strip_rows = []
    for replan in (False, True):
        recorder = None
        if strips:
            from toolgrasp_cli.analysis.figures import StripRecorder

            recorder = StripRecorder()
        run = executor.run(pl, metric="u", replan=replan, seed=seed, on_frame=recorder)
        res.runs.append(run)
        res.exec_rows.append(_exec_row(name, run))
        if recorder is not None:
            res.strip_s += recorder.render_s
            mode = "re-plan" if replan else "open-loop"
            strip_rows.append((f"{mode}: {run.outcome}", recorder.frames, run.grasp_success))
    if strips:
        from toolgrasp_cli.analysis.figures import StripRow, write_strip

        t0 = time.perf_counter()
        write_strip(
            out_dir / "strips" / f"{name}.png",
            [StripRow(*r) for r in strip_rows],
            title=f"{name} ({pl.label})",
        )
        res.strip_s += time.perf_counter() - t0
    return res


def _d1_item(executor: Executor, obj: str, pl: Placement, seed: int) -> dict[str, Any]:
    """The two-step recovery row of one D1 configuration that no single action rescues."""
    tree, _ = executor.plan(pl, seed=seed)
    two = [n for n in tree.nodes if n.depth == 2 and n.g > 0]
    return {
        "configuration": pl.label,
        "object": obj,
        "two_step_plans_with_grasp": len(two),
        "mean_grasps": round(float(np.mean([n.g for n in two])), 2) if two else 0.0,
        "recovered": bool(two),
        "best_u": ", ".join(best.actions) if (best := tree.best("u")) else "(none)",
    }


def _run_item(
    executor: Executor, item: Item, out_dir: Path, seed: int, execute: bool, strips: bool
) -> _D2Result | dict[str, Any]:
    which, name, pl = item
    if which == "d2":
        return _d2_item(executor, name, pl, out_dir, seed, execute, strips)
    return _d1_item(executor, name, pl, seed)


def _run_chunk(
    spec: ExecutorSpec,
    chunk: list[tuple[int, Item]],
    out_dir: Path,
    seed: int,
    execute: bool,
    strips: bool,
) -> list[tuple[int, _D2Result | dict[str, Any]]]:
    """A worker's task: its own executor for a chunk of configurations (one BLAS thread: with
    several processes more threads only fight)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1), spec.build() as ex:
        return [(k, _run_item(ex, item, out_dir, seed, execute, strips)) for k, item in chunk]


def _run_items(
    source: Executor | ExecutorSpec,
    items: list[Item],
    out_dir: Path,
    seed: int,
    execute: bool,
    strips: bool,
    workers: int,
    on_progress: ProgressHook | None,
) -> list[_D2Result | dict[str, Any]]:
    """Every item's result in order: in this process with a given executor, else over
    ``workers`` processes (each configuration is a function of its placement and the seed,
    so the results do not depend on how they are shared out)."""
    step = step_counter(len(items), on_progress)
    if isinstance(source, Executor):
        out = []
        for item in items:
            out.append(_run_item(source, item, out_dir, seed, execute, strips))
            step()
        return out
    n_workers = max(1, min(workers, len(items)))
    if n_workers == 1:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1), source.build() as ex:
            return _run_items(ex, items, out_dir, seed, execute, strips, 1, on_progress)
    from joblib import Parallel, delayed, parallel_config

    found: list[tuple[int, _D2Result | dict[str, Any]]] = []
    tasks = [
        delayed(_run_chunk)(source, chunk, out_dir, seed, execute, strips)
        for chunk in task_chunks(list(enumerate(items)), n_workers)
    ]
    with parallel_config(backend="loky", n_jobs=n_workers):
        for part in Parallel(return_as="generator_unordered")(tasks):
            found.extend(part)
            for _ in part:
                step()
    return [r for _, r in sorted(found, key=lambda kr: kr[0])]


def run_planning_report(
    source: Executor | ExecutorSpec,
    config_dir: Path,
    out_dir: Path,
    *,
    seed: int = 0,
    d1_unrescuable: Sequence[tuple[str, int]] = (),
    execute: bool = True,
    strips: bool = False,
    workers: int = 1,
    on_progress: ProgressHook | None = None,
) -> dict[str, Any]:
    """Table II, Fig. 12, Fig. 13 on the D2 configurations, and two-step recovery of the given
    D1 configurations (object, configuration index). Writes ``planning.md`` and its tables;
    ``strips``: also one picture strip per D2 configuration's executions, ``strips/<test>.png``.
    ``source``: the executor to plan with, or what ``workers`` processes need to build their
    own. ``on_progress(done, total)``: after each configuration (D2's, then D1's)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    if isinstance(source, Executor):
        cfg = source.cfg
    else:
        from toolgrasp_cli.config import load_config

        cfg = load_config(source.config_dir)
    items: list[Item] = [
        ("d2", f"t{i + 1}", pl) for i, pl in enumerate(d2_placements(cfg, config_dir))
    ]
    if d1_unrescuable:
        grid = load_grid("d1", cfg, config_dir)
        items += [
            ("d1", obj, placement_from_grid(cfg, grid, obj, idx)) for obj, idx in d1_unrescuable
        ]
    done = _run_items(source, items, out_dir, seed, execute, strips, workers, on_progress)
    d2 = [r for r in done if isinstance(r, _D2Result)]
    rec = [r for r in done if isinstance(r, dict)]
    rows = [r.row for r in d2]
    exec_rows = [e for r in d2 for e in r.exec_rows]
    runs = [run for r in d2 for run in r.runs]
    strip_s = sum(r.strip_s for r in d2)
    trees = pd.DataFrame(rows)
    table2 = trees[["test", "configuration", "g_now", "plan_u", "plan_g", "plan_p"]].copy()
    table2["paper_u"] = [PAPER_TABLE2[t][0] for t in table2.test]
    table2["paper_g"] = [PAPER_TABLE2[t][1] for t in table2.test]
    table2["paper_p"] = [PAPER_TABLE2[t][2] for t in table2.test]
    _write(table2, out_dir, "table2_plans")
    fig12 = trees[
        [
            "test",
            "configuration",
            "g_now",
            *[c for c in trees.columns if c.endswith(("_d1", "_d2"))],
            "plan_time_s",
        ]
    ]
    _write(fig12, out_dir, "fig12_plans")
    _fig12(trees, out_dir / "fig12_plans.png")
    parameterized = source.parameterized
    result: dict[str, Any] = {
        "parameterized": parameterized,
        "d2_without_one_step_plan": int((trees.plans_with_grasp_d1 == 0).sum()),
        "d2_two_step_plans_with_grasp": [int(v) for v in trees.plans_with_grasp_d2],
        "d2_initially_graspable": int((trees.g_now > 0).sum()),
    }
    if execute:
        fig13 = pd.DataFrame(exec_rows)
        _write(fig13, out_dir, "fig13_execution")
        from toolgrasp_cli.execution import write_execution_log

        write_execution_log(out_dir / "executions.mcap", cfg, runs, seed)
        for mode in ("open-loop", "re-plan"):
            sub = fig13[fig13["mode"] == mode]
            result[f"success_{mode}"] = int(sub.grasp_success.fillna(False).astype(bool).sum())
        if strips:
            result["strips_s"] = round(strip_s, 1)
    if d1_unrescuable:
        d1 = pd.DataFrame(rec)
        _write(d1, out_dir, "d1_two_step_recovery")
        result["d1_unrescuable"] = len(d1)
        result["d1_recovered"] = int(d1.recovered.sum())
        rec_only = d1[d1.recovered]
        result["d1_mean_two_step_plans"] = (
            round(float(rec_only.two_step_plans_with_grasp.mean()), 2) if len(rec_only) else 0.0
        )
        result["d1_mean_grasps"] = (
            round(float(rec_only.mean_grasps.mean()), 2) if len(rec_only) else 0.0
        )
        result["d1_by_object"] = (
            d1.groupby("object").recovered.agg(["sum", "size"]).to_dict("index")
        )
    (out_dir / "planning.json").write_text(json.dumps(result, indent=1, default=str))
    (out_dir / "planning.md").write_text(
        _report_md(result, table2, fig12, exec_rows, d1_unrescuable, out_dir)
    )
    return result


def _paper_rows(result: dict[str, Any], executed: bool, d1: bool) -> list[tuple[str, str, str]]:
    """The planning report's paper-vs-ours rows (executions and D1 recovery when they ran); the
    paper's numbers from :mod:`toolgrasp_cli.analysis.paper`."""
    fig12, ex, rec = P.FIG12, P.EXECUTION, P.TWO_STEP_RECOVERY_D1
    lo_hi, recovered = fig12["two_step_plans_with_grasp_range"], rec["recovered"]
    means, grasps = rec["mean_two_step_plans"], rec["mean_grasps"]
    assert isinstance(lo_hi, tuple) and isinstance(recovered, P.PaperFraction)
    assert isinstance(means, Mapping) and isinstance(grasps, Mapping)
    n_conf, n_exec = fig12["configurations"], ex["plans_executed"]
    two = result["d2_two_step_plans_with_grasp"]
    rows = [
        (
            "D2 configurations without a one-step plan with a grasp",
            f"{fig12['without_one_step_plan_with_grasp']} of {n_conf}",
            f"{result['d2_without_one_step_plan']} of 10",
        ),
        (
            f"two-step plans (of at most {fig12['two_step_candidates']}) with a predicted grasp",
            f"{lo_hi[0]} to {lo_hi[1]}",
            f"{min(two)} to {max(two)}",
        ),
    ]
    if executed:
        rows += [
            (
                "u-plans that ended in a successful grasp, open-loop",
                f"{ex['succeeded_first_try']} of {n_exec}",
                f"{result.get('success_open-loop')} of 10",
            ),
            (
                "... with re-planning",
                f"{ex['succeeded_with_replanning']} of {n_exec} (t1 recovered)",
                f"{result.get('success_re-plan')} of 10",
            ),
        ]
    if d1:
        rows += [
            (
                "D1 configurations no single action rescues, recovered by two-step plans",
                f"{recovered.count} of {recovered.total}",
                f"{result.get('d1_recovered')} of {result.get('d1_unrescuable')}",
            ),
            (
                "two-step plans per recovered configuration (mean)",
                f"{means['all']:g}",
                f"{result.get('d1_mean_two_step_plans')}",
            ),
            (
                "predicted grasps of those plans (mean)",
                f"{grasps['all']:g}",
                f"{result.get('d1_mean_grasps')}",
            ),
        ]
    return rows


def _report_md(
    result: dict[str, Any],
    table2: pd.DataFrame,
    fig12: pd.DataFrame,
    exec_rows: list[dict[str, Any]],
    d1: Sequence[tuple[str, int]],
    out: Path,
) -> str:
    parts = [
        "# Planning (paper Sec. IV-C, Table II, Figs. 12 and 13)\n",
        "The ten D2 configurations (each object against the left wall in two orientations) are "
        "t1..t10 in grid order; the paper's t1..t10 are its own configurations, so plans are "
        "compared in kind, not one by one.\n",
        *(
            [
                "Planned with the parameterized planner (beyond the paper): at every node it "
                "chooses each action's parameters among candidate vectors (the nominal one "
                "included), and a step reads `action[parameter=value,...]`.\n"
            ]
            if result.get("parameterized")
            else []
        ),
        markdown_table(
            _paper_rows(result, bool(exec_rows), bool(d1)), ["quantity", "paper", "ours"]
        )
        + "\n",
        "\n## Table II: plans chosen by u, g and p\n\n" + markdown_table(table2) + "\n",
        "\n## Fig. 12\n\n![Fig. 12](fig12_plans.png)\n\n" + markdown_table(fig12) + "\n",
    ]
    if exec_rows:
        execs = markdown_table(pd.DataFrame(exec_rows))
        parts.append("\n## Fig. 13: execution of the u-plans\n\n" + execs + "\n")
        # Only this run's strips: a directory left by an earlier run may not match its tables.
        strips = (out / "strips").glob("t*.png") if "strips_s" in result else ()
        shown = sorted(strips, key=lambda p: int(p.stem[1:]))
        if shown:
            parts.append(
                "\nEach strip: the start, the world after each executed action and the arm at "
                "the grasp, open-loop above and re-planning below; a check mark where the grasp "
                "held, a cross where it did not (no mark: no grasp was executed).\n\n"
                + "\n".join(f"![{p.stem}](strips/{p.name})" for p in shown)
                + "\n"
            )
    if d1:
        parts.append(
            "\n## D1 configurations recovered by two-step plans\n\n"
            + (out / "d1_two_step_recovery.md").read_text()
        )
    return "\n".join(parts)
