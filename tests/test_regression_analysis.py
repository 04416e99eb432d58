"""Grouped splits, cross-validated predictions, the regression-error analysis and the paper data."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from toolgrasp_cli.analysis import paper
from toolgrasp_cli.analysis.regression import (
    errors_from_frames,
    run_errors,
    run_train,
    summarize_errors,
)
from toolgrasp_cli.crossval import (
    config_keys,
    cross_validated_predictions,
    grasp_accuracy,
    grouped_kfold,
    leave_one_object_out,
    per_object,
    predicted_states,
    train_test,
)
from toolgrasp_cli.models import ModelError, load_model, model_info
from toolgrasp_cli.state import STATE_FIELDS, apply_difference

from .synthetic import SMALL, synthetic_trials

SCHEMA = [
    "trial_id", "dataset", "object", "position", "orientation", "action", "repeat", "status",
    "seed", *STATE_FIELDS, *(f"{f}_after" for f in STATE_FIELDS),
    "graspable", "graspable_after", "grasps", "grasps_after",
]  # fmt: skip


def test_synthetic_trials_schema_and_determinism() -> None:
    a = synthetic_trials("d1", seed=4)
    assert list(a.columns) == SCHEMA and len(a) == 600
    assert (
        set(a["status"]) <= {"ok", "unavailable", "invalid"} and (a["status"] == "ok").mean() > 0.8
    )
    pd.testing.assert_frame_equal(a, synthetic_trials("d1", seed=4))
    assert not a.equals(synthetic_trials("d1", seed=5))
    assert len(synthetic_trials("d2", seed=4)) == 100
    ok = a[a["status"] == "ok"]
    assert ok["theta"].between(-np.pi / 2, np.pi / 2, inclusive="right").all()


# --------------------------------------------------------------------------- splits
def test_grouped_kfold_never_shares_a_configuration(d1: pd.DataFrame) -> None:
    seen = []
    for name, train, test in grouped_kfold(d1, 4, seed=1):
        assert not set(config_keys(train)) & set(config_keys(test)), name
        assert len(train) + len(test) == len(d1)
        seen.append(test.index)
    assert sorted(np.concatenate(seen)) == sorted(d1.index)  # every trial tested once
    again = [t.index.tolist() for _, _, t in grouped_kfold(d1, 4, seed=1)]
    assert again == [s.tolist() for s in seen]
    other = [t.index.tolist() for _, _, t in grouped_kfold(d1, 4, seed=2)]
    assert other != again
    with pytest.raises(ModelError, match="cross-validation needs 2 to"):
        list(grouped_kfold(d1, 1))


def test_leave_one_object_out_holds_out_exactly_one_object(d1: pd.DataFrame) -> None:
    splits = list(leave_one_object_out(d1))
    assert [n for n, _, _ in splits] == ["loo:bath_toy", "loo:book", "loo:crayons"]
    for name, train, test in splits:
        obj = name.split(":")[1]
        assert set(test["object"]) == {obj}
        assert obj not in set(train["object"]) and len(train) + len(test) == len(d1)


def test_train_test_and_per_object(d1: pd.DataFrame, d2: pd.DataFrame) -> None:
    ((name, tr, te),) = list(train_test(d1, d2))
    assert name == "d1->d2" and tr is d1 and te is d2
    with pytest.raises(ValueError, match="share configurations"):
        list(train_test(d1, d1))
    pairs = list(per_object(d1, d2))
    assert [n for n, _, _ in pairs] == ["object:bath_toy", "object:book", "object:crayons"]
    for n, tr, te in pairs:
        assert set(tr["object"]) == set(te["object"]) == {n.split(":")[1]}
        assert set(tr["dataset"]) == {"d1"} and set(te["dataset"]) == {"d2"}


def test_cross_validated_predictions_and_grasp_hook(d1: pd.DataFrame) -> None:
    cv = cross_validated_predictions("linear", grouped_kfold(d1, 3, seed=0))
    ok = d1[d1["status"] == "ok"]
    assert len(cv) == len(ok) and set(cv["trial_id"]) == set(ok["trial_id"])
    assert set(cv["fold"]) == {"fold0", "fold1", "fold2"} and cv["predicted"].all()
    for f in STATE_FIELDS:
        assert {f"e_{f}", f"pe_{f}", f"ps_{f}"} <= set(cv.columns)
    assert cv["confidence"].between(0, 1, inclusive="right").all()
    assert predicted_states(cv).shape == (len(cv), 6)

    asked = []
    depth = float(np.median(cv["ps_x"]))

    def front_half(rows: pd.DataFrame, states: np.ndarray) -> np.ndarray:
        """Graspable where the predicted box lies in the front half: the hook is asked at the
        predicted states of its rows (not the observed ones)."""
        assert np.array_equal(states, predicted_states(rows), equal_nan=True)
        before = rows[list(STATE_FIELDS)].to_numpy(dtype=float)
        observed = apply_difference(before, rows[[f"e_{f}" for f in STATE_FIELDS]].to_numpy())
        assert not np.allclose(states, observed)
        asked.append(len(rows))
        return states[:, 0] < depth

    acc = grasp_accuracy(cv, front_half).set_index("fold")
    assert sum(asked) == len(cv)  # every row asked once
    right = (cv["ps_x"] < depth) == cv["graspable_after"].astype(bool)
    assert acc.loc["all", "accuracy"] == pytest.approx(right.mean())
    assert acc.loc["all", "n"] == len(cv)
    for fold, r in right.groupby(cv["fold"]):
        assert acc.loc[fold, "accuracy"] == pytest.approx(r.mean()) and acc.loc[fold, "n"] == len(r)


def test_cached_predictions_fit_once_and_only_for_the_same_question(
    d1: pd.DataFrame, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With a cache folder a split asked again (under another name, with other ``n_jobs``)
    is answered without fitting and equals a fresh fit; another seed, other data or other
    code fits again."""
    import toolgrasp_cli.crossval as cvmod
    from toolgrasp_cli.models import ActionModel

    fits: list[int] = []
    fit = ActionModel.fit

    def counting_fit(self: ActionModel, *a: object, **k: object) -> ActionModel:
        fits.append(1)
        return fit(self, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(ActionModel, "fit", counting_fit)
    splits = list(grouped_kfold(d1, 3, seed=0))[:1]
    _, tr, te = splits[0]

    def ask(name: str, seed: int = 0, n_jobs: int = 1, test: pd.DataFrame = te) -> pd.DataFrame:
        return cross_validated_predictions(
            "et_box", [(name, tr, test)], seed, n_jobs=n_jobs, cache_dir=tmp_path / "cache"
        )

    first = ask("fold0")
    again = ask("renamed", n_jobs=2)
    assert len(fits) == 1 and set(again["fold"]) == {"renamed"}
    pd.testing.assert_frame_equal(first.drop(columns="fold"), again.drop(columns="fold"))
    fresh = cross_validated_predictions("et_box", [("fold0", tr, te)], 0)
    assert len(fits) == 2
    pd.testing.assert_frame_equal(first, fresh)
    ask("fold0", seed=1)
    ask("fold0", test=te.iloc[: len(te) // 2])
    assert len(fits) == 4
    monkeypatch.setattr(cvmod, "code_version", lambda: "other code")
    ask("fold0")
    assert len(fits) == 5


def test_summarize_errors_units() -> None:
    cv = pd.DataFrame(
        {
            "kind": ["k", "k"],
            "predicted": [True, True],
            **{f"e_{f}": [0.0, 0.0] for f in STATE_FIELDS},
            **{f"pe_{f}": [0.01, 0.03] for f in STATE_FIELDS},
        }
    )
    cv["pe_theta"] = [np.radians(10.0), np.radians(175.0)]  # 175 deg is a 5 deg error
    t = summarize_errors(cv, ("kind",)).set_index("output")
    assert t.loc["x", "mae"] == pytest.approx(20.0) and t.loc["x", "unit"] == "mm"
    assert t.loc["x", "se"] == pytest.approx(np.std([10, 30], ddof=1) / np.sqrt(2))
    assert t.loc["theta", "mae"] == pytest.approx(7.5) and t.loc["theta", "unit"] == "deg"


# --------------------------------------------------------------------------- the analysis
def test_error_analysis_writes_figures_and_tables(
    d1: pd.DataFrame, d2: pd.DataFrame, tmp_path: Path
) -> None:
    report = errors_from_frames(
        d1, d2, tmp_path, kinds=("gp", "linear", "et_box"), n_splits=3, n_restarts_optimizer=0
    )
    names = {p.name for p in report.files}
    assert names == {
        "regression_errors.csv",
        "regression_errors.md",
        "cv_predictions.csv",
        "fig7_errors.png",
        "fig8_by_action.png",
        "fig9a_by_object.png",
        "fig9b_per_object.png",
    }
    for p in report.files:
        assert p.is_file() and p.stat().st_size > 500
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = pd.read_csv(tmp_path / "regression_errors.csv")
    assert set(table["analysis"]) == {"train_d1", "cv_d1", "d1_d2", "per_object", "loo_object"}
    assert {"action:a1", "object:book", "all"} <= set(table["group"])
    assert (table["mae"] >= 0).all() and (table["se"] >= 0).all()
    mae = report.mae
    # Plausible magnitudes: effects are centimetres, so errors are millimetres, not metres
    # (leave-one-object-out is left out: a linear model extrapolates to an unseen object's size).
    for name in ("train_d1", "cv_d1", "d1_d2", "per_object"):
        for per_out in mae[name].values():
            assert all(0 <= m < 60 for m, _ in per_out.values()), name
    # The GP fits its training set far better than the linear model (the paper's Fig. 7 left) ...
    assert mae["train_d1"]["gp"]["x"][0] < 0.5 * mae["train_d1"]["linear"]["x"][0]
    # ... and the held-out error is larger than the training error.
    assert mae["cv_d1"]["gp"]["x"][0] > mae["train_d1"]["gp"]["x"][0]
    md = (tmp_path / "regression_errors.md").read_text()
    assert "Paper vs ours" in md and "Fig. 7 right" in md and "± " in md
    cv = pd.read_csv(tmp_path / "cv_predictions.csv")
    assert {"analysis", "kind", "fold", "confidence", "ps_x"} <= set(cv.columns)
    assert report.to_dict()["best_kind"].keys() == mae.keys()


def test_error_analysis_without_test_set(d1: pd.DataFrame, tmp_path: Path) -> None:
    report = errors_from_frames(d1, None, tmp_path, kinds=("linear",), n_splits=3)
    assert set(report.mae) == {"train_d1", "cv_d1", "loo_object"}
    assert not (tmp_path / "fig8_by_action.png").exists()


def test_run_train_and_run_errors_use_load_trials(
    d1: pd.DataFrame, d2: pd.DataFrame, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    frames = {"d1.mcap": d1, "d2.mcap": d2}
    for name in frames:
        (tmp_path / name).write_bytes(name.encode())
    fake = types.ModuleType("toolgrasp_cli.dataset")
    fake.load_trials = lambda p: frames[Path(p).name]  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "toolgrasp_cli.dataset", fake)
    out = run_train(
        [tmp_path / "d1.mcap"],
        "linear",
        tmp_path / "m" / "lin.skops",
        seed=2,
        actions=SMALL["actions"],
    )
    model = load_model(out)
    assert model.actions_ == SMALL["actions"] and model.random_state == 2
    assert model_info(out)["datasets"][0]["name"] == "d1.mcap"
    res = run_errors(
        [tmp_path / "d1.mcap"],
        [tmp_path / "d2.mcap"],
        tmp_path / "r",
        kinds=("linear",),
        n_splits=3,
    )
    assert "d1_d2" in res["mae"] and Path(res["files"][0]).is_file()


# --------------------------------------------------------------------------- paper data
def test_paper_numbers_are_consistent() -> None:
    for frac in (paper.D1_START_GRASPABLE, paper.D1_RESCUED, paper.D1_DESTROYED):
        assert abs(100 * frac.fraction - frac.percent) < 0.1
    assert paper.D1_START_GRASPABLE.total - paper.D1_START_GRASPABLE.count == paper.D1_RESCUED.total
    counts = paper.D1_CONFIGURATIONS_WITHOUT_ONE_STEP_RESCUE
    assert counts["total"] == sum(v for k, v in counts.items() if k != "total") == 18
    assert len(paper.TABLE_II) == 10
    assert all(len(p) in (1, 2) for row in paper.TABLE_II.values() for p in row.values())
    assert paper.GRASP_ACCURACY_LOO.value == 89.0
    assert paper.DATASETS["d1"]["total"] == 5 * 4 * 3 * 10
    assert paper.LINEAR_D1_ERROR["theta"].unit == "deg" and paper.LINEAR_D1_ERROR["x"].approximate
