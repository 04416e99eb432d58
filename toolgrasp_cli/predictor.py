"""Prediction with a trained action model, and its model file's checks, without scikit-learn.

Why a separate module: ``toolgrasp plan`` only predicts, and importing scikit-learn and skops to
rebuild the fitted estimators costs more than expanding the plan tree. Every prediction of
:class:`toolgrasp_cli.models.ActionModel` is already plain array algebra (:func:`predict_effects`:
the GP posterior written out, the stacked trees, the OLS leverage), so :func:`save_model
<toolgrasp_cli.models.save_model>` also stores those arrays in the model file, as one ``.npz``
member (:data:`PREDICTOR_MEMBER`) of the skops zip archive, and :func:`load_predictor` reads them
back with numpy alone (``allow_pickle=False``: numbers and text only, nothing is executed) after
the same checks as :func:`~toolgrasp_cli.models.load_model`: the file and its metadata exist, the
scikit-learn major version matches, the sha256 of that member (of the whole file, for files that
do not record the member's) matches the metadata, and the actions listed in the metadata are the
model's. The result is an
:class:`ActionPredictor` whose predictions equal the full model's bit for bit (both call
:func:`predict_effects` on the same arrays; ``tests/test_models.py`` checks it).

A file written before the member existed still loads, through the full
:func:`~toolgrasp_cli.models.load_model`.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolgrasp_cli.state import STATE_FIELDS, THETA_INDEX, apply_difference
from toolgrasp_cli.state import wrap_half_turn as _wrap

if TYPE_CHECKING:
    from toolgrasp_cli.models import ActionModel

__all__ = [
    "CONFIDENCE_EPS",
    "KINDS",
    "PREDICTOR_MEMBER",
    "ActionPredictor",
    "EffectModel",
    "ModelError",
    "ModelFileError",
    "ParameterizedModel",
    "Prediction",
    "failure_probability",
    "forest_share",
    "graspable_probability",
    "load_predictor",
    "predict_effects",
]

KINDS: tuple[str, ...] = ("linear", "gp", "et_box")
"""Model kinds: the paper's two (Sec. III-F) and the box-frame extra-trees
(:mod:`toolgrasp_cli.models` docstring)."""
CONFIDENCE_EPS = 1e-3
"""Lower clip of a per-output confidence, so that a product of confidences never reaches 0."""
BOX_FEATURES: tuple[str, ...] = ("x", "y", "yaw_box", "ext_x", "ext_y", "h")
BOX_KINDS: frozenset[str] = frozenset({"et_box"})
"""Kinds learned in the box frame."""
CENTRES: tuple[str, ...] = ("mean", "median")
"""How a forest's effect centres its trees' predictions."""
CENTRE = "median"
"""The centre of models fitted now: where a push ends two ways, the trees' mean is a state
between the two that neither produces (``docs/models.md``)."""
PREDICTOR_MEMBER = "toolgrasp_predictor.npz"
"""The zip member of a model file that holds the prediction arrays (module docstring)."""
MODEL_FORMAT = "toolgrasp.ActionModel"
"""The ``format`` of a model's metadata record."""
_PREDICTOR_FORMAT = "toolgrasp.ActionPredictor"
_PREDICTOR_VERSION = 1
_FAIL_KEY = "__failures__"
"""The prefix of the learned failure probabilities' arrays (then the action id)."""
_UNAVAILABLE_KEY = "__unavailability__"
"""The prefix of the learned unavailability's arrays (then the action id)."""
_GRASP_KEY = "__graspability__"
"""The prefix of the learned graspability's arrays in :data:`PREDICTOR_MEMBER` (no action id)."""
_REQUIRED: Mapping[str, tuple[str, ...]] = {
    "common": ("feature_mean", "feature_scale", "target_var"),
    "linear": ("xtx_pinv", "residual_var", "coef"),
    "gp": ("amp", "length_scale", "noise", "X_train", "alpha", "L", "y_mean", "y_std"),
    "forest": ("roots", "children", "feature", "threshold", "value", "noise", "depth"),
    "graspability": ("feature_mean", "feature_scale", "n_states", "positive_share"),
}
"""The arrays of one action's entry: always ``common``, then those of its kind (``gp``: per
output, ``forest``: et_box's stacked trees)."""


class ModelError(ValueError):
    """A model cannot be trained or used as asked (missing action, too few trials, ...)."""


class ModelFileError(ValueError):
    """A model file cannot be loaded safely; the message is one line saying why."""


@dataclass(frozen=True)
class Prediction:
    """Predicted effects of one action on N states (SI units, theta wrapped to (-pi/2, pi/2])."""

    action: str
    effect: NDArray[np.float64]
    """``e = s' - s``, (N, 6)."""
    state: NDArray[np.float64]
    """``s' = apply_difference(s, e)``, (N, 6)."""
    confidence: NDArray[np.float64]
    """Geometric mean of the per-output confidences, (N,), in (0, 1]."""
    output_confidence: NDArray[np.float64]
    """Per-output confidences ``c_j``, (N, 6), in [eps, 1]."""
    effect_std: NDArray[np.float64]
    """Predictive standard deviation of each output including the observation noise, (N, 6)."""


class EffectModel(Protocol):
    """What the planner and the executor use of a model: its actions and its predictions."""

    @property
    def actions_(self) -> tuple[str, ...]: ...

    def predict(
        self, action: str, states: ArrayLike, params: ArrayLike | None = None
    ) -> Prediction: ...


class ParameterizedModel(EffectModel, Protocol):
    """A model some of whose actions take parameters, with the learned graspability the
    parameterized planner ranks candidates by."""

    @property
    def params_(self) -> Mapping[str, tuple[str, ...]]: ...

    def graspable_probability(self, states: ArrayLike) -> NDArray[np.float64]: ...


# --------------------------------------------------------------------------- the algebra
def box_frame(states: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Vectorized :meth:`ActionFrame.from_state`: features ``(x, y, yaw, ext_x, ext_y, h)`` and yaw.

    The box axes are turned by a multiple of 90 degrees so that ``yaw`` is in (-pi/4, pi/4] and the
    frame's x axis is the one closest to the shelf's +x (Sec. III-E assigns front/left/right so).
    """
    yaw = _wrap(states[:, THETA_INDEX])
    up = yaw > np.pi / 4
    down = yaw <= -np.pi / 4
    swap = up | down
    yaw = np.where(up, yaw - np.pi / 2, np.where(down, yaw + np.pi / 2, yaw))
    d, w = states[:, 5], states[:, 4]
    ext_x = np.where(swap, w, d)
    ext_y = np.where(swap, d, w)
    feats = np.column_stack([states[:, 0], states[:, 1], yaw, ext_x, ext_y, states[:, 3]])
    return feats, yaw


def rotate_xy(e: NDArray[np.float64], yaw: NDArray[np.float64], sign: float) -> NDArray[np.float64]:
    """Rotate columns 0, 1 of ``e`` by ``sign * yaw`` (shelf <-> box frame)."""
    c, s = np.cos(yaw), sign * np.sin(yaw)
    out = e.copy()
    out[:, 0] = c * e[:, 0] - s * e[:, 1]
    out[:, 1] = s * e[:, 0] + c * e[:, 1]
    return out


def gp_predict(
    gp: Mapping[str, Any], z: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Mean, latent variance and predictive variance of a fitted ``C * RBF + White`` GP.

    ``gp`` holds the fitted numbers (:data:`_REQUIRED` ``["gp"]``; taken from a
    ``GaussianProcessRegressor`` by :func:`toolgrasp_cli.models.gp_arrays`). The same algebra as
    ``GaussianProcessRegressor.predict(return_std=True)`` (Rasmussen & Williams Alg. 2.1) written
    out for our kernel, so that the white-noise part can be separated from the latent variance
    and a batch costs a few small matrix products (the planner calls this for every node).
    ``tests/test_models.py`` checks it against ``predict``.
    """
    from scipy.linalg import solve_triangular

    amp = float(gp["amp"])
    ls = np.asarray(gp["length_scale"], dtype=float)
    noise = float(gp["noise"])
    xt = gp["X_train"] / ls
    xs = z / ls
    d2 = (xs**2).sum(1)[:, None] + (xt**2).sum(1)[None, :] - 2.0 * xs @ xt.T
    kstar = amp * np.exp(-0.5 * np.maximum(d2, 0.0))
    y_mean = np.asarray(gp["y_mean"], dtype=float).reshape(())
    y_std = np.asarray(gp["y_std"], dtype=float).reshape(())
    mean = (kstar @ gp["alpha"]).reshape(-1) * y_std + y_mean
    v = solve_triangular(gp["L"], kstar.T, lower=True, check_finite=False)
    latent = np.maximum(amp - np.einsum("ij,ij->j", v, v), 0.0)
    return mean, latent * y_std**2, (latent + noise) * y_std**2


def forest_predict(
    forest: Mapping[str, Any], z: NDArray[np.float64], n_out: int, *, median: bool = False
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Centre, across-tree variance and predictive variance of stacked forests, all outputs at
    once.

    The centre is the trees' mean, which equals ``ExtraTreesRegressor.predict`` (the average of
    the trees' leaf values), or with ``median`` their median per output (what an effect model
    predicts, ``docs/models.md``); ``tests/test_models.py`` checks both. The variance is about
    the mean; the predictive variance adds the mean leaf noise (none where ``noise`` has no
    rows).
    """
    children, feature, threshold = forest["children"], forest["feature"], forest["threshold"]
    n_trees = len(forest["roots"])
    zf = np.ascontiguousarray(z).ravel()
    cur = np.tile(forest["roots"], len(z))  # path k: row k // n_trees, tree k % n_trees
    row = np.repeat(np.arange(len(z)) * z.shape[1], n_trees)
    path = np.arange(len(cur))
    leaf = cur.copy()
    for step in range(int(forest["depth"])):  # sklearn sends x[f] <= threshold to the left child
        nxt = children[2 * cur + (zf[row + feature[cur]] > threshold[cur])]
        if step % 4 == 3:  # every few levels, drop the paths that reached their leaf
            done = nxt == cur
            if done.any():
                leaf[path[done]] = nxt[done]
                keep = ~done
                path, nxt, row = path[keep], nxt[keep], row[keep]
        cur = nxt
    leaf[path] = cur
    # A node's value holds k outputs: the trees form n_out / k groups (one forest per output,
    # k = 1; or one forest for all, k = n_out), output g k + j is output j of group g.
    value, leaf_noise = forest["value"], forest["noise"]
    k = 1 if value.ndim == 1 else value.shape[1]
    shape = (len(z), n_out // k, n_trees * k // n_out, k)
    # (rows, outputs, trees), each row's trees contiguous: the variance and the median then
    # run over contiguous memory (on the strided view they cost three times as much)
    vals = np.ascontiguousarray(
        np.take(value, leaf, axis=0).reshape(shape).transpose(0, 1, 3, 2)
    ).reshape(len(z), n_out, -1)
    var = _var_last(vals)
    if len(leaf_noise):
        var_noise = var + leaf_noise[leaf].reshape(shape).mean(axis=2).reshape(len(z), n_out)
    else:  # leaves of one trial: no within-leaf variance (``models._stack_joint_forest``)
        var_noise = var.copy()
    return (tree_median(vals) if median else vals.mean(axis=2)), var, var_noise


def _var_last(vals: NDArray[np.float64]) -> NDArray[np.float64]:
    """``vals.var(axis=-1)`` bit for bit, by the same ufuncs in the same order (numpy's
    ``_var``) without its argument handling, which on a planner's few rows costs more than
    the arithmetic (``tests/test_models.py`` checks the equality)."""
    n = vals.shape[-1]
    dev = vals - np.add.reduce(vals, axis=-1, keepdims=True) / n
    np.multiply(dev, dev, out=dev)
    return np.asarray(np.add.reduce(dev, axis=-1) / n)


def tree_median(vals: NDArray[np.float64]) -> NDArray[np.float64]:
    """The median over the last axis, as ``np.median`` gives it (the mean of the two middle
    values for an even count), from one sort: on the planner's batches of a few rows,
    ``np.median`` and ``np.partition`` cost several times more than sorting 100 values."""
    n = vals.shape[-1]
    s = np.sort(vals, axis=-1)
    if n % 2:
        return s[..., n // 2]
    return (s[..., n // 2 - 1] + s[..., n // 2]) / 2.0


def predict_effects(
    kind: str,
    action: str,
    m: Mapping[str, Any],
    states: ArrayLike,
    params: ArrayLike | None = None,
    *,
    centre: str = "mean",
) -> Prediction:
    """Predict the effect of ``action`` on ``states`` (N, 6) from one action's fitted arrays ``m``.

    Effects, predicted states ``apply_difference(s, e)`` and confidences
    (:mod:`toolgrasp_cli.models` docstring); a single state of shape (6,) gives (6,) arrays and a
    0-d confidence. ``params`` (N, P) or (P,): the action's parameters, which a model trained on
    a parameterized dataset takes as inputs beside the state (its features beyond the six).
    ``centre``: a forest's effect is its trees' ``"mean"`` (models saved before 2026-12-17) or
    ``"median"`` (:data:`CENTRE`, models fitted since; ``docs/models.md``).
    """
    s = np.asarray(states, dtype=float)
    single = s.ndim == 1
    s = np.atleast_2d(s)
    if s.shape[1] != len(STATE_FIELDS):
        raise ModelError(f"states must have shape (N, 6) ordered {STATE_FIELDS}, got {s.shape}")
    if kind in BOX_KINDS:
        feats, yaw = box_frame(s)
    else:
        feats, yaw = s, None
    n_params = len(m["feature_mean"]) - feats.shape[1]
    if n_params:
        if params is None:
            raise ModelError(f"action {action} of this model takes {n_params} parameters")
        theta = np.asarray(params, dtype=float)
        if theta.shape not in ((n_params,), (len(s), n_params)):
            raise ModelError(
                f"action {action}: parameters must have shape ({n_params},) or "
                f"({len(s)}, {n_params}), got {theta.shape}"
            )
        feats = np.column_stack([feats, np.broadcast_to(theta, (len(s), n_params))])
    elif params is not None and np.size(params):
        raise ModelError(f"action {action} of this model takes no parameters")
    z = (feats - m["feature_mean"]) / m["feature_scale"]
    n_out = len(m["target_var"])
    mean = np.empty((len(s), n_out))
    latent_var = np.empty((len(s), n_out))
    pred_var = np.empty((len(s), n_out))
    if kind == "linear":
        zi = np.column_stack([np.ones(len(z)), z])
        lev = np.einsum("ij,jk,ik->i", zi, m["xtx_pinv"], zi)
        mean[:] = zi @ m["coef"]  # == LinearRegression.predict, without per-call validation
        latent_var[:] = lev[:, None] * m["residual_var"][None, :]
        pred_var[:] = latent_var + m["residual_var"][None, :]
    elif kind in BOX_KINDS:
        mean, latent_var, pred_var = forest_predict(
            m["forest"], z, n_out, median=centre == "median"
        )
    else:
        for j, gp in enumerate(m["gp"]):
            mean[:, j], latent_var[:, j], pred_var[:, j] = gp_predict(gp, z)
    tv = m["target_var"]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(tv > 1e-24, latent_var / tv, 0.0)
    c = np.clip(1.0 - ratio, CONFIDENCE_EPS, 1.0)
    conf = np.exp(np.mean(np.log(c), axis=1))
    if yaw is not None:  # box-frame translations back to the shelf frame
        mean = rotate_xy(mean, yaw, 1.0)
        cy, sy = np.cos(yaw) ** 2, np.sin(yaw) ** 2
        vx, vy = pred_var[:, 0].copy(), pred_var[:, 1].copy()
        pred_var[:, 0], pred_var[:, 1] = cy * vx + sy * vy, sy * vx + cy * vy
    mean[:, THETA_INDEX] = _wrap(mean[:, THETA_INDEX])
    state = apply_difference(s, mean)
    std = np.sqrt(np.maximum(pred_var, 0.0))
    if single:
        return Prediction(action, mean[0], state[0], np.asarray(conf[0]), c[0], std[0])
    return Prediction(action, mean, state, conf, c, std)


def graspable_probability(g: Mapping[str, Any] | None, states: ArrayLike) -> NDArray[np.float64]:
    """The learned ``P(g(s) > 0)`` at states (N, 6) from the arrays of
    :func:`~toolgrasp_cli.models.fit_graspability`; a model trained without grasp labels has
    none (:class:`ModelError`)."""
    if g is None:
        raise ModelError("this model has no learned graspability (trained without grasp labels)")
    return forest_share(g, box_frame(np.atleast_2d(np.asarray(states, dtype=float)))[0])


def forest_share(entry: Mapping[str, Any], feats: NDArray[np.float64]) -> NDArray[np.float64]:
    """The probability of a 0/1 outcome at features (N, F) from a forest regressing it on
    standardized features (``feature_mean``, ``feature_scale``, ``forest``: the learned
    graspability, an action's failures), clipped to [0, 1]."""
    z = (feats - entry["feature_mean"]) / entry["feature_scale"]
    mean, _, _ = forest_predict(entry["forest"], z, 1)
    return np.clip(mean[:, 0], 0.0, 1.0)


def failure_probability(
    failures: Mapping[str, Mapping[str, Any]] | None,
    action: str,
    states: ArrayLike,
    params: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """``P(the action fails in the physics)`` at states (N, 6) (and the action's parameters,
    (N, P) or (P,)) from the arrays of :func:`~toolgrasp_cli.models.fit_failures`: a learned
    forest, or the action's observed rate; 0 where the model has nothing for the action. The
    same for the arrays of :func:`~toolgrasp_cli.models.fit_unavailability` (``P(the action's
    tool path is unavailable)``), which have the same form."""
    s = np.atleast_2d(np.asarray(states, dtype=float))
    f = None if failures is None else failures.get(action)
    if f is None:
        return np.zeros(len(s))
    if "rate" in f:
        return np.full(len(s), float(f["rate"]))
    feats, _ = box_frame(s)
    n_params = len(f["feature_mean"]) - feats.shape[1]
    if n_params:
        if params is None:
            raise ModelError(f"action {action} of this model takes {n_params} parameters")
        theta = np.broadcast_to(np.asarray(params, dtype=float), (len(s), n_params))
        feats = np.column_stack([feats, theta])
    return forest_share(f, feats)


def check_action(actions: Sequence[str] | None, action: str) -> None:
    """Refuse a prediction from an unfitted model or for an action it was not trained on."""
    if actions is None:
        raise ModelError("this ActionModel is not fitted yet: call fit(trials) first")
    if action not in actions:
        raise ModelError(f"action {action!r} is not in this model (trained: {', '.join(actions)})")


class ActionPredictor:
    """The prediction half of a saved :class:`~toolgrasp_cli.models.ActionModel`: its kind,
    actions and fitted arrays, predicting exactly as the full model does."""

    def __init__(
        self,
        kind: str,
        models: Mapping[str, Mapping[str, Any]],
        *,
        feature_names: Sequence[str] = STATE_FIELDS,
        input_features: Sequence[str] = STATE_FIELDS,
        params: Mapping[str, Sequence[str]] | None = None,
        graspability: Mapping[str, Any] | None = None,
        failures: Mapping[str, Mapping[str, Any]] | None = None,
        unavailability: Mapping[str, Mapping[str, Any]] | None = None,
        centre: str = "mean",
    ) -> None:
        self.kind = kind
        self.centre_ = centre
        self.models_ = dict(models)
        self.actions_: tuple[str, ...] = tuple(models)
        self.feature_names_ = tuple(feature_names)
        self.input_features_ = tuple(input_features)
        self.params_: dict[str, tuple[str, ...]] = {a: tuple(n) for a, n in (params or {}).items()}
        self.graspability_ = graspability
        self.failures_ = dict(failures or {})
        self.unavailability_ = dict(unavailability or {})

    def predict(
        self, action: str, states: ArrayLike, params: ArrayLike | None = None
    ) -> Prediction:
        """As :meth:`ActionModel.predict <toolgrasp_cli.models.ActionModel.predict>`."""
        check_action(self.actions_, action)
        return predict_effects(
            self.kind, action, self.models_[action], states, params, centre=self.centre_
        )

    def graspable_probability(self, states: ArrayLike) -> NDArray[np.float64]:
        """As :meth:`ActionModel.graspable_probability
        <toolgrasp_cli.models.ActionModel.graspable_probability>`."""
        return graspable_probability(self.graspability_, states)

    def failure_probability(
        self, action: str, states: ArrayLike, params: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """As :meth:`ActionModel.failure_probability
        <toolgrasp_cli.models.ActionModel.failure_probability>`."""
        return failure_probability(self.failures_, action, states, params)

    def unavailable_probability(
        self, action: str, states: ArrayLike, params: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """As :meth:`ActionModel.unavailable_probability
        <toolgrasp_cli.models.ActionModel.unavailable_probability>`."""
        return failure_probability(self.unavailability_, action, states, params)


# --------------------------------------------------------------------------- arrays <-> npz
def predictor_bytes(model: ActionModel | ActionPredictor, entries: Mapping[str, Any]) -> bytes:
    """The :data:`PREDICTOR_MEMBER` of a model: its arrays per action (``entries``, laid out as
    :data:`_REQUIRED` says) and a small JSON header, as an uncompressed ``.npz``."""
    flat: dict[str, NDArray[Any]] = {}
    for a, m in entries.items():
        for name in _REQUIRED["common"]:
            flat[f"{a}/{name}"] = np.asarray(m[name])
        if model.kind == "linear":
            for name in _REQUIRED["linear"]:
                flat[f"{a}/{name}"] = np.asarray(m[name])
        elif model.kind in BOX_KINDS:
            _put_forest(flat, a, m["forest"])
        else:
            for j, gp in enumerate(m["gp"]):
                for name in _REQUIRED["gp"]:
                    flat[f"{a}/gp/{j}/{name}"] = np.asarray(gp[name])
    grasp = getattr(model, "graspability_", None)
    if grasp is not None:
        for name in _REQUIRED["graspability"]:
            flat[f"{_GRASP_KEY}/{name}"] = np.asarray(grasp[name])
        _put_forest(flat, _GRASP_KEY, grasp["forest"])
    failures = getattr(model, "failures_", None) or {}
    _put_outcomes(flat, _FAIL_KEY, failures)
    unavailability = getattr(model, "unavailability_", None) or {}
    _put_outcomes(flat, _UNAVAILABLE_KEY, unavailability)
    header = {
        "format": _PREDICTOR_FORMAT,
        "version": _PREDICTOR_VERSION,
        "kind": model.kind,
        "actions": list(entries),
        "feature_names": list(model.feature_names_),
        "input_features": list(model.input_features_),
        "params": {a: list(n) for a, n in getattr(model, "params_", {}).items()},
        "graspability": grasp is not None,
        "failures": _outcome_forms(failures),
        "unavailability": _outcome_forms(unavailability),
        "centre": model_centre(model),
    }
    flat["__header__"] = np.asarray(json.dumps(header))
    buf = io.BytesIO()
    np.savez(buf, allow_pickle=False, **flat)
    return buf.getvalue()


def _put_forest(flat: dict[str, NDArray[Any]], prefix: str, forest: Mapping[str, Any]) -> None:
    """A stacked forest's arrays under ``<prefix>/forest/``."""
    for name in _REQUIRED["forest"]:
        flat[f"{prefix}/forest/{name}"] = np.asarray(forest[name])


def _take_forest(take: Callable[[str], NDArray[Any]], prefix: str) -> dict[str, Any]:
    """The inverse of :func:`_put_forest`, each array through ``take``."""
    forest: dict[str, Any] = {name: take(f"{prefix}/forest/{name}") for name in _REQUIRED["forest"]}
    forest["depth"] = int(forest["depth"])
    return forest


def _numeric(arr: NDArray[Any], key: str) -> NDArray[Any]:
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{key} is not a numeric array ({arr.dtype})")
    return arr


def _local_header_size(local: bytes, name: str) -> int:
    """The size of a zip member's local header (its 30 fixed bytes, name and extra field) from
    those 30 bytes: where its stored data starts, from the header's offset."""
    if len(local) < 30 or local[:4] != b"PK\x03\x04":
        raise zipfile.BadZipFile(f"no local header for {name} where the directory says")
    return 30 + int.from_bytes(local[26:28], "little") + int.from_bytes(local[28:30], "little")


def npz_arrays(raw: bytes) -> dict[str, NDArray[Any]]:
    """The arrays of an uncompressed ``.npz`` (what :func:`predictor_bytes` writes), each copied
    once from ``raw``: ``np.load`` reads them through ``zipfile`` in chunks and computes their
    CRC, which the caller's sha256 makes redundant. Each member is located by ``zipfile`` and its
    header read by ``numpy.lib.format``; as with ``allow_pickle=False``, an object array (a
    pickle) is refused, and so is a compressed member (``ValueError``) or a misplaced one
    (``zipfile.BadZipFile``)."""
    out: dict[str, NDArray[Any]] = {}
    with zipfile.ZipFile(io.BytesIO(raw)) as z:
        for info in z.infolist():
            if info.compress_type != zipfile.ZIP_STORED or not info.filename.endswith(".npy"):
                raise ValueError(f"{info.filename} is not a stored .npy member")
            local = info.header_offset
            start = local + _local_header_size(raw[local : local + 30], info.filename)
            head = io.BytesIO(raw[start : start + min(info.file_size, 1 << 16)])
            version = np.lib.format.read_magic(head)
            read_header = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            shape, fortran, dtype = read_header(head)
            if dtype.hasobject:
                raise ValueError(f"{info.filename} holds objects (a pickle): refused")
            count = math.prod(shape)
            if head.tell() + count * dtype.itemsize > info.file_size:
                raise ValueError(f"{info.filename} is shorter than its header says")
            arr = np.frombuffer(raw, dtype, count, start + head.tell())
            # not the view itself: it lies unaligned in the file, which cost the trees'
            # traversal a quarter of its time
            out[info.filename[:-4]] = arr.reshape(shape, order="F" if fortran else "C").copy()
    return out


def predictor_from_bytes(raw: bytes) -> ActionPredictor:
    """Rebuild an :class:`ActionPredictor` from :func:`predictor_bytes`; ``ValueError`` (or
    ``KeyError``) if anything is missing, extra or not a plain numeric array."""
    arrays = npz_arrays(raw)
    header = json.loads(str(arrays.pop("__header__")))
    if header.get("format") != _PREDICTOR_FORMAT or header.get("version") != _PREDICTOR_VERSION:
        raise ValueError(f"not a {_PREDICTOR_FORMAT} v{_PREDICTOR_VERSION} record")
    kind = str(header["kind"])
    used: set[str] = set()

    def take(key: str) -> NDArray[Any]:
        used.add(key)
        return _numeric(arrays[key], key)

    models: dict[str, dict[str, Any]] = {}
    for a in map(str, header["actions"]):
        m: dict[str, Any] = {name: take(f"{a}/{name}") for name in _REQUIRED["common"]}
        if kind == "linear":
            m.update({name: take(f"{a}/{name}") for name in _REQUIRED["linear"]})
        elif kind in BOX_KINDS:
            m["forest"] = _take_forest(take, a)
        elif kind == "gp":
            m["gp"] = [
                {name: take(f"{a}/gp/{j}/{name}") for name in _REQUIRED["gp"]}
                for j in range(len(m["target_var"]))
            ]
        else:
            raise ValueError(f"unknown model kind {kind!r}")
        models[a] = m
    grasp: dict[str, Any] | None = None
    if header.get("graspability"):
        grasp = {name: take(f"{_GRASP_KEY}/{name}") for name in _REQUIRED["graspability"]}
        grasp["forest"] = _take_forest(take, _GRASP_KEY)
    failures = _take_outcomes(take, _FAIL_KEY, header.get("failures", {}))
    unavailability = _take_outcomes(take, _UNAVAILABLE_KEY, header.get("unavailability", {}))
    if set(arrays) - used:
        raise ValueError(f"unexpected arrays {sorted(set(arrays) - used)[:3]}")
    return ActionPredictor(
        kind,
        models,
        feature_names=header["feature_names"],
        input_features=header["input_features"],
        params={str(a): [str(n) for n in v] for a, v in header.get("params", {}).items()},
        graspability=grasp,
        failures=failures,
        unavailability=unavailability,
        centre=checked_centre(header.get("centre", "mean")),
    )


def _put_outcomes(
    flat: dict[str, NDArray[Any]], prefix: str, outcomes: Mapping[str, Mapping[str, Any]]
) -> None:
    """The arrays of per-action outcome probabilities (:func:`failure_probability`'s form: a
    rate, or a forest on standardized features) under ``prefix/<action>/``."""
    for a, f in outcomes.items():
        for name in ("rate",) if "rate" in f else ("feature_mean", "feature_scale"):
            flat[f"{prefix}/{a}/{name}"] = np.asarray(f[name])
        if "forest" in f:
            _put_forest(flat, f"{prefix}/{a}", f["forest"])


def _outcome_forms(outcomes: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    """The header's record of :func:`_put_outcomes`: each action's form."""
    return {a: "rate" if "rate" in f else "forest" for a, f in outcomes.items()}


def _take_outcomes(
    take: Callable[[str], NDArray[Any]], prefix: str, forms: Mapping[str, Any]
) -> dict[str, dict[str, Any]]:
    """The per-action outcome probabilities :func:`_put_outcomes` wrote (a file without them:
    none)."""
    out: dict[str, dict[str, Any]] = {}
    for a, form in dict(forms).items():
        key = f"{prefix}/{a}"
        if form == "rate":
            out[str(a)] = {"rate": take(f"{key}/rate")}
            continue
        f: dict[str, Any] = {n: take(f"{key}/{n}") for n in ("feature_mean", "feature_scale")}
        f["forest"] = _take_forest(take, key)
        out[str(a)] = f
    return out


def model_centre(model: Any) -> str:
    """How a model's forest centres its trees: ``"mean"`` for one fitted before the median
    (its file has no record of it), else the model's own."""
    return str(getattr(model, "centre_", "mean"))


def checked_centre(value: Any) -> str:
    """A recorded centre, refused unless it is one this code predicts with."""
    if value not in CENTRES:
        raise ValueError(f"unknown centre {value!r} (known: {', '.join(CENTRES)})")
    return str(value)


# --------------------------------------------------------------------------- model files
def sha256_of(path: Path) -> str:
    """The sha256 of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sidecar_path(path: str | os.PathLike[str]) -> Path:
    """Where :func:`~toolgrasp_cli.models.save_model` puts the metadata of ``path``:
    ``<path>.json``."""
    p = Path(path)
    return p.with_name(p.name + ".json")


def pending_pair(path: Path) -> tuple[Path, Path]:
    """Where :func:`~toolgrasp_cli.models.save_model` writes a new model and its metadata before
    they replace the old pair: hidden files beside them."""
    side = sidecar_path(path)
    return path.with_name(f".{path.name}.new"), side.with_name(f".{side.name}.new")


def fsynced(path: Path) -> None:
    """Push a file (or a folder's entries) to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(folder: Path) -> None:
    """:func:`fsynced` for a folder, where the platform allows it."""
    with contextlib.suppress(OSError):
        fsynced(folder)


def recover_pair(path: Path) -> None:
    """Finish or undo a :func:`~toolgrasp_cli.models.save_model` that was killed, so the pair on
    disk is whole.

    A new pair that is complete (its metadata's sha256 matches the new or the renamed model)
    is moved into place; an incomplete one is removed, leaving the old pair. Leftover
    temporaries are removed. A read-only folder is left as it is.
    """
    model_new, side_new = pending_pair(path)
    try:
        if side_new.exists():
            try:
                want = json.loads(side_new.read_text(encoding="utf-8")).get("model_sha256")
            except (OSError, UnicodeDecodeError, ValueError, AttributeError):
                want = None
            if want and model_new.is_file() and sha256_of(model_new) == want:
                os.replace(model_new, path)  # killed before the first rename
                os.replace(side_new, sidecar_path(path))
            elif want and path.is_file() and sha256_of(path) == want:
                os.replace(side_new, sidecar_path(path))  # killed between the two renames
            else:
                side_new.unlink()  # killed while writing the new pair: the old pair stands
            fsync_dir(path.parent)
        model_new.unlink(missing_ok=True)
        for old in path.parent.glob(f".{path.name}.*.tmp"):  # older versions' temporaries
            old.unlink(missing_ok=True)
    except OSError:
        pass


def one_line(exc: BaseException) -> str:
    """An exception as one short line: its type and message."""
    return " ".join(f"{type(exc).__name__}: {exc}".split())[:300]


def check_file(p: Path) -> None:
    """Refuse a model path that is a folder or does not exist."""
    if p.is_dir():
        raise ModelFileError(f"model {p} is a directory, not a model file (.skops)")
    if not p.is_file():
        raise ModelFileError(f"model file {p} not found")


def read_meta(path: Path) -> dict[str, Any]:
    """A model's metadata record, refused unless it is a readable toolgrasp model record."""
    side = sidecar_path(path)
    if not side.is_file():
        if path.suffix.lower() == ".mcap":
            raise ModelFileError(
                f"{path} is a dataset, not a model (make one with toolgrasp train {path} --out M)"
            )
        raise ModelFileError(f"metadata {side} not found: a model is saved with its metadata")
    try:
        meta = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"metadata {side} is unreadable ({one_line(exc)})") from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
        raise ModelFileError(f"metadata {side} is not a {MODEL_FORMAT} record")
    return meta


def sklearn_version() -> str:
    """The installed scikit-learn's version, read without importing it (that takes a second)."""
    try:
        return version("scikit-learn")
    except PackageNotFoundError:  # pragma: no cover - a dependency
        return "?"


def checked_meta(p: Path, *, whole_file: bool = True) -> dict[str, Any]:
    """The checks both loaders make before reading a model file; returns its metadata.

    In order: an interrupted save is finished or undone; the file and its metadata exist; the
    scikit-learn major version matches the recorded one; the file's sha256 matches the metadata
    (tampered or truncated files). Any failure raises :class:`ModelFileError`, one line.
    ``whole_file=False`` leaves the file's hash to the caller, which checks what it reads
    (:func:`load_predictor`) when the metadata records ``predictor_sha256``.
    """
    recover_pair(p)
    check_file(p)
    meta = read_meta(p)
    recorded = str(meta.get("versions", {}).get("scikit-learn", ""))
    installed = sklearn_version()
    if recorded.split(".")[0] != installed.split(".")[0]:
        raise ModelFileError(
            f"model {p} was saved with scikit-learn {recorded or '?'}, this is "
            f"{installed} (different major version): retrain it with `toolgrasp train`"
        )
    if (whole_file or not meta.get("predictor_sha256")) and sha256_of(p) != meta.get(
        "model_sha256"
    ):
        raise ModelFileError(
            f"model file {p} does not match the sha256 in its metadata (tampered or truncated): "
            "restore or retrain it"
        )
    return meta


def other_world(path: str | os.PathLike[str], digest: str) -> str | None:
    """Why a model may not hold in the world of config ``digest``, or None: its trials were
    collected in other worlds (the ``config_digests`` its metadata records since 2026-12-25;
    a model saved before records none and is not judged). A warning, not a refusal: a user
    may mean to try a model in a changed world on purpose."""
    p = Path(path)
    recorded = [str(d) for d in read_meta(p).get("config_digests") or []]
    if not recorded or digest in recorded:
        return None
    return (
        f"{p} was trained on trials of another world config (digest {', '.join(recorded)}; "
        f"this one is {digest}): its predictions may not hold here"
    )


def check_listed_actions(p: Path, meta: Mapping[str, Any], actions: Sequence[str]) -> None:
    """Refuse a model whose metadata lists other actions than the model has."""
    listed = [str(a) for a in meta.get("actions", [])]
    extra_listed = sorted(set(listed) - set(actions))
    if extra_listed or len(listed) != len(actions):
        raise ModelFileError(
            f"metadata of {p} lists actions {', '.join(extra_listed) or listed} that the model "
            f"does not have (model: {', '.join(actions)})"
        )


def member_bytes(path: Path, name: str) -> bytes | None:
    """A zip member's bytes (None if there is none), a stored one read straight from its place
    in the file: ``ZipFile.read`` would also compute its CRC, which the sha256 that the caller
    checks makes redundant."""
    with zipfile.ZipFile(path) as z:
        if name not in z.namelist():
            return None
        info = z.getinfo(name)
        if info.compress_type != zipfile.ZIP_STORED:
            return z.read(name)
    with path.open("rb") as f:
        f.seek(info.header_offset)
        f.seek(info.header_offset + _local_header_size(f.read(30), name))
        raw = f.read(info.file_size)
    if len(raw) != info.file_size:
        raise zipfile.BadZipFile(f"{name} is truncated")
    return raw


def load_predictor(path: str | os.PathLike[str]) -> EffectModel:
    """Load what prediction needs of a model saved by :func:`~toolgrasp_cli.models.save_model`,
    without scikit-learn: the checks of :func:`checked_meta`, then the arrays of
    :data:`PREDICTOR_MEMBER` (numbers only) and the recorded actions against them.

    Where the metadata records the member's sha256 (files saved since 2026-12-17), that is the
    hash checked, not the whole file's: the member is all this reads, and the skops part of a
    large forest is twice its size (``docs/models.md``, "Persistence"). A truncated file is still
    refused (its zip directory is gone), a flipped byte elsewhere is left to :func:`load_model`.
    A file without that member (saved by an older version) is loaded whole by
    :func:`~toolgrasp_cli.models.load_model`, which makes the skops type checks.
    """
    p = Path(path)
    meta = checked_meta(p, whole_file=False)
    try:
        raw = member_bytes(p, PREDICTOR_MEMBER)
    except (OSError, zipfile.BadZipFile) as exc:
        raise ModelFileError(f"model file {p} is corrupted ({one_line(exc)})") from None
    want = meta.get("predictor_sha256")
    if want and (raw is None or hashlib.sha256(raw).hexdigest() != want):
        raise ModelFileError(
            f"model file {p}: its prediction arrays do not match the sha256 in its metadata "
            "(tampered or truncated): restore or retrain it"
        )
    if raw is None:
        from toolgrasp_cli.models import load_model

        return load_model(p)
    try:
        pred = predictor_from_bytes(raw)
    except (ValueError, KeyError, TypeError, OSError, zipfile.BadZipFile) as exc:
        raise ModelFileError(
            f"model file {p}: its prediction arrays are damaged ({one_line(exc)})"
        ) from None
    if pred.kind != meta.get("kind"):
        raise ModelFileError(
            f"model file {p} holds a {pred.kind} model, its metadata says {meta.get('kind')}"
        )
    check_listed_actions(p, meta, pred.actions_)
    return pred
