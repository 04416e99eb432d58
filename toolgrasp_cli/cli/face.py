"""The face every ``toolgrasp`` command shares: the app and its consoles, how an expected error
becomes one line and exit code 2, the options several commands take, the progress bars.

Results go to stdout (:data:`out`); progress bars, the errors and a last line with the elapsed
time go to stderr (:data:`err`).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from functools import wraps
from inspect import cleandoc
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.text import Text
from typer.core import TyperCommand, TyperGroup

from toolgrasp_cli import __version__

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

    from toolgrasp_cli.progress import ProgressHook


class _FlagHelp:
    """Shows ``--help`` as the flag it is (typer prints ``<bool>`` beside it, as if it took a
    value)."""

    def get_help_option(self, ctx: Any) -> Any:
        opt = super().get_help_option(ctx)  # type: ignore[misc]
        if opt is not None:
            opt.metavar = ""
        return opt


class Command(_FlagHelp, TyperCommand):
    """A toolgrasp command; its help is its docstring with each paragraph on one line (the
    terminal's width wraps it: typer would keep the source's line breaks, mid-sentence)."""

    def __init__(self, *args: Any, help: str | None = None, **kwargs: Any) -> None:
        if help:
            paragraphs = cleandoc(help).split("\n\n")
            help = "\n\n".join(" ".join(p.split()) for p in paragraphs)
        super().__init__(*args, help=help, **kwargs)


class Group(_FlagHelp, TyperGroup):
    """A toolgrasp command group, and the one place the command line's own refusals (an
    unknown option, a missing one, a value out of its range) are printed: as one line, like
    the project's own errors (:func:`cli_command`), with exit code 2. Typer would print the
    usage and a framed panel; a log or ``grep`` reads one line whole, and every refusal then
    looks the same whichever part of the program made it."""

    def main(  # type: ignore[override]
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except typer.TyperException as e:
            if type(e).__name__ == "NoArgsIsHelpError":  # the help is already printed
                sys.exit(e.exit_code)
            ctx = getattr(e, "ctx", None)
            where = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            print_error(f"{e.format_message()}{where}")
            sys.exit(e.exit_code)
        except typer.Abort:
            err.print("Aborted!", highlight=False)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)  # (commands return None; an int: Exit's)


app = typer.Typer(
    name="toolgrasp",
    help="Make objects graspable in a shelf cell by pushing and pulling them with a tool.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=Group,
)

err = Console(stderr=True, emoji=False)
out = Console(emoji=False, soft_wrap=True)
"""Results on stdout: a result line stays one line (a log or ``grep`` reads it whole; the
terminal wraps it for the eye); tables still fit the console's width."""

F = TypeVar("F", bound=Callable[..., Any])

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


def cli_command(fn: F) -> F:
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
            print_error(_message(e))
            raise typer.Exit(2) from None
        err.print(
            f"toolgrasp {name}: done in {_elapsed(time.perf_counter() - t0)}",
            highlight=False,
            style="dim",
        )
        return result

    return wrapper  # type: ignore[return-value]


def _message(e: BaseException) -> str:
    """An error's line: the project's message as it is; an operating system's (a path that
    cannot be made or written) as ``path: reason``, without Python's ``[Errno 2]``."""
    if isinstance(e, OSError) and e.errno is not None and e.strerror and e.filename is not None:
        return f"{e.filename}: {e.strerror}"
    return str(e)


def print_error(message: str) -> None:
    """``error: message`` as one line on stderr (the message as it is: a bracket in a path is
    not read as markup)."""
    err.print(Text.assemble(("error:", "red"), " ", message), highlight=False, soft_wrap=True)


def print_warning(message: str) -> None:
    """``warning: message`` as one line on stderr (as text, like :func:`print_error`)."""
    err.print(Text.assemble(("warning:", "yellow"), " ", message), highlight=False, soft_wrap=True)


def warn_other_world(model_path: Path, digest: str) -> None:
    """A warning line where the model was trained in another world config than ``digest``."""
    from toolgrasp_cli.predictor import other_world

    why = other_world(model_path, digest)
    if why:
        print_warning(why)


def _version(value: bool) -> None:
    if value:
        out.print(f"toolgrasp {__version__}", highlight=False)
        raise typer.Exit()


def flag(*decls: str, help: str) -> Any:
    """A boolean option shown as a flag (without typer's ``<bool>``, as if it took a value)."""
    return typer.Option(*decls, metavar="", help=help)


def parse_kinds(text: str, option: str = "--kinds", *, single: bool = False) -> tuple[str, ...]:
    """The model kinds of ``option`` (comma-separated), checked before anything is trained."""
    from toolgrasp_cli.config import ConfigError
    from toolgrasp_cli.predictor import KINDS

    kinds = tuple(dict.fromkeys(parse_names(text)))
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds or (single and len(kinds) > 1):
        what = "one model kind" if single else "a list of model kinds"
        raise ConfigError(f"{option}: {text!r} is not {what} (known: {', '.join(KINDS)})")
    return kinds


def parse_actions(text: str) -> str | tuple[str, ...]:
    """``train --actions``: ``all``, ``available`` or a comma-separated list of action ids,
    checked before any data is read (a list in a1..a10 order, whatever order it was given in:
    the planner breaks its ties in the model's order)."""
    from toolgrasp_cli.config import ACTION_IDS, ConfigError

    if text.strip() in ("all", "available"):
        return text.strip()
    names = tuple(dict.fromkeys(parse_names(text)))
    bad = [a for a in names if a not in ACTION_IDS]
    if bad or not names:
        raise ConfigError(
            f"--actions: {text!r} is not all, available or a list of actions "
            f"({', '.join(ACTION_IDS)})"
        )
    return tuple(a for a in ACTION_IDS if a in names)  # in the actions' own order


def parse_names(text: str) -> tuple[str, ...]:
    """A comma-separated list option (``--objects``, ``--actions``)."""
    return tuple(o.strip() for o in text.split(",") if o.strip())


ConfigDir = Annotated[
    Path,
    typer.Option("--config-dir", help="Folder of the world, objects, actions and grids (TOML)."),
]
ShowProgress = Annotated[bool, flag("--progress/--no-progress", help="Show a progress bar.")]


def _out_dir(path: Path) -> Path:
    """``--out-dir`` refused where a file holds its name (the analysis would fail on its first
    write, with an errno)."""
    if path.exists() and not path.is_dir():
        raise typer.BadParameter(f"{path} is a file, not a folder")
    return path


OutDir = Annotated[
    Path,
    typer.Option(
        "--out-dir",
        callback=_out_dir,
        help="Folder the report is written into (created if missing).",
    ),
]
ModelFile = Annotated[
    Path, typer.Option("--model", help="A trained model file (.skops, from toolgrasp train).")
]
Workers = Annotated[int, typer.Option("--workers", min=0, help="Worker processes (0: all cores).")]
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
def one_blas_thread() -> Iterator[None]:
    """One BLAS thread while planning: the planner's matrices have a few dozen rows, and on busy
    cores threads mostly wait for each other (the results do not depend on it). The rescue
    workers do the same."""
    import scipy.linalg  # noqa: F401  # scipy's own BLAS is loaded now, so the limit covers it
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


@contextmanager
def progress_bar(
    enabled: bool, description: str, total: int | None = None
) -> Iterator[ProgressHook]:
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
