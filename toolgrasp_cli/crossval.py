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

from collections.abc import Callable, Iterable, Iterator, Sequence

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from toolgrasp_cli.config import ACTION_IDS
from toolgrasp_cli.models import ActionModel, ModelError, effects_from_frame
from toolgrasp_cli.state import STATE_FIELDS, wrap_half_turn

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
    "synthetic_trials",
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
        raise ValueError(f"n_splits={n_splits} needs 2 <= n_splits <= {len(groups)} configurations")
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(groups))
    fold_of = {groups[g]: i % n_splits for i, g in enumerate(order)}
    fold = keys.map(fold_of).to_numpy()
    for k in range(n_splits):
        yield f"fold{k}", df[fold != k], df[fold == k]


def leave_one_object_out(df: pd.DataFrame) -> Iterator[Split]:
    """Train on all objects but one, test on that one (the paper's 89% analysis, Sec. IV-B2)."""
    for obj in sorted(df["object"].astype(str).unique()):
        mask = (df["object"].astype(str) == obj).to_numpy()
        yield f"loo:{obj}", df[~mask], df[mask]


def train_test(train_df: pd.DataFrame, test_df: pd.DataFrame) -> Iterator[Split]:
    """One split: train on one dataset, test on another (Fig. 7 right: D1 -> D2)."""
    shared = set(config_keys(train_df)) & set(config_keys(test_df))
    if shared:
        raise ValueError(f"train and test share configurations, e.g. {sorted(shared)[0]}")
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


def _ok(df: pd.DataFrame) -> pd.DataFrame:
    after = [f"{f}_after" for f in STATE_FIELDS]
    finite = np.isfinite(df[after].to_numpy(dtype=float)).all(axis=1)
    return df[(df["status"] == "ok").to_numpy() & finite]


def cross_validated_predictions(
    kind: str,
    splits: Iterable[Split],
    random_state: int = 0,
    *,
    n_restarts_optimizer: int = 1,
    n_jobs: int = 1,
) -> pd.DataFrame:
    """Fit one model per split and predict its ok test trials.

    Returns one row per (split, ok test trial) with the trial's identifying columns, ``fold``,
    ``kind``, the observed effect ``e_<f>``, the predicted effect ``pe_<f>`` and state ``ps_<f>``
    (``f`` in x, y, theta, h, w, d), ``confidence`` and ``predicted`` (False when the training side
    had too few ok trials of the test trial's action; its predictions are NaN). Models train with
    ``actions="available"``.
    """
    frames: list[pd.DataFrame] = []
    for name, train_df, test_df in splits:
        test = _ok(test_df)
        if test.empty:
            continue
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
            continue
        s, e = effects_from_frame(test)
        pe = np.full_like(e, np.nan)
        ps = np.full_like(e, np.nan)
        conf = np.full(len(test), np.nan)
        actions = test["action"].astype(str).to_numpy()
        for a in np.unique(actions):
            if a not in model.actions_:
                continue
            idx = np.flatnonzero(actions == a)
            pred = model.predict(str(a), s[idx])
            pe[idx], ps[idx], conf[idx] = pred.effect, pred.state, pred.confidence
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
        out.insert(0, "fold", name)
        out.insert(1, "kind", kind)
        for i, f in enumerate(STATE_FIELDS):
            out[f"e_{f}"] = e[:, i]
            out[f"pe_{f}"] = pe[:, i]
            out[f"ps_{f}"] = ps[:, i]
        out["confidence"] = conf
        out["predicted"] = np.isfinite(conf)
        frames.append(out)
    if not frames:
        raise ModelError("no split produced predictions (too few ok trials everywhere?)")
    return pd.concat(frames, ignore_index=True)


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


# --------------------------------------------------------------------------- synthetic data
# Object footprints in their resting pose: (d, w, h) metres, whether a prism, a top to pull on.
_OBJECTS: dict[str, tuple[float, float, float, bool, float]] = {
    "crayons": (0.120, 0.038, 0.145, True, 0.7),
    "pencils": (0.195, 0.050, 0.018, True, 1.0),
    "book": (0.210, 0.130, 0.015, True, 1.0),
    "cat_food": (0.215, 0.140, 0.040, False, 0.3),
    "bath_toy": (0.135, 0.085, 0.100, False, 0.1),
}
_HALF_W, _DEPTH = 0.19, 0.38
_D1_POSITIONS = ((0.13, -0.06), (0.13, 0.06), (0.23, -0.06), (0.23, 0.06))
_D1_ORIENTATIONS = (0.0, np.pi / 4, np.pi / 2)
_D2_ORIENTATIONS = (np.pi / 6, np.pi / 3)
# Per action, in the box frame: (dx, dy, dtheta) nominal, and whether it is a pull.
_NOMINAL: dict[str, tuple[float, float, float, bool]] = {
    "a1": (0.05, 0.0, 0.0, False),
    "a2": (0.03, 0.0, 0.35, False),
    "a3": (0.03, 0.0, -0.35, False),
    "a4": (0.0, -0.03, 0.3, False),
    "a5": (0.0, 0.03, -0.3, False),
    "a6": (0.0, -0.05, 0.0, False),
    "a7": (0.0, 0.05, 0.0, False),
    "a8": (-0.03, 0.0, 0.0, True),
    "a9": (0.0, 0.045, 0.0, True),
    "a10": (0.0, -0.045, 0.0, True),
}


def _half_extents(theta: float, d: float, w: float) -> tuple[float, float]:
    c, s = abs(np.cos(theta)), abs(np.sin(theta))
    return 0.5 * (d * c + w * s), 0.5 * (d * s + w * c)


def _simulate(
    rng: np.random.Generator, obj: str, x: float, y: float, th: float, action: str
) -> tuple[str, NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """One synthetic trial: status, perceived state before and after (true dims, noisy)."""
    d, w, h, prism, grip = _OBJECTS[obj]
    th = float(wrap_half_turn(th))
    yaw = th
    ext_x, ext_y = d, w
    if yaw > np.pi / 4:
        yaw, ext_x, ext_y = yaw - np.pi / 2, w, d
    elif yaw <= -np.pi / 4:
        yaw, ext_x, ext_y = yaw + np.pi / 2, w, d
    _, hy = _half_extents(th, d, w)
    gap_right, gap_left = y - hy + _HALF_W, _HALF_W - y - hy
    dx_n, dy_n, dth_n, pull = _NOMINAL[action]
    if (action in ("a4", "a7") and gap_right < 0.035) or (
        action in ("a5", "a6") and gap_left < 0.035
    ):
        return "unavailable", np.array([x, y, th, h, w, d]), None
    if rng.random() < 0.01:
        return "invalid", np.array([x, y, th, h, w, d]), None
    gain = rng.uniform(0.8, 1.15) if prism else rng.uniform(0.3, 1.2)
    if not prism and rng.random() < 0.25:
        gain = rng.uniform(0.0, 0.15)  # the tool misses the loose bounding box
    if pull:
        gain *= grip
    dth = dth_n * gain * (min(1.0, ext_y / 0.1) if action in ("a2", "a3") else 1.0)
    dx_l, dy_l = dx_n * gain, dy_n * gain
    new_h, new_w, new_d = h, w, d
    # Tipping: a tall object pushed across its thin side falls over (Sec. IV-B1).
    push_ext = ext_x if action in ("a1", "a2", "a3") else ext_y
    if not pull and h > 1.8 * push_ext and rng.random() < 0.7:
        sgn = 1.0 if action in ("a1", "a2", "a3", "a5", "a7") else -1.0
        if action in ("a1", "a2", "a3"):
            dx_l += sgn * 0.5 * h
            axis = yaw
        else:
            dy_l = sgn * (abs(dy_l) + 0.5 * h)
            axis = yaw + np.pi / 2
        other = ext_y if action in ("a1", "a2", "a3") else ext_x
        new_h, new_d, new_w = push_ext, max(h, other), min(h, other)
        th_new = axis if h >= other else axis + np.pi / 2
        dth = float(wrap_half_turn(th_new - th)) + rng.normal(0, 0.05)
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = c * dx_l - s * dy_l, s * dx_l + c * dy_l
    dx += rng.normal(0, 0.003)
    dy += rng.normal(0, 0.003)
    dth += rng.normal(0, 0.035 if prism else 0.1)
    th2 = float(wrap_half_turn(th + dth))
    hx2, hy2 = _half_extents(th2, new_d, new_w)
    y2, x2 = y + dy, x + dx
    lo, hi = -_HALF_W + hy2, _HALF_W - hy2
    if y2 < lo or y2 > hi:  # a side wall stops the object and turns it towards the wall
        blocked = (lo - y2) if y2 < lo else (y2 - hi)
        y2 = float(np.clip(y2, lo, hi))
        x2 = x + 0.4 * dx
        th2 = float(wrap_half_turn(th2 - np.sign(wrap_half_turn(th2)) * min(abs(th2), 8 * blocked)))
    x2 = float(min(x2, _DEPTH - hx2))
    x2 = float(max(x2, -0.3 * hx2))
    return "ok", np.array([x, y, th, h, w, d]), np.array([x2, y2, th2, new_h, new_w, new_d])


def _perceive(rng: np.random.Generator, s: NDArray[np.float64], prism: bool) -> NDArray[np.float64]:
    k = 1.0 if prism else 2.5
    noise = rng.normal(0, [0.002 * k, 0.002 * k, 0.02 * k, 0.0015, 0.002 * k, 0.002 * k])
    out = s + noise
    out[2] = float(wrap_half_turn(out[2]))
    return out


def _graspable(s: NDArray[np.float64] | None) -> tuple[bool | None, int | None]:
    """A crude stand-in for the grasp evaluator: room beside a thin, tall-enough object, or overhang."""
    if s is None:
        return None, None
    x, y, th, h, w, d = s
    hx, hy = _half_extents(th, d, w)
    clearance = min(y - hy + _HALF_W, _HALF_W - y - hy)
    side = w < 0.08 and h >= 0.03 and clearance > 0.045 and x - hx < 0.12
    overhang = x - hx < -0.02
    ok = bool(side or overhang)
    return ok, int(ok) * (1 + int(100 * max(clearance, 0.0)) + int(overhang) * 3)


def synthetic_trials(
    dataset: str = "d1",
    *,
    seed: int = 0,
    repeats: int = 1,
    objects: Sequence[str] | None = None,
    actions: Sequence[str] = ACTION_IDS,
) -> pd.DataFrame:
    """A trial table with the dataset schema and a known, physically shaped ground truth.

    ``"d1"``: every object at 4 positions x 3 orientations (0, 45, 90 deg), as Fig. 4a;
    ``"d2"``: every object against the left wall in 2 intermediate orientations (30, 60 deg), Fig.
    4b. Effects are nominal box-frame pushes/pulls scaled by a random gain, blocked and turned by the
    side walls, tipping for tall thin objects, frequent misses on the two non-prism objects, plus
    placement and perception noise. Deterministic for a seed.
    """
    if dataset not in ("d1", "d2"):
        raise ValueError(f"synthetic dataset must be 'd1' or 'd2', got {dataset!r}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1 if dataset == "d1" else 2]))
    rows = []
    for obj in objects or list(_OBJECTS):
        d, w, _, prism, _ = _OBJECTS[obj]
        if dataset == "d1":
            configs = [
                (p, o, px, py, th)
                for p, (px, py) in enumerate(_D1_POSITIONS)
                for o, th in enumerate(_D1_ORIENTATIONS)
            ]
        else:
            configs = []
            for o, th in enumerate(_D2_ORIENTATIONS):
                _, hy = _half_extents(th, d, w)
                configs.append((0, o, 0.17, _HALF_W - hy - 0.004, th))
        for p, o, px, py, th in configs:
            for a in actions:
                for r in range(repeats):
                    seed_trial = int(rng.integers(2**31))
                    trng = np.random.default_rng(seed_trial)
                    x = px + trng.normal(0, 0.004)
                    y = py + trng.normal(0, 0.004)
                    t = th + trng.normal(0, 0.035)
                    status, s_true, s2_true = _simulate(trng, obj, x, y, t, a)
                    s = _perceive(trng, s_true, prism) if s_true is not None else None
                    s2 = _perceive(trng, s2_true, prism) if s2_true is not None else None
                    g, n = _graspable(s_true)
                    g2, n2 = _graspable(s2_true)
                    row = {
                        "trial_id": f"{dataset}/{obj}/p{p}/o{o}/{a}/r{r}",
                        "dataset": dataset,
                        "object": obj,
                        "position": p,
                        "orientation": o,
                        "action": a,
                        "repeat": r,
                        "status": status,
                        "seed": seed_trial,
                    }
                    for i, f in enumerate(STATE_FIELDS):
                        row[f] = np.nan if s is None else float(s[i])
                        row[f"{f}_after"] = np.nan if s2 is None else float(s2[i])
                    row.update(graspable=g, graspable_after=g2, grasps=n, grasps_after=n2)
                    rows.append(row)
    columns = [
        *("trial_id", "dataset", "object", "position", "orientation", "action", "repeat"),
        *("status", "seed", *STATE_FIELDS, *(f"{f}_after" for f in STATE_FIELDS)),
        *("graspable", "graspable_after", "grasps", "grasps_after"),
    ]
    return pd.DataFrame(rows, columns=columns)
