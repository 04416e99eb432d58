"""Learning at scale: the calibration report of held-out errors against the predicted spread,
training prefixes of a sampled dataset, and the exact GP's subsample on large data."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from toolgrasp_cli.analysis.scale import prefix_by_size
from toolgrasp_cli.crossval import calibration
from toolgrasp_cli.models import ActionModel
from toolgrasp_cli.state import STATE_FIELDS

from .synthetic import synthetic_trials


def _cv(sd_scale: float, n: int = 4000, seed: int = 0) -> pd.DataFrame:
    """Held-out rows whose errors are Gaussian with the stated sd times ``sd_scale``."""
    rng = np.random.default_rng(seed)
    sd = rng.uniform(0.001, 0.02, size=(n, 6))
    e = rng.normal(0, 0.05, size=(n, 6))
    pe = e + rng.standard_normal((n, 6)) * sd * sd_scale
    cols = {"kind": "k", "predicted": True}
    for i, f in enumerate(STATE_FIELDS):
        cols |= {f"e_{f}": e[:, i], f"pe_{f}": pe[:, i], f"sd_{f}": sd[:, i]}
    return pd.DataFrame(cols)


def test_calibration_of_a_calibrated_and_an_overconfident_spread() -> None:
    good = calibration(_cv(1.0)).set_index("output")
    assert good.loc[list(STATE_FIELDS), "within_1sd"].between(0.65, 0.71).all()
    assert good.loc[list(STATE_FIELDS), "within_2sd"].between(0.94, 0.97).all()
    assert good["median_z"].between(0.62, 0.73).all()  # median |z| of a normal: 0.674
    over = calibration(_cv(3.0)).set_index("output")  # errors three times the stated spread
    assert (over["within_1sd"] < 0.30).all() and (over["within_2sd"] < 0.55).all()


def test_a_prefix_takes_the_first_poses_of_every_object() -> None:
    rows = [
        {"object": o, "position": p, "action": a}
        for o in ("book", "crayons")
        for p in range(20)
        for a in ("a1", "a2", "a3")
    ]
    df = pd.DataFrame(rows)
    sub = prefix_by_size(df, 30)
    assert len(sub) == 30 and set(sub["position"]) == set(range(5))
    assert set(sub["object"]) == {"book", "crayons"}
    assert len(prefix_by_size(df, 31)) == 36  # whole poses: the smallest total at least asked
    assert prefix_by_size(df, 500) is df


def test_an_exact_gp_trains_on_a_seeded_subsample_of_a_large_action() -> None:
    df = synthetic_trials("d1", objects=["book", "crayons"])
    n_ok = int(((df["status"] == "ok") & (df["action"] == "a1")).sum())
    assert n_ok > 12
    m = ActionModel("gp", 0, actions=["a1"], gp_max_trials=10).fit(df)
    assert m.n_trials_["a1"] == 10
    again = ActionModel("gp", 0, actions=["a1"], gp_max_trials=10).fit(df)
    s = df[list(STATE_FIELDS)].to_numpy(dtype=float)[:5]
    assert np.array_equal(m.predict("a1", s).effect, again.predict("a1", s).effect)
    full = ActionModel("gp", 0, actions=["a1"], gp_max_trials=None).fit(df)
    assert full.n_trials_["a1"] == n_ok
    assert ActionModel("et_box", 0, actions=["a1"], gp_max_trials=10).fit(df).n_trials_[
        "a1"
    ] == pytest.approx(n_ok)  # only the exact GP is capped


def test_a_far_extrapolated_state_has_no_grasp_and_costs_nothing(cfg, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A linear model far from its data predicts boxes metres away or of negative size: g is 0
    with the reason, without moving the cloud there, where the box lies beyond the cell; its
    extents are those of the rigid box nearest them (``rigid_extents``)."""
    from toolgrasp_cli.grasping import GraspEvaluator, grasps_at, predicted
    from toolgrasp_cli.state import ObjectState

    ev = GraspEvaluator(cfg.world)
    before = ObjectState(0.05, 0.0, 0.0, 0.015, 0.13, 0.21)
    u, v = np.meshgrid(np.linspace(-0.1, 0.1, 40), np.linspace(-0.06, 0.06, 25))
    cloud = np.column_stack([0.05 + u.ravel(), v.ravel(), np.full(u.size, 0.015)])
    ok = grasps_at(ev, cloud, before, ObjectState(0.04, 0.0, 0.0, 0.015, 0.13, 0.21))
    assert ok.count > 0 and ok.reason == ""  # a plausible state is evaluated: it has grasps

    def no_move(*_: object, **__: object) -> None:
        raise AssertionError("the cloud was moved to an implausible state")

    monkeypatch.setattr(predicted, "move_cloud", no_move)
    for after, needle in (
        (ObjectState(300.0, -40.0, 0.0, 0.015, 0.13, 0.21), "beyond the cell"),
        (ObjectState(0.1, 0.0, 0.0, 0.015, 0.13, float("nan")), "not finite"),
    ):
        res = grasps_at(ev, cloud, before, after)
        assert res.count == 0 and needle in res.reason
    # extents at or below zero, or of metres, are no box the object becomes: the rigid move
    monkeypatch.undo()
    rigid = grasps_at(ev, cloud, before, ObjectState(0.06, 0.0, 0.0, 0.015, 0.13, 0.21))
    assert rigid.count > 0 and rigid.reason == ""
    for h, d in ((-0.02, 0.21), (0.015, 50.0)):
        res = grasps_at(ev, cloud, before, ObjectState(0.06, 0.0, 0.0, h, 0.13, d))
        assert res == rigid


def test_the_learning_curve_measures_each_prefix_once(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Each size's prefix goes to the accuracy measure once, sizes sorted and deduplicated; with
    no rescue no model file is written (the accuracy trains its own)."""
    from toolgrasp_cli.analysis.scale import learning_curve

    df = pd.DataFrame(
        [{"object": o, "position": p} for o in ("book", "crayons") for p in range(10)]
    )
    seen: list[int] = []

    def accuracy_of(sub: pd.DataFrame) -> dict[str, float]:
        seen.append(len(sub))
        return {"n": 7, "accuracy": 0.5 + len(sub) / 100, "baseline_same_as_before": 0.4,
                "precision": 0.6, "recall": 0.7}  # fmt: skip

    res = learning_curve(df, [8, 4, 8, 100], tmp_path, kind="et_box", seed=0,
                         accuracy_of=accuracy_of, rescue_of=None)  # fmt: skip
    assert seen == [4, 8, 20]
    assert [r["trials"] for r in res["rows"]] == [4, 8, 20]
    assert [r["accuracy"] for r in res["rows"]] == [0.54, 0.58, 0.7]
    assert not (tmp_path / "models").exists()
    table = pd.read_csv(tmp_path / "learning_curve.csv")
    assert list(table["size"]) == [4, 8, 100] and "planner_over_oracle" not in table
    assert (tmp_path / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"
