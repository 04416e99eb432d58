"""Per-action effect models ``e = s' - s = f_a(s)`` (paper Sec. III-F) and their persistence.

One :class:`ActionModel` holds, for every tool action ``a``, scikit-learn regressors of the effect
``e`` trained on the standardized 6-D state: one per output dimension for the paper's kinds (the
paper treats the outputs as independent), one forest for all six for ``et_box``. Kinds:

``"linear"``
    ``LinearRegression`` (ordinary least squares), the paper's LR.
``"gp"``
    ``GaussianProcessRegressor`` with ``ConstantKernel * RBF(per-dimension length scales) +
    WhiteKernel``, ``normalize_y=True``: the paper's GPR.
``"et_box"``
    ``ExtraTreesRegressor`` (extremely randomized trees) learned in the box frame the actions are
    defined in (Sec. III-E, :class:`toolgrasp_cli.state.ActionFrame`): inputs are
    ``(x, y, yaw, ext_x, ext_y, h)`` of the action frame and the translation outputs ``(dx, dy)``
    are expressed in that frame, rotated back to the shelf frame after prediction. One forest per
    action predicts all six outputs (standardized, the sizes weighted down:
    :data:`JOINT_OUTPUT_WEIGHTS`): a sixth of the trees of one forest per output, as accurate
    on held-out graspability, and four times faster to predict. An action pushes
    "along the box" whatever its yaw, so its effect is nearly constant in this frame, and the
    face relabelling at a yaw of 45 degrees (the robot picks a different face as the front) is a
    split, not a jump a smooth kernel must bridge; trees also follow the thresholds of the physics
    (tipping over, a side wall stopping the object). The effect is the trees' median, output by
    output: where a push ends two ways, their mean is a state between the two that neither
    produces. Kept because it beats both paper models on held-out data (``docs/models.md``).

Confidence of one prediction, in ``(0, 1]`` (used by the planner, Sec. III-G, as ``p(s_i)``):

* per output ``j``: ``c_j(s) = clip(1 - v_j(s) / Var_train(e_j), eps, 1)`` where ``v_j(s)`` is the
  model's variance *of the predicted mean* (epistemic, without the observation noise) and
  ``Var_train(e_j)`` is the variance of that output over the action's training trials;

  - GP: ``v_j`` is the latent posterior variance ``k(s, s) - k_*^T (K + sigma_n^2 I)^{-1} k_*``
    (Rasmussen & Williams Eq. 2.26), i.e. the predictive variance minus the fitted white noise;
  - linear: ``v_j = sigma_j^2 * x~^T (X~^T X~)^+ x~`` (the OLS variance of the fitted mean at the
    standardized input ``x~`` with an intercept; ``sigma_j^2`` the residual variance RSS/(n - rank));
  - et_box: ``v_j`` is the variance of the per-tree predictions (the disagreement of the randomized
    trees, which grows away from the training data and where the data disagree).

* the prediction's confidence is the geometric mean over the six outputs,
  ``p = (prod_j c_j)^(1/6)``, so that it stays on the scale of one output and a plan's confidence
  ``prod_i p(s_i)`` compares plans of different lengths; ``eps = 1e-3``.

Normalizing by the output's training variance (not by the GP's fitted prior amplitude) makes the
number unit-free and comparable across actions and outputs, and keeps an output the action never
changes (pure perception noise, tiny variance) from dragging every prediction of that action to
``eps``. Near training data ``p`` is close to 1; far from it a GP output falls to ``1 - C_j`` (its
fitted prior amplitude over the output variance), a linear output falls as the leverage grows, an
et_box output falls to about one half (trees cannot extrapolate, and say so only partly).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import warnings
import zipfile
import zlib
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray
from sklearn.base import BaseEstimator
from sklearn.ensemble import ExtraTreesRegressor
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel
from sklearn.gaussian_process.kernels import ConstantKernel as Constant
from sklearn.linear_model import LinearRegression
from threadpoolctl import threadpool_limits

from toolgrasp_cli.config import ACTION_IDS
from toolgrasp_cli.predictor import (
    BOX_FEATURES,
    BOX_KINDS,
    CENTRE,
    CONFIDENCE_EPS,
    KINDS,
    MODEL_FORMAT,
    PREDICTOR_MEMBER,
    ModelError,
    ModelFileError,
    Prediction,
    box_frame,
    check_action,
    check_file,
    check_listed_actions,
    checked_centre,
    checked_meta,
    failure_probability,
    fsync_dir,
    fsynced,
    gp_predict,
    graspable_probability,
    member_bytes,
    model_centre,
    one_line,
    pending_pair,
    predict_effects,
    predictor_bytes,
    read_meta,
    recover_pair,
    sha256_of,
    sidecar_path,
)
from toolgrasp_cli.predictor import rotate_xy as _rotate_xy
from toolgrasp_cli.progress import ProgressHook, counted
from toolgrasp_cli.state import STATE_FIELDS, THETA_INDEX, state_difference
from toolgrasp_cli.state import wrap_half_turn as _wrap

__all__ = [
    "CONFIDENCE_EPS",
    "KINDS",
    "MIN_TRIALS",
    "ActionModel",
    "ModelError",
    "ModelFileError",
    "Prediction",
    "effects_from_frame",
    "load_model",
    "model_info",
    "save_model",
]

MIN_TRIALS = 5
"""Fewest ``ok`` trials an action needs to be trained (fewer cannot pin a 6-D regression)."""
_LEAVE_OUT = " (actions='available', or toolgrasp train --actions available, leaves it out)"
"""How a refusal of a required action says the way round it."""
GP_MAX_TRIALS = 200
"""Trials per action beyond which an exact GP trains on a seeded subsample (``ActionModel``)."""

AFTER_FIELDS: tuple[str, ...] = tuple(f"{f}_after" for f in STATE_FIELDS)
_FORMAT = MODEL_FORMAT
_FORMAT_VERSION = 1
_ALLOWED_TYPES: frozenset[str] = frozenset(
    {
        "toolgrasp_cli.models.ActionModel",
        "sklearn.gaussian_process.kernels.ConstantKernel",
        "sklearn.gaussian_process.kernels.RBF",
        "sklearn.gaussian_process.kernels.WhiteKernel",
        "sklearn.gaussian_process.kernels.Product",
        "sklearn.gaussian_process.kernels.Sum",
        # The node arrays of a fitted decision tree, rebuilt by skops from plain arrays.
        "sklearn.tree._tree.Tree",
    }
)
"""The only types, beyond those skops trusts by default, that :func:`load_model` accepts."""


# --------------------------------------------------------------------------- data helpers
def usable_trials(df: pd.DataFrame) -> pd.DataFrame:
    """The rows of a trial table that measure an action's effect: ``ok``, with a finite after
    state, and with every face of both perceived boxes seen by the camera (``hidden`` and
    ``hidden_after`` empty; tables of datasets from before that check have neither column).
    A box with a hidden face holds a lower bound where a measurement should be, so it is kept
    out of training and of the held-out errors alike."""
    finite = np.isfinite(df[list(AFTER_FIELDS)].to_numpy(dtype=float)).all(axis=1)
    use = (df["status"] == "ok").to_numpy() & finite
    for col in ("hidden", "hidden_after"):
        if col in df:
            use &= (df[col].fillna("").astype(str) == "").to_numpy()
    return df[use]


def action_parameters(rows: pd.DataFrame, action: str) -> tuple[str, ...]:
    """The parameters (``param_<name>`` columns, names without the prefix) that every usable
    trial of ``action`` in ``rows`` carries: the inputs a model of it takes beside the state.
    A mix (some trials with a parameter, some without: a parameterized dataset with a fixed
    one) is refused, since the fixed trials' values are not recorded."""
    names = []
    for col in sorted(c for c in rows.columns if c.startswith("param_")):
        have = np.isfinite(rows[col].to_numpy(dtype=float))
        if have.all() and len(rows):
            names.append(col.removeprefix("param_"))
        elif have.any():
            raise ModelError(
                f"action {action}: {int(have.sum())} of its {len(rows)} usable trials have "
                f"{col} and the others none (a parameterized dataset mixed with a fixed-action "
                "one): train on one kind"
            )
    return tuple(names)


def fit_graspability(df: pd.DataFrame, random_state: int = 0) -> dict[str, Any] | None:
    """A learned ``P(g(s) > 0)`` from the grasp labels of a trial table (``None`` without them).

    Every perceived state with a label is an example: the before state of each trial (ok or
    unavailable) and the after state of each usable one, boxes with a hidden face left out.
    Extremely randomized trees (50, leaves of at least 3) regress the 0/1 label on the box-frame
    features; the planner ranks the parameter candidates of an action with it, then evaluates
    the real ``g`` on the chosen ones only (``docs/models.md``).
    """
    if "graspable" not in df or df["graspable"].isna().all():
        return None
    seen = df["status"].isin(["ok", "unavailable"]).to_numpy().copy()
    if "hidden" in df:
        seen &= (df["hidden"].fillna("").astype(str) == "").to_numpy()
    before = df[seen & df["graspable"].notna().to_numpy()]
    after = usable_trials(df)
    after = after[after["graspable_after"].notna()]
    s = np.vstack(
        [
            before[list(STATE_FIELDS)].to_numpy(dtype=float),
            after[list(AFTER_FIELDS)].to_numpy(dtype=float),
        ]
    )
    y = np.concatenate(
        [before["graspable"].to_numpy(dtype=float), after["graspable_after"].to_numpy(dtype=float)]
    )
    keep = np.isfinite(s).all(axis=1)
    s, y = s[keep], y[keep]
    if len(s) < MIN_TRIALS:
        return None
    return _share_forest(box_frame(s)[0], y, 3, _seed(random_state, 99_999)) | {
        "n_states": np.asarray(len(s)),
        "positive_share": np.asarray(float(y.mean())),
    }


def _share_forest(
    feats: NDArray[np.float64], y: NDArray[np.float64], min_leaf: int, seed: int
) -> dict[str, Any]:
    """Extra-trees (50) regressing a 0/1 outcome on standardized features: the arrays
    :func:`~toolgrasp_cli.predictor.forest_share` predicts the outcome's probability from (the
    learned graspability, an action's failures)."""
    mean, scale = feats.mean(axis=0), feats.std(axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    et = ExtraTreesRegressor(n_estimators=50, min_samples_leaf=min_leaf, random_state=seed)
    et.fit((feats - mean) / scale, y)
    return {"feature_mean": mean, "feature_scale": scale, "forest": _stack_forests([et])}


FAILURE_MIN_EVENTS = 5
"""Fewest failed executions of an action for a learned failure probability; below it, the
action's observed failure rate is used."""


def fit_failures(
    df: pd.DataFrame, params_by_action: Mapping[str, Sequence[str]], random_state: int = 0
) -> dict[str, dict[str, Any]]:
    """Per action, a learned probability that executing it fails in the physics (``invalid``:
    above all the object pulled off the open front of the shelf), from the action's executed
    trials (ok or invalid; unavailable ones never ran).

    With at least :data:`FAILURE_MIN_EVENTS` failures, extremely randomized trees (50, leaves
    of at least 5) regress the 0/1 outcome on the box-frame features and the action's
    parameters; with fewer, the action's failure rate stands for every state. The planner
    discounts a step's confidence by it (``docs/models.md``, "When an action fails").
    """
    return _fit_outcomes(df, ("ok", "invalid"), "invalid", params_by_action, random_state, 77_777)


def fit_unavailability(
    df: pd.DataFrame, params_by_action: Mapping[str, Sequence[str]], random_state: int = 0
) -> dict[str, dict[str, Any]]:
    """Per action that takes parameters, a learned probability that its tool path at a state
    and parameters is unavailable (the arm cannot follow it free of the shelf), from every
    trial of the action (ok, invalid or unavailable), as :func:`fit_failures` learns failures.
    Why: the parameterized planner checks the availability of the few candidates it ranks
    best, and a ranking blind to availability may spend every check on candidates of one
    unreachable kind, such as the longest pulls of a deep object (``docs/models.md``, "When a
    tool path is unavailable").
    """
    named = {a: n for a, n in params_by_action.items() if n}
    return _fit_outcomes(
        df, ("ok", "invalid", "unavailable"), "unavailable", named, random_state, 88_888
    )


def _fit_outcomes(
    df: pd.DataFrame,
    statuses: Sequence[str],
    positive: str,
    params_by_action: Mapping[str, Sequence[str]],
    random_state: int,
    salt: int,
) -> dict[str, dict[str, Any]]:
    """Per action of ``params_by_action``, the probability that a trial of ``statuses`` has
    the status ``positive``: a forest on the box-frame features and the action's parameters
    where there are at least :data:`FAILURE_MIN_EVENTS` of them, else the action's rate."""
    out: dict[str, dict[str, Any]] = {}
    rows_all = df[df["status"].isin(list(statuses))]
    action_col = rows_all["action"].astype(str)
    for ai, (a, names) in enumerate(params_by_action.items()):
        rows = rows_all[action_col == a]
        s = rows[list(STATE_FIELDS)].to_numpy(dtype=float)
        theta = rows[[f"param_{n}" for n in names]].to_numpy(dtype=float)
        keep = np.isfinite(s).all(axis=1) & np.isfinite(theta).all(axis=1)
        y = (rows["status"] == positive).to_numpy(dtype=float)[keep]
        if not len(y):
            continue
        if y.sum() < FAILURE_MIN_EVENTS:
            out[a] = {"rate": np.asarray(float(y.mean()))}
            continue
        feats = np.column_stack([box_frame(s[keep])[0], theta[keep]])
        out[a] = _share_forest(feats, y, 5, _seed(random_state, ai, salt))
    return out


def effects_from_frame(df: pd.DataFrame) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """States ``s`` (N, 6) and wrapped effects ``e = s' - s`` (N, 6) of the rows of a trial table."""
    s = df.loc[:, list(STATE_FIELDS)].to_numpy(dtype=float)
    s_after = df.loc[:, list(AFTER_FIELDS)].to_numpy(dtype=float)
    return s, state_difference(s_after, s)


def _seed(random_state: int, *keys: int) -> int:
    """An independent, reproducible 32-bit seed per (action, output) from the model's seed."""
    ss = np.random.SeedSequence([int(random_state) & 0xFFFFFFFF, *keys])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def _gp_kernel(n_features: int) -> Any:
    """``C * RBF(ARD) + White`` on standardized inputs and normalized outputs (DESIGN Sec. 7).

    Bounds: amplitude 1e-3..1e3 (outputs have unit variance), length scales 0.01..1000 input
    standard deviations (the upper end switches a dimension off), noise 1e-6..10.
    """
    return Constant(1.0, (1e-3, 1e3)) * RBF(
        np.ones(n_features), length_scale_bounds=(1e-2, 1e3)
    ) + WhiteKernel(0.1, (1e-6, 1e1))


FIXED_SPLIT_SHARE = 0.5
"""``max_features`` of an ``et_box`` action without parameters (:meth:`ActionModel.split_share`)."""


# --------------------------------------------------------------------------- the estimator
class ActionModel(BaseEstimator):
    """Per-action regressors of ``e = s' - s`` (paper Sec. III-F), scikit-learn style.

    Parameters
    ----------
    kind: ``"linear"``, ``"gp"`` or ``"et_box"`` (see the module docstring).
    random_state: seeds the GP optimizer restarts (one derived seed per action and output).
    actions: ``"all"`` (the ten actions of the paper, each must be trainable), ``"available"``
        (every action with at least ``min_trials`` ok trials; the others are listed in
        ``skipped_actions_``) or an explicit sequence of action ids.
    min_trials: fewest ok trials an action needs.
    n_restarts_optimizer: GP hyper-parameter optimizer restarts (from seeded random starts).
    n_estimators: trees of an ``et_box`` action's forest (one forest for all outputs).
    min_samples_leaf: fewest trials in a leaf of an ``et_box`` tree. One since 2026-12-17 (two
        before; a file saved before records no such parameter), chosen on a grouped
        cross-validation of r10k (``docs/models.md``).
    max_features: the share of the inputs an ``et_box`` split chooses among (scikit-learn's
        ``max_features``; 1.0: all of them). ``None`` (the default since 2026-12-25): 0.5 for
        an action without parameters, chosen leaving one object out of r10k, and 1.0 for a
        parameterized one, where 0.5 lost a D2 plan (``docs/models.md``). A file saved
        before records no such parameter: it was fitted with 1.0.
    gp_max_trials: an exact GP is cubic in its trials: a ``gp`` action with more usable trials
        trains on this many of them, drawn without replacement from ``random_state`` and the
        action (``n_trials_`` says how many were used; ``None``: all).
    n_jobs: joblib workers over (action, output) fits; the result does not depend on it.

    scikit-learn estimators may not take ``**params`` (``get_params`` reads the signature), so the
    tunables are explicit keyword arguments.
    """

    min_samples_leaf: int = 2
    """What a model unpickled from a file saved before the parameter existed was fitted with
    (it has no instance attribute, and ``get_params``, hence ``repr``, reads this); a model made
    now sets its own in ``__init__``."""

    max_features: float | None = 1.0
    """The same for ``max_features``: every input, as the files saved before it were fitted."""

    def split_share(self, n_params: int) -> float:
        """The ``max_features`` an ``et_box`` action with ``n_params`` parameters is fitted
        with (``max_features``, or its default when None)."""
        if self.max_features is not None:
            return float(self.max_features)
        return FIXED_SPLIT_SHARE if n_params == 0 else 1.0

    def __init__(
        self,
        kind: str = "gp",
        random_state: int = 0,
        *,
        actions: str | Sequence[str] = "all",
        min_trials: int = MIN_TRIALS,
        n_restarts_optimizer: int = 1,
        n_estimators: int = 100,
        min_samples_leaf: int = 1,
        max_features: float | None = None,
        gp_max_trials: int | None = GP_MAX_TRIALS,
        n_jobs: int = 1,
    ) -> None:
        self.kind = kind
        self.random_state = random_state
        self.actions = actions
        self.min_trials = min_trials
        self.n_restarts_optimizer = n_restarts_optimizer
        self.n_estimators = n_estimators
        self.min_samples_leaf = min_samples_leaf
        self.max_features = max_features
        self.gp_max_trials = gp_max_trials
        self.n_jobs = n_jobs

    # ---------------------------------------------------------------- fitting
    def _requested_actions(self, df: pd.DataFrame) -> tuple[list[str], bool]:
        if isinstance(self.actions, str):
            if self.actions == "all":
                return list(ACTION_IDS), True
            if self.actions == "available":
                present = set(df["action"].astype(str))
                return [a for a in ACTION_IDS if a in present], False
            raise ModelError(
                f"actions={self.actions!r}: use 'all', 'available' or a list of action ids"
            )
        return [str(a) for a in self.actions], True

    def fit(
        self,
        X: pd.DataFrame,
        y: None = None,
        *,
        on_progress: ProgressHook | None = None,
    ) -> ActionModel:
        """Train the regressors of every action on the usable trials of a trial table ``X``
        (:func:`usable_trials`: ok, every face of the box seen).

        Raises :class:`ModelError` naming the action when a required action has no trials, fewer
        than ``min_trials`` ok trials, or only unavailable/invalid trials. ``on_progress(done,
        total)`` is called as the regressors (per action and output; et_box: per action) are fitted.
        """
        if self.kind not in KINDS:
            raise ModelError(f"unknown model kind {self.kind!r}; choose one of {', '.join(KINDS)}")
        if not isinstance(X, pd.DataFrame):
            raise ModelError("ActionModel.fit expects a trial table (pandas DataFrame)")
        missing = [c for c in ("action", "status", *STATE_FIELDS, *AFTER_FIELDS) if c not in X]
        if missing:
            raise ModelError(f"trial table lacks columns {missing}")
        df = X
        requested, strict = self._requested_actions(df)
        action_col = df["action"].astype(str)
        ok = usable_trials(df)
        ok_action = ok["action"].astype(str)
        trainable: list[str] = []
        skipped: dict[str, str] = {}
        for a in requested:
            n_all = int((action_col == a).sum())
            n_ok = int((ok_action == a).sum())
            if n_all == 0:
                why = f"action {a}: no trials in the data"
            elif n_ok == 0:
                why = (
                    f"action {a}: none of its {n_all} trials is usable "
                    "(unavailable, invalid, or a face of the box hidden from the camera)"
                )
            elif n_ok < self.min_trials:
                why = (
                    f"action {a}: only {n_ok} usable trial{'' if n_ok == 1 else 's'}, at least "
                    f"{self.min_trials} are needed"
                )
            else:
                trainable.append(a)
                continue
            if strict:
                raise ModelError(why + _LEAVE_OUT)
            skipped[a] = why
        if not trainable:
            raise ModelError(
                "no action has enough ok trials to train: " + "; ".join(skipped.values())
            )

        jobs = []
        share: dict[str, float] = {}  # et_box: each action's max_features
        prepared: dict[str, dict[str, Any]] = {}
        params_by_action: dict[str, tuple[str, ...]] = {}
        for a in trainable:
            ai = ACTION_IDS.index(a) if a in ACTION_IDS else zlib.crc32(a.encode())
            rows = ok[ok_action == a]
            cap = self.gp_max_trials
            if self.kind == "gp" and cap is not None and len(rows) > cap:
                pick = np.random.default_rng(_seed(self.random_state, ai, 1_000)).choice(
                    len(rows), size=cap, replace=False
                )
                rows = rows.iloc[np.sort(pick)]
            s, e = effects_from_frame(rows)
            names = action_parameters(rows, a)
            params_by_action[a] = names
            theta = rows[[f"param_{n}" for n in names]].to_numpy(dtype=float)
            feats, targets = self._features_targets(s, e)
            feats = np.column_stack([feats, theta])
            mean = feats.mean(axis=0)
            scale = feats.std(axis=0)
            scale = np.where(scale > 1e-12, scale, 1.0)
            z = (feats - mean) / scale
            prepared[a] = {
                "mean": mean,
                "scale": scale,
                "z": z,
                "t": targets,
                "s": s,
                "e": e,
                "theta": theta,
            }
            if self.kind == "et_box":  # one forest predicts all outputs (_fit_one)
                share[a] = self.split_share(len(names))
                jobs.append((a, -1, z, targets, _seed(self.random_state, ai, 0)))
                continue
            for j in range(targets.shape[1]):
                jobs.append((a, j, z, targets[:, j], _seed(self.random_state, ai, j)))

        if self.n_jobs == 1 or self.kind == "linear":  # OLS fits take microseconds
            # Matrices of a few dozen rows: threaded BLAS only adds contention.
            with threadpool_limits(1):
                serial = (self._fit_one(z, t, seed, share.get(a, 1.0)) for a, _, z, t, seed in jobs)
                fitted = counted(serial, len(jobs), on_progress)
        else:
            from joblib import Parallel, delayed

            parallel = Parallel(n_jobs=self.n_jobs, return_as="generator")(
                delayed(self._fit_one)(z, t, seed, share.get(a, 1.0)) for a, _, z, t, seed in jobs
            )
            fitted = counted(parallel, len(jobs), on_progress)
        by_action: dict[str, list[Any]] = {a: [] for a in trainable}
        for (a, _, _, _, _), reg in zip(jobs, fitted, strict=True):
            by_action[a].append(reg)

        self.models_: dict[str, dict[str, Any]] = {}
        for a in trainable:
            p = prepared[a]
            entry = {
                "feature_mean": p["mean"],
                "feature_scale": p["scale"],
                "regressors": by_action[a],
                "target_var": p["t"].var(axis=0),
                "n_trials": len(p["z"]),
            }
            if self.kind == "linear":
                entry.update(_linear_uncertainty(p["z"], p["t"], by_action[a]))
            elif self.kind == "et_box":
                entry["target_scale"] = joint_target_scale(p["t"])
                entry["forest"] = _stack_joint_forest(
                    by_action[a][0], p["z"], p["t"], entry["target_scale"]
                )
            self.models_[a] = entry
        self.actions_: tuple[str, ...] = tuple(trainable)
        self.centre_: str = CENTRE
        """How the forest centres its trees (a file saved before the median has none: the mean,
        :func:`~toolgrasp_cli.predictor.model_centre`)."""
        self.skipped_actions_: dict[str, str] = skipped
        digests = set(X["config_digest"].dropna().astype(str)) if "config_digest" in X else set()
        self.config_digests_: tuple[str, ...] = tuple(sorted(digests))
        """The world configs (``Config.digest``) the trials were collected in: a planner in
        another world is warned (:func:`~toolgrasp_cli.predictor.other_world`)."""
        self.feature_names_: tuple[str, ...] = STATE_FIELDS
        self.input_features_: tuple[str, ...] = (
            BOX_FEATURES if self.kind in BOX_KINDS else STATE_FIELDS
        )
        self.params_: dict[str, tuple[str, ...]] = {a: n for a, n in params_by_action.items() if n}
        self.n_trials_: dict[str, int] = {a: int(self.models_[a]["n_trials"]) for a in trainable}
        self.training_scores_: dict[str, dict[str, dict[str, float]]] = {
            a: effect_scores(
                prepared[a]["e"],
                self.predict(
                    a, prepared[a]["s"], prepared[a]["theta"] if a in self.params_ else None
                ).effect,
            )
            for a in trainable
        }
        # Only the parameterized planner ranks by it: fixed-action models stay as they were.
        self.graspability_: dict[str, Any] | None = (
            fit_graspability(df, self.random_state) if self.params_ else None
        )
        self.failures_: dict[str, dict[str, Any]] = fit_failures(
            df, {a: params_by_action[a] for a in trainable}, self.random_state
        )
        self.unavailability_: dict[str, dict[str, Any]] = fit_unavailability(
            df, {a: params_by_action[a] for a in trainable}, self.random_state
        )
        return self

    def failure_probability(
        self, action: str, states: ArrayLike, params: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """The learned probability that executing ``action`` at each state (N, 6) fails in the
        physics (:func:`~toolgrasp_cli.predictor.failure_probability`; 0 for a model trained
        before it existed)."""
        return failure_probability(getattr(self, "failures_", None), action, states, params)

    def unavailable_probability(
        self, action: str, states: ArrayLike, params: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """The learned probability that ``action``'s tool path at each state (N, 6) and its
        parameters is unavailable (:func:`fit_unavailability`; 0 for an action without
        parameters and for a model trained before it existed)."""
        return failure_probability(getattr(self, "unavailability_", None), action, states, params)

    def graspable_probability(self, states: ArrayLike) -> NDArray[np.float64]:
        """The learned probability that ``g(s) > 0`` at each state (N, 6): the planner's cheap
        ranking of parameter candidates (:func:`~toolgrasp_cli.predictor.graspable_probability`)."""
        return graspable_probability(getattr(self, "graspability_", None), states)

    def _features_targets(
        self, s: NDArray[np.float64], e: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if self.kind in BOX_KINDS:
            feats, yaw = box_frame(s)
            return feats, _rotate_xy(e, yaw, -1.0)
        return s.copy(), e.copy()

    def _fit_one(
        self, z: NDArray[np.float64], t: NDArray[np.float64], seed: int, share: float = 1.0
    ) -> Any:
        if self.kind == "linear":
            return LinearRegression().fit(z, t)
        if self.kind == "et_box":
            return ExtraTreesRegressor(
                n_estimators=self.n_estimators,
                min_samples_leaf=self.min_samples_leaf,
                max_features=share,
                random_state=seed,
            ).fit(z, t / joint_target_scale(t))
        gp = GaussianProcessRegressor(
            kernel=_gp_kernel(z.shape[1]),
            normalize_y=True,
            n_restarts_optimizer=self.n_restarts_optimizer,
            random_state=seed,
        )
        with warnings.catch_warnings():
            # A length scale at its upper bound is ARD switching an input off: expected, not a fault.
            warnings.simplefilter("ignore", ConvergenceWarning)
            return gp.fit(z, t)

    # ---------------------------------------------------------------- prediction
    def predict(
        self, action: str, states: ArrayLike, params: ArrayLike | None = None
    ) -> Prediction:
        """Predict the effect of ``action`` on ``states`` (N, 6) in one batched call.

        Returns effects, predicted states ``apply_difference(s, e)`` and confidences (module
        docstring); a single state of shape (6,) gives (6,) arrays and a 0-d confidence.
        ``params``: the action's parameters (N, P) or (P,), in the order of ``params_[action]``,
        for an action trained on a parameterized dataset. Raises :class:`ModelError` for an
        action the model was not trained on, or parameters it does not take.
        """
        check_action(getattr(self, "actions_", None), action)
        return predict_effects(
            self.kind, action, self._arrays(action), states, params, centre=model_centre(self)
        )

    def _arrays(self, action: str) -> dict[str, Any]:
        """One action's fitted arrays as :func:`~toolgrasp_cli.predictor.predict_effects` and the
        model file's prediction member take them (a GP's numbers read off its regressors)."""
        m = self.models_[action]
        if self.kind == "gp":
            return {**m, "gp": [gp_arrays(reg) for reg in m["regressors"]]}
        return m


def gp_arrays(gp: GaussianProcessRegressor) -> dict[str, Any]:
    """The fitted numbers of a ``C * RBF + White`` GP that :func:`~toolgrasp_cli.predictor.
    gp_predict` needs: amplitude, length scales, noise, training inputs, ``alpha``, Cholesky
    factor ``L`` and the output normalization."""
    k = gp.kernel_
    return {
        "amp": float(k.k1.k1.constant_value),
        "length_scale": np.asarray(k.k1.k2.length_scale, dtype=float),
        "noise": float(k.k2.noise_level),
        "X_train": gp.X_train_,
        "alpha": gp.alpha_,
        "L": gp.L_,
        "y_mean": np.asarray(gp._y_train_mean, dtype=float).reshape(()),
        "y_std": np.asarray(gp._y_train_std, dtype=float).reshape(()),
    }


def _gp_predict(
    gp: GaussianProcessRegressor, z: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`~toolgrasp_cli.predictor.gp_predict` of a fitted regressor."""
    return gp_predict(gp_arrays(gp), z)


def _stack_forests(forests: Sequence[ExtraTreesRegressor]) -> dict[str, Any]:
    """All trees of an action's per-output forests as flat node arrays, for one joint traversal.

    ``children[2 i + go]`` is node ``i``'s left (``go = 0``) or right child, offset into the flat
    arrays; a leaf's children are the leaf itself, so a traversal can run a fixed number of steps.
    ``noise`` is a leaf's within-node target variance with the small-sample correction n / (n - 1).
    """
    trees = [est.tree_ for forest in forests for est in forest.estimators_]
    sizes = np.array([t.node_count for t in trees])
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    children = []
    for t, off in zip(trees, offsets, strict=True):
        own = np.arange(t.node_count) + off
        left = np.where(t.children_left >= 0, t.children_left + off, own)
        right = np.where(t.children_right >= 0, t.children_right + off, own)
        children.append(np.column_stack([left, right]).ravel())
    n = np.concatenate([t.weighted_n_node_samples for t in trees])[:, None]
    impurity = np.concatenate([t.impurity for t in trees])[:, None]
    return {
        "roots": offsets.astype(np.int64),
        "children": np.concatenate(children).astype(np.int64),
        "feature": np.concatenate([np.maximum(t.feature, 0) for t in trees]).astype(np.int64),
        "threshold": np.concatenate([t.threshold for t in trees]),
        "value": np.concatenate([t.value[:, :, 0] for t in trees]),
        "noise": impurity * n / np.maximum(n - 1.0, 1.0),
        "depth": int(max(t.max_depth for t in trees)),
    }


JOINT_OUTPUT_WEIGHTS = np.array([1.0, 1.0, 1.0, 0.25, 0.25, 0.25])
"""How much each effect output ``(x, y, theta, h, w, d)`` counts in the splits of an ``et_box``
forest, on standardized outputs: the pose leads (the grasp test moves the cloud by it), the
sizes, which change only when the box tips and are otherwise perception noise, follow at a
quarter (``docs/models.md``)."""


def joint_target_scale(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """What an ``et_box`` forest's targets are divided by: each output's standard deviation over
    :data:`JOINT_OUTPUT_WEIGHTS` (an output that never varies keeps its units)."""
    sd = t.std(axis=0)
    sd = np.where(sd > 1e-12, sd, 1.0)
    return np.asarray(sd / JOINT_OUTPUT_WEIGHTS[: t.shape[1]], dtype=float)


def _stack_joint_forest(
    forest: ExtraTreesRegressor,
    z: NDArray[np.float64],
    t: NDArray[np.float64],
    scale: NDArray[np.float64],
) -> dict[str, Any]:
    """:func:`_stack_forests` of a forest fitted on ``t / scale``, in the units of ``t``: leaf
    values scaled back, and each leaf's noise the within-leaf variance of every output over the
    training rows ``z`` that reach it (a multi-output tree's impurity is their mean), or no rows
    where every leaf's is zero."""
    stacked = _stack_forests([forest])
    stacked["value"] = stacked["value"] * scale
    noise = np.zeros_like(stacked["value"])
    # what sklearn's trees compare against their thresholds, as ``Tree.apply`` takes it (the
    # estimator's ``apply`` would validate it again for every tree)
    zf = np.ascontiguousarray(z, dtype=np.float32)
    t2 = t**2
    for root, est in zip(stacked["roots"].tolist(), forest.estimators_, strict=True):
        tree = est.tree_
        leaf = tree.apply(zf)  # the tree's own node numbers: its counts are its own length
        n = np.bincount(leaf, minlength=tree.node_count)
        rows = np.flatnonzero(n > 1)
        if len(rows) == 0:  # leaves of one trial each (the default): no variance to add
            continue
        own = noise[root : root + tree.node_count]
        for j in range(t.shape[1]):
            s1 = np.bincount(leaf, weights=t[:, j], minlength=tree.node_count)[rows]
            s2 = np.bincount(leaf, weights=t2[:, j], minlength=tree.node_count)[rows]
            var = (s2 - s1**2 / n[rows]) / (n[rows] - 1.0)
            own[rows, j] += np.maximum(var, 0.0)
    # Leaves of one trial (the default) have no within-leaf variance: an empty array says so,
    # and spares the model file and every prediction a gather of zeros.
    stacked["noise"] = noise if noise.any() else noise[:0]
    return stacked


def _linear_uncertainty(
    z: NDArray[np.float64], t: NDArray[np.float64], regs: Sequence[LinearRegression]
) -> dict[str, NDArray[np.float64]]:
    """OLS pieces for the variance of the fitted mean: ``(X~^T X~)^+`` and residual variances."""
    zi = np.column_stack([np.ones(len(z)), z])
    rank = int(np.linalg.matrix_rank(zi))
    resid = t - np.column_stack([r.predict(z) for r in regs])
    dof = max(len(z) - rank, 1)
    coef = np.vstack([[r.intercept_ for r in regs], np.column_stack([r.coef_ for r in regs])])
    return {
        "xtx_pinv": np.linalg.pinv(zi.T @ zi),
        "residual_var": (resid**2).sum(0) / dof,
        "coef": coef,
    }


def effect_errors(true_e: ArrayLike, pred_e: ArrayLike) -> NDArray[np.float64]:
    """Absolute errors per output (N, 6), theta errors wrapped to [0, pi/2]."""
    err = np.asarray(pred_e, dtype=float) - np.asarray(true_e, dtype=float)
    err[..., THETA_INDEX] = _wrap(err[..., THETA_INDEX])
    return np.abs(err)


def effect_scores(true_e: ArrayLike, pred_e: ArrayLike) -> dict[str, dict[str, float]]:
    """Per-output mean absolute error (SI) and R^2 (theta residual wrapped)."""
    t = np.asarray(true_e, dtype=float)
    err = effect_errors(t, pred_e)
    var = t.var(axis=0)
    mse = (err**2).mean(axis=0)
    r2 = np.where(var > 1e-24, 1.0 - mse / np.where(var > 1e-24, var, 1.0), np.nan)
    return {
        "mae": {f: float(v) for f, v in zip(STATE_FIELDS, err.mean(axis=0), strict=True)},
        "r2": {f: float(v) for f, v in zip(STATE_FIELDS, r2, strict=True)},
    }


# --------------------------------------------------------------------------- persistence
def _versions() -> dict[str, str]:
    import numpy
    import sklearn
    import skops

    from toolgrasp_cli import __version__

    return {
        "toolgrasp": __version__,
        "scikit-learn": sklearn.__version__,
        "numpy": numpy.__version__,
        "skops": skops.__version__,
        "python": platform.python_version(),
    }


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


_R = TypeVar("_R")


def _write_new(path: Path, write: Callable[[Path], _R]) -> _R:
    """Write a file of the new pair and push it to the disk; returns what ``write`` returns."""
    path.unlink(missing_ok=True)
    out = write(path)
    fsynced(path)
    return out


def _dump(model: ActionModel, path: Path) -> str:
    """The model file: the skops archive of the model, plus its prediction arrays as one more
    zip member (:data:`~toolgrasp_cli.predictor.PREDICTOR_MEMBER`) for
    :func:`~toolgrasp_cli.predictor.load_predictor`. Returns the member's sha256.

    The skops members are deflated at level 1 (``et_box`` on r10k: 299 -> 167 MB for 2-5 s
    more of ``train``, ``docs/models.md``); the prediction member is stored as it is, since
    ``load_predictor`` reads it straight from its place in the file."""
    import skops.io as sio

    sio.dump(model, path, compression=zipfile.ZIP_DEFLATED, compresslevel=1)
    member = predictor_bytes(model, {a: model._arrays(a) for a in model.actions_})
    with zipfile.ZipFile(path, "a") as z:
        z.writestr(PREDICTOR_MEMBER, member, compress_type=zipfile.ZIP_STORED)
    return hashlib.sha256(member).hexdigest()


def model_target(path: str | os.PathLike[str]) -> Path:
    """``path`` as the file :func:`save_model` writes, or a one-line :class:`ModelError` saying
    why it cannot be one: it must end in ``.skops`` and not be a folder. Why: ``train --out``
    given a dataset's name by mistake replaced the dataset with the model (checked before any
    training, and again where the file is written)."""
    out = Path(path)
    if out.suffix.lower() != ".skops":
        raise ModelError(f"{out}: a model file must end in .skops (not overwriting it)")
    if out.is_dir():
        raise ModelError(f"{out}: is a directory, not a model file")
    return out


def save_model(
    model: ActionModel,
    path: str | os.PathLike[str],
    *,
    dataset_paths: Sequence[str | os.PathLike[str]] = (),
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a fitted model with skops and its metadata to ``<path>.json``; returns ``path``
    (which must end in ``.skops``: :func:`model_target`).

    The file is a skops archive that also carries the model's prediction arrays
    (:mod:`toolgrasp_cli.predictor`). The metadata records the library versions, the training datasets (name and sha256), the
    actions, features, kind, seed, training scores, creation time, the sha256 of the model file
    (``model_sha256``) and of its prediction arrays (``predictor_sha256``), so the loaders can
    detect tampering or a version mismatch.
    """
    if not hasattr(model, "models_"):
        raise ModelError("save_model needs a fitted ActionModel")
    out = model_target(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    recover_pair(out)
    model_new, side_new = pending_pair(out)
    datasets = []
    for d in dataset_paths:
        dp = Path(d)
        datasets.append(
            {"name": dp.name, "path": str(dp), "sha256": sha256_of(dp) if dp.is_file() else None}
        )
    meta = {
        "format": _FORMAT,
        "format_version": _FORMAT_VERSION,
        "model_file": out.name,
        "model_sha256": "",
        "predictor_sha256": "",
        "versions": _versions(),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "kind": model.kind,
        "random_state": model.random_state,
        "params": model.get_params(),
        "actions": list(model.actions_),
        "skipped_actions": model.skipped_actions_,
        "feature_names": list(model.feature_names_),
        "input_features": list(model.input_features_),
        "centre": model_centre(model),
        "n_trials": model.n_trials_,
        "training_scores": model.training_scores_,
        "datasets": datasets,
        "config_digests": list(getattr(model, "config_digests_", ())),
        "extra": dict(extra or {}),
    }
    # The old pair stays until the new pair is complete on disk; then two renames, and a kill
    # between them is finished by the next load or save (``recover_pair``).
    try:
        meta["predictor_sha256"] = _write_new(model_new, lambda p: _dump(model, p))
        meta["model_sha256"] = sha256_of(model_new)
        text = json.dumps(_json_safe(meta), indent=2, sort_keys=False, allow_nan=False)
        _write_new(side_new, lambda p: p.write_text(text + "\n", encoding="utf-8"))
    except BaseException:
        model_new.unlink(missing_ok=True)
        side_new.unlink(missing_ok=True)
        raise
    os.replace(model_new, out)
    os.replace(side_new, sidecar_path(out))
    fsync_dir(out.parent)
    return out


def model_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The metadata of a saved model (for ``toolgrasp inspect``), plus whether its hashes match:
    the whole file's (``model_sha256_ok``) and, where recorded, its prediction member's
    (``predictor_sha256_ok``, what ``plan`` checks), so a damaged file says which part is.

    Does not load the model. Raises :class:`ModelFileError` if the file or its metadata is missing.
    """
    p = Path(path)
    recover_pair(p)
    check_file(p)
    meta = read_meta(p)
    meta["sidecar"] = str(sidecar_path(p))
    meta["model_sha256_ok"] = sha256_of(p) == meta.get("model_sha256")
    if meta.get("predictor_sha256"):
        try:
            raw = member_bytes(p, PREDICTOR_MEMBER)
        except (OSError, zipfile.BadZipFile):
            raw = None
        ok = raw is not None and hashlib.sha256(raw).hexdigest() == meta["predictor_sha256"]
        meta["predictor_sha256_ok"] = ok
    return meta


def load_model(path: str | os.PathLike[str]) -> ActionModel:
    """Load a model saved by :func:`save_model`, refusing anything unsafe or inconsistent.

    Checks, in order: those of :func:`~toolgrasp_cli.predictor.checked_meta` (the file and its
    metadata exist, the scikit-learn major version matches the recorded one, the file's sha256
    matches the metadata: tampered or truncated files); the file contains only types skops trusts
    plus an explicit allow list (``_ALLOWED_TYPES``); the loaded object is an :class:`ActionModel`
    with exactly the recorded actions. Any failure raises :class:`ModelFileError` with a one-line
    message. :func:`~toolgrasp_cli.predictor.load_predictor` loads what prediction needs, faster.
    """
    import skops.io as sio

    p = Path(path)
    meta = checked_meta(p)
    try:
        types = sio.get_untrusted_types(file=p)
    except Exception as exc:
        raise ModelFileError(f"model file {p} is corrupted ({one_line(exc)})") from None
    untrusted = sorted(set(types) - _ALLOWED_TYPES)
    if untrusted:
        raise ModelFileError(f"model file {p} contains untrusted types: {', '.join(untrusted)}")
    try:
        model = sio.load(p, trusted=sorted(types))
    except Exception as exc:
        raise ModelFileError(f"model file {p} cannot be loaded ({one_line(exc)})") from None
    if not isinstance(model, ActionModel) or not hasattr(model, "models_"):
        raise ModelFileError(f"model file {p} does not hold a fitted ActionModel")
    check_listed_actions(p, meta, model.actions_)
    try:  # as the prediction member's header is checked (load_predictor)
        checked_centre(model_centre(model))
    except ValueError as exc:
        raise ModelFileError(f"model file {p}: {exc}") from None
    return model
