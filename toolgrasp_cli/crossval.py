"""Grouped train/test splits and cross-validated predictions (paper Sec. IV-B, Figs. 7-10).

A *configuration* is ``(dataset, object, position, orientation)``: the ten actions (and any repeats)
applied to one placement. Trials of one configuration share their initial state up to placement
noise, so a split that puts one in train and another in test measures memory, not generalization.
Every split here keeps configurations whole.

Each split generator yields ``(name, train_df, test_df)``; :func:`cross_validated_predictions` fits
one :class:`~toolgrasp_cli.models.ActionModel` per split and returns, per ok test trial, the
observed and predicted effect/state and the confidence: the table every error and accuracy analysis
is computed from. Grasp-prediction accuracy (Fig. 10) plugs in through :func:`grasp_accuracy`.

:func:`synthetic_trials` makes trial tables with the dataset schema and a known, physically shaped
ground truth (pushes and pulls in the box frame, walls, tipping, irregular objects, noise), for
tests, benchmarks and model selection before real data exist.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from functools import cache
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from toolgrasp_cli.models import (
    ActionModel,
    ModelError,
    effect_errors,
    effects_from_frame,
    usable_trials,
)
from toolgrasp_cli.state import STATE_FIELDS

__all__ = [
    "CONFIG_COLUMNS",
    "Split",
    "config_keys",
    "cross_validated_predictions",
    "grasp_accuracy",
    "grouped_kfold",
    "leave_one_object_out",
    "per_object",
    "predicted_states",
    "train_test",
]

CONFIG_COLUMNS: tuple[str, ...] = ("dataset", "object", "position", "orientation")
"""The columns that identify a configuration."""
Split = tuple[str, pd.DataFrame, pd.DataFrame]


def config_keys(df: pd.DataFrame) -> pd.Series:
    """One string key per row naming its configuration, e.g. ``d1/book/p2/o0``."""
    parts = [df[c].astype(str) for c in CONFIG_COLUMNS]
    key = parts[0]
    for p in parts[1:]:
        key = key + "/" + p
    return key


def grouped_kfold(df: pd.DataFrame, n_splits: int = 5, seed: int = 0) -> Iterator[Split]:
    """K folds over shuffled configurations (no configuration on both sides), seeded.

    Configurations are shuffled with ``np.random.default_rng(seed)`` and dealt round-robin, so
    fold sizes differ by at most one configuration.
    """
    keys = config_keys(df)
    groups = np.array(sorted(keys.unique()))
    if n_splits < 2 or n_splits > len(groups):
        raise ModelError(
            f"a grouped {n_splits}-fold cross-validation needs 2 to {len(groups)} folds: the "
            f"training set has {len(groups)} configuration(s)"
        )
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(groups))
    fold_of = {groups[g]: i % n_splits for i, g in enumerate(order)}
    fold = keys.map(fold_of).to_numpy()
    for k in range(n_splits):
        yield f"fold{k}", df[fold != k], df[fold == k]


def leave_one_object_out(df: pd.DataFrame) -> Iterator[Split]:
    """Train on all objects but one, test on that one (the paper's grasp-accuracy analysis, Sec. IV-B2)."""
    for obj in sorted(df["object"].astype(str).unique()):
        mask = (df["object"].astype(str) == obj).to_numpy()
        yield f"loo:{obj}", df[~mask], df[mask]


def train_test(train_df: pd.DataFrame, test_df: pd.DataFrame) -> Iterator[Split]:
    """One split: train on one dataset, test on another (Fig. 7 right: D1 -> D2)."""
    shared = set(config_keys(train_df)) & set(config_keys(test_df))
    if shared:
        raise ModelError(
            f"train and test share configurations, e.g. {sorted(shared)[0]}: a test set must "
            "hold trials the model was not trained on"
        )
    name = "+".join(sorted(train_df["dataset"].astype(str).unique()))
    name += "->" + "+".join(sorted(test_df["dataset"].astype(str).unique()))
    yield name, train_df, test_df


def per_object(train_df: pd.DataFrame, test_df: pd.DataFrame) -> Iterator[Split]:
    """Per-object models (Fig. 9b): train on one object's trials of ``train_df``, test on its own."""
    test_objects = set(test_df["object"].astype(str))
    for obj in sorted(set(train_df["object"].astype(str)) & test_objects):
        tr = train_df[train_df["object"].astype(str) == obj]
        te = test_df[test_df["object"].astype(str) == obj]
        yield f"object:{obj}", tr, te


@cache
def code_version() -> str:
    """The package's source digest (:func:`~toolgrasp_cli.provenance.code_digest`) and the
    numerical libraries' versions: the part of a cached prediction's key that no argument
    carries (a changed model, split or table code must not be answered from the cache)."""
    import joblib
    import scipy
    import sklearn

    from toolgrasp_cli.provenance import code_digest

    libs = ";".join(f"{m.__name__}={m.__version__}" for m in (np, pd, scipy, sklearn, joblib))
    return f"{code_digest()};{libs}"


def _split_predictions(
    kind: str,
    train_df: pd.DataFrame,
    test_df: pd.DataFrame,
    random_state: int,
    n_restarts_optimizer: int,
    n_jobs: int,
    code: str = "",
) -> pd.DataFrame | None:
    """One split of :func:`cross_validated_predictions` without its ``fold`` column; None when
    it has nothing to predict or too few trials to train on. ``code`` (:func:`code_version`)
    only keys the cache."""
    test = usable_trials(test_df)
    if test.empty:
        return None
    model = ActionModel(
        kind,
        random_state,
        actions="available",
        n_restarts_optimizer=n_restarts_optimizer,
        n_jobs=n_jobs,
    )
    try:
        model.fit(train_df)
    except ModelError:
        return None
    s, e = effects_from_frame(test)
    pe = np.full_like(e, np.nan)
    ps = np.full_like(e, np.nan)
    sd = np.full_like(e, np.nan)
    conf = np.full(len(test), np.nan)
    actions = test["action"].astype(str).to_numpy()
    for a in np.unique(actions):
        if a not in model.actions_:
            continue
        idx = np.flatnonzero(actions == a)
        theta = None
        names = getattr(model, "params_", {}).get(str(a), ())
        if names:  # a parameterized model predicts each trial at its own drawn parameters
            cols = [f"param_{n}" for n in names]
            if any(c not in test for c in cols):
                continue  # test trials without them (a fixed-action set): nothing to predict
            theta = test.iloc[idx][cols].to_numpy(dtype=float)
            drawn = np.isfinite(theta).all(axis=1)
            idx, theta = idx[drawn], theta[drawn]
        pred = model.predict(str(a), s[idx], theta)
        pe[idx], ps[idx], conf[idx] = pred.effect, pred.state, pred.confidence
        sd[idx] = pred.effect_std
    keep = [
        c
        for c in (
            "trial_id",
            *CONFIG_COLUMNS,
            "action",
            "repeat",
            "graspable",
            "graspable_after",
            "grasps",
            "grasps_after",
            *STATE_FIELDS,
        )
        if c in test
    ]
    out = test[keep].reset_index(drop=True).copy()
    out.insert(0, "kind", kind)
    for i, f in enumerate(STATE_FIELDS):
        out[f"e_{f}"] = e[:, i]
        out[f"pe_{f}"] = pe[:, i]
        out[f"ps_{f}"] = ps[:, i]
        out[f"sd_{f}"] = sd[:, i]
    out["confidence"] = conf
    out["predicted"] = np.isfinite(conf)
    return out


def cross_validated_predictions(
    kind: str,
    splits: Iterable[Split],
    random_state: int = 0,
    *,
    n_restarts_optimizer: int = 1,
    n_jobs: int = 1,
    on_split: Callable[[], None] | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
) -> pd.DataFrame:
    """Fit one model per split and predict its ok test trials; ``on_split()`` after each split.

    ``cache_dir``: keep each split's predictions there (joblib's ``Memory``), keyed on the kind,
    the two tables, the seed, the optimizer restarts and :func:`code_version` (not on
    ``n_jobs``, on which they do not depend), so that ``evaluate errors`` and ``evaluate
    accuracy`` on the same data fit each model once between them.

    Returns one row per (split, ok test trial) with the trial's identifying columns, ``fold``,
    ``kind``, the observed effect ``e_<f>``, the predicted effect ``pe_<f>``, its predictive standard
    deviation ``sd_<f>`` (observation noise included) and state ``ps_<f>`` (``f`` in x, y, theta,
    h, w, d), ``confidence`` and ``predicted`` (False when the training side
    had too few ok trials of the test trial's action; its predictions are NaN). Models train with
    ``actions="available"``.
    """
    predict: Callable[..., pd.DataFrame | None] = _split_predictions
    code = ""
    if cache_dir is not None:
        from joblib import Memory

        predict = Memory(Path(cache_dir), verbose=0).cache(_split_predictions, ignore=["n_jobs"])
        code = code_version()
    frames: list[pd.DataFrame] = []
    for name, train_df, test_df in splits:
        frame = predict(
            kind, train_df, test_df, random_state, n_restarts_optimizer, n_jobs, code=code
        )
        if frame is not None:
            frame.insert(0, "fold", name)
            frames.append(frame)
        if on_split is not None:
            on_split()
    if not frames:
        raise ModelError("no split produced predictions (too few ok trials everywhere?)")
    return pd.concat(frames, ignore_index=True)


def calibration(cv: pd.DataFrame) -> pd.DataFrame:
    """How well the predicted uncertainty covers the held-out errors, per kind and output: the
    fraction of errors within 1 and 2 predictive standard deviations (a calibrated Gaussian:
    0.683 and 0.954) and the median of ``|error| / sd``. Theta errors are wrapped."""
    rows = []
    for kind, g in cv[cv["predicted"].astype(bool)].groupby("kind", sort=False):
        e = g[[f"e_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)
        pe = g[[f"pe_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)
        sd = g[[f"sd_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)
        z = np.abs(effect_errors(e, pe)) / np.maximum(sd, 1e-12)
        for i, f in enumerate(STATE_FIELDS):
            zi = z[:, i][np.isfinite(z[:, i])]
            rows.append(
                {
                    "kind": kind,
                    "output": f,
                    "n": len(zi),
                    "within_1sd": float((zi <= 1).mean()) if len(zi) else np.nan,
                    "within_2sd": float((zi <= 2).mean()) if len(zi) else np.nan,
                    "median_z": float(np.median(zi)) if len(zi) else np.nan,
                }
            )
    return pd.DataFrame(rows)


def predicted_states(cv: pd.DataFrame) -> NDArray[np.float64]:
    """The predicted after-states ``s'`` (N, 6) of a :func:`cross_validated_predictions` table."""
    return cv[[f"ps_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)


GraspPredictor = Callable[[pd.DataFrame, NDArray[np.float64]], NDArray[np.bool_]]
"""Hook for Fig. 10: ``(cv_rows, predicted_states) -> predicted graspable`` (N,) booleans.

An implementation moves each trial's *before* cloud rigidly to its predicted state and runs the
grasp evaluator (Sec. III-G); this module does no grasping itself.
"""


def grasp_accuracy(cv: pd.DataFrame, predict_graspable: GraspPredictor) -> pd.DataFrame:
    """Accuracy of predicted graspability against the observed ``graspable_after`` (Fig. 10).

    Returns one row per fold plus an ``all`` row: ``n``, ``correct``, ``accuracy``.
    """
    rows = cv[cv["predicted"] & cv["graspable_after"].notna()]
    pred = np.asarray(predict_graspable(rows, predicted_states(rows)), dtype=bool)
    hit = pred == rows["graspable_after"].astype(bool).to_numpy()
    table = (
        pd.DataFrame({"fold": rows["fold"].to_numpy(), "correct": hit})
        .groupby("fold")["correct"]
        .agg(n="size", correct="sum")
        .reset_index()
    )
    total = pd.DataFrame({"fold": ["all"], "n": [len(hit)], "correct": [int(hit.sum())]})
    table = pd.concat([table, total], ignore_index=True)
    table["accuracy"] = table["correct"] / table["n"].where(table["n"] > 0)
    return table
