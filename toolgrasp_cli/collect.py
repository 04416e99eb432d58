"""Collect a grid of trials into an MCAP dataset, in parallel, resumably (``toolgrasp collect``).

Workers (joblib processes, or a Dask cluster through joblib's Dask backend) each build their own
world and return plain trial records; only this driver writes the dataset. Every finished trial is
flushed to a shard at once, so an interrupted run (Ctrl-C, kill -9) loses at most the trials in
flight, and the same command again runs only what is missing, then merges the shards.
"""

from __future__ import annotations

import math
import os
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli import __version__
from toolgrasp_cli.config import (
    Config,
    ConfigError,
    GridConfig,
    load_config,
    load_grid,
    resolve_grid_path,
)
from toolgrasp_cli.dataset.mcap_io import (
    DatasetWriteError,
    DatasetWriter,
    collection_lock,
    completed_ids,
    finalize,
    parts_dir,
    read_records,
)
from toolgrasp_cli.dataset.records import TrialRecord
from toolgrasp_cli.progress import worker_count
from toolgrasp_cli.provenance import code_digest
from toolgrasp_cli.trials import TrialSpec, chunks, expand_grid, run_chunk, trial_seed
from toolgrasp_cli.world.client import empty_shelf_window
from toolgrasp_cli.world.shelf import shelf_boxes

SCHEDULER_TIMEOUT_S = 5.0
"""How long ``--backend dask`` waits to reach its scheduler before it says it cannot."""


MAX_TRIALS = 50_000
"""Largest grid ``collect`` runs without ``--yes``: 83 times D1, about an hour on 2 workers."""
SECONDS_PER_TRIAL_PER_WORKER = 0.075 * 2
"""Seconds a trial with grasp labels takes one worker, from D1's collection on 2 workers
(docs/benchmarks.md): the rate behind :func:`estimated_seconds`."""


@dataclass(frozen=True)
class CollectResult:
    path: Path
    planned: int
    skipped: int
    ran: int
    total_in_file: int
    status_counts: dict[str, int]


_WATCH_THREAD = "toolgrasp-driver-watch"
WATCH_INTERVAL_S = 0.5
"""How often a local worker checks that its driver is alive."""


def exit_with_driver(driver_pid: int, interval_s: float = WATCH_INTERVAL_S) -> None:
    """End this worker process when the driver ``driver_pid`` (its parent) dies.

    Loky's workers are the driver's children; after a ``kill -9`` of the driver they would go on
    simulating, on the cores a resume needs. A daemon thread, started once a process, polls the
    parent pid and exits the process as soon as it changes (the orphan was re-parented), which
    also closes the pipes that keep loky's resource trackers alive.
    """
    if os.getpid() == driver_pid or os.getppid() != driver_pid:
        return  # in the driver itself, or not its direct child (e.g. a Dask worker)
    if any(t.name == _WATCH_THREAD for t in threading.enumerate()):
        return

    def watch() -> None:
        while os.getppid() == driver_pid:
            time.sleep(interval_s)
        os._exit(1)

    threading.Thread(target=watch, name=_WATCH_THREAD, daemon=True).start()


def _worker(
    cfg: Config,
    grid: GridConfig,
    specs: list[TrialSpec],
    seed: int,
    grasp_check: bool,
    grasp_labels: bool,
    background_window: NDArray[np.float32] | None = None,
    driver_pid: int | None = None,
) -> list[TrialRecord]:
    from threadpoolctl import threadpool_limits

    if driver_pid is not None:
        exit_with_driver(driver_pid)

    # One BLAS thread per worker: with several processes, more threads only fight (measured:
    # two processes ran slower than one).
    with threadpool_limits(limits=1):
        return run_chunk(cfg, grid, specs, seed, grasp_check, grasp_labels, background_window)


def default_chunk_size(n_trials: int, n_workers: int) -> int:
    """Trials per task: six tasks a worker balance the load; at most 25, so that an interrupted
    run loses little (a task's trials are written when it returns)."""
    return max(1, min(25, math.ceil(n_trials / (n_workers * 6))))


def config_metadata(cfg: Config, seed: int, grid_path: Path | None = None) -> dict[str, str]:
    """The config snapshot stored with a dataset: every config file's text, digest, seed, version."""
    root = Path(cfg.root)
    meta = {
        "toolgrasp_version": __version__,
        "code_version": __version__,
        "config_digest": cfg.digest(),
        "code_digest": code_digest(),
        "seed": str(seed),
    }
    if grid_path is not None:
        meta["grid"] = grid_path.read_text()
        meta["grid_path"] = str(grid_path)
    for name in ("world.toml", "objects.toml", "actions.toml"):
        meta[name] = (root / name).read_text()
    return meta


def estimated_seconds(n_trials: int, n_workers: int) -> float:
    """Wall-clock seconds a collection of ``n_trials`` takes on ``n_workers`` (D1's rate)."""
    return n_trials * SECONDS_PER_TRIAL_PER_WORKER / max(1, n_workers)


def _duration(seconds: float) -> str:
    for unit, size in (("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= 2 * size:
            return f"{seconds / size:.0f} {unit}"
    return f"{seconds:.0f} s"


def plan_trials(
    grid_arg: str,
    config_dir: str | Path,
    objects: Sequence[str] = (),
    actions: Sequence[str] = (),
    *,
    max_trials: int | None = MAX_TRIALS,
    n_workers: int = 1,
) -> tuple[Config, GridConfig, Path, list[TrialSpec]]:
    """Load and check everything, expand the grid and apply the filters (before any simulation).

    A grid of more than ``max_trials`` trials (after the filters, counted before it is expanded)
    is refused with its size and estimated time; ``None`` lifts the limit (``--yes``).
    """
    cfg = load_config(config_dir)
    grid_path = resolve_grid_path(grid_arg, config_dir)

    def check_size(g: GridConfig, path: Path) -> None:
        n = g.size(objects, actions)
        if max_trials is not None and n > max_trials:
            raise ConfigError(
                f"{path}: grid {g.name} has {n:,} trials, about "
                f"{_duration(estimated_seconds(n, n_workers))} on {n_workers} workers; more than "
                f"the limit of {max_trials:,}: pass --yes to collect it anyway"
            )

    grid = load_grid(grid_path, cfg, config_dir, check_size=check_size)
    specs = expand_grid(grid, cfg)
    for o in objects:
        if o not in grid.objects:
            raise ConfigError(
                f"--objects: {o!r} is not in grid {grid.name} ({', '.join(grid.objects)})"
            )
    for a in actions:
        if a not in grid.actions:
            raise ConfigError(
                f"--actions: {a!r} is not in grid {grid.name} ({', '.join(grid.actions)})"
            )
    if objects:
        specs = [s for s in specs if s.object in objects]
    if actions:
        specs = [s for s in specs if s.action in actions]
    return cfg, grid, grid_path, specs


def _check_resume(
    out: Path,
    cfg: Config,
    grid: GridConfig,
    seed: int,
    grasp_labels: bool,
    wanted: Sequence[str] = (),
    params: Mapping[str, Mapping[str, float]] | None = None,
) -> set[str]:
    """The trial ids ``out`` holds, after checking that this run may add to them (``wanted``:
    the ids this run asks for; other code is warned of only when some of them are to run;
    ``params``: the action parameters this run draws, by trial id).

    Refused (one line): a file that is not a toolgrasp dataset, trials of another grid, and
    trials collected with another config or seed, checked on every trial's own record (its
    config digest, its seed against the one this run's seed gives its grid index, and its
    action parameters against the ones this run draws for it), not only on the metadata
    record, which may be damaged (its checksum says so: a warning).
    """
    if not out.exists() and not parts_dir(out).exists():
        return set()
    res = read_records(out)  # refuses a file that is not a toolgrasp dataset
    recs = res.records
    done = {r.trial_id for r in recs}
    if not done:
        return done
    other_grids = sorted({r.dataset for r in recs} - {grid.name})
    if other_grids:
        raise ConfigError(
            f"{out}: holds trials of grid {', '.join(other_grids)}, not {grid.name}; "
            "use another --out"
        )
    for problem in res.problems:
        if "config metadata" in problem:
            warnings.warn(
                f"{problem}; the trials' own digests and seeds were checked", stacklevel=3
            )
    meta = res.metadata
    digest = cfg.digest()
    stored = (meta.get("config_digest"), *(r.config_digest for r in recs))
    old = next((d for d in stored if d and d != digest), None)
    if old and old != digest:
        raise ConfigError(
            f"{out}: was collected with config digest {old}, this config is {digest}; "
            "use another --out to keep both"
        )
    old_code = meta.get("code_digest")
    if old_code and old_code != code_digest() and not done.issuperset(wanted):
        warnings.warn(
            f"{out}: was collected by other code (digest {old_code}, this is "
            f"{code_digest()}); the trials resumed now mix both (another --out keeps "
            "them apart)",
            stacklevel=3,
        )
    labelled = meta.get("grasp_labels", "true") == "true"
    if labelled != grasp_labels:
        raise ConfigError(
            f"{out}: was collected {'with' if labelled else 'without'} grasp labels; "
            "resume the same way or use another --out"
        )
    if meta.get("seed") not in (None, str(seed)):
        raise ConfigError(
            f"{out}: was collected with --seed {meta.get('seed')}; resume with that seed "
            "or use another --out"
        )
    wrong = next((r for r in recs if r.seed != trial_seed(seed, r.index)), None)
    if wrong is not None:
        raise ConfigError(
            f"{out}: trial {wrong.trial_id} was not collected with --seed {seed} (its seed "
            f"{wrong.seed} does not derive from it); resume with the seed it was collected "
            "with or use another --out"
        )
    if params is not None:
        for r in recs:
            want = params.get(r.trial_id)
            if want is not None and dict(r.params) != dict(want):
                raise ConfigError(
                    f"{out}: trial {r.trial_id} was collected with action parameters "
                    f"{dict(r.params) or 'nominal'}, this config draws {dict(want) or 'nominal'} "
                    "(actions.toml [parameters] changed?); use another --out"
                )
    return done


def collect(
    grid_arg: str,
    out: str | Path,
    *,
    config_dir: str | Path = "configs",
    workers: int | None = None,
    seed: int = 0,
    objects: Sequence[str] = (),
    actions: Sequence[str] = (),
    backend: str = "loky",
    scheduler: str | None = None,
    grasp_check: bool = False,
    grasp_labels: bool = True,
    chunk_size: int | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    max_trials: int | None = MAX_TRIALS,
) -> CollectResult:
    """Run every trial of the grid that ``out`` does not hold yet; returns what was done.

    ``grasp_labels=False`` leaves the graspability fields empty (``None``): the dynamics alone,
    for training models, in about 60 % of the time (the benchmark's perception-and-logging run).
    A grid larger than ``max_trials`` is refused before it is expanded (``None``: no limit).
    """
    if grasp_check and not grasp_labels:
        raise ConfigError("grasp_check needs grasp_labels: it checks the trials labelled graspable")
    if Path(out).suffix.lower() != ".mcap":
        raise ConfigError(f"--out: {out}: a dataset is an MCAP file, its name ends in .mcap")
    from joblib import Parallel, delayed, parallel_config

    if backend not in ("loky", "dask"):
        raise ConfigError(f"--backend: unknown backend {backend!r} (loky or dask)")
    if backend == "dask" and not scheduler:
        raise ConfigError("--backend dask needs --scheduler ADDRESS (a running Dask scheduler)")
    n_workers = worker_count(workers)
    cfg, grid, grid_path, specs = plan_trials(
        grid_arg, config_dir, objects, actions, max_trials=max_trials, n_workers=n_workers
    )
    out = Path(out)
    with collection_lock(out):  # a second run on the same --out is refused
        done = _check_resume(
            out,
            cfg,
            grid,
            seed,
            grasp_labels,
            [s.trial_id for s in specs],
            {s.trial_id: dict(s.params) for s in specs},
        )
        todo = [s for s in specs if s.trial_id not in done]
        size = chunk_size or default_chunk_size(len(todo), n_workers)
        counts: dict[str, int] = {}
        ran = 0
        if todo:
            out.parent.mkdir(parents=True, exist_ok=True)
            meta = config_metadata(cfg, seed, grid_path)
            meta["grasp_labels"] = "true" if grasp_labels else "false"
            background = empty_shelf_window(cfg)  # once here, not once a task (docs/benchmarks.md)
            tasks = [
                delayed(_worker)(
                    cfg, grid, c, seed, grasp_check, grasp_labels, background, os.getpid()
                )
                for c in chunks(todo, size)
            ]
            client = None
            if backend == "dask":
                from dask.distributed import Client

                try:  # a few seconds, not distributed's 30 s and an 85-line traceback
                    client = Client(scheduler, timeout=SCHEDULER_TIMEOUT_S)
                except OSError as exc:
                    raise ConfigError(
                        f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})"
                    ) from None
                ctx = parallel_config(backend="dask")
            else:
                ctx = parallel_config(backend="loky", n_jobs=n_workers)
            try:
                with (
                    DatasetWriter(out, metadata=meta, shelf=shelf_boxes(cfg.world.shelf)) as writer,
                    ctx,
                ):
                    if n_workers == 1 and backend == "loky":  # in this process: simplest to debug
                        results: Iterable[list[TrialRecord]] = (f(*a, **k) for f, a, k in tasks)
                    else:
                        results = Parallel(
                            n_jobs=n_workers if backend == "loky" else -1,
                            return_as="generator_unordered",
                        )(tasks)
                    for recs in results:
                        for rec in recs:
                            writer.write(rec)
                            counts[rec.status] = counts.get(rec.status, 0) + 1
                            ran += 1
                            if on_progress:
                                on_progress(ran, len(todo))
            except DatasetWriteError as exc:  # disk full: one line, what is stored is kept
                raise DatasetWriteError(
                    f"{out}: cannot write ({os.strerror(exc.errno) if exc.errno else exc}); "
                    f"{len(completed_ids(out))} trials are stored and kept: free space and run "
                    "the same command again to resume",
                    exc.errno,
                ) from None
            finally:
                if client is not None:
                    client.close()
        total = finalize(out) if (todo or Path(f"{out}.parts").exists()) else len(done)
        return CollectResult(out, len(specs), len(specs) - len(todo), ran, total, counts)
