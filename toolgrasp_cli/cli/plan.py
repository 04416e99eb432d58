"""``toolgrasp plan``: perceive a configuration, plan tool actions that make it graspable, list
the best plans and, if asked, execute one in simulation."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from toolgrasp_cli.cli.face import (
    Command,
    ConfigDir,
    ModelFile,
    app,
    cli_command,
    err,
    flag,
    one_blas_thread,
    out,
    warn_other_world,
)

if TYPE_CHECKING:
    from toolgrasp_cli.config import Config
    from toolgrasp_cli.execution import Executor, Placement
    from toolgrasp_cli.planning import Metric, PlanTree


PLANS_SHOWN = 6
"""Plans ``toolgrasp plan`` lists, best first."""


@app.command(cls=Command)
@cli_command
def plan(
    model_path: ModelFile,
    config: Annotated[
        str, typer.Option("--config", help="GRID:OBJECT:INDEX, e.g. d2:crayons:0.")
    ] = "",
    obj: Annotated[
        str, typer.Option("--object", help="Object name (with --x, --y, --theta-deg).")
    ] = "",
    x: Annotated[float, typer.Option("--x", help="Box centre x (m, shelf frame).")] = 0.2,
    y: Annotated[float, typer.Option("--y", help="Box centre y (m, shelf frame).")] = 0.0,
    theta_deg: Annotated[float, typer.Option("--theta-deg", help="Yaw of the object (deg).")] = 0.0,
    depth: Annotated[int, typer.Option("--depth", min=0, max=4, help="Plan tree depth.")] = 2,
    metric: Annotated[
        str,
        typer.Option(
            "--metric",
            help="u (p*g), g or p (the paper's), or p_grasp: the probability of a grasp under "
            "the predictive distribution, from sampled states.",
        ),
    ] = "u",
    execute: Annotated[bool, flag("--execute", help="Execute in simulation, then grasp.")] = False,
    replan: Annotated[
        bool, flag("--replan/--no-replan", help="Re-plan after every action (with --execute).")
    ] = True,
    max_steps: Annotated[
        int, typer.Option("--max-steps", min=1, help="Step budget when executing.")
    ] = 3,
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of the placement variation and sensor noise.")
    ] = 0,
    tree_json: Annotated[
        Path | None,
        typer.Option(
            "--tree-json",
            help="Write the whole tree to this JSON file (every node's g counted, and its "
            "p_grasp with --metric p_grasp).",
        ),
    ] = None,
    log: Annotated[
        Path | None,
        typer.Option(
            "--log",
            help="Write an MCAP log of the execution to this .mcap file (with --execute; an "
            "earlier log there is replaced, any other file refused).",
        ),
    ] = None,
    parameterized: Annotated[
        bool,
        flag(
            "--parameterized",
            help="Choose each action's parameters (push/pull distance, height, contact "
            "offset, tool yaw) within actions.toml [parameters]; needs a model trained on a "
            "parameterized dataset (e.g. r10k-params).",
        ),
    ] = False,
    workers: Annotated[
        int,
        typer.Option(
            "--workers",
            min=0,
            help="Processes the arm's reach stage spreads a tree's new grasp poses over (0: one "
            "a core; 1: this process only). The plans do not depend on it.",
        ),
    ] = 0,
    config_dir: ConfigDir = Path("configs"),
) -> None:
    """Plan tool actions that make an object graspable (and optionally execute them)."""
    from toolgrasp_cli.config import ConfigError, load_config, load_grid
    from toolgrasp_cli.execution import (
        Executor,
        check_model_parameters,
        log_target,
        placement_at,
        placement_from_grid,
    )
    from toolgrasp_cli.planning import METRICS
    from toolgrasp_cli.predictor import load_predictor
    from toolgrasp_cli.progress import worker_count

    if metric not in METRICS:
        raise ConfigError(f"--metric: {metric!r} is not one of {', '.join(METRICS)}")
    if log is not None:  # the outputs, before any work
        if not execute:
            raise ConfigError("--log: logs the execution; give --execute too")
        try:
            log_target(log)
        except ConfigError as e:
            raise ConfigError(f"--log: {e}") from None
    if tree_json is not None and tree_json.suffix.lower() != ".json":
        raise ConfigError(f"--tree-json: {tree_json}: the tree is written as JSON, to a .json file")
    if tree_json is not None and not tree_json.parent.is_dir():
        raise ConfigError(f"--tree-json: {tree_json}: its folder {tree_json.parent} does not exist")
    cfg = load_config(config_dir)
    if config:
        parts = config.split(":")
        if len(parts) != 3 or not parts[2].isdigit():
            raise ConfigError(f"--config: {config!r} is not GRID:OBJECT:INDEX (e.g. d2:crayons:0)")
        grid = load_grid(parts[0], cfg, config_dir)
        pl = placement_from_grid(cfg, grid, parts[1], int(parts[2]))
    elif obj:
        pl = placement_at(cfg, obj, x, y, theta_deg)
    else:
        raise ConfigError("give --config GRID:OBJECT:INDEX or --object with --x/--y/--theta-deg")
    model = load_predictor(model_path)
    warn_other_world(model_path, cfg.digest())
    if parameterized:
        check_model_parameters(model, str(model_path))  # the message names the file
    with (
        one_blas_thread(),
        Executor(
            cfg,
            model,
            depth=depth,
            parameterized=parameterized,
            reach_workers=worker_count(workers),
        ) as ex,
    ):
        # the table shows the six best; a tree written out has every node's g and p_grasp
        top = None if tree_json else PLANS_SHOWN
        tree, per = ex.plan(
            pl,
            seed=seed,
            metric=metric,
            p_grasp_top=top,
            u_top=top if metric == "u" else None,
        )
        if tree_json:
            tree.to_json(tree_json)
        s = per.state
        out.print(
            f"{pl.label}: perceived x={s.x:.3f} y={s.y:.3f} m theta={math.degrees(s.theta):.1f} deg "
            f"h={s.h * 1000:.0f} w={s.w * 1000:.0f} d={s.d * 1000:.0f} mm; "
            f"{len(tree.nodes)} nodes"
            + (f" ({tree.pruned} more could not rank among the best)" if tree.pruned else "")
            + f", g(now)={tree.nodes[0].g}, {tree.timings['total_s']:.2f} s"
        )
        _print_plans(tree, metric, depth)
        if execute:
            _execute(
                ex, cfg, pl, metric=metric, replan=replan, max_steps=max_steps, seed=seed, log=log
            )


def _print_plans(tree: PlanTree, metric: Metric, depth: int) -> None:
    """The best plans by ``metric``, or why there is none."""
    from rich.markup import escape
    from rich.table import Table

    from toolgrasp_cli.planning import step_text

    if tree.best(metric) is not None:
        table = Table(title=f"plans by {metric} (best first)")
        cols = ("plan", "p", "g", "u", *(("p_grasp",) if metric == "p_grasp" else ()))
        for col in cols:
            table.add_column(col, justify="right" if col != "plan" else "left")
        for n in tree.ranked(metric, PLANS_SHOWN):
            plan_text = escape(", ".join(step_text(a, th) for a, th in n.steps))
            cells = [plan_text, f"{n.p:.3f}", str(n.g), f"{n.u:.2f}"]
            table.add_row(*cells, *([f"{n.p_grasp:.2f}"] if metric == "p_grasp" else []))
        out.print(table)
    elif depth == 0:
        out.print("[yellow]--depth 0 expands nothing: no plan[/yellow]")
    elif len(tree.nodes) == 1:
        why = "; ".join(
            f"{', '.join(actions)}: {reason}" for reason, actions in tree.unavailable_at(0).items()
        )
        out.print(
            f"[yellow]no plan: every action is unavailable at the perceived state[/yellow] ({why})",
            highlight=False,
            soft_wrap=True,
        )
    else:
        partial = tree.best_partial()
        out.print(
            "[yellow]no node of the tree is predicted graspable[/yellow]"
            + (
                f"; most confident partial plan: {', '.join(partial.actions)} (p={partial.p:.3f})"
                if partial
                else ""
            )
        )


def _execute(
    ex: Executor,
    cfg: Config,
    pl: Placement,
    *,
    metric: Metric,
    replan: bool,
    max_steps: int,
    seed: int,
    log: Path | None,
) -> None:
    """``plan --execute``: run the plan in simulation (a status line per executed action)."""
    from rich.markup import escape

    from toolgrasp_cli.execution import write_execution_log
    from toolgrasp_cli.planning import step_text

    with err.status("executing the plan") as status:

        def on_frame(what: str, _world: Any) -> None:
            if what not in ("start", "grasp"):
                status.update(f"executed {what}; perceiving, then re-planning or grasping")

        run = ex.run(
            pl, metric=metric, replan=replan, max_steps=max_steps, seed=seed, on_frame=on_frame
        )
    steps = " -> ".join(step_text(s.action, s.params) for s in run.steps) or "(none)"
    out.print(escape(f"executed: {steps}; {run.outcome}"))
    if log:
        write_execution_log(log, cfg, [run], seed)
        out.print(f"log: {log}")
