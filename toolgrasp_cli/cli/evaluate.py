"""``toolgrasp evaluate``: the analyses, the paper's (dataset, errors, accuracy, plans, world)
and beyond it (rescue, parameters, learning-curve, spread). Each command runs one analysis of
:mod:`toolgrasp_cli.analysis` and prints its headline figures."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from toolgrasp_cli.cli.face import (
    CacheDir,
    Command,
    ConfigDir,
    GradeWorkers,
    Group,
    ModelFile,
    OutDir,
    ShowProgress,
    Workers,
    app,
    cli_command,
    err,
    flag,
    one_blas_thread,
    out,
    parse_kinds,
    parse_names,
    progress_bar,
    warn_other_world,
)

evaluate_app = typer.Typer(
    help="The analyses: the paper's (dataset, errors, accuracy, plans, world) and beyond it "
    "(rescue, parameters, learning-curve, spread).",
    no_args_is_help=True,
    cls=Group,
)
app.add_typer(evaluate_app, name="evaluate")


@evaluate_app.command("dataset", cls=Command)
@cli_command
def evaluate_dataset(
    paths: Annotated[list[Path], typer.Argument(help="Dataset file(s) (.mcap).")],
    out_dir: OutDir = Path("reports/dataset"),
) -> None:
    """Dataset characterization as the paper's Fig. 5 and Fig. 6, with its numbers beside ours."""
    from toolgrasp_cli.analysis.dataset import run_dataset_report
    from toolgrasp_cli.analysis.paper import D1_START_GRASPABLE

    out_dir.mkdir(parents=True, exist_ok=True)
    with err.status("characterizing the dataset"):
        res = run_dataset_report(paths, out_dir)
    sg = res["start_graspable"]["over_all"]
    out.print(
        f"{res['n_trials']} trials; start graspable {sg['fraction']:.1%} "
        f"(paper {D1_START_GRASPABLE.percent}%); "
        f"report: {out_dir / 'dataset.md'}"
    )


@evaluate_app.command("errors", cls=Command)
@cli_command
def evaluate_errors(
    train: Annotated[list[Path], typer.Option("--train", help="Training dataset(s).")],
    test: Annotated[
        list[Path] | None, typer.Option("--test", help="Test dataset(s), e.g. D2.")
    ] = None,
    out_dir: OutDir = Path("reports/errors"),
    kinds: Annotated[
        str, typer.Option("--kinds", help="Comma-separated model kinds (gp, linear, et_box).")
    ] = "gp,linear,et_box",
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of the cross-validation folds and the models.")
    ] = 0,
    cache_dir: CacheDir = None,
    progress: ShowProgress = True,
) -> None:
    """Regression errors as the paper's Figs. 7, 8, 9 (GP vs linear, by action and object)."""
    import json

    from toolgrasp_cli.analysis.regression import run_errors

    ks = parse_kinds(kinds)
    out_dir.mkdir(parents=True, exist_ok=True)
    with progress_bar(progress, "fit and test models") as on_progress:
        res = run_errors(
            train,
            test or [],
            out_dir,
            kinds=ks,
            seed=seed,
            n_jobs=-1,
            cache_dir=cache_dir,
            on_progress=on_progress,
        )
    (out_dir / "regression.json").write_text(json.dumps(res, indent=1, default=str))
    out.print(f"regression errors: {out_dir / 'regression_errors.md'}")


@evaluate_app.command("accuracy", cls=Command)
@cli_command
def evaluate_accuracy(
    train: Annotated[list[Path], typer.Option("--train", help="Training dataset(s).")],
    test: Annotated[
        list[Path] | None, typer.Option("--test", help="Test dataset(s), e.g. D2.")
    ] = None,
    out_dir: OutDir = Path("reports/accuracy"),
    loo: Annotated[
        bool, flag("--leave-one-object-out", help="Only the leave-one-object-out folds.")
    ] = False,
    kinds: Annotated[
        str, typer.Option("--kinds", help="Comma-separated model kinds (gp, linear, et_box).")
    ] = "linear,gp,et_box",
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of the cross-validation folds and the models.")
    ] = 0,
    grasp_samples: Annotated[
        int,
        typer.Option(
            "--grasp-samples",
            min=0,
            help="Also judge each kind by p_grasp: graspable where more than half of this many "
            "states drawn from the predictive distribution are (0: only the paper's mean "
            "state; each sample costs one more grasp evaluation a trial).",
        ),
    ] = 0,
    observed_state: Annotated[
        bool,
        flag(
            "--observed-state",
            help="Also grade a perfect state predictor on the held-out trials (the before cloud "
            "moved to the state observed after the action): what the rigid move and the grasp "
            "boundary cost by themselves (one more grasp evaluation a trial).",
        ),
    ] = False,
    workers: GradeWorkers = 0,
    config_dir: ConfigDir = Path("configs"),
    cache_dir: CacheDir = None,
    progress: ShowProgress = True,
) -> None:
    """Grasp-prediction accuracy as the paper's Fig. 10 (moved before cloud vs observed), for
    every model kind, with precision, recall, the 'no change' baseline and the calibration of
    each kind's predicted spread."""
    from toolgrasp_cli.analysis.accuracy import run_accuracy

    ks = parse_kinds(kinds)
    with progress_bar(progress, "fit models, predict grasps") as on_progress:
        res = run_accuracy(
            train,
            test or [],
            out_dir,
            config_dir=config_dir,
            kinds=ks,
            leave_one_object_out_only=loo,
            seed=seed,
            grasp_samples=grasp_samples,
            cache_dir=cache_dir,
            on_progress=on_progress,
            workers=workers,
            observed_state=observed_state,
        )
    from toolgrasp_cli.analysis.paper import GRASP_ACCURACY_LOO

    loo_acc = ", ".join(f"{k} {v:.1%}" for k, v in res["loo_accuracy"].items())
    perfect = res.get("loo_observed_state_accuracy")
    out.print(
        f"leave-one-object-out accuracy: {loo_acc} (paper {GRASP_ACCURACY_LOO.value:g}%"
        + (f"; the observed state {perfect:.1%}" if perfect is not None else "")
        + f"); {out_dir / 'accuracy.md'}"
    )


@evaluate_app.command("plans", cls=Command)
@cli_command
def evaluate_plans(
    model_path: ModelFile,
    d1: Annotated[
        Path | None,
        typer.Option("--d1", help="D1 dataset: recover its unrescuable configurations."),
    ] = None,
    out_dir: OutDir = Path("reports/planning"),
    execute: Annotated[
        bool, flag("--execute/--no-execute", help="Execute the u-plans (Fig. 13).")
    ] = True,
    strips: Annotated[
        bool, flag("--strips/--no-strips", help="Render a picture strip per execution.")
    ] = True,
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of the placement variation and sensor noise.")
    ] = 0,
    config_dir: ConfigDir = Path("configs"),
    workers: Annotated[
        int,
        typer.Option(
            "--workers",
            min=0,
            help="Worker processes, each with its own world (0: all cores; 1: in this "
            "process). The tables do not depend on it; the plan times of Fig. 12 are each "
            "worker's own.",
        ),
    ] = 0,
    parameterized: Annotated[
        bool,
        flag(
            "--parameterized",
            help="Plan with the parameterized planner (it chooses each action's parameters); "
            "the model must be trained on a parameterized dataset, e.g. r10k-params.",
        ),
    ] = False,
    progress: ShowProgress = True,
) -> None:
    """Planning analyses: Table II, Figs. 12 and 13 on D2, and D1's unrescuable configurations."""
    from contextlib import nullcontext

    from toolgrasp_cli.analysis.planning import (
        ExecutorSpec,
        run_planning_report,
        unrescuable_configurations,
    )
    from toolgrasp_cli.config import load_config
    from toolgrasp_cli.execution import Executor, check_model_actions, check_model_parameters
    from toolgrasp_cli.predictor import load_predictor
    from toolgrasp_cli.progress import worker_count

    cfg = load_config(config_dir)
    todo = unrescuable_configurations(d1, cfg, config_dir) if d1 else []
    model = load_predictor(model_path)
    check_model_actions(cfg, model)  # refused here, not in a worker
    warn_other_world(model_path, cfg.digest())
    if parameterized:
        check_model_parameters(model, str(model_path))
    n_workers = worker_count(workers)
    with (
        one_blas_thread(),
        Executor(cfg, model, parameterized=parameterized)
        if n_workers == 1
        else nullcontext() as ex,
        progress_bar(progress, "plan configurations") as on_progress,
    ):
        res = run_planning_report(
            ex if ex is not None else ExecutorSpec(config_dir, model_path, parameterized),
            config_dir,
            out_dir,
            seed=seed,
            d1_unrescuable=todo,
            execute=execute,
            strips=strips and execute,
            workers=n_workers,
            on_progress=on_progress,
        )
    out.print(
        f"D2: {res['d2_without_one_step_plan']} of 10 without a one-step plan; "
        + (
            f"executed u-plans grasped: open-loop {res['success_open-loop']}, re-plan "
            f"{res['success_re-plan']}; "
            if execute
            else ""
        )
        + (f"D1 two-step recovery {res['d1_recovered']}/{res['d1_unrescuable']}; " if d1 else "")
        + f"report: {out_dir / 'planning.md'}"
    )


@evaluate_app.command("world", cls=Command)
@cli_command
def evaluate_world(
    out_dir: OutDir = Path("reports/world"),
    config_dir: ConfigDir = Path("configs"),
) -> None:
    """Pictures of the world: the robot holding the tool at a push and a pull (Figs. 1, 3)."""
    from toolgrasp_cli.analysis.figures import world_figure
    from toolgrasp_cli.config import load_config

    with err.status("rendering the world"):
        info = world_figure(load_config(config_dir), out_dir)
    shown = ", ".join(f"{p['object']} {p['action']}" for p in info["panels"] if "action" in p)
    out.print(f"world figure ({shown}): {out_dir / 'world.png'}")


@evaluate_app.command("rescue", cls=Command)
@cli_command
def evaluate_rescue(
    model_path: ModelFile,
    n: Annotated[int, typer.Option("--n", help="Configurations to draw.")] = 50,
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of the draws, placement variation and noise.")
    ] = 0,
    out_dir: OutDir = Path("reports/rescue"),
    objects: Annotated[
        str, typer.Option("--objects", help="Comma-separated objects, cycled (default: all).")
    ] = "",
    depth: Annotated[
        int, typer.Option("--depth", help="Step budget of the oracle, planner and baselines.")
    ] = 2,
    workers: Workers = 0,
    verify: Annotated[
        bool,
        flag(
            "--verify/--no-verify",
            help="Check the planner's executed sequences against the oracle's outcomes.",
        ),
    ] = True,
    metric: Annotated[
        str,
        typer.Option(
            "--metric", help="The planner's ranking: u (the paper's, default) or p_grasp."
        ),
    ] = "u",
    parameterized: Annotated[
        bool,
        flag(
            "--parameterized",
            help="Also run the parameterized planner (it chooses each action's parameters); "
            "the model must be trained on a parameterized dataset, e.g. r10k-params.",
        ),
    ] = False,
    progress: ShowProgress = True,
    config_dir: ConfigDir = Path("configs"),
) -> None:
    """Rescue benchmark: the planner against a simulation oracle on drawn configurations."""

    from toolgrasp_cli.analysis.rescue import prepare_rescue, run_rescue
    from toolgrasp_cli.config import ConfigError, load_config
    from toolgrasp_cli.planning import METRICS
    from toolgrasp_cli.rescue import RANDOM_SEEDS

    if metric not in METRICS:
        raise ConfigError(f"--metric: {metric!r} is not one of {', '.join(METRICS)}")
    confs = prepare_rescue(
        model_path,
        n=n,
        seed=seed,
        objects=parse_names(objects),
        depth=depth,
        config_dir=config_dir,
        parameterized=parameterized,
    )
    warn_other_world(model_path, load_config(config_dir).digest())  # (both checked by now)
    with progress_bar(progress, "rescue", total=len(confs)) as on_progress:
        res = run_rescue(
            model_path,
            out_dir,
            confs,
            seed=seed,
            depth=depth,
            workers=workers or None,
            config_dir=config_dir,
            verify=verify,
            metric=metric,
            parameterized=parameterized,
            on_progress=on_progress,
        )
    ratio = "n/a" if res["planner_over_oracle"] is None else f"{res['planner_over_oracle']:.0%}"
    if parameterized:
        out.print(
            f"parameterized planner: rescued {res['param_planner_rescued']} (open loop "
            f"{res['param_planner_open_loop_rescued']}), {res['param_beyond_oracle']} where no "
            f"fixed plan can; mean steps {res['param_steps_mean']} vs fixed "
            f"{res['fixed_steps_mean']} on the {res['both_rescued']} both rescued"
        )
    out.print(
        f"{res['n']} configuration{'s' if res['n'] != 1 else ''}, {res['ungraspable']} "
        "ungraspable at the start; rescued: "
        f"oracle {res['oracle_rescued']}, planner {res['planner_rescued']} ({ratio} of the "
        f"oracle), open loop {res['planner_open_loop_rescued']}, a8 {res['a8_rescued']}, "
        f"random {res['random_rescued']:.1f} (mean of {RANDOM_SEEDS} seeds); "
        f"{res['seconds_per_configuration']:.1f} s a "
        f"configuration; report: {out_dir / 'rescue.md'}"
    )


@evaluate_app.command("parameters", cls=Command)
@cli_command
def evaluate_parameters(
    dataset: Annotated[
        Path,
        typer.Argument(help="A parameterized dataset (.mcap), e.g. datasets/r10k-params.mcap."),
    ],
    out_dir: OutDir = Path("reports/params"),
) -> None:
    """What the action parameters do: parameter -> effect correlations and figures."""
    from toolgrasp_cli.analysis.params import run_parameters

    res = run_parameters(dataset, out_dir)
    out.print(
        f"{res['trials']} usable trials, {res['pairs']} (action, parameter) pairs; report: "
        f"{out_dir / 'parameters.md'}"
    )


@evaluate_app.command("learning-curve", cls=Command)
@cli_command
def evaluate_learning_curve(
    train: Annotated[list[Path], typer.Option("--train", help="Random-configuration dataset(s).")],
    test: Annotated[
        list[Path], typer.Option("--test", help="Held-out random-configuration dataset(s).")
    ],
    sizes: Annotated[
        str, typer.Option("--sizes", help="Comma-separated training-set sizes (trials).")
    ] = "600,2000,5000,10000",
    kind: Annotated[
        str, typer.Option("--kind", help="Model kind (et_box, gp, linear).")
    ] = "et_box",
    rescue_n: Annotated[
        int,
        typer.Option(
            "--rescue-n", min=0, help="evaluate rescue configurations per size (0: skip)."
        ),
    ] = 50,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the models and the rescue.")] = 0,
    workers: Workers = 0,
    out_dir: OutDir = Path("reports/scale/learning-curve"),
    config_dir: ConfigDir = Path("configs"),
) -> None:
    """Grasp-prediction accuracy and rescue success against the training-set size (models
    trained on the first poses of every object of the training dataset)."""
    from toolgrasp_cli.analysis.scale import run_learning_curve
    from toolgrasp_cli.config import ConfigError

    (kind,) = parse_kinds(kind, "--kind", single=True)
    try:
        ns = [int(v) for v in sizes.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--sizes: {sizes!r} is not a comma-separated list of integers") from None
    res = run_learning_curve(
        train,
        test,
        out_dir,
        sizes=ns,
        kind=kind,
        seed=seed,
        rescue_n=rescue_n,
        workers=workers or None,
        config_dir=config_dir,
    )
    cells = "; ".join(
        f"{r['trials']} trials: accuracy {r['accuracy']:.1%} (no change {r['baseline']:.1%})"
        + (f", planner/oracle {r['planner_over_oracle']}" if "planner_over_oracle" in r else "")
        for r in res["rows"]
    )
    out.print(f"{cells}; report: {out_dir / 'learning_curve.md'}")


@evaluate_app.command("spread", cls=Command)
@cli_command
def evaluate_spread(
    paths: Annotated[
        list[Path],
        typer.Argument(help="Dataset(s) of a grid with repeats >= 2 (.mcap), e.g. spread."),
    ],
    train: Annotated[
        list[Path] | None,
        typer.Option(
            "--train",
            help="Also judge a model trained on these dataset(s) on the repeated trials.",
        ),
    ] = None,
    kind: Annotated[
        str, typer.Option("--kind", help="Model kind with --train (et_box, gp, linear).")
    ] = "et_box",
    seed: Annotated[int, typer.Option("--seed", help="Seed of the model and its draws.")] = 0,
    grasp_samples: Annotated[
        int,
        typer.Option(
            "--grasp-samples",
            min=0,
            help="With --train, also each trial's p_grasp from this many states drawn from the "
            "predictive distribution (every one graded: one grasp evaluation each), and its "
            "calibration against the outcomes (0: skip).",
        ),
    ] = 0,
    workers: GradeWorkers = 0,
    out_dir: OutDir = Path("reports/scale/spread"),
    config_dir: ConfigDir = Path("configs"),
    progress: ShowProgress = True,
) -> None:
    """How much of an action's outcome its configuration decides: where repeated trials of one
    configuration end on both sides of the grasp boundary, and the accuracy ceiling that sets
    for any grasp predictor (with --train, a model's accuracy beside it)."""
    from toolgrasp_cli.analysis.spread import run_spread

    (kind,) = parse_kinds(kind, "--kind", single=True)
    with progress_bar(progress, "grade the repeated trials") as on_progress:
        res = run_spread(
            paths,
            out_dir,
            train_paths=train or [],
            kind=kind,
            config_dir=config_dir,
            seed=seed,
            grasp_samples=grasp_samples,
            workers=workers,
            on_progress=on_progress,
        )
    cells = "; ".join(
        f"{ds}: {r['configurations']} configurations, ceiling "
        f"{r['ceiling_low']:.1%}-{r['ceiling_high']:.1%}"
        + (f", model {r['model']['accuracy']:.1%}" if r.get("model", {}).get("trials") else "")
        for ds, r in res["datasets"].items()
        if "ceiling_low" in r
    )
    out.print(f"{cells}; report: {out_dir / 'spread.md'}")
