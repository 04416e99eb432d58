"""Fig. 10's grasp-prediction accuracy (``analysis/accuracy.py``) on synthetic trials with grasp
evaluators whose answers are known, and ``REPORT.md`` assembled from what the analyses wrote
(``analysis/report.py``; its planning rows are tested in ``test_planning.py``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd
import pytest
from numpy.typing import NDArray

from toolgrasp_cli.analysis.accuracy import (
    accuracy_from_frames,
    cloud_grasp_predictor,
    grasp_votes,
    sampled_graspable,
)
from toolgrasp_cli.analysis.dataset import dataset_report
from toolgrasp_cli.analysis.markdown import markdown_table
from toolgrasp_cli.analysis.regression import errors_from_frames
from toolgrasp_cli.analysis.report import write_report
from toolgrasp_cli.analysis.rescue import write_outputs
from toolgrasp_cli.config import load_config
from toolgrasp_cli.grasping import moved_state
from toolgrasp_cli.grasping.predicted import implausible, rigid_extents
from toolgrasp_cli.rescue import ConfigurationResult
from toolgrasp_cli.state import STATE_FIELDS, ObjectState, apply_difference

from .conftest import CONFIGS
from .tables import has_row, table_rows

SHELF = load_config(CONFIGS).world.shelf

COMBINATIONS = [
    "train D1 / test D1 (training)",
    "D1 grouped 5-fold CV",
    "train D1 / test D2",
    "leave one object out (D1)",
]


class Evaluator:
    """A grasp evaluator with a known answer: every cloud it is given has one grasp (or none);
    it records the clouds and the boxes it was given."""

    def __init__(self, graspable: bool = True) -> None:
        self.graspable = graspable
        self.world = load_config(CONFIGS).world  # the cell a predicted state must lie near
        self.calls: list[tuple[NDArray[np.float64], ObjectState | None]] = []

    def evaluate(
        self, cloud: Any, obstacles: Any = (), *, state: ObjectState | None = None
    ) -> SimpleNamespace:
        self.calls.append((np.asarray(cloud, dtype=float), state))
        return SimpleNamespace(graspable=self.graspable)

    def evaluate_many(self, clouds: Any, obstacles: Any = ()) -> list[SimpleNamespace]:
        return [self.evaluate(c, obstacles, state=s) for c, s, *_ in clouds]

    def graspable_many(self, clouds: Any, obstacles: Any = ()) -> list[bool]:
        return [self.evaluate(c, obstacles, state=s).graspable for c, s, *_ in clouds]


def _cloud(row: pd.Series) -> NDArray[np.float32]:
    """Points symmetric about the trial's perceived box centre (its footprint's corners and
    edge middles at half height): their mean is the centre wherever the cloud is moved."""
    s = ObjectState.from_array(row[list(STATE_FIELDS)].to_numpy(dtype=float))
    c, n = math.cos(s.theta), math.sin(s.theta)
    pts = [
        (s.x + c * u * s.d / 2 - n * v * s.w / 2, s.y + n * u * s.d / 2 + c * v * s.w / 2, s.h / 2)
        for u in (-1, 0, 1)
        for v in (-1, 0, 1)
    ]
    return np.array(pts, dtype=np.float32)


def _labelled(df: pd.DataFrame) -> pd.DataFrame:
    """The trials Fig. 10 tests: executed, with an after-state and its observed graspability."""
    after = df[[f"{f}_after" for f in STATE_FIELDS]].to_numpy(dtype=float)
    keep = (df.status == "ok") & np.isfinite(after).all(axis=1) & df.graspable_after.notna()
    return df[keep]


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("reports")


def _with_far(d2: pd.DataFrame) -> pd.DataFrame:
    """D2 and copies of three of its labelled trials 3 m deeper, before and after: a box no
    cell holds, and so is any state a model predicts from there."""
    far = _labelled(d2).head(3).copy()
    far["trial_id"] = far["trial_id"].astype(str) + "/far"
    far["x"] += 3.0
    far["x_after"] += 3.0
    return pd.concat([d2, far], ignore_index=True)


@pytest.fixture(scope="module")
def accuracy(
    d1: pd.DataFrame, d2: pd.DataFrame, reports: Path
) -> tuple[dict[str, Any], Path, Evaluator]:
    """Fig. 10 with an evaluator that finds a grasp on every cloud, into ``<reports>/accuracy``;
    D1 -> D2 with three trials of D2 far beyond the cell (:func:`_with_far`)."""
    test = _with_far(d2)
    clouds = {str(r.trial_id): _cloud(r) for _, r in pd.concat([d1, test]).iterrows()}
    out, ev = reports / "accuracy", Evaluator()
    return accuracy_from_frames(d1, test, clouds, ev, out, kinds=("linear",)), out, ev


def test_accuracy_tests_every_held_out_trial_once_against_what_was_observed(
    d1: pd.DataFrame, d2: pd.DataFrame, accuracy: tuple[dict[str, Any], Path, Evaluator]
) -> None:
    """Every cloud has a grasp, so every held-out trial is predicted graspable unless its
    predicted state, its extents a rigid box's, is no box the cell can hold (a linear
    extrapolation, or a start far beyond the cell: never evaluated): TP are the others observed
    graspable after the action, FP the rest, for every combination; each combination tests each
    of its trials once (D1's three over D1, D1 -> D2 over D2). The baseline predicts "no
    change"."""
    res, out, ev = accuracy
    d2 = _with_far(d2)
    table = pd.read_csv(out / "fig10_accuracy.csv")
    assert list(table.combination) == COMBINATIONS and set(table.kind) == {"linear"}
    detail = pd.read_csv(out / "fig10_predictions.csv")
    md = (out / "accuracy.md").read_text()
    for row in table.to_dict("records"):
        combo = row["combination"]
        src = d2 if combo == "train D1 / test D2" else d1
        tested = _labelled(src)
        seen = detail[detail.combination == combo]
        assert sorted(seen.trial_id) == sorted(tested.trial_id)  # each once
        observed = tested.graspable_after.astype(bool)
        pos, n = int(observed.sum()), len(tested)
        assert pos < n and (pos > 0 or src is d2)  # D2's are never graspable after
        ps = seen[[f"ps_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)
        # judged as evaluated: the extents those of the rigid box nearest the prediction's
        before = tested.set_index("trial_id").loc[seen.trial_id, ["h", "w", "d"]]
        for i, b in enumerate(before.to_numpy(dtype=float)):
            ps[i, 3:] = rigid_extents(b, ps[i, 3:])[0]
        off = np.array([bool(implausible(ObjectState.from_array(v), SHELF)) for v in ps])
        far = seen.trial_id.str.endswith("/far").to_numpy()
        assert (off >= far).all() and (far.any() or src is d1)  # the far ones: every one off
        assert (seen.predicted_graspable.to_numpy() == ~off).all()
        obs = seen.observed_graspable.to_numpy()
        tp, fn = int((obs & ~off).sum()), int((obs & off).sum())
        fp, tn = int((~obs & ~off).sum()), int((~obs & off).sum())
        assert tp + fn == pos and [row[k] for k in ("n", "tp", "fp", "fn", "tn")] == [
            n,
            tp,
            fp,
            fn,
            tn,
        ]
        acc, base = row["accuracy"], row["baseline_same_as_before"]
        assert acc == round((tp + tn) / n, 4)
        same = (tested.graspable.astype(bool) == observed).mean()
        assert base == round(float(same), 4)
        paper = "89%" if combo.startswith("leave") else ""
        precision = f"{tp / (tp + fp):.1%}" if tp + fp else "-"
        recall = f"{tp / pos:.1%}" if pos else "-"  # nothing observed graspable: undefined
        assert has_row(
            md,
            *(combo, "linear", str(n), f"{acc:.1%}", paper, f"{base:.1%}", precision),
            *(recall, str(tp), str(fp), str(fn), str(tn)),
        )
    # no cloud was moved to a state no cell holds and evaluated there
    assert ev.calls and max(float(c[:, 0].mean()) for c, _ in ev.calls) < SHELF.cell_depth + 0.3
    loo = table[table.combination == COMBINATIONS[-1]].accuracy.iloc[0]
    assert res["loo_accuracy"] == {"linear": loo} and res["paper_loo_accuracy"] == 0.89
    assert json.loads((out / "accuracy.json").read_text()) == res
    assert (out / "fig10_accuracy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_trial_without_its_cloud_is_predicted_not_graspable(
    d1: pd.DataFrame, tmp_path: Path
) -> None:
    """Only the book's clouds are given: the book's trials are predicted graspable, the other
    objects' not (there is nothing to grasp on), and only the book's clouds are evaluated."""
    book = d1[d1.object == "book"]
    clouds = {str(r.trial_id): _cloud(r) for _, r in book.iterrows()}
    ev = Evaluator()
    res = accuracy_from_frames(
        d1, None, clouds, ev, tmp_path, kinds=("linear",), leave_one_object_out_only=True
    )
    (row,) = res["table"]
    tested = _labelled(d1)
    has_cloud = tested.object == "book"
    observed = tested.graspable_after.astype(bool)
    assert row["combination"] == COMBINATIONS[-1]
    assert row["tp"] == int((observed & has_cloud).sum()) > 0
    assert row["fp"] == int((~observed & has_cloud).sum())
    assert row["fn"] == int((observed & ~has_cloud).sum()) > 0
    assert row["tn"] == int((~observed & ~has_cloud).sum())
    assert len(ev.calls) == int(has_cloud.sum())


def test_the_predictor_moves_each_cloud_to_its_predicted_state(d1: pd.DataFrame) -> None:
    """The Fig. 10 hook evaluates the before cloud moved rigidly to the predicted state, in the
    box it was moved into; a trial without a finite prediction is not evaluated."""
    rows = d1[d1.status == "ok"].head(3)
    before = rows[list(STATE_FIELDS)].to_numpy(dtype=float)
    after = before + np.array([-0.05, 0.02, 0.3, 0.0, 0.0, 0.0])
    after[2] = np.nan
    ev = Evaluator()
    clouds = {str(r.trial_id): _cloud(r) for _, r in rows.iterrows()}
    got = cloud_grasp_predictor(ev, clouds)(rows, after)
    assert list(got) == [True, True, False] and len(ev.calls) == 2
    for (cloud, state), s0, s1 in zip(ev.calls, before, after, strict=False):
        assert np.allclose(cloud[:, :2].mean(axis=0), s1[:2], atol=1e-6)
        a, b = ObjectState.from_array(s0), ObjectState.from_array(s1)
        assert state == moved_state(a, b)


def _rescue_result(start: bool, depth: str, planner: bool, a8: bool, rnd: float) -> Any:
    row = {
        "object": "book",
        "x": 0.2,
        "y": 0.0,
        "theta_deg": 0.0,
        "start_graspable": start,
        "oracle_depth": depth,
        "oracle_plan": "",
        "planner_plan": "a8",
        "planner_grasped": planner,
        "planner_open_loop_grasped": planner,
        "a8_grasped": a8,
        "random_grasped": rnd,
    }
    diag = {"seconds": 1.0, "physical_grasps": 1, "physical_grasps_held": int(start or planner)}
    return ConfigurationResult(row, diag | {"sequences_executed": 4, "planner_consistent": True})


def test_report_md_puts_each_analysis_numbers_beside_the_papers(
    d1: pd.DataFrame,
    d2: pd.DataFrame,
    accuracy: tuple[dict[str, Any], Path, Evaluator],
    reports: Path,
) -> None:
    """REPORT.md from the dataset, regression, accuracy and rescue analyses' own outputs: each
    headline row has the numbers of the inputs, each analysis has its section in order with its
    figure links re-rooted into its directory; the planning analysis, not run, says so."""
    dataset_report(d1, reports / "dataset")
    errors = errors_from_frames(d1, d2, reports / "errors", kinds=("linear",), n_splits=3)
    (reports / "errors" / "regression.json").write_text(json.dumps(errors.to_dict()))
    results = [
        _rescue_result(True, "0", True, True, 1.0),
        _rescue_result(False, "1", True, False, 0.3333),
        _rescue_result(False, "2", False, True, 0.6667),
        _rescue_result(False, "none", False, False, 0.0),
    ]
    write_outputs(results, reports / "rescue", wall_s=4.0, workers=2, depth=2, seed=0)
    text = write_report(reports).read_text()
    head = text[: text.index("## Where and why")]

    start = d1.graspable.dropna().astype(bool)
    m = errors.mae["train_d1"]["linear"]
    loo = accuracy[0]["loo_accuracy"]["linear"]
    for row in (
        (
            "D1 trials starting graspable",
            "48.5% (291/600)",
            f"{start.mean():.1%} ({int(start.sum())}/{len(start)})",
        ),
        (
            "D1 trials whose action was unavailable (not executed)",
            "0",
            f"{int((d1.status == 'unavailable').sum())} of {len(d1)}",
        ),
        ("grasp-prediction accuracy, leave one object out", "89%", f"linear {loo:.1%}"),
        ("-", "1 / 2 of 3 ungraspable (50%); always a8 1, one random action 1.0 (mean of 3 seeds)"),
    ):
        assert has_row(head, *row), row
    training = next(r for r in table_rows(head) if r[0] == "D1 training error")
    assert training[2] == (
        f"linear: x {m['x'][0]:.0f} mm, y {m['y'][0]:.0f} mm, theta {m['theta'][0]:.1f} deg"
    )
    assert "D2 configurations" not in head  # no planning.json
    titles = [
        "## Dataset characterization",
        "## Regression errors",
        "## Grasp-prediction accuracy",
        "## Planning",
        "## Rescue benchmark",
    ]
    at = [text.index(t) for t in titles]
    assert at == sorted(at) and at[0] > len(head)
    for line in (
        "From [`accuracy/accuracy.md`](accuracy/accuracy.md).",
        "![Fig. 10](accuracy/fig10_accuracy.png)",
        "![rescue](rescue/rescue.png)",
        "(not produced: `planning/planning.md` is missing)",
        (reports / "accuracy" / "accuracy.md").read_text().splitlines()[-1],
    ):
        assert line in text, line
    assert "\n# Grasp-prediction accuracy (paper" not in text  # sub-reports' titles dropped


def test_markdown_tables_keep_the_cells_as_the_analysis_wrote_them() -> None:
    """Tabulate is told not to parse numbers: a "0.50" string stays, counts stay integers,
    floats take the given format and a missing value the given mark."""
    df = pd.DataFrame({"a": ["0.50", "2.00"], "n": [1, 2], "f": [1.25, np.nan]})
    md = markdown_table(df, float_format=".1f", missing="–")
    assert table_rows(md) == [("a", "n", "f"), ("0.50", "1", "1.2"), ("2.00", "2", "–")]
    rows = markdown_table([("q", 3), ("r", 0.5)], ["quantity", "value"])
    assert table_rows(rows)[1:] == [("q", "3"), ("r", "0.5")]


class FrontEvaluator(Evaluator):
    """Graspable where the box it is given lies in the front half of the cell (x < 0.15 m)."""

    def evaluate(
        self, cloud: Any, obstacles: Any = (), *, state: ObjectState | None = None
    ) -> SimpleNamespace:
        self.calls.append((np.asarray(cloud, dtype=float), state))
        return SimpleNamespace(graspable=state is not None and state.x < 0.15)


def test_p_grasp_rows_judge_the_predictive_distribution(d1: pd.DataFrame, tmp_path: Path) -> None:
    """With grasp samples, each kind gets a ``<kind> p_grasp`` row beside its own: a trial is
    predicted graspable where more than half of the states drawn from its predictive
    distribution are. Where the predicted mean lies several standard deviations inside either
    side of the evaluator's boundary, both rows agree; a trial is graded only until its
    decision is settled (4 to 8 of its 8 samples; none for a draw that is no box the cell can
    hold)."""
    clouds = {str(r.trial_id): _cloud(r) for _, r in d1.iterrows()}
    plain, sampled = FrontEvaluator(), FrontEvaluator()
    kw: dict[str, Any] = {"kinds": ("linear",), "leave_one_object_out_only": True}
    accuracy_from_frames(d1, None, clouds, plain, tmp_path / "a", **kw)
    res = accuracy_from_frames(d1, None, clouds, sampled, tmp_path / "b", grasp_samples=8, **kw)
    assert [r["kind"] for r in res["table"]] == ["linear", "linear p_grasp"]
    detail = pd.read_csv(tmp_path / "b" / "fig10_predictions.csv")
    mean, votes = (detail[detail.kind == k].set_index("trial_id") for k in res["loo_accuracy"])
    n = len(plain.calls)  # the trials whose predicted mean the cell can hold
    assert 0 < n <= len(mean) and n + 4 * n <= len(sampled.calls) < n + 8 * len(mean)
    assert set(res["loo_accuracy"]) == {"linear", "linear p_grasp"}
    table = pd.read_csv(tmp_path / "b" / "fig10_accuracy.csv")
    assert list(table.kind) == ["linear", "linear p_grasp"]
    assert (mean.index == votes.index).all()
    far = (mean.ps_x - 0.15).abs() > 4 * mean.sd_x  # x alone decides here
    assert far.sum() > 5
    assert (mean.predicted_graspable[far] == votes.predicted_graspable[far]).all()
    assert (mean.predicted_graspable[far] == (mean.ps_x[far] < 0.15)).all()
    assert (votes.predicted_graspable != mean.predicted_graspable).any()  # near the boundary
    with pytest.raises(ValueError, match="grasp_samples must be >= 0"):
        accuracy_from_frames(d1, None, clouds, plain, tmp_path / "c", grasp_samples=-1, **kw)


def test_a_p_grasp_decision_grades_a_trial_only_until_it_is_settled() -> None:
    """The decision "more than half of 16 draws graspable" is that of grading every draw of
    the same random stream, while the settled trials (a predicted mean far on either side of
    the boundary) stop being graded after 8 or 9 draws."""
    rng = np.random.default_rng(3)
    n = 200
    rows = pd.DataFrame({"trial_id": [f"t{i}" for i in range(n)]})
    for f, v in zip(STATE_FIELDS, (0.15, 0.0, 0.0, 0.1, 0.05, 0.05), strict=True):
        rows[f] = v
        rows[f"pe_{f}"] = rng.normal(0.0, 0.03, n) if f == "x" else 0.0
        rows[f"sd_{f}"] = 0.01 if f == "x" else 0.0
    graded: list[int] = []

    def front(r: pd.DataFrame, states: NDArray[np.float64]) -> NDArray[np.bool_]:
        graded.append(len(r))
        return states[:, 0] < 0.15

    got = sampled_graspable(rows, front, 16, seed=4)
    draws = np.random.default_rng([4, 20261216])
    before = rows[list(STATE_FIELDS)].to_numpy(dtype=float)
    mean = rows[[f"pe_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)
    sd = rows[[f"sd_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)
    votes = np.zeros(n)
    for _ in range(16):
        votes += (
            apply_difference(before, mean + sd * draws.standard_normal(mean.shape))[:, 0] < 0.15
        )
    assert (got == (votes / 16 > 0.5)).all() and 0.2 < got.mean() < 0.8
    assert sum(graded) < 16 * n * 0.7 and graded[0] == n
    # without a decision to settle, every draw is graded: the p_grasp estimate of each row
    graded.clear()
    full = grasp_votes(rows, front, 16, seed=4)
    assert (full == votes).all() and sum(graded) == 16 * n
    assert ((full > 0) & (full < 16)).any()  # rows near the boundary get fractions


def _another_analysis(reports: Path) -> None:
    """One analysis's results in ``reports``, so that ``write_report`` has something to report
    (a folder without any is refused) beside the section a test looks for."""
    (reports / "dataset").mkdir()
    (reports / "dataset" / "dataset.md").write_text("the dataset's figures\n")


@pytest.mark.parametrize(
    ("sub", "md", "body", "absent", "heading", "link"),
    [
        pytest.param(
            "accuracy-p_grasp",
            "accuracy.md",
            "# Grasp-prediction accuracy\n\n![Fig. 10](fig10_accuracy.png)\n",
            "predictive distribution",
            "## Grasp prediction from the predictive distribution (p_grasp)",
            "](scale/accuracy-p_grasp/fig10_accuracy.png)",
            id="p_grasp accuracy",
        ),
        pytest.param(
            "planning",
            "planning.md",
            "# Planning\n\n| a | b |\n\n![t1](strips/t1.png)\n",
            "The paper's plans (Table II",
            "## The paper's plans (Table II, Fig. 13) with the model trained at scale",
            "](scale/planning/strips/t1.png)",
            id="plans with the scale model",
        ),
        pytest.param(
            "spread",
            "spread.md",
            "# Spread\n\n![spread](spread.png)\n\n### Per object\n",
            "repeated trials",
            "## How much of an action's outcome its configuration decides (repeated",
            "](scale/spread/spread.png)",
            id="spread of repeated trials",
        ),
    ],
)
def test_report_md_has_an_optional_scale_section_where_it_was_produced(
    tmp_path: Path, sub: str, md: str, body: str, absent: str, heading: str, link: str
) -> None:
    """Three runs of `make scale` (or of a user: `evaluate accuracy --grasp-samples 16 --out-dir
    reports/scale/accuracy-p_grasp`) each get a section of REPORT.md, their figures' links
    re-rooted, and none where that run was not made: `evaluate plans` with the r10k model
    into `scale/planning`, `evaluate spread` into `scale/spread`."""
    _another_analysis(tmp_path)
    (tmp_path / "scale").mkdir()
    assert absent not in write_report(tmp_path).read_text()
    (tmp_path / "scale" / sub).mkdir()
    (tmp_path / "scale" / sub / md).write_text(body)
    text = write_report(tmp_path).read_text()
    assert heading in text
    assert link in text


def test_report_md_has_the_et_box_plans_on_d1_where_they_were_made(tmp_path: Path) -> None:
    """`make reproduce` also plans with et_box trained on D1 (`planning-et_box`): a headline
    row beside the paper's GP and a section; neither where that run was not made."""
    _another_analysis(tmp_path)
    assert "recommended et_box" not in write_report(tmp_path).read_text()
    sub = tmp_path / "planning-et_box"
    sub.mkdir()
    summary = {"success_open-loop": 8, "success_re-plan": 9, "d1_unrescuable": 11}
    (sub / "planning.json").write_text(json.dumps({**summary, "d1_recovered": 9}))
    (sub / "planning.md").write_text("# Planning\n\n![t1](strips/t1.png)\n")
    text = write_report(tmp_path).read_text()
    row = next(ln for ln in text.splitlines() if "with the recommended et_box" in ln)
    assert "8 / 9 of 10" in row and "D1 two-step recovery 9 of 11" in row
    assert "## Planning with the recommended model (et_box) trained on D1" in text
    assert "](planning-et_box/strips/t1.png)" in text


def test_report_md_has_the_parameterized_plans_where_they_were_made(tmp_path: Path) -> None:
    """`make params` also plans D2 with the parameterized planner (`params/planning`): a
    section of REPORT.md with its strips re-rooted; none where that run was not made."""
    heading = "## The paper's plans (Table II, Fig. 13) with parameterized actions"
    _another_analysis(tmp_path)
    (tmp_path / "params").mkdir()
    assert heading not in write_report(tmp_path).read_text()
    sub = tmp_path / "params" / "planning"
    sub.mkdir()
    (sub / "planning.md").write_text("# Planning\n\n![t10](strips/t10.png)\n")
    text = write_report(tmp_path).read_text()
    assert heading in text
    assert "](params/planning/strips/t10.png)" in text


def test_the_observed_state_is_judged_as_a_model_is_and_graded_once_a_trial(
    d1: pd.DataFrame, d2: pd.DataFrame, tmp_path: Path
) -> None:
    """``observed_state``: each held-out trial's before cloud is also judged at the state
    observed after the action, by the same grader as the models' predictions; each trial is
    graded that way once however many kinds and combinations test it, and every held-out row carries
    that predictor's accuracy on its trials (none for the training row)."""
    clouds = {str(r.trial_id): _cloud(r) for _, r in pd.concat([d1, d2]).iterrows()}
    kinds = ("linear", "et_box")
    plain, ev_plain = tmp_path / "plain", FrontEvaluator()
    accuracy_from_frames(d1, d2, clouds, ev_plain, plain, kinds=kinds)
    out, ev = tmp_path / "perfect", FrontEvaluator()
    res = accuracy_from_frames(d1, d2, clouds, ev, out, kinds=kinds, observed_state=True)
    tested = pd.concat([_labelled(d1), _labelled(d2)])
    assert len(ev.calls) - len(ev_plain.calls) == len(tested)  # once a trial
    detail = pd.read_csv(out / "fig10_predictions.csv")
    perfect = detail[detail.kind == "observed state"]
    grade = cloud_grasp_predictor(FrontEvaluator(), clouds)
    for row in res["table"]:
        combo = row["combination"]
        if "(training)" in combo:
            assert "observed_state_accuracy" not in row
            continue
        mine = perfect[perfect.combination == combo].set_index("trial_id")
        models = detail[(detail.combination == combo) & (detail.kind == row["kind"])]
        assert sorted(mine.index) == sorted(models.trial_id)  # the same trials as the models'
        src = tested.set_index("trial_id").loc[mine.index]
        after = src[[f"{f}_after" for f in STATE_FIELDS]].to_numpy(dtype=float)
        assert np.allclose(mine[[f"ps_{f}" for f in STATE_FIELDS]].to_numpy(), after)
        expected = grade(src.reset_index(), after)  # the grader of the models' predictions
        assert (mine.predicted_graspable.to_numpy() == expected).all()
        assert 0 < expected.sum() < len(expected)  # the state decides: some of each
        right = expected == mine.observed_graspable.to_numpy()
        assert row["observed_state_accuracy"] == round(float(right.mean()), 4)
    loo = next(r for r in res["table"] if r["combination"].startswith("leave one"))
    assert res["loo_observed_state_accuracy"] == loo["observed_state_accuracy"]
    assert "loo_observed_state_accuracy" not in json.loads((plain / "accuracy.json").read_text())
    md = (out / "accuracy.md").read_text()
    assert "observed s'" in md and "observed s'" not in (plain / "accuracy.md").read_text()


def test_report_md_headline_gives_the_observed_state_where_it_was_graded(tmp_path: Path) -> None:
    """The headline row of the leave-one-object-out accuracy carries the perfect state
    predictor's where `evaluate accuracy --observed-state` graded it, and only there."""
    (tmp_path / "accuracy").mkdir()
    row = {"combination": "leave one object out (D1)", "kind": "linear", "accuracy": 0.8}
    label = "grasp-prediction accuracy, leave one object out"
    plain = {"table": [row], "loo_accuracy": {"linear": 0.8}}
    for acc, expected in (
        (plain, "linear 80.0%"),
        (
            plain | {"loo_observed_state_accuracy": 0.961},
            "linear 80.0% (the observed state, a perfect state predictor: 96.1%)",
        ),
    ):
        (tmp_path / "accuracy" / "accuracy.json").write_text(json.dumps(acc))
        assert has_row(write_report(tmp_path).read_text(), label, "89%", expected)
