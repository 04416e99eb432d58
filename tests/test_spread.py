"""The spread of repeated trials (``evaluate spread``): the pooled pair disagreement and the
ceiling it brackets, on hand-made tables; and on real simulated repeats, that a grid without
placement error or depth noise perceives the same state in every repeat while one with them
does not; and that a dataset without repeats, a test set inside the training set and a training
set of fewer configurations than folds are refused in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from toolgrasp_cli.analysis.spread import (
    SpreadError,
    model_on_groups,
    outcome_groups,
    p_grasp_by_dataset,
    p_grasp_calibration,
    run_spread,
    spread_from_frames,
    spread_summary,
)
from toolgrasp_cli.cli import app
from toolgrasp_cli.config import Config
from toolgrasp_cli.models import AFTER_FIELDS
from toolgrasp_cli.state import STATE_FIELDS

from .conftest import CONFIGS


def _table(outcomes: dict[tuple[str, int, str], list[object]]) -> pd.DataFrame:
    """Usable trials of one dataset: per (object, pose, action) one row per repeat, its
    graspability after the action (``None``: an unavailable repeat); graspable before."""
    rows = []
    for (obj, pose, action), after in outcomes.items():
        for r, g in enumerate(after):
            row = {
                "dataset": "rep",
                "object": obj,
                "position": pose,
                "orientation": 0,
                "action": action,
                "repeat": r,
                "trial_id": f"rep/{obj}/p{pose}/o0/{action}/r{r}",
                "status": "ok" if g is not None else "unavailable",
                "graspable": True,
                "graspable_after": g,
                "hidden": "",
                "hidden_after": "",
            }
            for i, f in enumerate(STATE_FIELDS):
                row[f] = 0.1 + 0.001 * r * (i == 0)  # x differs by 1 mm a repeat
            for f in AFTER_FIELDS:
                row[f] = 0.1 if g is not None else np.nan
            rows.append(row)
    return pd.DataFrame(rows)


def test_the_pair_disagreement_brackets_the_ceiling() -> None:
    t = _table(
        {
            ("book", 0, "a1"): [True, True, False, False],  # 4 of 6 pairs disagree
            ("book", 1, "a1"): [True, True, True, True],  # none
            ("book", 2, "a1"): [True, None, None, None],  # one usable repeat: left out
        }
    )
    g = outcome_groups(t)
    assert len(g) == 2
    assert g["mixed"].tolist() == [True, False]
    assert g["spread_x"].tolist() == pytest.approx([0.003, 0.003])
    s = spread_summary(g)
    assert s["trials"] == 8
    assert s["pair_disagreement"] == pytest.approx(4 / 12, abs=1e-4)
    assert s["ceiling_low"] == pytest.approx(1 - 4 / 12, abs=1e-4)
    assert s["ceiling_high"] == pytest.approx(1 - 2 / 12, abs=1e-4)
    assert s["majority_in_sample"] == pytest.approx(6 / 8)
    # the other three of [T, T, F, F] split 1-2 against each: all four wrong; of [T]*4 all right
    assert s["majority_of_the_others"] == pytest.approx(4 / 8)
    assert s["mixed"] == pytest.approx(0.5)
    # [T, T, F]: each T's other two tie (one half), the F's two others outvote it
    tie = spread_summary(outcome_groups(_table({("book", 0, "a1"): [True, True, False]})))
    assert tie["majority_of_the_others"] == pytest.approx(1 / 3, abs=1e-4)
    assert tie["majority_in_sample"] == pytest.approx(2 / 3, abs=1e-4)


@pytest.mark.parametrize("yaws_deg", [(89.5, -89.5), (44.5, -44.5), (10.0, 11.0)])
def test_a_yaw_spread_is_measured_modulo_a_quarter_turn(yaws_deg: tuple[float, float]) -> None:
    """A box at +89.5 and at -89.5 degrees, or at 44.5 and at -44.5 degrees (its axes labelled
    the other way round), is one degree from itself, not 179 or 89."""
    t = _table({("book", 0, "a1"): [True, True]})
    t["theta"] = np.radians(yaws_deg)
    assert outcome_groups(t)["spread_theta"].iloc[0] == pytest.approx(np.radians(1.0))


def test_a_models_errors_are_split_by_whether_the_repeats_agree() -> None:
    t = _table({("book", 0, "a1"): [True, False, True], ("book", 1, "a2"): [False, False, False]})
    groups = outcome_groups(t)
    pred = t.assign(
        observed_graspable=t["graspable_after"].astype(bool),
        predicted_graspable=[True, True, True, False, False, True],
    )
    m = model_on_groups(pred, groups)
    assert m["trials"] == 6
    assert m["errors"] == 2 and m["errors_in_mixed"] == 1 and m["trials_in_mixed"] == 3
    assert m["accuracy_where_repeats_mixed"] == pytest.approx(2 / 3, abs=1e-4)
    assert m["accuracy_where_repeats_agree"] == pytest.approx(2 / 3, abs=1e-4)
    assert m["baseline_same_as_before"] == pytest.approx(2 / 6, abs=1e-4)


def test_p_grasp_is_scored_against_the_outcomes_and_the_configurations_floor() -> None:
    t = _table({("book", 0, "a1"): [True, True, False, False], ("book", 1, "a1"): [True] * 4})
    groups = outcome_groups(t)
    pred = t.assign(
        observed_graspable=t["graspable_after"].astype(bool),
        predicted_graspable=[True, True, True, True, True, True, True, True],
        p_grasp=[0.5, 0.5, 0.5, 0.5, 1.0, 1.0, 1.0, 0.95],
    )
    c = p_grasp_calibration(pred, groups)
    assert c["trials"] == 8
    assert c["brier"] == pytest.approx((4 * 0.25 + 0.05**2) / 8, abs=1e-4)
    assert c["brier_mean_state"] == pytest.approx(2 / 8)  # the two ungraspable repeats
    # k (n - k) / (n (n - 1)): 1/3 for the 2-2 configuration's four trials, 0 for the other
    assert c["brier_floor"] == pytest.approx(4 * (1 / 3) / 8, abs=1e-4)
    assert [(b["lo"], b["trials"]) for b in c["bins"]] == [(0.5, 4), (0.9, 4)]
    assert c["bins"][0]["observed"] == pytest.approx(0.5)
    assert c["calibration_error"] == pytest.approx(0.5 * abs(0.9875 - 1.0), abs=1e-4)


def test_a_datasets_p_grasp_does_not_depend_on_the_others_judged_with_it() -> None:
    """Each dataset draws its own states: judged after another dataset, its rows get the
    p_grasp they get alone (fractions, not all 0 or 1, so that other draws would show)."""
    rng = np.random.default_rng(7)

    def rows(ds: str, n: int) -> pd.DataFrame:
        out = pd.DataFrame({"dataset": [ds] * n, "trial_id": [f"{ds}{i}" for i in range(n)]})
        for f in STATE_FIELDS:
            out[f] = 0.1
            out[f"pe_{f}"] = rng.normal(0.0, 0.01, n) if f == "x" else 0.0
            out[f"sd_{f}"] = 0.01 if f == "x" else 0.0
        return out

    def front(r: pd.DataFrame, states: np.ndarray) -> np.ndarray:
        return states[:, 0] < 0.1

    a, b = rows("a", 30), rows("b", 20)
    alone = p_grasp_by_dataset(a, front, 16)
    both = p_grasp_by_dataset(pd.concat([b, a], ignore_index=True), front, 16)
    assert ((alone > 0) & (alone < 1)).sum() > 10
    assert (both[len(b) :] == alone).all()


def test_a_table_without_two_usable_repeats_is_refused(tmp_path: Path) -> None:
    t = _table({("book", 0, "a1"): [True, None]})
    with pytest.raises(SpreadError, match="repeats >= 2"):
        spread_from_frames(t, tmp_path)


def _grid(tmp_path: Path, name: str, noise: bool, repeats: int, poses: int = 1) -> Path:
    text = (CONFIGS / "datasets" / "spread.toml").read_text()
    text = text.replace('name = "spread"', f'name = "{name}"')
    text = text.replace("configurations = 20", f"configurations = {poses}")
    if poses > 1:  # a training grid: poses of its own draw, not the repeated ones
        text = text.replace("\nseed = 2 ", "\nseed = 5 ")
    text = text.replace("repeats = 4", f"repeats = {repeats}")
    if not noise:
        text = text.replace("position_error = 0.004", "position_error = 0.0")
        text = text.replace("orientation_error_deg = 3.0", "orientation_error_deg = 0.0")
        text = text.replace("depth_noise = true", "depth_noise = false")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def repeated(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Real simulated repeats of the book's first spread pose, a push (a1: it leaves the book
    deep inside, never graspable) and a pull (a8: towards the front edge, where it may be):
    without and with placement error and depth noise (3 repeats each); one trial of a grid
    without repeats; and the two actions at 6 poses of their own, to train a model on."""
    from toolgrasp_cli.collect import collect

    tmp = tmp_path_factory.mktemp("spread")
    out = {}
    grids = (
        ("quiet", False, 3, 1),
        ("noisy", True, 3, 1),
        ("once", True, 1, 1),
        ("train", True, 1, 6),
    )
    for name, noise, repeats, poses in grids:
        path = tmp / f"{name}.mcap"
        collect(
            str(_grid(tmp, name, noise, repeats, poses)),
            path,
            config_dir=CONFIGS,
            workers=1,
            objects=["book"],
            actions=["a1", "a8"],
        )
        out[name] = path
    return out


def test_a_box_repeated_without_placement_or_depth_noise_is_perceived_alike(
    repeated: dict[str, Path], tmp_path: Path
) -> None:
    res = run_spread([repeated["quiet"], repeated["noisy"]], tmp_path)
    quiet, noisy = res["datasets"]["quiet"], res["datasets"]["noisy"]
    assert quiet["trials"] == 6 and noisy["trials"] == 6
    assert max(quiet["state_spread_max"].values()) < 1e-9
    # 4 mm placement error and depth noise: the repeats start (and are seen) apart
    assert max(noisy["state_spread_max"][f] for f in ("x", "y")) > 5e-4
    assert 0.5 <= quiet["ceiling_low"] <= quiet["ceiling_high"] <= 1.0
    # the perfect state predictor was graded on every repeat (the arm and the moved clouds)
    assert quiet["observed_state"]["trials"] == 6 and noisy["observed_state"]["trials"] == 6
    groups = pd.read_csv(tmp_path / "spread.csv")
    assert len(groups) == 4 and (groups["n"] == 3).all()
    assert (tmp_path / "spread.png").stat().st_size > 0
    assert "| quiet" in (tmp_path / "spread.md").read_text()


def test_a_model_and_its_p_grasp_are_judged_on_the_repeats(
    repeated: dict[str, Path], tmp_path: Path
) -> None:
    """With ``--train`` and ``--grasp-samples``, every repeated trial gets the model's grasp
    prediction and a ``p_grasp`` of that many graded draws; the mean-state decision's Brier
    score is its error rate, computed apart from its accuracy; per action, the pull makes the
    book graspable in every repeat and the push in none."""
    reports: list[tuple[int, int]] = []
    res = run_spread(
        [repeated["noisy"], repeated["quiet"]],
        tmp_path,
        train_paths=[repeated["train"]],
        kind="et_box",
        grasp_samples=4,
        on_progress=lambda done, total: reports.append((done, total)),
    )
    # a step a stage: the observed states, the fit, its predictions, each dataset's draws
    assert reports == [(k, 5) for k in range(1, 6)]
    inside = []  # bins of a p_grasp strictly between 0 and 1
    for ds in ("quiet", "noisy"):
        m, c = res["datasets"][ds]["model"], res["datasets"][ds]["p_grasp"]
        assert m["trials"] == 6 and c["trials"] == 6
        assert sum(b["trials"] for b in c["bins"]) == 6
        assert c["brier_mean_state"] == pytest.approx(1.0 - m["accuracy"], abs=1e-3)
        assert 0.0 <= c["brier"] <= 1.0 and c["brier_floor"] <= 0.25 + 1e-9
        # each p_grasp of 4 draws is a multiple of a quarter, so is a bin's sum of them
        assert all(round(4 * b["mean_p_grasp"] * b["trials"], 6) % 1 == 0 for b in c["bins"])
        inside += [b for b in c["bins"] if 0.0 < b["mean_p_grasp"] < 1.0]
    assert inside  # the draws fell on both sides of the grasp boundary somewhere
    assert res["grasp_samples"] == 4 and (tmp_path / "p_grasp.png").stat().st_size > 0
    md = (tmp_path / "spread.md").read_text()
    assert "Is `p_grasp` a probability?" in md and "### Per action" in md
    per_action = pd.DataFrame(res["per_action"]).set_index(["dataset", "action"])
    assert sorted(per_action.index) == [(d, a) for d in ("noisy", "quiet") for a in ("a1", "a8")]
    graspable = per_action["graspable_after"].xs("a8", level="action")
    assert (graspable == 1.0).all()
    assert (per_action["graspable_after"].xs("a1", level="action") == 0.0).all()
    for ds in ("quiet", "noisy"):  # the per-action accuracies make up the dataset's
        rows = per_action.loc[ds]
        mean = (rows["model_accuracy"] * rows["trials"]).sum() / rows["trials"].sum()
        assert mean == pytest.approx(res["datasets"][ds]["model"]["accuracy"], abs=1e-3)


def test_grasp_samples_without_a_model_are_refused(repeated: dict[str, Path]) -> None:
    r = CliRunner().invoke(
        app, ["evaluate", "spread", str(repeated["quiet"]), "--grasp-samples", "4"]
    )
    assert r.exit_code == 2 and "give --train too" in r.output, r.output


def test_evaluate_spread_refuses_a_dataset_without_repeats(
    repeated: dict[str, Path], tmp_path: Path
) -> None:
    r = CliRunner().invoke(
        app, ["evaluate", "spread", str(repeated["once"]), "--out-dir", str(tmp_path)]
    )
    assert r.exit_code == 2, r.output
    line = r.output.strip().splitlines()[0]
    assert "every trial is repeat 0" in line and "once.mcap" in line
    assert not (tmp_path / "spread.json").exists()


@pytest.mark.parametrize(
    ("command", "message"),
    [
        ("spread", "share configurations, e.g. quiet/book/0/0"),
        ("accuracy", "5-fold cross-validation needs 2 to 1 folds: the training set has 1 conf"),
    ],
)
def test_a_split_that_cannot_be_made_is_refused_in_one_line(
    repeated: dict[str, Path], tmp_path: Path, command: str, message: str
) -> None:
    """A model judged on the trials it was trained on (``evaluate spread --train`` on the same
    data), or cross-validated over fewer configurations than folds (``evaluate accuracy`` on a
    single configuration), is refused in one line before anything is fitted."""
    data = str(repeated["quiet"])
    args = (
        [data, "--train", data, "--kind"] if command == "spread" else ["--train", data, "--kinds"]
    )
    r = CliRunner().invoke(app, ["evaluate", command, *args, "linear", "--out-dir", str(tmp_path)])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.output


def test_grading_over_workers_gives_the_grades_of_one_process(
    repeated: dict[str, Path], cfg: Config, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Real before clouds of the book moved to states that are graspable (pulled to 5 cm from
    the front edge) or not (where the push left it), some draws unusable (NaN: never graded),
    a copy of every row without its cloud, the rows interleaved one by one between two worker
    processes: the votes are those of this process, row for row, with and without stopping at
    ``need`` votes, and both are the votes the states call for; the arm's answers the workers
    found come back into the calling evaluator's memo."""
    from toolgrasp_cli.analysis import accuracy
    from toolgrasp_cli.dataset import load_trials
    from toolgrasp_cli.dataset.mcap_io import load_clouds
    from toolgrasp_cli.grasping import GraspEvaluator
    from toolgrasp_cli.world.robot import ArmModel

    paths = [repeated["noisy"], repeated["train"]]
    trials = load_trials(paths)
    trials = trials[(trials.status == "ok") & (trials.action == "a1")].reset_index(drop=True)
    assert not trials.graspable_after.astype(bool).any()  # the push leaves the book deep inside
    clouds = {t: b for p in paths for t, (b, _) in load_clouds(p).items() if b is not None}
    rows = pd.concat([trials, trials.assign(trial_id="no/such/trial")], ignore_index=True)
    n = len(rows)
    states = rows[list(AFTER_FIELDS)].to_numpy(dtype=float)
    front = np.arange(n) % 2 == 0
    states[front, 0], states[front, 2] = 0.05, 0.0  # pulled out, square to the front
    draws = np.repeat(states[None], 4, axis=0)
    for i in range(n):
        draws[: i % 4, i] = np.nan  # row i has 4 - i % 4 draws to grade
    has_cloud = np.arange(n) < len(trials)
    expected = np.where(front & has_cloud, 4 - np.arange(n) % 4, 0)
    assert len(set(expected.tolist())) >= 3  # rows differ: a row given another's grade shows
    monkeypatch.setattr(accuracy, "GRADE_MIN_ROWS", 1)
    monkeypatch.setattr(accuracy, "GRADE_BLOCK", 1)
    with ArmModel(cfg.world) as arm, ArmModel(cfg.world) as arm2:
        ev, ev2 = GraspEvaluator(cfg.world, arm), GraspEvaluator(cfg.world, arm2)
        here = accuracy.CloudGrader(ev, clouds)
        there = accuracy.CloudGrader(ev2, clouds, workers=2)
        assert (here.votes(rows, draws) == expected).all()
        assert (there.votes(rows, draws) == expected).all()
        # the workers handed back the arm's answers they found: the memo this process made
        assert len(ev.reach_memo) > 0 and dict(ev2.reach_memo) == dict(ev.reach_memo)
        # stopping at 2 votes: the rows with 4 graspable draws stop at 2
        capped = np.minimum(expected, 2)
        assert (here.votes(rows, draws, 2) == capped).all()
        assert (there.votes(rows, draws, 2) == capped).all()
        assert (there(rows, states) == (front & has_cloud)).all()
