"""Regression errors of the action models, as the paper's Figs. 7, 8 and 9 (Sec. IV-B1).

Mean absolute error of each effect dimension (x, y, h, w, d in mm; theta in degrees, wrapped) with
its standard error, per model kind, for:

``train_d1``   trained and tested on D1: the paper's training error (Fig. 7 left);
``cv_d1``      grouped k-fold on D1 (no configuration on both sides): the honest held-out number
               the paper does not report;
``d1_d2``      trained on D1, tested on D2 (Fig. 7 right), also by action (Fig. 8) and by object
               (Fig. 9a);
``per_object`` one model per object, trained on its D1 trials, tested on its D2 (Fig. 9b);
``loo_object`` leave-one-object-out on D1 (the split of the paper's grasp accuracy).

Writes PNG bar charts with standard-error bars, CSV and markdown tables and the cross-validated
predictions (the input of the grasp-accuracy analysis, see
:func:`toolgrasp_cli.crossval.grasp_accuracy`) into an output directory, and returns the key numbers.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from toolgrasp_cli.analysis import paper
from toolgrasp_cli.analysis.markdown import markdown_table
from toolgrasp_cli.crossval import (
    cross_validated_predictions,
    grouped_kfold,
    leave_one_object_out,
    per_object,
    train_test,
)
from toolgrasp_cli.models import ActionModel, effect_errors, save_model
from toolgrasp_cli.progress import ProgressHook, step_counter
from toolgrasp_cli.state import STATE_FIELDS

__all__ = [
    "ANALYSES",
    "RegressionReport",
    "errors_from_frames",
    "load_frames",
    "run_errors",
    "run_train",
    "summarize_errors",
]

UNITS: Mapping[str, str] = {f: ("deg" if f == "theta" else "mm") for f in STATE_FIELDS}
_SCALE = np.array([180.0 / np.pi if f == "theta" else 1000.0 for f in STATE_FIELDS])
ANALYSES: Mapping[str, str] = {
    "train_d1": "train D1 / test D1 (training error, Fig. 7 left)",
    "cv_d1": "grouped k-fold on D1 (held-out configurations)",
    "d1_d2": "train D1 / test D2 (Fig. 7 right)",
    "per_object": "per-object models, D1 -> D2 of the same object (Fig. 9b)",
    "loo_object": "leave-one-object-out on D1",
}
_KIND_COLORS = {"gp": "#1f77b4", "linear": "#ff7f0e", "et_box": "#2ca02c"}


@dataclass
class RegressionReport:
    """Key numbers of :func:`errors_from_frames` and the files it wrote."""

    mae: dict[str, dict[str, dict[str, tuple[float, float]]]]
    """``mae[analysis][kind][output] = (mean abs error, standard error)`` in mm / degrees."""
    n_test: dict[str, dict[str, int]]
    """Test trials per analysis and kind."""
    best_kind: dict[str, str]
    """Per analysis, the kind with the lowest mean of per-output MAE ratios to the first kind."""
    files: list[Path] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "mae": self.mae,
            "n_test": self.n_test,
            "best_kind": self.best_kind,
            "files": [str(p) for p in self.files],
        }


# --------------------------------------------------------------------------- error tables
def summarize_errors(cv: pd.DataFrame, by: Sequence[str] = ()) -> pd.DataFrame:
    """MAE and standard error per output (mm, degrees) of a cross-validated predictions table.

    One row per group of ``by`` (e.g. ``("kind",)``, ``("kind", "action")``) and output, with
    columns ``output, unit, mae, se, n``. Rows without a prediction are left out.
    """
    rows = cv[cv["predicted"]]
    true_e = rows[[f"e_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)
    pred_e = rows[[f"pe_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)
    err = pd.DataFrame(effect_errors(true_e, pred_e) * _SCALE, columns=list(STATE_FIELDS))
    keys = [rows[c].astype(str).to_numpy() for c in by]
    for c, k in zip(by, keys, strict=True):
        err[c] = k
    long = err.melt(id_vars=list(by), var_name="output", value_name="abs_error")
    grouped = long.groupby([*by, "output"], sort=False)["abs_error"]
    out = grouped.agg(mae="mean", sd="std", n="size").reset_index()
    out["se"] = out["sd"].fillna(0.0) / np.sqrt(out["n"])
    out["unit"] = out["output"].map(UNITS)
    return out[[*by, "output", "unit", "mae", "se", "n"]]


def _ratio_score(table: pd.DataFrame, kinds: Sequence[str]) -> dict[str, float]:
    """Mean over outputs of each kind's MAE divided by the first kind's (lower is better)."""
    piv = table.pivot(index="output", columns="kind", values="mae")
    base = piv[kinds[0]].where(piv[kinds[0]] > 0)
    return {k: float((piv[k] / base).mean()) for k in kinds if k in piv}


# --------------------------------------------------------------------------- figures
def _bar_chart(
    ax: Any,
    table: pd.DataFrame,
    group: str,
    series: str,
    groups: Sequence[str],
    series_order: Sequence[str],
    colors: Mapping[str, str] | None = None,
) -> None:
    """Grouped bars with standard-error bars (the style of the paper's Figs. 7-9)."""
    width = 0.8 / max(len(series_order), 1)
    x = np.arange(len(groups))
    for i, s in enumerate(series_order):
        sub = table[table[series] == s].set_index(group).reindex(list(groups))
        ax.bar(
            x + (i - (len(series_order) - 1) / 2) * width,
            sub["mae"].to_numpy(dtype=float),
            width,
            yerr=sub["se"].to_numpy(dtype=float),
            capsize=2,
            label=s,
            color=None if colors is None else colors.get(s),
        )
    ax.set_xticks(x, [str(g) for g in groups])
    ax.grid(axis="y", alpha=0.3)


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def _fig_overall(tables: Mapping[str, pd.DataFrame], kinds: Sequence[str], path: Path) -> Path:
    """Fig. 7: per-output error of every kind, one panel per analysis."""
    fig = Figure(figsize=(4.2 * len(tables), 3.6))
    for i, (name, table) in enumerate(tables.items()):
        ax = fig.add_subplot(1, len(tables), i + 1)
        _bar_chart(ax, table, "output", "kind", STATE_FIELDS, kinds, _KIND_COLORS)
        ax.set_title(ANALYSES.get(name, name), fontsize=8)
        ax.set_ylabel("mean abs. error (mm; theta: deg)")
        ax.legend(fontsize=7)
    return _save(fig, path)


def _fig_breakdown(
    table: pd.DataFrame, group: str, kinds: Sequence[str], title: str, path: Path
) -> Path:
    """Figs. 8 / 9: x, y, theta errors broken down by ``group``, bars per kind."""
    groups = list(dict.fromkeys(table[group].astype(str)))
    if group == "action":
        groups.sort(key=_action_key)
    fig = Figure(figsize=(max(6.0, 0.9 * len(groups) * len(kinds) / 2 + 3), 7.5))
    for i, out in enumerate(("x", "y", "theta")):
        ax = fig.add_subplot(3, 1, i + 1)
        _bar_chart(ax, table[table["output"] == out], group, "kind", groups, kinds, _KIND_COLORS)
        ax.set_ylabel(f"{out} error ({UNITS[out]})")
        if i == 0:
            ax.set_title(title, fontsize=9)
            ax.legend(fontsize=7)
    return _save(fig, path)


# --------------------------------------------------------------------------- markdown
def _md_table(df: pd.DataFrame) -> str:
    """The regression report's tables: errors to 0.1 (mm, degrees)."""
    return markdown_table(df, float_format=".1f", missing="–")


def _action_key(a: str) -> int:
    return int(a[1:]) if a[1:].isdigit() else 99


def _wide(table: pd.DataFrame, index: Sequence[str], kinds: Sequence[str]) -> pd.DataFrame:
    """``mae ± se`` strings, one column per output; kinds in the given order, actions a1..a10."""
    t = table.copy()
    t["cell"] = [f"{m:.1f} ± {s:.1f}" for m, s in zip(t["mae"], t["se"], strict=True)]
    t["kind"] = pd.Categorical(t["kind"], categories=[k for k in kinds if k in set(t["kind"])])
    if "action" in t:
        acts = sorted(set(t["action"]), key=_action_key)
        t["action"] = pd.Categorical(t["action"], categories=acts)
    wide = t.pivot_table(
        index=list(index), columns="output", values="cell", aggfunc="first", observed=True
    )
    wide = wide.reindex(columns=[f for f in STATE_FIELDS if f in wide.columns])
    wide.columns = [f"{c} ({UNITS[c]})" for c in wide.columns]
    return wide.reset_index()


def _paper_rows(overall: Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """Paper vs ours for the one set of numbers the paper prints (linear, D1 training error)."""
    rows = []
    train = overall.get("train_d1")
    for f, pv in paper.LINEAR_D1_ERROR.items():
        ours = np.nan
        if train is not None:
            hit = train[(train["kind"] == "linear") & (train["output"] == f)]
            if len(hit):
                ours = float(hit["mae"].to_numpy(dtype=float)[0])
        rows.append(
            {
                "quantity": f"linear, train D1 / test D1, {f}",
                "paper": f"~{pv.value:g} {pv.unit}",
                "ours": f"{ours:.1f} {pv.unit}",
                "source": pv.source,
            }
        )
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- the analysis
def errors_from_frames(
    train_df: pd.DataFrame,
    test_df: pd.DataFrame | None,
    out_dir: str | os.PathLike[str],
    *,
    kinds: Sequence[str] = ("gp", "linear", "et_box"),
    seed: int = 0,
    n_splits: int = 5,
    n_restarts_optimizer: int = 1,
    n_jobs: int = 1,
    cache_dir: str | os.PathLike[str] | None = None,
    on_progress: ProgressHook | None = None,
) -> RegressionReport:
    """Run every regression-error analysis on trial tables (D1 = ``train_df``, D2 = ``test_df``).

    Writes into ``out_dir``: ``regression_errors.csv`` (long table: analysis, kind, group, output,
    unit, mae, se, n), ``regression_errors.md``, ``cv_predictions.csv`` (every test prediction,
    with ``analysis`` and ``kind`` columns), ``fig7_errors.png``, and with a test set
    ``fig8_by_action.png``, ``fig9a_by_object.png``, ``fig9b_per_object.png``.
    ``on_progress(done, total)``: after each fitted and tested split of each kind.
    ``cache_dir``: as :func:`~toolgrasp_cli.crossval.cross_validated_predictions`.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    has_test = test_df is not None and not test_df.empty
    split_sets: dict[str, Any] = {
        "train_d1": lambda: [("train", train_df, train_df)],
        "cv_d1": lambda: grouped_kfold(train_df, n_splits, seed),
        "loo_object": lambda: leave_one_object_out(train_df),
    }
    if has_test:
        assert test_df is not None
        split_sets["d1_d2"] = lambda: train_test(train_df, test_df)
        split_sets["per_object"] = lambda: per_object(train_df, test_df)

    splits = {analysis: list(make()) for analysis, make in split_sets.items()}
    step = step_counter(sum(map(len, splits.values())) * len(kinds), on_progress)
    preds: list[pd.DataFrame] = []
    for analysis, these in splits.items():
        for kind in kinds:
            cv = cross_validated_predictions(
                kind,
                these,
                seed,
                n_restarts_optimizer=n_restarts_optimizer,
                n_jobs=n_jobs,
                on_split=step,
                cache_dir=cache_dir,
            )
            cv.insert(0, "analysis", analysis)
            preds.append(cv)
    allp = pd.concat(preds, ignore_index=True)

    overall = {
        a: summarize_errors(allp[allp["analysis"] == a], ("kind",))
        for a in ANALYSES
        if a in split_sets
    }
    long_parts = [t.assign(analysis=a, group="all") for a, t in overall.items()]
    breakdowns: dict[str, pd.DataFrame] = {}
    if has_test:
        d2 = allp[allp["analysis"] == "d1_d2"]
        breakdowns["action"] = summarize_errors(d2, ("kind", "action"))
        breakdowns["object"] = summarize_errors(d2, ("kind", "object"))
        breakdowns["per_object"] = summarize_errors(
            allp[allp["analysis"] == "per_object"], ("kind", "object")
        )
        for name, t in breakdowns.items():
            col = "action" if name == "action" else "object"
            a = "per_object" if name == "per_object" else "d1_d2"
            part = t.rename(columns={col: "group"})
            part["group"] = col + ":" + part["group"].astype(str)
            long_parts.append(part.assign(analysis=a))
    long = pd.concat(long_parts, ignore_index=True)[
        ["analysis", "kind", "group", "output", "unit", "mae", "se", "n"]
    ]

    files = [out / "regression_errors.csv", out / "cv_predictions.csv"]
    long.to_csv(files[0], index=False, float_format="%.4f")
    allp.to_csv(files[1], index=False, float_format="%.6g")
    files.append(_fig_overall(overall, kinds, out / "fig7_errors.png"))
    if has_test:
        files.append(
            _fig_breakdown(
                breakdowns["action"],
                "action",
                kinds,
                "train D1 / test D2, by action (Fig. 8)",
                out / "fig8_by_action.png",
            )
        )
        files.append(
            _fig_breakdown(
                breakdowns["object"],
                "object",
                kinds,
                "train D1 / test D2, by object (Fig. 9a)",
                out / "fig9a_by_object.png",
            )
        )
        files.append(
            _fig_breakdown(
                breakdowns["per_object"],
                "object",
                kinds,
                "per-object models, D1 -> D2 of the object (Fig. 9b)",
                out / "fig9b_per_object.png",
            )
        )

    mae: dict[str, dict[str, dict[str, tuple[float, float]]]] = {}
    n_test: dict[str, dict[str, int]] = {}
    best: dict[str, str] = {}
    for a, t in overall.items():
        mae[a] = {}
        for k in kinds:
            sub_k = t[t["kind"] == k]
            vals = sub_k[["mae", "se"]].to_numpy(dtype=float)
            mae[a][k] = {
                str(o): (float(m), float(e))
                for o, (m, e) in zip(sub_k["output"], vals, strict=True)
            }
        sub = allp[(allp["analysis"] == a) & allp["predicted"]]
        n_test[a] = {k: int((sub["kind"] == k).sum()) for k in kinds}
        scores = _ratio_score(t, kinds)
        best[a] = min(scores, key=lambda k: scores[k])

    md = ["# Regression errors (mean absolute error ± standard error)", ""]
    md.append(
        f"Kinds: {', '.join(kinds)}. x, y, h, w, d in mm; theta in degrees (wrapped). "
        f"Grouped CV: {n_splits} folds over configurations, seed {seed}."
    )
    for a, t in overall.items():
        md += ["", f"## {ANALYSES[a]}", "", _md_table(_wide(t, ["kind"], kinds))]
        md.append(f"\nTest trials: {n_test[a]}. Lowest error: **{best[a]}**.")
    for name, t in breakdowns.items():
        col = "action" if name == "action" else "object"
        title = {
            "action": "train D1 / test D2 by action (Fig. 8)",
            "object": "train D1 / test D2 by object (Fig. 9a)",
            "per_object": "per-object models (Fig. 9b)",
        }[name]
        md += ["", f"## {title}", "", _md_table(_wide(t, ["kind", col], kinds))]
    md += ["", "## Paper vs ours", "", _md_table(_paper_rows(overall)), ""]
    md += [f"- {k}: {v}" for k, v in paper.REGRESSION_CLAIMS.items()]
    md_path = out / "regression_errors.md"
    md_path.write_text("\n".join(md) + "\n", encoding="utf-8")
    files.insert(1, md_path)
    return RegressionReport(mae=mae, n_test=n_test, best_kind=best, files=files)


# --------------------------------------------------------------------------- CLI entry points
def load_frames(paths: Iterable[str | os.PathLike[str]]) -> pd.DataFrame:
    """Read and concatenate trial tables with :func:`toolgrasp_cli.dataset.load_trials`."""
    from toolgrasp_cli.dataset import load_trials

    frames = [load_trials(Path(p)) for p in paths]
    if not frames:
        return pd.DataFrame()
    return pd.concat(frames, ignore_index=True)


def run_errors(
    train_paths: Sequence[str | os.PathLike[str]],
    test_paths: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    kinds: Sequence[str] = ("gp", "linear", "et_box"),
    seed: int = 0,
    n_splits: int = 5,
    n_jobs: int = 1,
    cache_dir: str | os.PathLike[str] | None = None,
    on_progress: ProgressHook | None = None,
) -> dict[str, Any]:
    """``toolgrasp evaluate`` regression errors: load datasets, run :func:`errors_from_frames`."""
    train_df = load_frames(train_paths)
    test_df = load_frames(test_paths) if test_paths else None
    report = errors_from_frames(
        train_df,
        test_df,
        out_dir,
        kinds=kinds,
        seed=seed,
        n_splits=n_splits,
        n_jobs=n_jobs,
        cache_dir=cache_dir,
        on_progress=on_progress,
    )
    return report.to_dict()


def run_train(
    dataset_paths: Sequence[str | os.PathLike[str]],
    kind: str,
    out: str | os.PathLike[str],
    seed: int = 0,
    *,
    actions: str | Sequence[str] = "all",
    n_jobs: int = -1,
    on_progress: ProgressHook | None = None,
    min_samples_leaf: int | None = None,
    max_features: float | None = None,
) -> Path:
    """``toolgrasp train``: fit an :class:`ActionModel` on the ok trials of the datasets and save it.

    ``n_jobs=-1`` fits the (action, output) regressors on all cores; the model does not depend
    on it. The metadata records the dataset files and their sha256. ``on_progress(done, total)``: as regressors are fitted.
    ``min_samples_leaf``, ``max_features``: of an ``et_box`` model's trees (``None``:
    :class:`ActionModel`'s).
    """
    df = load_frames(dataset_paths)
    trees: dict[str, Any] = {}
    if min_samples_leaf is not None:
        trees["min_samples_leaf"] = min_samples_leaf
    if max_features is not None:
        trees["max_features"] = max_features
    model = ActionModel(kind, seed, actions=actions, n_jobs=n_jobs, **trees)
    model.fit(df, on_progress=on_progress)
    return save_model(
        model,
        out,
        dataset_paths=[str(p) for p in dataset_paths],
        extra={"n_trials_total": len(df), "n_ok": int((df["status"] == "ok").sum())},
    )
