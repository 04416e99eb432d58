"""How much of an action's outcome its configuration decides: the spread of repeated trials.

A grid with ``repeats`` > 1 runs each (object, pose, action) several times, each repeat with
its own draw of the grid's variation (placement, mass, friction, depth noise). Where the
repeats of one configuration end on both sides of the grasp boundary, no predictor that knows
only the configuration can be right about all of them: that share bounds the grasp-prediction
accuracy of any predictor of the configuration, whatever it is trained on.

With ``p`` the chance that a configuration's outcome is graspable, the best such predictor errs
``min(p, 1 - p)`` of the time, and ``p (1 - p) <= min(p, 1 - p) <= 2 p (1 - p)``. ``2 p (1 - p)``
is the chance that two repeats disagree, which the repeats estimate without bias (the share of
disagreeing pairs within each configuration), so the *ceiling* accuracy lies between ``1 - D``
and ``1 - D / 2``, with ``D`` the pooled pair disagreement. Beside it: the majority of each
configuration's own repeats (an optimistic in-sample figure) and of its other repeats, a
perfect state predictor (the before cloud moved to the state observed after the action, graded
as ``evaluate accuracy`` grades a model) and, with a model, the model's accuracy on the same
trials, split by whether their configuration's repeats agree.

A grid without placement error or depth noise starts every repeat from the same pose and
perceives the same state (up to how the object settles under its drawn mass: to the bit for a
box, within a millimetre for the pouch and the bath toy), so its repeats differ in the object's
mass and friction alone: there the bound holds for any predictor of the perceived state
(``docs/models.md``). The largest spread of each perceived start field within a configuration
is reported, so that this can be checked on any grid.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from toolgrasp_cli.analysis.markdown import markdown_table, percent
from toolgrasp_cli.crossval import CONFIG_COLUMNS
from toolgrasp_cli.dataset.mcap_io import DatasetError
from toolgrasp_cli.models import AFTER_FIELDS, usable_trials
from toolgrasp_cli.progress import ProgressHook, step_counter, worker_count
from toolgrasp_cli.state import STATE_FIELDS

GROUP_COLUMNS: tuple[str, ...] = (*CONFIG_COLUMNS, "action")
"""A configuration and its action: the trials that differ only in their repeat."""


class SpreadError(DatasetError):
    """A dataset that cannot measure the spread (no repeats, no grasp labels)."""


def _labelled(trials: pd.DataFrame) -> pd.DataFrame:
    """The usable trials with a grasp label before and after the action."""
    use = usable_trials(trials)
    return use[use["graspable_after"].notna() & use["graspable"].notna()]


def outcome_groups(trials: pd.DataFrame) -> pd.DataFrame:
    """One row per (configuration, action) with at least two usable repeats that carry a grasp
    label: ``n`` such repeats, ``k`` of them graspable after the action, ``k_before`` graspable
    before it, ``pairs_disagree`` (pairs of repeats on both sides of the grasp boundary),
    ``mixed`` (both outcomes seen), and the largest spread of each perceived start field
    across the repeats (``spread_<f>``; 0 where every repeat perceived the same state; the yaw
    modulo a quarter turn, under which a box is itself)."""
    use = _labelled(trials)
    if use.empty:
        return pd.DataFrame(columns=[*GROUP_COLUMNS, "n", "k"])
    keys = list(GROUP_COLUMNS)
    # A box's yaw is defined to a quarter turn (its axes labelled the other way round, w and
    # d swapped, it is the same box; the box frame of the models has yaw in (-45, 45] deg):
    # the yaw spread is that of the turns from the first repeat's, wrapped to a quarter turn,
    # so that 44 and -44 degrees lie 2 degrees apart.
    first = use.groupby(keys, observed=True, sort=False)["theta"].transform("first")
    turn = use["theta"].to_numpy(float) - first.to_numpy(float)
    use = use.assign(
        _after=use["graspable_after"].astype(bool).astype(int),
        _before=use["graspable"].astype(bool).astype(int),
        theta=np.mod(turn + np.pi / 4, np.pi / 2) - np.pi / 4,
    )
    agg: dict[str, Any] = {"n": ("_after", "size"), "k": ("_after", "sum")}
    agg["k_before"] = ("_before", "sum")
    for f in STATE_FIELDS:
        agg[f"_lo_{f}"] = (f, "min")
        agg[f"_hi_{f}"] = (f, "max")
    g = use.groupby(keys, observed=True, sort=True).agg(**agg).reset_index()
    g = g[g["n"] >= 2].reset_index(drop=True)
    for f in STATE_FIELDS:
        g[f"spread_{f}"] = g.pop(f"_hi_{f}") - g.pop(f"_lo_{f}")
    g["pairs"] = g["n"] * (g["n"] - 1) // 2
    g["pairs_disagree"] = g["k"] * (g["n"] - g["k"])
    g["mixed"] = (g["k"] > 0) & (g["k"] < g["n"])
    g["mixed_before"] = (g["k_before"] > 0) & (g["k_before"] < g["n"])
    return g


def _agree(same: NDArray[np.int64], others: NDArray[np.int64]) -> NDArray[np.float64]:
    """Whether the majority of ``others`` repeats, ``same`` of which share a trial's outcome,
    predicts it: 1, 0, or 0.5 for a tie (a coin's expected score)."""
    return np.where(2 * same > others, 1.0, np.where(2 * same == others, 0.5, 0.0))


def spread_summary(groups: pd.DataFrame) -> dict[str, Any]:
    """The pooled figures of :func:`outcome_groups`' rows: configurations, trials, the share of
    mixed ones, the pair disagreement ``D`` and the ceiling's bracket ``[1 - D, 1 - D/2]``, the
    accuracy of each configuration's majority over all its repeats (in sample: optimistic) and
    over its other repeats (held out: a predictor that has seen the configuration ``n - 1``
    times)."""
    n = int(groups["n"].sum()) if len(groups) else 0
    pairs = int(groups["pairs"].sum()) if len(groups) else 0
    if not pairs:
        return {"configurations": len(groups), "trials": n}
    d = float(groups["pairs_disagree"].sum() / pairs)
    k, m = groups["k"].to_numpy(), groups["n"].to_numpy()
    majority = float(np.maximum(k, m - k).sum() / n)
    others = float((k * _agree(k - 1, m - 1) + (m - k) * _agree(m - k - 1, m - 1)).sum() / n)
    return {
        "configurations": len(groups),
        "trials": n,
        "mixed": round(float(groups["mixed"].mean()), 4),
        "mixed_before": round(float(groups["mixed_before"].mean()), 4),
        "pair_disagreement": round(d, 4),
        "ceiling_low": round(1.0 - d, 4),
        "ceiling_high": round(1.0 - d / 2.0, 4),
        "majority_in_sample": round(majority, 4),
        "majority_of_the_others": round(others, 4),
        "graspable_after": round(float(groups["k"].sum() / n), 4),
        "state_spread_max": {
            f: float(groups[f"spread_{f}"].max()) for f in STATE_FIELDS if f"spread_{f}" in groups
        },
    }


def model_on_groups(predictions: pd.DataFrame, groups: pd.DataFrame) -> dict[str, Any]:
    """A model's grasp predictions (rows of :func:`~toolgrasp_cli.analysis.accuracy` with
    ``predicted_graspable`` and ``observed_graspable``) on the trials of ``groups``: its accuracy,
    the 'no change' baseline's, and its accuracy on the trials whose repeats agree and on those
    whose repeats are mixed."""
    keyed = predictions.merge(
        groups[[*GROUP_COLUMNS, "mixed"]], on=list(GROUP_COLUMNS), how="inner"
    )
    if keyed.empty:
        return {"trials": 0}
    right = keyed["predicted_graspable"].to_numpy(bool) == keyed["observed_graspable"].to_numpy(
        bool
    )
    same = keyed["graspable"].astype(bool).to_numpy() == keyed["observed_graspable"].to_numpy(bool)
    mixed = keyed["mixed"].to_numpy(bool)
    out: dict[str, Any] = {
        "trials": len(keyed),
        "accuracy": round(float(right.mean()), 4),
        "baseline_same_as_before": round(float(same.mean()), 4),
        "errors": int((~right).sum()),
        "errors_in_mixed": int((~right & mixed).sum()),
        "trials_in_mixed": int(mixed.sum()),
    }
    if (~mixed).any():
        out["accuracy_where_repeats_agree"] = round(float(right[~mixed].mean()), 4)
    if mixed.any():
        out["accuracy_where_repeats_mixed"] = round(float(right[mixed].mean()), 4)
    return out


def p_grasp_by_dataset(
    predictions: pd.DataFrame,
    predict: Callable[..., NDArray[np.bool_]],
    samples: int,
    seed: int = 0,
    on_dataset: Callable[[], None] | None = None,
) -> NDArray[np.float64]:
    """Each row's ``p_grasp``: the share of ``samples`` states drawn from its predictive
    distribution that ``predict`` finds graspable (:func:`~toolgrasp_cli.analysis.accuracy.
    grasp_votes`, every draw graded). Each dataset draws its own stream, so that a dataset's
    figures do not depend on which others it was judged with. ``on_dataset()``: after each
    dataset's rows."""
    from toolgrasp_cli.analysis.accuracy import grasp_votes

    votes = np.zeros(len(predictions))
    for _, idx in predictions.groupby("dataset", observed=True, sort=False).indices.items():
        votes[idx] = grasp_votes(predictions.iloc[idx], predict, samples, seed)
        if on_dataset is not None:
            on_dataset()
    return votes / samples


P_GRASP_BINS = np.linspace(0.0, 1.0, 11)
"""Bins of the reliability table of ``p_grasp`` (tenths; 1.0 falls in the last)."""


def p_grasp_calibration(predictions: pd.DataFrame, groups: pd.DataFrame) -> dict[str, Any]:
    """How well a model's ``p_grasp`` (column of ``predictions``: the share of states drawn from
    its predictive distribution that are graspable) forecasts the observed outcome, on the
    trials of ``groups``: the Brier score, the same of the paper's mean-state decision (0 or 1),
    the *floor* a predictor that knew each configuration's chance ``p`` exactly would score
    (the mean of ``p (1 - p)``, estimated without bias from each configuration's repeats:
    ``k (n - k) / (n (n - 1))``), the expected calibration error and the reliability table."""
    from sklearn.metrics import brier_score_loss

    keyed = predictions.merge(groups[[*GROUP_COLUMNS, "n", "k"]], on=list(GROUP_COLUMNS))
    if keyed.empty:
        return {"trials": 0}
    p = keyed["p_grasp"].to_numpy(float)
    o = keyed["observed_graspable"].to_numpy(bool).astype(float)
    n, k = keyed["n"].to_numpy(float), keyed["k"].to_numpy(float)
    decision = keyed["predicted_graspable"].to_numpy(bool).astype(float)
    which = np.clip(np.digitize(p, P_GRASP_BINS[1:-1]), 0, len(P_GRASP_BINS) - 2)
    bins, ece = [], 0.0
    for b in range(len(P_GRASP_BINS) - 1):
        inside = which == b
        if not inside.any():
            continue
        mean_p, freq = float(p[inside].mean()), float(o[inside].mean())
        ece += inside.mean() * abs(mean_p - freq)
        bins.append(
            {
                "lo": round(float(P_GRASP_BINS[b]), 2),
                "hi": round(float(P_GRASP_BINS[b + 1]), 2),
                "trials": int(inside.sum()),
                "mean_p_grasp": round(mean_p, 4),
                "observed": round(freq, 4),
            }
        )
    return {
        "trials": len(keyed),
        "brier": round(float(brier_score_loss(o, p)), 4),
        "brier_mean_state": round(float(brier_score_loss(o, decision)), 4),
        "brier_floor": round(float((k * (n - k) / (n * (n - 1))).mean()), 4),
        "calibration_error": round(float(ece), 4),
        "bins": bins,
    }


def _per(
    column: str,
    groups: pd.DataFrame,
    observed: pd.DataFrame | None,
    predictions: pd.DataFrame | None,
) -> pd.DataFrame:
    """:func:`spread_summary` and the predictors' accuracy per dataset and ``column`` value
    (an object, an action)."""
    rows = []
    for (ds, value), g in groups.groupby(["dataset", column], observed=True, sort=True):
        row: dict[str, Any] = {"dataset": ds, column: value, **spread_summary(g)}
        row.pop("state_spread_max", None)
        for name, preds in (("observed_state", observed), ("model", predictions)):
            if preds is not None:
                m = model_on_groups(preds[preds["dataset"] == ds], g)
                row[f"{name}_accuracy"] = m.get("accuracy")
                row["baseline_same_as_before"] = m.get("baseline_same_as_before")
        rows.append(row)
    return pd.DataFrame(rows)


def _figure(per_object: pd.DataFrame, path: Path) -> None:
    datasets = list(dict.fromkeys(per_object["dataset"]))
    fig, axes = plt.subplots(1, len(datasets), figsize=(5.5 * len(datasets), 3.8), squeeze=False)
    for ax, ds in zip(axes[0], datasets, strict=True):
        t = per_object[per_object["dataset"] == ds]
        x = np.arange(len(t))
        lo, hi = t["ceiling_low"].to_numpy(float), t["ceiling_high"].to_numpy(float)
        ax.bar(x, hi - lo, bottom=lo, width=0.6, color="0.8", label="ceiling (bracket)")
        marks = (
            ("observed_state_accuracy", "s", "C2", "moved to the observed state"),
            ("model_accuracy", "o", "C0", "model"),
            ("baseline_same_as_before", "x", "C3", "no change"),
        )
        low = 0.5  # the ceiling's bracket never goes below one half; a model may
        for col, marker, color, label in marks:
            if col in t and t[col].notna().any():
                ax.plot(x, t[col].to_numpy(float), marker, color=color, label=label)
                low = min(low, float(np.nanmin(t[col].to_numpy(float))) - 0.02)
        ax.set_xticks(x, [str(o) for o in t["object"]], rotation=20)
        ax.set_ylim(max(0.0, low), 1.0)
        ax.set_title(str(ds))
        ax.set_ylabel("grasp-prediction accuracy")
        ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pct(v: Any) -> str:
    return percent(v, missing="")


def _markdown(
    result: dict[str, Any], per_object: pd.DataFrame, per_action: pd.DataFrame | None = None
) -> str:
    lines = [
        "# How much of an action's outcome its configuration decides",
        "",
        "Each (object, pose, action) of a grid with repeats was run several times, each repeat "
        "with its own draw of the grid's variation. Where the repeats end on both sides of the "
        "grasp boundary no predictor of the configuration is right about all of them: with `D` "
        "the share of disagreeing pairs of repeats, the best such predictor's accuracy lies "
        "between `1 - D` and `1 - D/2` (the *ceiling*). Without placement error and depth "
        "noise, every repeat perceives the same state (up to the object's settling) and the "
        "bound holds for any predictor of it. *Majority*: each trial predicted by the "
        "outcome most of its configuration's repeats had, all of them (in sample, optimistic) "
        "or the others (a predictor that saw this very configuration n - 1 times; a tie "
        "scores one half). *Moved to the observed state*: the before cloud moved to the state the camera "
        "saw after the action, a perfect state predictor judged as `evaluate accuracy` judges "
        "a model (what the rigid move of the before cloud costs by itself).",
        "",
        "![spread](spread.png)",
        "",
    ]
    head = [
        "dataset",
        "configurations",
        "trials",
        "mixed",
        "mixed before",
        "ceiling",
        "majority of all / of the other repeats",
        "moved to the observed state",
        "model",
        "model where repeats agree / mixed",
        "no change",
    ]
    rows = []
    for ds, r in result["datasets"].items():
        o, m = r.get("observed_state", {}), r.get("model", {})
        rows.append(
            [
                ds,
                r["configurations"],
                r["trials"],
                _pct(r.get("mixed")),
                _pct(r.get("mixed_before")),
                f"{_pct(r.get('ceiling_low'))} - {_pct(r.get('ceiling_high'))}",
                f"{_pct(r.get('majority_in_sample'))} / {_pct(r.get('majority_of_the_others'))}",
                _pct(o.get("accuracy")),
                _pct(m.get("accuracy")),
                f"{_pct(m.get('accuracy_where_repeats_agree'))} / "
                f"{_pct(m.get('accuracy_where_repeats_mixed'))}"
                if m
                else "",
                _pct((m or o).get("baseline_same_as_before")),
            ]
        )
    lines += [markdown_table(rows, head), ""]
    if result.get("model"):
        lines += [f"Model: {result['model']}.", ""]
    cols = [
        c
        for c in (
            "dataset",
            "object",
            "configurations",
            "trials",
            "mixed",
            "ceiling_low",
            "ceiling_high",
            "observed_state_accuracy",
            "model_accuracy",
            "baseline_same_as_before",
        )
        if c in per_object
    ]
    shown = per_object[cols].copy()
    for c in cols[4:]:
        shown[c] = shown[c].map(_pct)
    names = {
        "ceiling_low": "ceiling from",
        "ceiling_high": "ceiling to",
        "observed_state_accuracy": "moved to the observed state",
        "model_accuracy": "model",
        "baseline_same_as_before": "no change",
    }
    lines += ["### Per object", "", markdown_table(shown.rename(columns=names)), ""]
    if per_action is not None and len(per_action):
        lines += _per_action_markdown(per_action)
    lines += _p_grasp_markdown(result)
    return "\n".join(lines)


def _per_action_markdown(per_action: pd.DataFrame) -> list[str]:
    """Per action (rows) and dataset (columns): the share of mixed configurations and, where a
    model was judged, its accuracy."""
    datasets = list(dict.fromkeys(per_action["dataset"]))
    actions = sorted(set(per_action["action"]), key=lambda a: int(str(a).lstrip("a") or 0))
    table = []
    for a in actions:
        row: list[object] = [a]
        for ds in datasets:
            r = per_action[(per_action["action"] == a) & (per_action["dataset"] == ds)]
            if r.empty:
                row.append("")
                continue
            cell = _pct(r["mixed"].iloc[0])
            if "model_accuracy" in r and pd.notna(r["model_accuracy"].iloc[0]):
                cell += f" / {_pct(r['model_accuracy'].iloc[0])}"
            row.append(cell)
        table.append(row)
    what = "configurations mixed / model accuracy" if "model_accuracy" in per_action else "mixed"
    return [
        f"### Per action ({what})",
        "",
        markdown_table(table, ["action", *datasets]),
        "",
    ]


def _p_grasp_markdown(result: dict[str, Any]) -> list[str]:
    """The section on ``p_grasp``'s calibration (none where it was not computed)."""
    cal = {ds: r["p_grasp"] for ds, r in result["datasets"].items() if r.get("p_grasp", {})}
    cal = {ds: c for ds, c in cal.items() if c.get("trials")}
    if not cal:
        return []
    lines = [
        "### Is `p_grasp` a probability?",
        "",
        f"Each trial's `p_grasp`: the share of {result.get('grasp_samples', '')} states drawn "
        "from the model's predictive distribution that are graspable (every draw graded), "
        "against the outcome. *Floor*: the Brier score of a predictor that knew each "
        "configuration's chance of a graspable outcome exactly (from its repeats); *mean "
        "state*: the paper's decision, graspable or not at the predicted mean (its Brier score "
        "is its error rate).",
        "",
        "![p_grasp](p_grasp.png)",
        "",
    ]
    rows = [
        [
            ds,
            c["trials"],
            f"{c['brier']:.3f}",
            f"{c['brier_mean_state']:.3f}",
            f"{c['brier_floor']:.3f}",
            _pct(c["calibration_error"]),
        ]
        for ds, c in cal.items()
    ]
    head = ["dataset", "trials", "Brier p_grasp", "Brier mean state", "floor", "calibration error"]
    lines += [markdown_table(rows, head), ""]
    bins = sorted({(b["lo"], b["hi"]) for c in cal.values() for b in c["bins"]})
    table = []
    for lo, hi in bins:
        row: list[object] = [f"{lo:.1f}-{hi:.1f}"]
        for c in cal.values():
            b = next((b for b in c["bins"] if (b["lo"], b["hi"]) == (lo, hi)), None)
            row.append(
                "" if b is None else f"{b['trials']}: {b['mean_p_grasp']:.2f} / {b['observed']:.2f}"
            )
        table.append(row)
    lines += [
        "Reliability (trials: mean `p_grasp` / share observed graspable):",
        "",
        markdown_table(table, ["p_grasp", *cal]),
        "",
    ]
    return lines


def _p_grasp_figure(result: dict[str, Any], path: Path) -> None:
    """Reliability diagram: mean ``p_grasp`` of each bin against the share observed graspable."""
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, label="calibrated")
    for ds, r in result["datasets"].items():
        bins = r.get("p_grasp", {}).get("bins", [])
        if bins:
            x = [b["mean_p_grasp"] for b in bins]
            y = [b["observed"] for b in bins]
            size = [8 + 60 * b["trials"] / max(bb["trials"] for bb in bins) for b in bins]
            ax.plot(x, y, "-", lw=1)
            ax.scatter(x, y, s=size, label=str(ds))
    ax.set_xlabel("p_grasp (bin mean)")
    ax.set_ylabel("observed graspable")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _repeated_groups(trials: pd.DataFrame) -> pd.DataFrame:
    """:func:`outcome_groups`, refused where there are none."""
    groups = outcome_groups(trials)
    if groups.empty:
        raise SpreadError(
            "no configuration has two usable repeats with grasp labels: collect a grid with "
            "repeats >= 2 and grasp labels"
        )
    return groups


def spread_from_frames(
    trials: pd.DataFrame,
    out_dir: Path,
    *,
    observed: pd.DataFrame | None = None,
    predictions: pd.DataFrame | None = None,
    model: str = "",
    grasp_samples: int = 0,
    groups: pd.DataFrame | None = None,
) -> dict[str, Any]:
    """The spread of every dataset in ``trials``; given grasp predictions on its trials, how
    they fare against it: ``observed``, those of the before cloud moved to the state observed
    after the action (a perfect state predictor: what the rigid move itself costs), and
    ``predictions``, a model's; where those carry a ``p_grasp`` column (from ``grasp_samples``
    draws a trial), its calibration. Writes ``spread.json``, ``spread.md``, ``spread.csv`` (one
    row per configuration and action), ``spread.png`` and, with ``p_grasp``, ``p_grasp.png``
    into ``out_dir``. ``groups``: :func:`outcome_groups` of ``trials``, when already made."""
    groups = _repeated_groups(trials) if groups is None else groups
    out_dir.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"model": model, "grasp_samples": grasp_samples, "datasets": {}}
    for ds, g in groups.groupby("dataset", observed=True, sort=True):
        r = spread_summary(g)
        for key, rows in (("observed_state", observed), ("model", predictions)):
            if rows is not None:
                r[key] = model_on_groups(rows[rows["dataset"] == ds], g)
        if predictions is not None and "p_grasp" in predictions:
            r["p_grasp"] = p_grasp_calibration(predictions[predictions["dataset"] == ds], g)
        result["datasets"][str(ds)] = r
    per_object = _per("object", groups, observed, predictions)
    result["per_object"] = per_object.to_dict("records")
    per_action = _per("action", groups, observed, predictions)
    result["per_action"] = per_action.to_dict("records")
    groups.to_csv(out_dir / "spread.csv", index=False)
    _figure(per_object, out_dir / "spread.png")
    if any(r.get("p_grasp", {}).get("bins") for r in result["datasets"].values()):
        _p_grasp_figure(result, out_dir / "p_grasp.png")
    (out_dir / "spread.json").write_text(json.dumps(result, indent=1, default=float))
    (out_dir / "spread.md").write_text(_markdown(result, per_object, per_action))
    return result


def run_spread(
    paths: Sequence[Path],
    out_dir: Path,
    *,
    train_paths: Sequence[Path] = (),
    kind: str = "et_box",
    config_dir: Path = Path("configs"),
    seed: int = 0,
    grasp_samples: int = 0,
    n_jobs: int = -1,
    workers: int | None = None,
    on_progress: ProgressHook | None = None,
) -> dict[str, Any]:
    """CLI entry: load the repeated datasets, grade the perfect state predictor on them and,
    with ``train_paths``, fit ``kind`` on those and predict each repeated trial's graspability
    as ``evaluate accuracy`` does (the before cloud moved to the predicted state, the grasp
    evaluator with the arm on it). ``grasp_samples`` > 0 (with ``train_paths``): also each
    trial's ``p_grasp`` from that many states drawn from the predictive distribution, every
    one graded, and its calibration against the outcomes (:func:`p_grasp_calibration`).
    ``workers``: processes that grade the moved clouds (0 or None: one a core; the grades do not
    depend on it, :class:`~toolgrasp_cli.analysis.accuracy.CloudGrader`). ``on_progress(done,
    total)``: after each stage (the observed states graded, the model fitted, its predictions
    graded, each dataset's ``p_grasp`` draws graded)."""
    from toolgrasp_cli.analysis.accuracy import cloud_grasp_predictor, evaluated
    from toolgrasp_cli.config import load_config
    from toolgrasp_cli.crossval import cross_validated_predictions, train_test
    from toolgrasp_cli.dataset import load_trials
    from toolgrasp_cli.dataset.table import load_trials_and_clouds, require_grasp_labels
    from toolgrasp_cli.grasping import GraspEvaluator
    from toolgrasp_cli.world.robot import ArmModel

    if grasp_samples < 0:
        raise SpreadError(f"grasp_samples must be 0 or more, got {grasp_samples}")
    if grasp_samples and not train_paths:
        raise SpreadError("grasp samples are drawn from a model's predictions: give --train too")
    names = ", ".join(map(str, paths))
    trials, clouds = load_trials_and_clouds(list(paths))
    require_grasp_labels(trials, names, "evaluate spread")
    if int(trials["repeat"].max()) < 1:
        raise SpreadError(
            f"{names}: every trial is repeat 0; the spread needs a grid with repeats >= 2"
        )
    groups = _repeated_groups(trials)
    use = _labelled(trials).merge(groups[list(GROUP_COLUMNS)], on=list(GROUP_COLUMNS))
    train = load_trials(list(train_paths)) if train_paths else None
    splits = []
    if train is not None:
        require_grasp_labels(train, ", ".join(map(str, train_paths)), "evaluate spread")
        splits = list(train_test(train, use))  # a split that cannot be made: refused now
    cfg = load_config(config_dir)
    per_dataset = use["dataset"].nunique() if grasp_samples else 0
    stages = 1 + (2 + per_dataset if train_paths else 0)
    step = step_counter(stages, on_progress)
    with ArmModel(cfg.world) as arm:
        grader = GraspEvaluator(cfg.world, arm)
        predict = cloud_grasp_predictor(grader, clouds, worker_count(workers))
        observed = use.assign(
            predicted_graspable=predict(use, use[list(AFTER_FIELDS)].to_numpy(dtype=float)),
            observed_graspable=use["graspable_after"].astype(bool),
        )
        step()
        predictions = None
        if train is not None:
            cv = cross_validated_predictions(kind, splits, seed, n_jobs=n_jobs)
            step()
            predictions = evaluated(cv, predict)
            step()
            if grasp_samples > 0:
                p = p_grasp_by_dataset(predictions, predict, grasp_samples, seed, on_dataset=step)
                predictions = predictions.assign(p_grasp=p)
    model = f"{kind} trained on {', '.join(p.name for p in train_paths)}" if train_paths else ""
    return spread_from_frames(
        trials,
        out_dir,
        observed=observed,
        predictions=predictions,
        model=model,
        grasp_samples=grasp_samples if predictions is not None else 0,
        groups=groups,
    )
