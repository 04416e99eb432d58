"""The ``toolgrasp`` command line: thin wrappers, no science (that lives in the modules).

One face for every command: a model kind is ``--kind``/``--kinds``, a model file ``--model``, an
output file ``--out``, an output folder ``--out-dir``. Results go to stdout; progress bars, the
errors and a last line with the elapsed time go to stderr. Heavy modules are imported inside the
commands that need them, so that ``toolgrasp plan`` starts fast.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import wraps
from inspect import cleandoc
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer
from rich.console import Console
from typer.core import TyperCommand, TyperGroup

from toolgrasp_cli import __version__

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

    from toolgrasp_cli.config import Config
    from toolgrasp_cli.execution import Executor, Placement
    from toolgrasp_cli.planning import Metric, PlanTree
    from toolgrasp_cli.progress import ProgressHook


class _FlagHelp:
    """Shows ``--help`` as the flag it is (typer prints ``<bool>`` beside it, as if it took a
    value)."""

    def get_help_option(self, ctx: Any) -> Any:
        opt = super().get_help_option(ctx)  # type: ignore[misc]
        if opt is not None:
            opt.metavar = ""
        return opt


class _Command(_FlagHelp, TyperCommand):
    """A toolgrasp command; its help is its docstring with each paragraph on one line (the
    terminal's width wraps it: typer would keep the source's line breaks, mid-sentence)."""

    def __init__(self, *args: Any, help: str | None = None, **kwargs: Any) -> None:
        if help:
            paragraphs = cleandoc(help).split("\n\n")
            help = "\n\n".join(" ".join(p.split()) for p in paragraphs)
        super().__init__(*args, help=help, **kwargs)


class _Group(_FlagHelp, TyperGroup):
    """A toolgrasp command group."""


app = typer.Typer(
    name="toolgrasp",
    help="Make objects graspable in a shelf cell by pushing and pulling them with a tool.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=_Group,
)

err = Console(stderr=True, emoji=False)
out = Console(emoji=False, soft_wrap=True)
"""Results on stdout: a result line stays one line (a log or ``grep`` reads it whole; the
terminal wraps it for the eye); tables still fit the console's width."""

F = TypeVar("F", bound=Callable[..., Any])

PLANS_SHOWN = 6
"""Plans ``toolgrasp plan`` lists, best first."""

_USER_ERRORS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("toolgrasp_cli.config", ("ConfigError",)),
    ("toolgrasp_cli.dataset.mcap_io", ("DatasetError",)),
    ("toolgrasp_cli.predictor", ("ModelError", "ModelFileError")),
)
"""The project's expected errors (bad config, damaged dataset, unusable model), by module."""


def _is_user_error(exc: BaseException) -> bool:
    """Whether ``exc`` is one of :data:`_USER_ERRORS` (or a path that cannot be used: missing,
    a file where a folder is asked for or the reverse, not writable). Only modules already
    imported are looked at: an error class whose module was never imported cannot have been
    raised, and importing them here would cost ``plan`` its start-up time."""
    types: list[type[BaseException]] = [
        FileNotFoundError,
        FileExistsError,
        NotADirectoryError,
        IsADirectoryError,
        PermissionError,
    ]
    for module, names in _USER_ERRORS:
        mod = sys.modules.get(module)
        if mod is not None:
            types += [getattr(mod, n) for n in names]
    return isinstance(exc, tuple(types))


def _elapsed(seconds: float) -> str:
    """``4.2 s`` or ``3 min 12 s``."""
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, rest = divmod(round(seconds), 60)
    return f"{minutes} min {rest} s"


def _command(fn: F) -> F:
    """A command's common face: the project's expected errors become one line on stderr and
    exit code 2 instead of a traceback; a finished command ends with its elapsed time (stderr)."""
    name = fn.__name__.replace("_", " ")

    @wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            result = fn(*args, **kwargs)
        except Exception as e:
            if not _is_user_error(e):
                raise
            err.print(f"[red]error:[/red] {e}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None
        err.print(
            f"toolgrasp {name}: done in {_elapsed(time.perf_counter() - t0)}",
            highlight=False,
            style="dim",
        )
        return result

    return wrapper  # type: ignore[return-value]


def _version(value: bool) -> None:
    if value:
        out.print(f"toolgrasp {__version__}", highlight=False)
        raise typer.Exit()


def _flag(*decls: str, help: str) -> Any:
    """A boolean option shown as a flag (without typer's ``<bool>``, as if it took a value)."""
    return typer.Option(*decls, metavar="", help=help)


def _kinds(text: str, option: str = "--kinds", *, single: bool = False) -> tuple[str, ...]:
    """The model kinds of ``option`` (comma-separated), checked before anything is trained."""
    from toolgrasp_cli.config import ConfigError
    from toolgrasp_cli.predictor import KINDS

    kinds = tuple(dict.fromkeys(_names(text)))
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds or (single and len(kinds) > 1):
        what = "one model kind" if single else "a list of model kinds"
        raise ConfigError(f"{option}: {text!r} is not {what} (known: {', '.join(KINDS)})")
    return kinds


def _names(text: str) -> tuple[str, ...]:
    """A comma-separated list option (``--objects``, ``--actions``)."""
    return tuple(o.strip() for o in text.split(",") if o.strip())


ConfigDir = Annotated[
    Path,
    typer.Option("--config-dir", help="Folder of the world, objects, actions and grids (TOML)."),
]
ShowProgress = Annotated[bool, _flag("--progress/--no-progress", help="Show a progress bar.")]
OutDir = Annotated[
    Path, typer.Option("--out-dir", help="Folder the report is written into (created if missing).")
]
ModelFile = Annotated[
    Path, typer.Option("--model", help="A trained model file (.skops, from toolgrasp train).")
]
GradeWorkers = Annotated[
    int,
    typer.Option(
        "--workers",
        min=0,
        help="Worker processes that grade the predicted states (0: all cores; the grades do "
        "not depend on it).",
    ),
]
CacheDir = Annotated[
    Path | None,
    typer.Option(
        "--cache-dir",
        help="Keep every split's fitted predictions here and reuse them (keyed on the data, "
        "the seed and the code): evaluate errors and evaluate accuracy on the same data then "
        "fit each model once between them.",
    ),
]


@app.callback()
def main(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, metavar="", help="Print the version."
        ),
    ] = False,
) -> None:
    """toolgrasp: collect trials, train action models, evaluate them, plan tool actions."""


def _progress(enabled: bool) -> Progress:
    """The progress bar of the long commands (on stderr, kept when done)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err,
        disable=not enabled,
        transient=False,
    )


@contextmanager
def _one_blas_thread() -> Iterator[None]:
    """One BLAS thread while planning: the planner's matrices have a few dozen rows, and on busy
    cores threads mostly wait for each other (the results do not depend on it). The rescue
    workers do the same."""
    import scipy.linalg  # noqa: F401  # scipy's own BLAS is loaded now, so the limit covers it
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


@contextmanager
def _bar(enabled: bool, description: str, total: int | None = None) -> Iterator[ProgressHook]:
    """A progress bar for one long step; yields the ``on_progress(done, total)`` hook the
    step's function takes. Without a ``total`` known at the start, the bar appears at the
    step's first report: a step refused before any work (a bad path, a missing config)
    prints its error alone."""
    bar = _progress(enabled)
    task: TaskID | None = None

    def start(of: int | None) -> TaskID:
        bar.start()
        return bar.add_task(description, total=of)

    def on_progress(done: int, total: int) -> None:
        nonlocal task
        if task is None:
            task = start(total)
        bar.update(task, completed=done, total=total)

    if total is not None:
        task = start(total)
    try:
        yield on_progress
    finally:
        if task is not None:
            bar.stop()


@app.command(cls=_Command)
@_command
def collect(
    grid: Annotated[
        str,
        typer.Argument(
            help="Grid name in <config-dir>/datasets/ (d1, d2) or a path to a grid TOML."
        ),
    ],
    out_path: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Dataset file to write (.mcap); an interrupted run resumes into it. "
            "Default: datasets/<grid>.mcap.",
            show_default=False,
        ),
    ] = None,
    config_dir: ConfigDir = Path("configs"),
    workers: Annotated[
        int, typer.Option("--workers", min=0, help="Worker processes (0: all cores).")
    ] = 0,
    seed: Annotated[
        int, typer.Option("--seed", help="Run seed; each trial's seed derives from it.")
    ] = 0,
    objects: Annotated[
        str, typer.Option("--objects", help="Comma-separated subset of objects.")
    ] = "",
    actions: Annotated[
        str, typer.Option("--actions", help="Comma-separated subset of actions (a1..a10).")
    ] = "",
    backend: Annotated[
        str, typer.Option("--backend", help="loky (local processes) or dask.")
    ] = "loky",
    scheduler: Annotated[
        str, typer.Option("--scheduler", help="Dask scheduler address (with --backend dask).")
    ] = "",
    grasp_check: Annotated[
        bool,
        _flag(
            "--grasp-check", help="Execute the best grasp of graspable after-states with the arm."
        ),
    ] = False,
    progress: ShowProgress = True,
    yes: Annotated[
        bool, _flag("--yes", help="Collect a grid above the size limit (50,000 trials).")
    ] = False,
) -> None:
    """Collect (s, a, s') trials over a grid into an MCAP dataset; resumes an interrupted run."""

    from toolgrasp_cli.collect import MAX_TRIALS
    from toolgrasp_cli.collect import collect as run_collect

    out_path = out_path or Path("datasets") / f"{Path(grid).stem}.mcap"
    with _bar(progress, f"collect {grid}") as on_progress:
        try:
            res = run_collect(
                grid,
                out_path,
                config_dir=config_dir,
                workers=workers or None,
                seed=seed,
                objects=_names(objects),
                actions=_names(actions),
                backend=backend,
                scheduler=scheduler or None,
                grasp_check=grasp_check,
                on_progress=on_progress,
                max_trials=None if yes else MAX_TRIALS,
            )
        except KeyboardInterrupt:
            _interrupted(out_path)
    counts = ", ".join(f"{k} {v}" for k, v in sorted(res.status_counts.items())) or "nothing to run"
    out.print(
        f"{res.path}: {res.total_in_file} trials in the file; ran {res.ran} ({counts}), "
        f"{res.skipped} already there"
    )


def _interrupted(out_path: Path) -> None:
    """Ctrl-C during a collection: say what was kept and how to go on; exit code 130."""
    from toolgrasp_cli.dataset.mcap_io import completed_ids

    # Objects the interrupt left half-built (a PyBullet client) complain as they are collected.
    sys.unraisablehook = lambda _: None

    try:
        n = f"{len(completed_ids(out_path))} trials are"
    except Exception:  # the message matters more than the count
        n = "the trials finished so far are"
    err.print(
        f"interrupted: {n} stored in {out_path} (and {out_path}.parts); run the same "
        "command again to resume",
        highlight=False,
        soft_wrap=True,
    )
    raise typer.Exit(130)


evaluate_app = typer.Typer(
    help="The analyses: the paper's (dataset, errors, accuracy, plans, world) and beyond it "
    "(rescue, parameters, learning-curve, spread).",
    no_args_is_help=True,
    cls=_Group,
)
app.add_typer(evaluate_app, name="evaluate")


@evaluate_app.command("dataset", cls=_Command)
@_command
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


@evaluate_app.command("errors", cls=_Command)
@_command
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

    ks = _kinds(kinds)
    out_dir.mkdir(parents=True, exist_ok=True)
    with _bar(progress, "fit and test models") as on_progress:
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


@evaluate_app.command("accuracy", cls=_Command)
@_command
def evaluate_accuracy(
    train: Annotated[list[Path], typer.Option("--train", help="Training dataset(s).")],
    test: Annotated[
        list[Path] | None, typer.Option("--test", help="Test dataset(s), e.g. D2.")
    ] = None,
    out_dir: OutDir = Path("reports/accuracy"),
    loo: Annotated[
        bool, _flag("--leave-one-object-out", help="Only the leave-one-object-out folds.")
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
        _flag(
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

    ks = _kinds(kinds)
    with _bar(progress, "fit models, predict grasps") as on_progress:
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


@evaluate_app.command("plans", cls=_Command)
@_command
def evaluate_plans(
    model_path: ModelFile,
    d1: Annotated[
        Path | None,
        typer.Option("--d1", help="D1 dataset: recover its unrescuable configurations."),
    ] = None,
    out_dir: OutDir = Path("reports/planning"),
    execute: Annotated[
        bool, _flag("--execute/--no-execute", help="Execute the u-plans (Fig. 13).")
    ] = True,
    strips: Annotated[
        bool, _flag("--strips/--no-strips", help="Render a picture strip per execution.")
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
        _flag(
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
    if parameterized:
        check_model_parameters(model, str(model_path))
    n_workers = worker_count(workers)
    with (
        _one_blas_thread(),
        Executor(cfg, model, parameterized=parameterized)
        if n_workers == 1
        else nullcontext() as ex,
        _bar(progress, "plan configurations") as on_progress,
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


@evaluate_app.command("world", cls=_Command)
@_command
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


@evaluate_app.command("rescue", cls=_Command)
@_command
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
    workers: Annotated[int, typer.Option("--workers", help="Worker processes (0: all cores).")] = 0,
    verify: Annotated[
        bool,
        _flag(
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
        _flag(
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
    from toolgrasp_cli.config import ConfigError
    from toolgrasp_cli.planning import METRICS
    from toolgrasp_cli.rescue import RANDOM_SEEDS

    if workers < 0:
        raise ConfigError(f"--workers: must be 0 (all cores) or more, not {workers}")
    if metric not in METRICS:
        raise ConfigError(f"--metric: {metric!r} is not one of {', '.join(METRICS)}")
    confs = prepare_rescue(
        model_path,
        n=n,
        seed=seed,
        objects=_names(objects),
        depth=depth,
        config_dir=config_dir,
        parameterized=parameterized,
    )
    with _bar(progress, "rescue", total=len(confs)) as on_progress:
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


@evaluate_app.command("parameters", cls=_Command)
@_command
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


@evaluate_app.command("learning-curve", cls=_Command)
@_command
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
        typer.Option("--rescue-n", help="evaluate rescue configurations per size (0: skip)."),
    ] = 50,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the models and the rescue.")] = 0,
    workers: Annotated[int, typer.Option("--workers", help="Worker processes (0: all cores).")] = 0,
    out_dir: OutDir = Path("reports/scale/learning-curve"),
    config_dir: ConfigDir = Path("configs"),
) -> None:
    """Grasp-prediction accuracy and rescue success against the training-set size (models
    trained on the first poses of every object of the training dataset)."""
    from toolgrasp_cli.analysis.scale import run_learning_curve
    from toolgrasp_cli.config import ConfigError

    (kind,) = _kinds(kind, "--kind", single=True)
    try:
        ns = [int(v) for v in sizes.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--sizes: {sizes!r} is not a comma-separated list of integers") from None
    if rescue_n < 0 or workers < 0:
        raise ConfigError("--rescue-n and --workers must be 0 or more")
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


@evaluate_app.command("spread", cls=_Command)
@_command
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

    (kind,) = _kinds(kind, "--kind", single=True)
    with _bar(progress, "grade the repeated trials") as on_progress:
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


@app.command(cls=_Command)
@_command
def report(
    reports: Annotated[
        Path, typer.Argument(help="The reports folder the analyses filled (make reproduce).")
    ] = Path("reports"),
) -> None:
    """Assemble reports/REPORT.md from the analyses, the paper's numbers beside ours."""
    from toolgrasp_cli.analysis.report import write_report

    path = write_report(reports)
    out.print(f"report: {path}")


@app.command(cls=_Command)
@_command
def train(
    datasets: Annotated[list[Path], typer.Argument(help="Dataset file(s) (.mcap).")],
    kind: Annotated[
        str,
        typer.Option(
            "--kind",
            help="Model kind: et_box (recommended: trains on 10^4 trials in well under a "
            "minute, with a spread), gp (the paper's; an exact GP on at most 200 trials an "
            "action) or linear.",
        ),
    ] = "et_box",
    out_path: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Model file to write (.skops, and its .json metadata). Default: "
            "models/<kind>.skops.",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[
        int,
        typer.Option("--seed", help="Seed of the GP optimizer restarts and of the trees."),
    ] = 0,
    min_samples_leaf: Annotated[
        int | None,
        typer.Option(
            "--min-samples-leaf",
            min=1,
            help="et_box only: fewest trials in a leaf of its trees (default 1; 2 before "
            "2026-12-17, docs/models.md).",
            show_default=False,
        ),
    ] = None,
    progress: ShowProgress = True,
) -> None:
    """Train one regressor per action of s' - s = f_a(s) and save it (skops + JSON sidecar)."""
    (kind,) = _kinds(kind, "--kind", single=True)
    if min_samples_leaf is not None and kind != "et_box":
        from toolgrasp_cli.config import ConfigError

        raise ConfigError(f"--min-samples-leaf applies to et_box's trees, not to a {kind} model")
    from toolgrasp_cli.analysis.regression import run_train

    out_path = out_path or Path("models") / f"{kind}.skops"
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with _bar(progress, f"train {kind}") as on_progress:
        path = run_train(
            datasets,
            kind,
            out_path,
            seed,
            on_progress=on_progress,
            min_samples_leaf=min_samples_leaf,
        )
    out.print(f"{kind} model: {path}")


@app.command(cls=_Command)
@_command
def inspect(
    path: Annotated[Path, typer.Argument(help="A dataset (.mcap) or a model (.skops).")],
    csv: Annotated[
        Path | None,
        typer.Option(
            "--csv",
            help="Also write the dataset's trials to this .csv file: one row per trial, the "
            "columns of load_trials (docs/design.md, 'Data'), for tools outside Python.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Summarize a dataset (counts per object / action / status, config) or a model's metadata."""
    if csv is not None:
        if path.suffix == ".skops":
            from toolgrasp_cli.config import ConfigError

            raise ConfigError("--csv: a model has no trials to write; give a dataset (.mcap)")
        from toolgrasp_cli.dataset.table import csv_target

        csv_target(csv)  # refused before the dataset is read
    if path.suffix == ".skops":
        import json

        from toolgrasp_cli.models import model_info

        out.print_json(json.dumps(model_info(path), default=str))
        return
    from toolgrasp_cli.dataset.inspect import render, summarize
    from toolgrasp_cli.dataset.mcap_io import read_records

    res = read_records(path)
    summary = summarize(path, res)
    for problem in summary.problems:
        err.print(f"[yellow]warning:[/yellow] {problem}", highlight=False, soft_wrap=True)
    out.print(render(summary))
    if csv is not None:
        from toolgrasp_cli.dataset.table import records_to_frame, write_trials_csv

        df = records_to_frame(res.records, res.point_counts)
        out.print(f"{len(df)} trials, {len(df.columns)} columns: {write_trials_csv(df, csv)}")


@app.command(cls=_Command)
@_command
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
    execute: Annotated[bool, _flag("--execute", help="Execute in simulation, then grasp.")] = False,
    replan: Annotated[
        bool, _flag("--replan/--no-replan", help="Re-plan after every action (with --execute).")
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
        Path | None, typer.Option("--log", help="Write an MCAP log of the execution here.")
    ] = None,
    parameterized: Annotated[
        bool,
        _flag(
            "--parameterized",
            help="Choose each action's parameters (push/pull distance, height, contact "
            "offset, tool yaw) within actions.toml [parameters]; needs a model trained on a "
            "parameterized dataset (e.g. r10k-params).",
        ),
    ] = False,
    config_dir: ConfigDir = Path("configs"),
) -> None:
    """Plan tool actions that make an object graspable (and optionally execute them)."""
    from toolgrasp_cli.config import ConfigError, load_config, load_grid
    from toolgrasp_cli.execution import (
        Executor,
        check_model_parameters,
        placement_at,
        placement_from_grid,
    )
    from toolgrasp_cli.planning import METRICS
    from toolgrasp_cli.predictor import load_predictor

    if metric not in METRICS:
        raise ConfigError(f"--metric: {metric!r} is not one of {', '.join(METRICS)}")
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
    if parameterized:
        check_model_parameters(model, str(model_path))  # the message names the file
    with (
        _one_blas_thread(),
        Executor(cfg, model, depth=depth, parameterized=parameterized) as ex,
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


if __name__ == "__main__":
    app()
