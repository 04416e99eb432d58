"""The trial table: one pandas row per trial, the input of every analysis.

States are in metres and radians, with ``NaN`` where a state is missing (an unavailable trial keeps
its before state but has no after state). Booleans that may be missing use pandas' nullable
``boolean`` dtype, counts that may be missing ``Int64``. ``hidden``/``hidden_after`` name the faces
of the perceived box the camera could not see, comma-separated (empty: every face seen). Drawn
variation becomes ``drawn_<key>`` columns, the action parameters a parameterized grid drew
``param_<name>`` columns (``NaN`` where a trial's action has no such parameter, and in tables of
fixed-action datasets, which have no ``param_`` column), and stage timings ``t_<stage>``
columns.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from toolgrasp_cli.dataset.mcap_io import DatasetError, read_records
from toolgrasp_cli.dataset.records import TrialRecord
from toolgrasp_cli.state import STATE_FIELDS

__all__ = [
    "TABLE_COLUMNS",
    "csv_target",
    "load_trials",
    "load_trials_and_clouds",
    "records_to_frame",
    "require_grasp_labels",
    "write_trials_csv",
]

_ID_COLUMNS: dict[str, str] = {
    "trial_id": "object",
    "dataset": "object",
    "object": "object",
    "position": "int64",
    "orientation": "int64",
    "action": "object",
    "repeat": "int64",
    "index": "int64",
    "status": "object",
    "reason": "object",
    "seed": "int64",
    "available": "bool",
}
_LABEL_COLUMNS: dict[str, str] = {
    "graspable": "boolean",
    "graspable_after": "boolean",
    "grasps": "Int64",
    "grasps_after": "Int64",
    "grasp_success_after": "boolean",
    "grasp_check_reason": "object",
    "hidden": "object",
    "hidden_after": "object",
    "n_points": "int64",
    "n_points_after": "int64",
    "config_digest": "object",
    "code_version": "object",
}
_STATE_COLUMNS = [*STATE_FIELDS, *(f"{k}_after" for k in STATE_FIELDS)]
TABLE_COLUMNS: tuple[str, ...] = (*_ID_COLUMNS, *_STATE_COLUMNS, *_LABEL_COLUMNS)
"""The columns every trial table has (``drawn_*``, ``param_*`` and ``t_*`` columns come on top)."""


def _state_values(state: dict[str, Any] | None, suffix: str) -> dict[str, float]:
    out = {}
    for k in STATE_FIELDS:
        v = None if state is None else state.get(k)
        out[k + suffix] = np.nan if v is None else float(v)
    return out


def _row(rec: TrialRecord) -> dict[str, Any]:
    row: dict[str, Any] = {k: getattr(rec, k) for k in _ID_COLUMNS}
    row.update(_state_values(rec.state, ""))
    row.update(_state_values(rec.state_after, "_after"))
    for k in ("graspable", "graspable_after", "grasps", "grasps_after", "grasp_success_after"):
        row[k] = getattr(rec, k)
    row["grasp_check_reason"] = rec.grasp_check_reason
    row["hidden"], row["hidden_after"] = ",".join(rec.hidden), ",".join(rec.hidden_after)
    row["n_points"] = 0 if rec.cloud is None else len(rec.cloud)
    row["n_points_after"] = 0 if rec.cloud_after is None else len(rec.cloud_after)
    row["config_digest"] = rec.config_digest
    row["code_version"] = rec.code_version
    for k, v in rec.drawn.items():
        row[f"drawn_{k}"] = np.nan if v is None else float(v)
    for k, v in rec.params.items():
        row[f"param_{k}"] = np.nan if v is None else float(v)
    for k, v in rec.timings.items():
        row[f"t_{k}"] = np.nan if v is None else float(v)
    return row


def records_to_frame(
    records: Sequence[TrialRecord], point_counts: dict[str, tuple[int, int]] | None = None
) -> pd.DataFrame:
    """Trial records as a table, sorted by dataset then index (see the module docstring).

    ``point_counts`` gives the stored cloud sizes by trial id when the clouds were not loaded.
    """
    rows = [_row(r) for r in records]
    for row in rows:
        if point_counts and row["trial_id"] in point_counts:
            row["n_points"], row["n_points_after"] = point_counts[row["trial_id"]]
    df = pd.DataFrame(rows, columns=None if rows else list(TABLE_COLUMNS))
    extra = sorted(c for c in df.columns if c not in TABLE_COLUMNS)
    df = df[[*TABLE_COLUMNS, *extra]]
    dtypes = {**_ID_COLUMNS, **_LABEL_COLUMNS, **dict.fromkeys(_STATE_COLUMNS, "float64")}
    if len(df) and not df["seed"].map(lambda s: -(2**63) <= int(s) < 2**63).all():
        dtypes["seed"] = "object"  # seeds beyond int64 stay exact Python ints
    for c in extra:
        dtypes[c] = "float64"
    df = df.astype(dtypes)
    return df.sort_values(["dataset", "index", "trial_id"], kind="stable").reset_index(drop=True)


def load_trials(path: str | Path | Sequence[str | Path]) -> pd.DataFrame:
    """The trial table of one dataset or several (concatenated); see the module docstring.

    Damaged or unfinished files are salvaged: each problem is printed to stderr as one
    ``warning: ...`` line and the recovered trials are returned. A missing or non-MCAP path raises
    :class:`~toolgrasp_cli.dataset.mcap_io.DatasetError`.
    """
    return _load(path, before_clouds=False)[0]


def load_trials_and_clouds(
    path: str | Path | Sequence[str | Path],
) -> tuple[pd.DataFrame, dict[str, NDArray[np.float32]]]:
    """:func:`load_trials`, and the before clouds of its trials by trial id (a later file's
    cloud wins where two files hold a trial id), in one read of each file: what grading
    predicted states needs (``evaluate accuracy``, ``spread``, ``learning-curve``)."""
    return _load(path, before_clouds=True)


def _load(
    path: str | Path | Sequence[str | Path], *, before_clouds: bool
) -> tuple[pd.DataFrame, dict[str, NDArray[np.float32]]]:
    paths = [path] if isinstance(path, str | Path) else list(path)
    records: list[TrialRecord] = []
    counts: dict[str, tuple[int, int]] = {}
    clouds: dict[str, NDArray[np.float32]] = {}
    for p in paths:
        res = read_records(p, before_clouds=before_clouds)
        for problem in res.problems:
            print(f"warning: {problem}", file=sys.stderr)
        records += res.records
        counts.update(res.point_counts)
        clouds.update(res.before_clouds)
    return records_to_frame(records, counts), clouds


def require_grasp_labels(df: pd.DataFrame, source: str, analysis: str) -> None:
    """Refuse (``DatasetError``, one line) a table whose trials carry no grasp labels: a dataset
    collected with ``grasp_labels=False`` holds the dynamics only."""
    if len(df) and df["graspable"].isna().all():
        raise DatasetError(
            f"{source}: no grasp labels (collected with grasp_labels=False); {analysis} needs "
            "them: collect the dataset again with its labels"
        )


def csv_target(out: str | Path) -> Path:
    """``out`` as the target of :func:`write_trials_csv`, or a one-line
    :class:`~toolgrasp_cli.dataset.mcap_io.DatasetError` saying why it cannot be one (checked
    before any work: a name not ending in ``.csv``, a directory, a missing folder)."""
    path = Path(out)
    if path.suffix.lower() != ".csv":
        raise DatasetError(f"{path}: a CSV export must end in .csv (not overwriting it)")
    if path.is_dir():
        raise DatasetError(f"{path}: is a directory, not a CSV file")
    if not path.parent.is_dir():
        raise DatasetError(f"{path}: its folder {path.parent} does not exist")
    return path


def write_trials_csv(df: pd.DataFrame, out: str | Path) -> Path:
    """Write a trial table to ``out`` as CSV (one row per trial, its columns as
    :func:`load_trials` names them; empty cells where a value is missing), for tools outside
    Python. Written to a temporary file beside ``out`` and renamed, so an interrupted export
    leaves no half file; ``out`` must end in ``.csv`` (a dataset or model passed by mistake is
    refused, not overwritten: :class:`~toolgrasp_cli.dataset.mcap_io.DatasetError`)."""
    path = csv_target(out)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        df.to_csv(tmp, index=False)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
