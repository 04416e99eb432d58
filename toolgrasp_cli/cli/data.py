"""The commands that make and read the data and the models: ``collect``, ``report``,
``train`` and ``inspect``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from toolgrasp_cli.cli.face import (
    Command,
    ConfigDir,
    ShowProgress,
    Workers,
    app,
    cli_command,
    err,
    flag,
    out,
    parse_actions,
    parse_kinds,
    parse_names,
    print_error,
    print_warning,
    progress_bar,
)


@app.command(cls=Command)
@cli_command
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
    workers: Workers = 0,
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
        flag(
            "--grasp-check", help="Execute the best grasp of graspable after-states with the arm."
        ),
    ] = False,
    progress: ShowProgress = True,
    yes: Annotated[
        bool, flag("--yes", help="Collect a grid above the size limit (50,000 trials).")
    ] = False,
) -> None:
    """Collect (s, a, s') trials over a grid into an MCAP dataset; resumes an interrupted run."""

    from toolgrasp_cli.collect import MAX_TRIALS
    from toolgrasp_cli.collect import collect as run_collect

    out_path = out_path or Path("datasets") / f"{Path(grid).stem}.mcap"
    with progress_bar(progress, f"collect {grid}") as on_progress:
        try:
            res = run_collect(
                grid,
                out_path,
                config_dir=config_dir,
                workers=workers or None,
                seed=seed,
                objects=parse_names(objects),
                actions=parse_names(actions),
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
    parts = out_path.with_name(out_path.name + ".parts")
    where = " and ".join(str(p) for p in (out_path, parts) if p.exists()) or str(parts)
    err.print(
        f"interrupted: {n} stored in {where}; run the same command again to resume "
        f"(it finishes {out_path})",
        highlight=False,
        soft_wrap=True,
    )
    raise typer.Exit(130)


@app.command(cls=Command)
@cli_command
def report(
    reports: Annotated[
        Path, typer.Argument(help="The reports folder the analyses filled (make reproduce).")
    ] = Path("reports"),
) -> None:
    """Assemble reports/REPORT.md from the analyses, the paper's numbers beside ours."""
    from toolgrasp_cli.analysis.report import write_report

    path = write_report(reports)
    out.print(f"report: {path}")


@app.command(cls=Command)
@cli_command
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
    max_features: Annotated[
        float | None,
        typer.Option(
            "--max-features",
            min=0.0,
            max=1.0,
            help="et_box only: the share of the inputs each split of its trees chooses among, "
            "in (0, 1] (default: 0.5 for an action without parameters, 1.0 for a "
            "parameterized one; 1.0 for all before 2026-12-25, docs/models.md).",
            show_default=False,
        ),
    ] = None,
    actions: Annotated[
        str,
        typer.Option(
            "--actions",
            help="Actions to train: all (the ten; each needs 5 usable trials), available "
            "(those that have them; the others are left out and listed in the metadata) or a "
            "comma-separated list (a1..a10). A model of fewer actions plans in a world whose "
            "actions.toml enables those.",
        ),
    ] = "all",
    progress: ShowProgress = True,
) -> None:
    """Train one regressor per action of s' - s = f_a(s) and save it (skops + JSON sidecar)."""
    (kind,) = parse_kinds(kind, "--kind", single=True)
    chosen = parse_actions(actions)
    from toolgrasp_cli.config import ConfigError

    for name, value in (("--min-samples-leaf", min_samples_leaf), ("--max-features", max_features)):
        if value is not None and kind != "et_box":
            raise ConfigError(f"{name} applies to et_box's trees, not to a {kind} model")
    if max_features is not None and max_features <= 0.0:
        raise ConfigError(
            f"--max-features: {max_features} is not in (0, 1]: a split needs an input"
        )
    from toolgrasp_cli.analysis.regression import run_train
    from toolgrasp_cli.models import model_target

    out_path = model_target(out_path or Path("models") / f"{kind}.skops")  # before any work
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with progress_bar(progress, f"train {kind}") as on_progress:
        path = run_train(
            datasets,
            kind,
            out_path,
            seed,
            actions=chosen,
            on_progress=on_progress,
            min_samples_leaf=min_samples_leaf,
            max_features=max_features,
        )
    out.print(f"{kind} model: {path}")


@app.command(cls=Command)
@cli_command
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
    as_json: Annotated[
        bool,
        flag("--json", help="A model's whole metadata as JSON (its training scores too)."),
    ] = False,
) -> None:
    """Summarize a dataset (counts per object / action / status, config) or a model (what it
    was trained on, in which world, with which versions, and whether its files are intact)."""
    if csv is not None:
        if path.suffix == ".skops":
            from toolgrasp_cli.config import ConfigError

            raise ConfigError("--csv: a model has no trials to write; give a dataset (.mcap)")
        from toolgrasp_cli.dataset.table import csv_target

        csv_target(csv)  # refused before the dataset is read
    if path.suffix == ".skops":
        from toolgrasp_cli.models import model_info

        info = model_info(path)
        if as_json:
            import json

            out.print_json(json.dumps(info, default=str))
        else:
            out.print(_model_table(path, info))
        checks = {
            "model_sha256_ok": "the model file",
            "predictor_sha256_ok": "its prediction arrays",
        }
        damaged = [what for key, what in checks.items() if info.get(key) is False]
        if damaged:
            # after the summary, so that a script sees the failed check in the exit code
            verb = "does" if len(damaged) == 1 else "do"
            print_error(
                f"{path}: {' and '.join(damaged)} {verb} not match the hashes in its metadata "
                "(damaged or changed since it was saved)"
            )
            raise typer.Exit(1)
        return
    from toolgrasp_cli.dataset.inspect import render, summarize
    from toolgrasp_cli.dataset.mcap_io import read_records

    res = read_records(path)
    summary = summarize(path, res)
    for problem in summary.problems:
        print_warning(problem)
    out.print(render(summary))
    if csv is not None:
        from toolgrasp_cli.dataset.table import records_to_frame, write_trials_csv

        df = records_to_frame(res.records, res.point_counts)
        out.print(f"{len(df)} trials, {len(df.columns)} columns: {write_trials_csv(df, csv)}")


def _model_table(path: Path, info: dict[str, Any]) -> Any:
    """The summary ``inspect`` prints of a model: its kind and parameters, actions and trials,
    the datasets and world configs it was trained on, its versions, and its files' hashes."""
    from rich.table import Table

    params = info.get("params") or {}
    kind = str(info.get("kind", "?"))
    shown = {
        "et_box": ("n_estimators", "min_samples_leaf", "max_features"),
        "gp": ("gp_max_trials", "n_restarts_optimizer"),
    }.get(kind, ())
    shown_params = dict(params)
    if kind == "et_box" and "max_features" in params and params["max_features"] is None:
        from toolgrasp_cli.models import FIXED_SPLIT_SHARE  # (ActionModel.split_share)

        shown_params["max_features"] = f"{FIXED_SPLIT_SHARE}, 1.0 with parameters"
    settings = ", ".join(f"{k} {shown_params[k]}" for k in shown if k in params)
    n_trials = info.get("n_trials") or {}
    skipped = info.get("skipped_actions") or {}
    datasets = info.get("datasets") or []
    versions = info.get("versions") or {}

    def ok(key: str) -> str:
        if key not in info:
            return "not recorded"
        return "matches its metadata" if info[key] else "DOES NOT MATCH its metadata"

    rows = [
        ("kind", f"{kind}" + (f" ({settings})" if settings else "")),
        ("seed", str(info.get("random_state", "?"))),
        (
            "trials per action",
            ", ".join(f"{a} {n_trials.get(a, '?')}" for a in info.get("actions", [])),
        ),
        *([("left out", "; ".join(skipped.values()))] if skipped else []),
        (
            "trained on",
            "; ".join(f"{d['path']} (sha256 {str(d.get('sha256'))[:12]})" for d in datasets)
            or "not recorded",
        ),
        ("world config", ", ".join(info.get("config_digests") or []) or "not recorded"),
        ("created", str(info.get("created", "?"))),
        ("versions", ", ".join(f"{k} {v}" for k, v in versions.items())),
        ("model file", ok("model_sha256_ok")),
        ("prediction arrays", ok("predictor_sha256_ok")),
    ]
    table = Table(title=f"Model {path}", show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value", overflow="fold")
    for k, v in rows:
        table.add_row(k, v)
    return table
