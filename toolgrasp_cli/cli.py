"""The ``toolgrasp`` command line: thin wrappers, no science (that lives in the modules)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console

from toolgrasp_cli import __version__

app = typer.Typer(
    name="toolgrasp",
    help="Make objects graspable in a shelf cell by pushing and pulling them with a tool.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
err = Console(stderr=True)
out = Console()

F = TypeVar("F", bound=Callable[..., Any])


def _user_errors(fn: F) -> F:
    """Turn the project's expected errors (bad config, damaged file, ...) into one line on stderr
    and exit code 2, instead of a traceback."""

    @wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from toolgrasp_cli.config import ConfigError
        from toolgrasp_cli.dataset.mcap_io import DatasetError

        errors: tuple[type[BaseException], ...] = (ConfigError, DatasetError, FileNotFoundError)
        try:
            from toolgrasp_cli.models import ModelError, ModelFileError

            errors += (ModelError, ModelFileError)
        except ImportError:  # pragma: no cover - models are optional at import time
            pass
        try:
            return fn(*args, **kwargs)
        except errors as e:
            err.print(f"[red]error:[/red] {e}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None

    return wrapper  # type: ignore[return-value]


def _version(value: bool) -> None:
    if value:
        out.print(f"toolgrasp {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """toolgrasp: collect trials, train action models, evaluate them, plan tool actions."""


@app.command()
@_user_errors
def collect(
    grid: Annotated[
        str,
        typer.Argument(
            help="Grid name in <config-dir>/datasets/ (d1, d2) or a path to a grid TOML."
        ),
    ],
    out_path: Annotated[Path, typer.Option("--out", help="Dataset file (.mcap).")] = Path(
        "datasets/out.mcap"
    ),
    config_dir: Annotated[
        Path, typer.Option("--config-dir", help="World, objects, actions and grids.")
    ] = Path("configs"),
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
        typer.Option(
            "--grasp-check", help="Execute the best grasp of graspable after-states with the arm."
        ),
    ] = False,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Show a progress bar.")
    ] = True,
) -> None:
    """Collect (s, a, s') trials over a grid into an MCAP dataset; resumes an interrupted run."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from toolgrasp_cli.collect import collect as run_collect

    objs = tuple(o.strip() for o in objects.split(",") if o.strip())
    acts = tuple(a.strip() for a in actions.split(",") if a.strip())
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err,
        disable=not progress,
        transient=False,
    ) as bar:
        task = bar.add_task(f"collect {grid}", total=None)

        def on_progress(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        res = run_collect(
            grid,
            out_path,
            config_dir=config_dir,
            workers=workers or None,
            seed=seed,
            objects=objs,
            actions=acts,
            backend=backend,
            scheduler=scheduler or None,
            grasp_check=grasp_check,
            on_progress=on_progress,
        )
    counts = ", ".join(f"{k} {v}" for k, v in sorted(res.status_counts.items())) or "nothing to run"
    out.print(
        f"{res.path}: {res.total_in_file} trials in the file; ran {res.ran} ({counts}), "
        f"{res.skipped} already there"
    )


@app.command()
@_user_errors
def inspect(
    path: Annotated[Path, typer.Argument(help="A dataset (.mcap) or a model (.skops).")],
) -> None:
    """Summarize a dataset (counts per object / action / status, config) or a model's metadata."""
    if path.suffix == ".skops":
        import json

        from toolgrasp_cli.models import model_info

        out.print_json(json.dumps(model_info(path), default=str))
        return
    from toolgrasp_cli.dataset.inspect import render, summarize

    summary = summarize(path)
    for problem in summary.problems:
        err.print(f"[yellow]warning:[/yellow] {problem}", highlight=False, soft_wrap=True)
    out.print(render(summary))


def run() -> None:  # pragma: no cover - console entry point helper
    app()
    sys.exit(0)
