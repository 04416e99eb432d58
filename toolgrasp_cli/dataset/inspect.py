"""A dataset at a glance: counts per object, action and status, provenance, problems.

``toolgrasp inspect <file.mcap>`` prints :func:`render` of :func:`summarize`. The graspability
counts are the paper's D1 statistics (Sec. V-A): trials that start graspable, ungraspable trials
that one action makes graspable, and graspable trials that the action makes ungraspable.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from rich.console import Group, RenderableType
from rich.table import Table
from rich.text import Text

from toolgrasp_cli.dataset.mcap_io import ReadResult, read_records

__all__ = ["DatasetSummary", "render", "summarize"]


@dataclass
class DatasetSummary:
    """What :func:`summarize` found; plain values, so tests and the CLI can use them."""

    path: str
    n_trials: int
    by_object: dict[str, int]
    by_action: dict[str, int]
    by_status: dict[str, int]
    datasets: dict[str, int]
    config_digest: str
    seed: str
    code_version: str
    started_at: str | None = None
    finished_at: str | None = None
    compute_seconds: float = 0.0
    """Worker wall-clock seconds over all trials (each trial's total, else its stages' sum)."""
    code_digest: str = ""
    """Digest of the code that collected the dataset (``toolgrasp_cli.provenance``)."""
    graspable_before: int = 0
    became_graspable: int = 0
    lost_graspability: int = 0
    n_ok: int = 0
    hidden: int = 0
    """Trials with a perceived box, before or after, that has a face hidden from the camera."""
    problems: list[str] = field(default_factory=list)

    @property
    def wall_seconds(self) -> float | None:
        """Wall-clock span of the collection, when its start and end were recorded."""
        if not (self.started_at and self.finished_at):
            return None
        t0 = datetime.fromisoformat(self.started_at)
        t1 = datetime.fromisoformat(self.finished_at)
        return (t1 - t0).total_seconds()


_NOT_WALL_TIME = ("total", "sim_time")
"""Timing keys that are not one stage's wall-clock seconds: the trial's total and the simulated
time."""


def _trial_seconds(timings: dict[str, float]) -> float:
    """A trial's wall-clock seconds: its recorded total, else the sum of its stages."""
    if timings.get("total") is not None:
        return float(timings["total"])
    return float(sum(v for k, v in timings.items() if v is not None and k not in _NOT_WALL_TIME))


def _one(values: list[str], fallback: str) -> str:
    distinct = sorted({v for v in values if v})
    if not distinct:
        return fallback
    return distinct[0] if len(distinct) == 1 else f"mixed: {', '.join(distinct)}"


def summarize(path: str | Path, res: ReadResult | None = None) -> DatasetSummary:
    """Counts, provenance and problems of a dataset (unfinished collections included);
    ``res``: what :func:`read_records` already read of it."""
    res = read_records(path) if res is None else res
    recs = res.records
    meta = res.metadata
    ok = [r for r in recs if r.status == "ok"]
    return DatasetSummary(
        path=str(path),
        n_trials=len(recs),
        by_object=dict(sorted(Counter(r.object for r in recs).items())),
        by_action=dict(
            sorted(Counter(r.action for r in recs).items(), key=lambda kv: _action_key(kv[0]))
        ),
        by_status=dict(sorted(Counter(r.status for r in recs).items())),
        datasets=dict(sorted(Counter(r.dataset for r in recs).items())),
        config_digest=meta.get("config_digest") or _one([r.config_digest for r in recs], "?"),
        seed=meta.get("seed", "?"),
        code_version=meta.get("code_version") or _one([r.code_version for r in recs], "?"),
        started_at=res.collection.get("started_at"),
        finished_at=res.collection.get("finished_at"),
        compute_seconds=float(sum(_trial_seconds(r.timings) for r in recs)),
        code_digest=meta.get("code_digest", ""),
        graspable_before=sum(r.graspable is True for r in ok),
        became_graspable=sum(r.graspable is False and r.graspable_after is True for r in ok),
        lost_graspability=sum(r.graspable is True and r.graspable_after is False for r in ok),
        n_ok=len(ok),
        hidden=sum(bool(r.hidden or r.hidden_after) for r in recs),
        problems=list(res.problems),
    )


def _action_key(name: str) -> tuple[int, str]:
    """``a2`` before ``a10``."""
    digits = name[1:] if name[:1] == "a" else ""
    return (int(digits), name) if digits.isdigit() else (10**9, name)


def _counts(title: str, counts: dict[str, int]) -> Table:
    t = Table(title=title, title_justify="left")
    t.add_column(title.split()[-1])
    t.add_column("trials", justify="right")
    for k, v in counts.items():
        t.add_row(k, str(v))
    return t


def _pct(n: int, d: int) -> str:
    return f"{n} ({100 * n / d:.1f}%)" if d else str(n)


def render(summary: DatasetSummary) -> RenderableType:
    """Tables for a terminal: overview, graspability, counts per status, object and action."""
    s = summary
    over = Table(title=f"Dataset {s.path}", title_justify="left", show_header=False)
    over.add_column("key", style="bold")
    over.add_column("value")
    over.add_row("trials", str(s.n_trials))
    over.add_row("datasets", ", ".join(f"{k} ({v})" for k, v in s.datasets.items()) or "-")
    over.add_row("config digest", s.config_digest)
    over.add_row("seed", s.seed)
    over.add_row(
        "code version",
        s.code_version + (f" (code digest {s.code_digest})" if s.code_digest else ""),
    )
    if s.started_at:
        over.add_row("collected", f"{s.started_at} .. {s.finished_at or '?'}")
    if (wall := s.wall_seconds) is not None:
        over.add_row("wall time", f"{wall:.0f} s")
    over.add_row("compute time", f"{s.compute_seconds:.1f} s (sum of the trials' wall times)")
    grasp = Table(title="Graspability (ok trials)", title_justify="left", show_header=False)
    grasp.add_column("what")
    grasp.add_column("trials", justify="right")
    ungraspable = s.n_ok - s.graspable_before
    grasp.add_row("start graspable", _pct(s.graspable_before, s.n_ok))
    grasp.add_row("ungraspable -> graspable", _pct(s.became_graspable, ungraspable))
    grasp.add_row("graspable -> ungraspable", _pct(s.lost_graspability, s.n_ok))
    over.add_row(
        "hidden faces",
        f"{s.hidden} trial{'' if s.hidden == 1 else 's'} with a box face the camera could not "
        "see (kept out of training)",
    )
    parts: list[RenderableType] = [
        over,
        grasp,
        _counts("Trials per status", s.by_status),
        _counts("Trials per object", s.by_object),
        _counts("Trials per action", s.by_action),
    ]
    for p in s.problems:
        parts.append(Text(f"warning: {p}", style="yellow"))
    return Group(*parts)
