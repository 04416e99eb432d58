"""Per-action models: learning, confidence, errors, determinism and safe persistence."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import skops.io as sio
from sklearn.base import clone
from sklearn.gaussian_process import GaussianProcessRegressor

from toolgrasp_cli.config import ACTION_IDS
from toolgrasp_cli.models import (
    CONFIDENCE_EPS,
    ActionModel,
    ModelError,
    ModelFileError,
    _gp_predict,
    box_frame,
    effect_errors,
    effects_from_frame,
    load_model,
    model_info,
    save_model,
    sidecar_path,
    usable_trials,
)
from toolgrasp_cli.predictor import (
    PREDICTOR_MEMBER,
    ActionPredictor,
    forest_predict,
    load_predictor,
)
from toolgrasp_cli.state import STATE_FIELDS, ActionFrame, ObjectState, wrap_half_turn

EffectFn = Callable[[np.ndarray, np.random.Generator], np.ndarray]
OBJECT_DIMS = {
    "book": (0.015, 0.13, 0.21),
    "pencils": (0.018, 0.05, 0.195),
    "toy": (0.1, 0.085, 0.135),
}


def make_trials(
    effect: EffectFn,
    *,
    actions: Sequence[str] = ("a1",),
    n_configs: int = 30,
    repeats: int = 2,
    seed: int = 0,
    noise: float = 0.001,
    x_range: tuple[float, float] = (0.08, 0.30),
) -> pd.DataFrame:
    """A trial table (dataset schema) whose effect is ``effect(states)`` plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    rows = []
    objects = list(OBJECT_DIMS)
    for c in range(n_configs):
        obj = objects[c % len(objects)]
        h, w, d = OBJECT_DIMS[obj]
        base = np.array(
            [rng.uniform(*x_range), rng.uniform(-0.12, 0.12), rng.uniform(-1.5, 1.5), h, w, d]
        )
        for a in actions:
            for r in range(repeats):
                s = base + rng.normal(0, [0.002, 0.002, 0.02, 0.0005, 0.0005, 0.0005])
                s[2] = wrap_half_turn(s[2])
                e = effect(s[None, :], rng)[0] + rng.normal(0, noise, 6) * [1, 1, 10, 1, 1, 1]
                s2 = s + e
                s2[2] = wrap_half_turn(s2[2])
                row = {
                    "trial_id": f"t/{obj}/p{c}/o0/{a}/r{r}",
                    "dataset": "t",
                    "object": obj,
                    "position": c,
                    "orientation": 0,
                    "action": a,
                    "repeat": r,
                    "status": "ok",
                    "seed": int(rng.integers(2**31)),
                    "graspable": False,
                    "graspable_after": False,
                    "grasps": 0,
                    "grasps_after": 0,
                }
                for i, f in enumerate(STATE_FIELDS):
                    row[f] = float(s[i])
                    row[f"{f}_after"] = float(s2[i])
                rows.append(row)
    return pd.DataFrame(rows)


def nonlinear(s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    e = np.zeros_like(s)
    e[:, 0] = 0.03 * np.sin(s[:, 0] * 30.0)
    e[:, 1] = 0.02 * np.tanh(s[:, 1] * 25.0)
    return e


def linear_effect(s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    e = np.zeros_like(s)
    e[:, 0] = 0.04 - 0.1 * (s[:, 0] - 0.2)
    e[:, 1] = -0.2 * s[:, 1]
    return e


def split_by_position(df: pd.DataFrame, n_test: int = 8) -> tuple[pd.DataFrame, pd.DataFrame]:
    test = df["position"] < n_test
    return df[~test], df[test]


# --------------------------------------------------------------------------- learning
def test_gp_recovers_nonlinear_effect_better_than_linear() -> None:
    df = make_trials(nonlinear, n_configs=48)
    train, test = split_by_position(df, 10)
    s, e = effects_from_frame(test)
    err = {
        kind: effect_errors(e, ActionModel(kind, actions=["a1"]).fit(train).predict("a1", s).effect)
        for kind in ("gp", "linear")
    }
    assert err["gp"][:, 0].mean() < 0.5 * err["linear"][:, 0].mean()
    assert err["gp"][:, 1].mean() < 0.5 * err["linear"][:, 1].mean()
    assert err["gp"][:, 0].mean() < 0.004  # 4 mm on a +-30 mm sine


def test_linear_recovers_linear_effect() -> None:
    df = make_trials(linear_effect, n_configs=30, noise=0.0005)
    train, test = split_by_position(df, 6)
    s, e = effects_from_frame(test)
    pred = ActionModel("linear", actions=["a1"]).fit(train).predict("a1", s)
    assert effect_errors(e, pred.effect)[:, :2].mean() < 0.001
    np.testing.assert_allclose(
        pred.effect[:, :2], linear_effect(s, np.random.default_rng())[:, :2], atol=0.0015
    )


@pytest.mark.parametrize("kind", ["linear", "gp", "et_box"])
def test_theta_effect_is_wrapped(kind: str) -> None:
    """A rotation of +170 degrees of a box is a rotation of -10 degrees."""

    def turn(s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        e = np.zeros_like(s)
        e[:, 2] = np.radians(170.0)
        return e

    df = make_trials(turn, n_configs=15, noise=0.0)
    s, e = effects_from_frame(df)
    np.testing.assert_allclose(np.degrees(e[:, 2]), -10.0, atol=1e-6)
    pred = ActionModel(kind, actions=["a1"]).fit(df).predict("a1", s[:5])
    np.testing.assert_allclose(np.degrees(pred.effect[:, 2]), -10.0, atol=0.5)
    expected = wrap_half_turn(s[:5, 2] + pred.effect[:, 2])
    np.testing.assert_allclose(pred.state[:, 2], expected)
    assert np.all(pred.state[:, 2] > -np.pi / 2) and np.all(pred.state[:, 2] <= np.pi / 2)


@pytest.mark.parametrize("kind", ["linear", "gp", "et_box"])
def test_confidence_lower_far_from_training_data(kind: str) -> None:
    df = make_trials(nonlinear, n_configs=30)
    model = ActionModel(kind, actions=["a1"]).fit(df)
    s, _ = effects_from_frame(df)
    near = model.predict("a1", s[:10]).confidence
    far_states = s[:10].copy()
    far_states[:, 0] += 0.6  # 60 cm deeper than any training state
    far_states[:, 1] -= 0.5
    far = model.predict("a1", far_states).confidence
    assert np.all((near > 0) & (near <= 1)) and np.all((far > 0) & (far <= 1))
    assert far.mean() < near.mean() - 0.1
    if kind == "gp":
        assert near.mean() > 0.8 and far.mean() < 0.3


def test_prediction_shapes_and_single_state() -> None:
    df = make_trials(nonlinear, actions=("a1", "a2"), n_configs=10)
    model = ActionModel("gp", actions="available").fit(df)
    s, _ = effects_from_frame(df)
    p = model.predict("a2", s[:7])
    assert p.effect.shape == p.state.shape == p.output_confidence.shape == p.effect_std.shape
    assert p.effect.shape == (7, 6) and p.confidence.shape == (7,)
    assert np.all(p.output_confidence >= CONFIDENCE_EPS) and np.all(p.output_confidence <= 1)
    np.testing.assert_allclose(p.confidence, np.exp(np.log(p.output_confidence).mean(axis=1)))
    one = model.predict("a2", s[0])
    assert one.effect.shape == (6,) and one.confidence.shape == ()
    np.testing.assert_allclose(one.effect, p.effect[0])


# --------------------------------------------------------------------------- exactness of fast paths
def test_fast_gp_prediction_matches_sklearn() -> None:
    df = make_trials(nonlinear, n_configs=20)
    model = ActionModel("gp", actions=["a1"]).fit(df)
    entry = model.models_["a1"]
    s, _ = effects_from_frame(df)
    z = (s[:9] + 0.01 - entry["feature_mean"]) / entry["feature_scale"]
    for reg in entry["regressors"]:
        assert isinstance(reg, GaussianProcessRegressor)
        mean, std = reg.predict(z, return_std=True)
        m2, latent, total = _gp_predict(reg, z)
        np.testing.assert_allclose(m2, mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(total, std**2, rtol=1e-7, atol=1e-14)
        assert np.all(latent >= 0) and np.all(latent <= total)


def test_fast_forest_and_linear_predictions_match_sklearn() -> None:
    df = make_trials(nonlinear, n_configs=20)
    s, _ = effects_from_frame(df)
    et = ActionModel("et_box", actions=["a1"]).fit(df)
    entry = et.models_["a1"]
    feats, yaw = box_frame(s)
    z = (feats - entry["feature_mean"]) / entry["feature_scale"]
    (forest,) = entry["regressors"]  # one forest for all outputs, fitted on scaled targets
    # the effect is the trees' median, output by output (their mean is sklearn's predict)
    trees = np.stack([t.predict(z.astype(np.float32)) for t in forest.estimators_], axis=-1)
    np.testing.assert_allclose(trees.mean(axis=-1), forest.predict(z), atol=1e-12)
    ref = np.median(trees, axis=-1) * entry["target_scale"]
    c, sn = np.cos(yaw), np.sin(yaw)
    ref_x, ref_y = c * ref[:, 0] - sn * ref[:, 1], sn * ref[:, 0] + c * ref[:, 1]
    p = et.predict("a1", s)
    np.testing.assert_allclose(p.effect[:, 0], ref_x, atol=1e-12)
    np.testing.assert_allclose(p.effect[:, 1], ref_y, atol=1e-12)
    np.testing.assert_allclose(p.effect[:, 3:], ref[:, 3:], atol=1e-12)
    lin = ActionModel("linear", actions=["a1"]).fit(df)
    entry = lin.models_["a1"]
    z = (s - entry["feature_mean"]) / entry["feature_scale"]
    ref = np.column_stack([r.predict(z) for r in entry["regressors"]])
    ref[:, 2] = wrap_half_turn(ref[:, 2])
    np.testing.assert_allclose(lin.predict("a1", s).effect, ref, atol=1e-12)


def test_a_model_saved_before_the_median_still_predicts_with_the_mean(tmp_path: Path) -> None:
    """A model fitted now centres its trees on their median, and its file says so (the
    prediction member's header, the metadata); a model or member without that record (saved
    before it existed) predicts with the trees' mean, sklearn's ``predict``, as it did; a
    centre this code does not know is refused."""
    from toolgrasp_cli.predictor import predictor_bytes, predictor_from_bytes

    df = make_trials(nonlinear, n_configs=20)
    s, _ = effects_from_frame(df)
    s = s + 0.01  # off the training states, where trees of single-trial leaves all agree
    et = ActionModel("et_box", actions=["a1"]).fit(df)
    assert et.centre_ == "median"
    path = tmp_path / "et.skops"
    save_model(et, path)
    assert model_info(path)["centre"] == "median"
    new = et.predict("a1", s).effect
    np.testing.assert_array_equal(load_predictor(path).predict("a1", s).effect, new)
    np.testing.assert_array_equal(load_model(path).predict("a1", s).effect, new)
    entry = et.models_["a1"]
    feats, _ = box_frame(s)
    z = (feats - entry["feature_mean"]) / entry["feature_scale"]
    (forest,) = entry["regressors"]
    mean = forest.predict(z) * entry["target_scale"]
    raw = predictor_bytes(et, {"a1": et._arrays("a1")})
    with np.load(io.BytesIO(raw)) as npz:
        arrays = {k: npz[k] for k in npz.files}

    def member(**change: object) -> bytes:
        header = json.loads(str(arrays["__header__"]))
        header.pop("centre")
        header.update(change)
        buf = io.BytesIO()
        np.savez(buf, **{**arrays, "__header__": np.asarray(json.dumps(header))})
        return buf.getvalue()

    old_file = predictor_from_bytes(member())
    np.testing.assert_allclose(old_file.predict("a1", s).effect[:, 3:], mean[:, 3:], atol=1e-12)
    assert not np.allclose(new[:, 3:], mean[:, 3:])  # the two centres differ on these trials
    del et.centre_  # an ActionModel unpickled from an old file has no such attribute
    assert et.get_params()["min_samples_leaf"] == 1
    del et.min_samples_leaf  # nor this parameter: it was fitted with leaves of two
    assert et.get_params()["min_samples_leaf"] == 2 and "ActionModel(" in repr(et)
    assert et.get_params()["max_features"] is None and et.split_share(0) == 0.5
    del et.max_features  # nor this one: its splits chose among every input
    assert et.get_params()["max_features"] == 1.0 and et.split_share(0) == 1.0
    np.testing.assert_array_equal(et.predict("a1", s).effect, old_file.predict("a1", s).effect)
    with pytest.raises(ValueError, match="unknown centre 'mode'"):
        predictor_from_bytes(member(centre="mode"))
    et.centre_ = "mode"  # both loaders refuse a file that records it
    save_model(et, tmp_path / "mode.skops")
    _refuses(tmp_path / "mode.skops", "unknown centre 'mode'")


@pytest.mark.parametrize("n", [1, 2, 3, 100, 101])
def test_tree_median_is_numpys_median_bit_for_bit(n: int) -> None:
    from toolgrasp_cli.predictor import tree_median

    vals = np.random.default_rng(n).normal(size=(7, 6, n))
    np.testing.assert_array_equal(tree_median(vals), np.median(vals, axis=-1))


@pytest.mark.parametrize("n", [1, 2, 100, 101])
def test_tree_variance_is_numpys_var_bit_for_bit(n: int) -> None:
    from toolgrasp_cli.predictor import _var_last

    rng = np.random.default_rng(n)
    vals = 1e3 + rng.normal(size=(7, 6, n)) * rng.uniform(1e-6, 1.0, size=(7, 6, 1))
    np.testing.assert_array_equal(_var_last(vals), vals.var(axis=-1))


def test_forest_leaf_noise_is_each_outputs_variance_in_the_leaf() -> None:
    """One forest predicts all six outputs, so each leaf's noise is measured per output from the
    training rows that reach it (sklearn keeps only their mean over the outputs). Leaves of
    two trials at least, so that most leaves have a noise (the default leaves of one have it
    only where trials share their inputs)."""
    df = make_trials(nonlinear, n_configs=20)
    et = ActionModel("et_box", actions=["a1"], n_estimators=3, min_samples_leaf=2).fit(df)
    entry = et.models_["a1"]
    rows = usable_trials(df)
    rows = rows[rows["action"] == "a1"]
    s, e = effects_from_frame(rows)
    feats, t = et._features_targets(s, e)
    z = ((feats - entry["feature_mean"]) / entry["feature_scale"]).astype(np.float32)
    (forest,) = entry["regressors"]
    stacked = entry["forest"]
    checked = 0
    for root, est in zip(stacked["roots"], forest.estimators_, strict=True):
        leaf = est.apply(z)
        for node in np.unique(leaf):
            here = t[leaf == node]
            if len(here) < 2:
                continue
            np.testing.assert_allclose(
                stacked["noise"][root + node], here.var(axis=0, ddof=1), rtol=1e-9, atol=1e-15
            )
            np.testing.assert_allclose(stacked["value"][root + node], here.mean(axis=0), atol=1e-12)
            checked += 1
    assert checked > 10
    _, latent, total = forest_predict(stacked, z.astype(float), 6)
    assert np.all(total >= latent) and np.any(total > latent)


def test_et_box_leaves_of_one_trial_carry_no_leaf_noise() -> None:
    """The default ``et_box`` grows its trees to leaves of one trial: no within-leaf variance,
    so its stacked forest stores none (an empty array) and predicts the trees' spread alone, as
    the same forest with the zeros stored would."""
    df = make_trials(nonlinear, n_configs=20)
    et = ActionModel("et_box", actions=["a1"], n_estimators=5).fit(df)
    entry = et.models_["a1"]
    (forest,) = entry["regressors"]
    leaves = [est.tree_.children_left < 0 for est in forest.estimators_]
    assert all(
        est.tree_.n_node_samples[leaf].max() == 1
        for est, leaf in zip(forest.estimators_, leaves, strict=True)
    )
    stacked = entry["forest"]
    assert stacked["noise"].shape == (0, 6)
    s, _ = effects_from_frame(df)
    z = (box_frame(s + 0.01)[0] - entry["feature_mean"]) / entry["feature_scale"]
    c, latent, total = forest_predict(stacked, z, 6, median=True)
    zeros = {**stacked, "noise": np.zeros_like(stacked["value"])}
    c0, latent0, total0 = forest_predict(zeros, z, 6, median=True)
    for a, b in ((c, c0), (latent, latent0), (total, total0), (total, latent)):
        np.testing.assert_array_equal(a, b)
    assert np.any(latent > 0)


def test_box_frame_matches_action_frame() -> None:
    rng = np.random.default_rng(3)
    states = np.column_stack(
        [
            rng.uniform(0, 0.3, 300),
            rng.uniform(-0.1, 0.1, 300),
            rng.uniform(-np.pi / 2, np.pi / 2, 300),
            rng.uniform(0.01, 0.1, 300),
            rng.uniform(0.02, 0.1, 300),
            rng.uniform(0.1, 0.2, 300),
        ]
    )
    states[:4, 2] = [np.pi / 4, -np.pi / 4, np.pi / 2, 0.0]
    feats, _ = box_frame(states)
    for st, f in zip(states, feats, strict=True):
        af = ActionFrame.from_state(ObjectState.from_array(st))
        np.testing.assert_allclose(f, [af.x, af.y, af.yaw, af.ext_x, af.ext_y, af.h], atol=1e-12)


# --------------------------------------------------------------------------- contract and errors
def test_sklearn_contract_and_determinism() -> None:
    df = make_trials(nonlinear, actions=("a1", "a2"), n_configs=12)
    m = ActionModel("gp", 7, actions="available", n_restarts_optimizer=2)
    assert m.get_params()["random_state"] == 7 and not hasattr(m, "models_")
    assert clone(m).get_params() == m.get_params()
    m.set_params(kind="et_box")
    assert m.kind == "et_box"
    s, _ = effects_from_frame(df)
    for kind in ("gp", "et_box"):
        a = ActionModel(kind, 7, actions="available").fit(df)
        b = ActionModel(kind, 7, actions="available").fit(df.copy())
        assert a.fit(df) is a
        for act in a.actions_:
            pa, pb = a.predict(act, s), b.predict(act, s)
            np.testing.assert_array_equal(pa.effect, pb.effect)
            np.testing.assert_array_equal(pa.confidence, pb.confidence)
    assert a.actions_ == ("a1", "a2") and a.training_scores_["a1"]["mae"].keys() == set(
        STATE_FIELDS
    )


def test_missing_action_raises_naming_it() -> None:
    df = make_trials(
        nonlinear, actions=tuple(a for a in ACTION_IDS if a != "a3"), n_configs=6, repeats=1
    )
    with pytest.raises(ModelError, match=r"action a3: no trials"):
        ActionModel("linear").fit(df)
    model = ActionModel("linear", actions="available").fit(df)
    assert "a3" not in model.actions_ and len(model.actions_) == 9
    with pytest.raises(ModelError, match=r"'a3' is not in this model"):
        model.predict("a3", np.zeros((1, 6)))


def test_too_few_and_only_invalid_trials_raise() -> None:
    df = make_trials(nonlinear, actions=("a1", "a2"), n_configs=10, repeats=1)
    few = df[(df["action"] == "a1") | (df["position"] < 3)]
    with pytest.raises(ModelError, match=r"action a2: only 3 usable trials, at least 5"):
        ActionModel("gp", actions=["a1", "a2"]).fit(few)
    bad = df.copy()
    bad.loc[bad["action"] == "a2", "status"] = "invalid"
    with pytest.raises(ModelError, match=r"action a2: none of its 10 trials is usable"):
        ActionModel("gp", actions=["a1", "a2"]).fit(bad)
    skipping = ActionModel("linear", actions="available").fit(bad)
    assert skipping.actions_ == ("a1",) and "a2" in skipping.skipped_actions_
    with pytest.raises(ModelError, match="unknown model kind"):
        ActionModel("svm").fit(df)


# --------------------------------------------------------------------------- persistence
@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ActionModel, pd.DataFrame]:
    tmp = tmp_path_factory.mktemp("models")
    df = make_trials(nonlinear, actions=("a1", "a8"), n_configs=10)
    data = tmp / "d1.mcap"
    data.write_bytes(b"not really mcap")
    model = ActionModel("gp", 3, actions="available").fit(df)
    path = save_model(model, tmp / "m.skops", dataset_paths=[str(data)], extra={"note": "test"})
    return path, model, df


def _copy(saved_path: Path, dest: Path) -> Path:
    out = dest / saved_path.name
    out.write_bytes(saved_path.read_bytes())
    sidecar_path(out).write_text(sidecar_path(saved_path).read_text())
    return out


def _refuses(path: Path, match: str, loaders: Sequence[Callable[[Path], object]] = ()) -> None:
    """Both loaders refuse ``path`` with a one-line message (``loaders``: only those)."""
    for load in loaders or (load_model, load_predictor):
        with pytest.raises(ModelFileError, match=match) as info:
            load(path)
        assert "\n" not in str(info.value)


@pytest.mark.parametrize("kind", ["linear", "gp", "et_box"])
def test_save_load_round_trip_identical_predictions(kind: str, tmp_path: Path) -> None:
    df = make_trials(nonlinear, actions=("a1", "a2"), n_configs=8)
    model = ActionModel(kind, 1, actions="available").fit(df)
    path = save_model(model, tmp_path / "sub" / f"{kind}.skops")
    loaded = load_model(path)
    s, _ = effects_from_frame(df)
    for a in model.actions_:
        p, q = model.predict(a, s), loaded.predict(a, s)
        np.testing.assert_array_equal(p.effect, q.effect)
        np.testing.assert_array_equal(p.confidence, q.confidence)
    assert loaded.get_params() == model.get_params()
    assert not list(tmp_path.glob("sub/.*.tmp"))  # no temporary left behind


def test_metadata_records_versions_datasets_and_hash(
    saved: tuple[Path, ActionModel, pd.DataFrame],
) -> None:
    path, _, _ = saved
    info = model_info(path)
    assert info["model_sha256_ok"] and info["kind"] == "gp" and info["random_state"] == 3
    assert info["predictor_sha256_ok"]
    assert info["actions"] == ["a1", "a8"] and info["feature_names"] == list(STATE_FIELDS)
    assert {"toolgrasp", "scikit-learn", "numpy", "skops"} <= set(info["versions"])
    assert info["datasets"][0]["name"] == "d1.mcap" and len(info["datasets"][0]["sha256"]) == 64
    assert set(info["training_scores"]["a1"]) == {"mae", "r2"} and info["extra"] == {"note": "test"}


def test_load_refuses_missing_files(
    saved: tuple[Path, ActionModel, pd.DataFrame], tmp_path: Path
) -> None:
    _refuses(tmp_path / "nope.skops", "not found")
    p = _copy(saved[0], tmp_path)
    sidecar_path(p).unlink()
    _refuses(p, "metadata .* not found")
    data = tmp_path / "d1.mcap"  # a dataset given where a model belongs
    data.write_bytes(b"\x89MCAP0\r\n")
    _refuses(data, "is a dataset, not a model .*toolgrasp train")


def test_load_refuses_truncated_and_tampered(
    saved: tuple[Path, ActionModel, pd.DataFrame], tmp_path: Path
) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "c").mkdir()
    truncated = _copy(saved[0], tmp_path / "a")
    truncated.write_bytes(truncated.read_bytes()[:-200])
    _refuses(truncated, "sha256", [load_model])
    _refuses(truncated, "corrupted|do not match the sha256", [load_predictor])
    # A byte flipped in the prediction arrays: refused by both.
    tampered = _copy(saved[0], tmp_path / "b")
    _flip_byte_in(tampered, PREDICTOR_MEMBER)
    _refuses(tampered, "tampered|corrupted")
    assert not model_info(tampered)["predictor_sha256_ok"]
    # A corrupted file whose metadata was rewritten to match still fails, as corrupted.
    corrupt = _copy(saved[0], tmp_path / "c")
    corrupt.write_bytes(corrupt.read_bytes()[:100])
    meta = json.loads(sidecar_path(corrupt).read_text())
    import hashlib

    meta["model_sha256"] = hashlib.sha256(corrupt.read_bytes()).hexdigest()
    sidecar_path(corrupt).write_text(json.dumps(meta))
    _refuses(corrupt, "corrupted")


def _flip_byte_in(path: Path, member: str) -> None:
    """Flip one byte in the middle of a zip member's stored data."""
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(member)
    raw = bytearray(path.read_bytes())
    name_len = int.from_bytes(raw[info.header_offset + 26 : info.header_offset + 28], "little")
    extra_len = int.from_bytes(raw[info.header_offset + 28 : info.header_offset + 30], "little")
    start = info.header_offset + 30 + name_len + extra_len
    raw[start + info.compress_size // 2] ^= 0xFF
    path.write_bytes(bytes(raw))


def test_predictor_checks_the_arrays_it_reads_and_load_model_the_whole_file(
    saved: tuple[Path, ActionModel, pd.DataFrame], tmp_path: Path
) -> None:
    """``load_predictor`` hashes only its member (the skops part is most of a large forest's
    file): a byte flipped in the skops part leaves its predictions intact, and ``load_model``
    refuses the file; a member forged with a consistent zip but the old hash is refused."""
    skops_part = _copy(saved[0], tmp_path)
    with zipfile.ZipFile(skops_part) as z:
        largest = max(
            (i for i in z.infolist() if i.filename != PREDICTOR_MEMBER), key=lambda i: i.file_size
        )
    _flip_byte_in(skops_part, largest.filename)
    _refuses(skops_part, "tampered", [load_model])
    info = model_info(skops_part)  # `inspect` says which part is damaged
    assert not info["model_sha256_ok"] and info["predictor_sha256_ok"]
    s = np.array([[0.15, 0.0, 0.3, 0.02, 0.13, 0.21]])
    np.testing.assert_array_equal(
        load_predictor(skops_part).predict("a1", s).effect, saved[1].predict("a1", s).effect
    )
    forged = tmp_path / "forged"
    forged.mkdir()
    forged = _copy(saved[0], forged)
    with zipfile.ZipFile(forged) as z, np.load(io.BytesIO(z.read(PREDICTOR_MEMBER))) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["a1/feature_mean"] = arrays["a1/feature_mean"] + 1.0
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _rewrite_member(forged, buf.getvalue(), rehash_member=False)
    _refuses(forged, "prediction arrays do not match the sha256", [load_predictor])


def test_load_refuses_other_sklearn_major_and_wrong_actions(
    saved: tuple[Path, ActionModel, pd.DataFrame], tmp_path: Path
) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    other = _copy(saved[0], tmp_path / "a")
    meta = json.loads(sidecar_path(other).read_text())
    meta["versions"]["scikit-learn"] = "0.24.2"
    sidecar_path(other).write_text(json.dumps(meta))
    _refuses(other, "different major version")
    wrong = _copy(saved[0], tmp_path / "b")
    meta = json.loads(sidecar_path(wrong).read_text())
    meta["actions"] = ["a1", "a8", "a9"]
    sidecar_path(wrong).write_text(json.dumps(meta))
    _refuses(wrong, "lists actions a9 that the model does not have")


class Payload:
    """A type no allow list contains."""


def test_load_refuses_untrusted_types(
    saved: tuple[Path, ActionModel, pd.DataFrame], tmp_path: Path
) -> None:
    model = saved[1]
    evil = clone(model)
    evil.__dict__.update(model.__dict__)
    evil.payload_ = Payload()
    path = save_model(evil, tmp_path / "evil.skops")  # metadata and hash are consistent
    assert any("Payload" in t for t in sio.get_untrusted_types(file=path))
    _refuses(path, "untrusted types: .*Payload", [load_model])
    with zipfile.ZipFile(path) as z:  # the file itself is a well-formed skops archive
        assert "schema.json" in z.namelist()
    # The predictor never builds the skops objects: it reads numbers, and predicts as the model.
    fast = load_predictor(path)
    s = np.array([[0.15, 0.0, 0.3, 0.02, 0.13, 0.21]])
    np.testing.assert_array_equal(fast.predict("a1", s).effect, model.predict("a1", s).effect)


@pytest.mark.parametrize("kind", ["linear", "gp", "et_box"])
def test_predictor_predicts_as_the_model_bit_for_bit(kind: str, tmp_path: Path) -> None:
    df = make_trials(nonlinear, actions=("a1", "a8"), n_configs=8)
    model = ActionModel(kind, 2, actions="available").fit(df)
    fast = load_predictor(save_model(model, tmp_path / f"{kind}.skops"))
    assert isinstance(fast, ActionPredictor) and fast.actions_ == model.actions_
    s, _ = effects_from_frame(df)
    s = np.vstack([s, s + 0.03])  # off the training states too
    for a in model.actions_:
        p, q = model.predict(a, s), fast.predict(a, s)
        for field in ("effect", "state", "confidence", "output_confidence", "effect_std"):
            np.testing.assert_array_equal(getattr(p, field), getattr(q, field), err_msg=field)
    with pytest.raises(ModelError, match="not in this model"):
        fast.predict("a5", s)
    # copied out of the file, not views of it: unaligned, the traversal is a quarter slower
    for m in fast.models_.values():
        arrays = [v for v in m.get("forest", m).values() if isinstance(v, np.ndarray)]
        assert arrays and all(v.flags.aligned and v.flags.writeable for v in arrays)
    # the skops part deflated, the prediction member stored (read in place); skops loads it
    with zipfile.ZipFile(tmp_path / f"{kind}.skops") as z:
        kinds = {i.filename: i.compress_type for i in z.infolist()}
    assert kinds.pop(PREDICTOR_MEMBER) == zipfile.ZIP_STORED
    assert kinds and set(kinds.values()) == {zipfile.ZIP_DEFLATED}
    assert load_model(tmp_path / f"{kind}.skops").actions_ == model.actions_


def _rewrite_member(path: Path, member: bytes, *, rehash_member: bool = True) -> None:
    """Replace the prediction member of a model file and re-hash it in the metadata, as a
    forger who controls both files would (the member's own hash too, unless
    ``rehash_member`` is False; an empty ``member`` makes a file saved before it existed)."""
    import hashlib

    with zipfile.ZipFile(path) as z:
        others = [(i, z.read(i)) for i in z.infolist() if i.filename != PREDICTOR_MEMBER]
    with zipfile.ZipFile(path, "w") as z:
        for info, data in others:
            z.writestr(info, data)
        if member:
            z.writestr(PREDICTOR_MEMBER, member)
    meta = json.loads(sidecar_path(path).read_text())
    meta["model_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    if not member:
        meta.pop("predictor_sha256", None)
    elif rehash_member:
        meta["predictor_sha256"] = hashlib.sha256(member).hexdigest()
    sidecar_path(path).write_text(json.dumps(meta))


def test_predictor_refuses_damaged_or_pickled_arrays_and_reads_old_files(
    saved: tuple[Path, ActionModel, pd.DataFrame], tmp_path: Path
) -> None:

    for sub in ("a", "b", "c", "d"):
        (tmp_path / sub).mkdir()
    pickled = _copy(saved[0], tmp_path / "a")
    with zipfile.ZipFile(pickled) as z, np.load(io.BytesIO(z.read(PREDICTOR_MEMBER))) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["a1/feature_mean"] = np.array([Payload()], dtype=object)
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # allow_pickle: what a forged file would hold
    _rewrite_member(pickled, buf.getvalue())
    _refuses(pickled, "prediction arrays are damaged .*pickle", [load_predictor])
    missing = _copy(saved[0], tmp_path / "b")
    del arrays["a1/feature_mean"]
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _rewrite_member(missing, buf.getvalue())
    _refuses(missing, "prediction arrays are damaged .*a1/feature_mean", [load_predictor])
    squeezed = _copy(saved[0], tmp_path / "d")  # read as views in place: stored members only
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    _rewrite_member(squeezed, buf.getvalue())
    _refuses(squeezed, "prediction arrays are damaged .*not a stored .npy member", [load_predictor])
    old = _copy(saved[0], tmp_path / "c")  # saved before the member existed: loaded whole
    _rewrite_member(old, b"")
    loaded = load_predictor(old)
    assert isinstance(loaded, ActionModel) and loaded.actions_ == saved[1].actions_


def test_predictor_loads_without_scikit_learn(
    saved: tuple[Path, ActionModel, pd.DataFrame],
) -> None:
    """The point of the predictor: ``toolgrasp plan`` does not pay for importing scikit-learn."""
    code = (
        "import sys; from toolgrasp_cli.predictor import load_predictor; "
        f"m = load_predictor({str(saved[0])!r}); m.predict('a1', [0.15, 0, 0.3, 0.02, 0.13, 0.21]); "
        "heavy = sorted({n.split('.')[0] for n in sys.modules} & {'sklearn', 'skops', 'pandas'}); "
        "print(','.join(heavy) or 'none')"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "none"


# --------------------------------------------------------------------------- failures
def _with_failures(df: pd.DataFrame, fails: np.ndarray) -> pd.DataFrame:
    """The table with the rows ``fails`` turned into physics failures (no after-state)."""
    out = df.copy()
    out.loc[fails, "status"] = "invalid"
    out.loc[fails, "reason"] = "during the action: the object fell off the shelf"
    for c in [c for c in out.columns if c.endswith("_after")]:
        if out[c].dtype.kind == "f":
            out.loc[fails, c] = np.nan
    return out


def test_failure_probability_is_learned_where_the_object_falls(tmp_path: Path) -> None:
    """A pull fails where the box starts near the open front (x < 0.12 m): the learned
    probability is high there and low deep in the cell, a model file gives the same numbers,
    and an action with fewer than five failures falls back to its observed rate."""
    df = make_trials(linear_effect, actions=("a1", "a8"), n_configs=60, x_range=(0.05, 0.30))
    near = (df["action"] == "a8").to_numpy() & (df["x"] < 0.12).to_numpy()
    rare = np.flatnonzero((df["action"] == "a1").to_numpy())[:2]
    mask = near.copy()
    mask[rare] = True
    table = _with_failures(df, mask)
    model = ActionModel("et_box", actions=["a1", "a8"]).fit(table)
    front = np.array([0.07, 0.0, 0.0, 0.05, 0.08, 0.12])
    deep = np.array([0.25, 0.0, 0.0, 0.05, 0.08, 0.12])
    p = model.failure_probability("a8", np.vstack([front, deep]))
    assert p[0] > 0.6 and p[1] < 0.1, p
    n_a1 = int((table["action"] == "a1").sum())
    np.testing.assert_allclose(model.failure_probability("a1", front), [2 / n_a1])
    path = save_model(model, tmp_path / "m.skops")
    loaded = load_predictor(path)
    np.testing.assert_array_equal(loaded.failure_probability("a8", np.vstack([front, deep])), p)
    np.testing.assert_array_equal(
        load_model(path).failure_probability("a1", front), model.failure_probability("a1", front)
    )
    # Trained on executions that never failed, every action's probability is 0.
    clean = ActionModel("linear", actions=["a1"]).fit(df)
    assert clean.failure_probability("a1", front).tolist() == [0.0]
