"""What an action's parameters do (``toolgrasp evaluate parameters``): the parameter -> effect
relation measured on a parameterized dataset (``[sampling] parameters = true``).

For every action and each of its drawn parameters: the rank correlation (Spearman) of the
parameter with each effect ``x' - x``, ``y' - y``, ``theta' - theta`` over the action's usable
trials, and a figure of the relations the actions are built around (pull distance -> the
object's move towards the robot, push distance -> its move into the shelf or its turn (front
side push), corner push distance -> its turn, side pull and side push distance -> its move
sideways), each with the
binned median. Writes ``parameters.csv``, ``parameters.png`` and ``parameters.md``.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from toolgrasp_cli.analysis.markdown import markdown_table
from toolgrasp_cli.dataset.mcap_io import DatasetError

EFFECTS: tuple[tuple[str, str], ...] = (
    ("dx", "x' - x (m)"),
    ("dy", "y' - y (m)"),
    ("dtheta", "theta' - theta (deg)"),
)
PANELS: tuple[tuple[str, str, str], ...] = (
    ("a8", "pull_distance", "dx"),
    ("a1", "push_distance", "dx"),
    ("a4", "corner_push_distance", "dtheta"),
    ("a2", "front_side_push_distance", "dtheta"),
    ("a9", "side_pull_distance", "dy"),
    ("a6", "push_distance", "dy"),
)
"""(action, parameter, effect) of the figure's panels: each action's main relation."""


def effects_with_parameters(df: pd.DataFrame) -> pd.DataFrame:
    """The usable trials of a parameterized table with their effects ``dx``, ``dy`` (m) and
    ``dtheta`` (deg, wrapped to a half turn); refused (:class:`DatasetError`) without any
    ``param_`` column."""
    from toolgrasp_cli.models import usable_trials
    from toolgrasp_cli.state import wrap_half_turn

    if not any(c.startswith("param_") for c in df.columns):
        raise DatasetError(
            "no action parameters in this dataset (collected with fixed actions): collect a "
            "parameterized grid, e.g. r10k-params"
        )
    ok = usable_trials(df).copy()
    ok["dx"] = ok["x_after"] - ok["x"]
    ok["dy"] = ok["y_after"] - ok["y"]
    ok["dtheta"] = np.degrees(wrap_half_turn((ok["theta_after"] - ok["theta"]).to_numpy()))
    return ok


def correlations(ok: pd.DataFrame) -> pd.DataFrame:
    """Per action and parameter with at least 10 trials: the trials, the drawn range and the
    Spearman correlation with each effect."""
    from scipy.stats import spearmanr

    rows: list[dict[str, Any]] = []
    params = sorted(c for c in ok.columns if c.startswith("param_"))
    for action, g in ok.groupby("action", sort=False):
        for col in params:
            v = g[col].to_numpy(dtype=float)
            have = np.isfinite(v)
            if have.sum() < 10:
                continue
            row: dict[str, Any] = {
                "action": action,
                "parameter": col.removeprefix("param_"),
                "trials": int(have.sum()),
                "range": f"{np.nanmin(v):.3f}-{np.nanmax(v):.3f}",
            }
            for eff, _ in EFFECTS:
                rho = spearmanr(v[have], g[eff].to_numpy(dtype=float)[have]).statistic
                row[f"rho_{eff}"] = round(float(rho), 3)
            rows.append(row)
    columns = ["action", "parameter", "trials", "range", *(f"rho_{e}" for e, _ in EFFECTS)]
    out = pd.DataFrame(rows, columns=columns)
    if len(out):  # the paper's action order, a1..a10
        rank = out["action"].str.removeprefix("a").astype(int)
        out = out.assign(_rank=rank).sort_values(["_rank", "parameter"]).drop(columns="_rank")
    return out.reset_index(drop=True)


def _figure(ok: pd.DataFrame, path: Path) -> None:
    fig, axes = plt.subplots(2, 3, figsize=(11, 6.5))
    labels = dict(EFFECTS)
    for ax, (action, param, eff) in zip(axes.ravel(), PANELS, strict=True):
        g = ok[ok["action"] == action]
        col = f"param_{param}"
        if col not in g or g[col].isna().all():
            ax.set_axis_off()
            ax.set_title(f"{action}: no {param} drawn", fontsize=9)
            continue
        x, y = g[col].to_numpy(dtype=float), g[eff].to_numpy(dtype=float)
        ax.scatter(x, y, s=4, alpha=0.35, color="#3b75af")
        edges = np.linspace(np.nanmin(x), np.nanmax(x), 7)
        mids, meds = [], []
        for lo, hi in itertools.pairwise(edges):
            sel = (x >= lo) & (x <= hi)
            if sel.sum() >= 5:
                mids.append((lo + hi) / 2)
                meds.append(float(np.median(y[sel])))
        ax.plot(mids, meds, color="#c44e52", lw=2, label="binned median")
        ax.set_xlabel(f"{param} (m)", fontsize=8)
        ax.set_ylabel(labels[eff], fontsize=8)
        ax.set_title(f"{action}: {param} -> {eff} ({len(g)} trials)", fontsize=9)
        ax.tick_params(labelsize=7)
    axes.ravel()[0].legend(fontsize=7)
    fig.suptitle(
        "Action parameter -> effect (usable trials of the parameterized dataset)", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_parameters(dataset: Path, out_dir: Path) -> dict[str, Any]:
    """``toolgrasp evaluate parameters``: the correlations and the figure of a parameterized
    dataset, written to ``out_dir``; returns a short summary."""
    from toolgrasp_cli.dataset import load_trials

    ok = effects_with_parameters(load_trials(dataset))
    out_dir.mkdir(parents=True, exist_ok=True)
    table = correlations(ok)
    table.to_csv(out_dir / "parameters.csv", index=False)
    _figure(ok, out_dir / "parameters.png")
    text = (
        "# Action parameters and their effects\n\n"
        f"{len(ok)} usable trials of `{dataset.name}`, each action's parameters drawn over "
        "their ranges (`configs/actions.toml` `[parameters]`). Spearman rank correlation of "
        "each parameter with each effect (shelf frame: x into the shelf, y to the robot's "
        "left):\n\n" + markdown_table(table) + "\n\n![parameters](parameters.png)\n"
    )
    (out_dir / "parameters.md").write_text(text)
    return {"trials": len(ok), "pairs": len(table)}
