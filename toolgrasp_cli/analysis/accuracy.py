"""Grasp-prediction accuracy (paper Sec. IV-B2, Fig. 10).

For each held-out trial the *before* cloud is moved rigidly to the state the model predicts after
the action (Sec. III-G) and the grasp evaluator runs on it; the prediction is right when its
graspability matches the graspability observed after the real action (``graspable_after``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from toolgrasp_cli.analysis.markdown import markdown_table, percent
from toolgrasp_cli.analysis.paper import GRASP_ACCURACY_LOO
from toolgrasp_cli.crossval import (
    Split,
    calibration,
    cross_validated_predictions,
    grouped_kfold,
    leave_one_object_out,
    predicted_states,
    train_test,
)
from toolgrasp_cli.models import AFTER_FIELDS, KINDS
from toolgrasp_cli.progress import ProgressHook, step_counter, worker_count
from toolgrasp_cli.state import STATE_FIELDS, ObjectState

PAPER_LOO_ACCURACY = 0.89
"""Paper Sec. IV-B2: trained on four objects, tested on the fifth."""


GRADE_MIN_ROWS = 200
"""Rows a worker process must have to be worth starting (its start and the clouds shipped to
it cost a second or two; a row's grade costs a few milliseconds)."""
GRADE_BLOCK = 40
"""Rows that stay together in one worker: consecutive trials share a before cloud (one pose's
actions and repeats), so their grasp poses share the arm's memo."""


class CloudGrader:
    """The Fig. 10 hook: move each row's before cloud to its predicted state, and ask whether
    it has a grasp (:func:`~toolgrasp_cli.grasping.graspable_at_many`: the arm asked only
    until one is reachable). Called as ``grader(rows, states)`` -> bool (N,);
    :meth:`votes` grades several draws of each row at once.

    ``workers`` > 1: the rows are graded in that many worker processes (fewer when there are
    fewer than ``GRADE_MIN_ROWS`` rows each), each with its own arm and grasp evaluator built
    from ``evaluator``'s world, parameters and arm clearance; each starts from ``evaluator``'s
    memo of the arm's answers and hands back what it added (so that a later call, e.g. the
    next model kind's predictions of nearly the same states, finds them as a single process
    would). The answers are those of this process: a row's grade does not depend on which
    rows are graded with it, or where (the arm's answers are computed at quantised poses,
    whatever the memo holds; ``tests/test_spread.py``)."""

    def __init__(
        self, evaluator: Any, clouds: dict[str, NDArray[np.float32]], workers: int = 1
    ) -> None:
        if workers > 1 and getattr(evaluator, "arm", None) is None:
            raise ValueError("grading over workers needs a grasp evaluator with an arm")
        self.evaluator = evaluator
        self.clouds = clouds
        self.workers = max(1, int(workers))

    def __call__(self, rows: pd.DataFrame, states: NDArray[np.float64]) -> NDArray[np.bool_]:
        return self.votes(rows, np.asarray(states, dtype=float)[None]) > 0

    def here(self, rows: pd.DataFrame, states: NDArray[np.float64]) -> NDArray[np.bool_]:
        """The grades of ``rows`` at ``states`` (N, 6), in this process."""
        from toolgrasp_cli.grasping import graspable_at_many

        out = np.zeros(len(rows), dtype=bool)
        before = rows[list(STATE_FIELDS)].to_numpy(dtype=float)
        where, moves = [], []
        for i, (tid, s0, s1) in enumerate(zip(rows["trial_id"], before, states, strict=True)):
            cloud = self.clouds.get(str(tid))
            if cloud is None or len(cloud) == 0 or not np.all(np.isfinite(s1)):
                continue
            where.append(i)
            moves.append((cloud, ObjectState.from_array(s0), ObjectState.from_array(s1)))
        for i, ok in zip(where, graspable_at_many(self.evaluator, moves), strict=True):
            out[i] = ok
        return out

    def votes(
        self, rows: pd.DataFrame, draws: NDArray[np.float64], need: int | None = None
    ) -> NDArray[np.int64]:
        """How many of each row's states ``draws`` (S, N, 6) have a grasp (N,); with ``need``,
        a row is graded only until it has ``need`` votes or can no longer reach them."""
        n_workers = min(self.workers, len(rows) // GRADE_MIN_ROWS)
        if n_workers <= 1:
            return count_votes(rows, draws, self.here, need)
        from joblib import Parallel, delayed

        blocks = np.array_split(np.arange(len(rows)), -(-len(rows) // GRADE_BLOCK))
        parts = [np.concatenate(blocks[w::n_workers]) for w in range(n_workers)]
        ev = self.evaluator
        memo = dict(ev.reach_memo)
        cols = ["trial_id", *STATE_FIELDS]
        tasks = []
        for idx in parts:
            sub = rows.iloc[idx][cols].reset_index(drop=True)
            clouds = {t: self.clouds[t] for t in map(str, sub["trial_id"]) if t in self.clouds}
            tasks.append(
                delayed(_grade_part)(
                    ev.world, ev.params, ev.arm.margin, memo, clouds, sub, draws[:, idx], need
                )
            )
        out = np.zeros(len(rows), dtype=np.int64)
        done = Parallel(n_jobs=n_workers, backend="loky")(tasks)
        for idx, (got, learned) in zip(parts, done, strict=True):
            out[idx] = got
            ev.remember(learned)
        return out


def _grade_part(
    world: Any,
    params: Any,
    margin: float,
    memo: dict[tuple[int, ...], Any],
    clouds: dict[str, NDArray[np.float32]],
    rows: pd.DataFrame,
    draws: NDArray[np.float64],
    need: int | None,
) -> tuple[NDArray[np.int64], dict[tuple[int, ...], Any]]:
    """A worker's share of :meth:`CloudGrader.votes`, with an arm (of the caller's clearance
    ``margin``) and evaluator of its own that start from ``memo``; returns the votes and the
    arm's answers it added to the memo."""
    from toolgrasp_cli.grasping import GraspEvaluator
    from toolgrasp_cli.world.robot import ArmModel

    with ArmModel(world, margin=margin) as arm:
        ev = GraspEvaluator(world, arm, params=params)
        ev.remember(memo)
        votes = count_votes(rows, draws, CloudGrader(ev, clouds).here, need)
        return votes, {k: r for k, r in ev.reach_memo.items() if k not in memo}


def count_votes(
    rows: pd.DataFrame,
    draws: NDArray[np.float64],
    predict: Callable[..., NDArray[np.bool_]],
    need: int | None = None,
) -> NDArray[np.int64]:
    """How many of each row's states ``draws`` (S, N, 6) ``predict`` finds graspable (N,),
    one draw of every open row at a time; with ``need``, a row is open only while it has fewer
    than ``need`` votes and enough draws left to reach them."""
    samples = len(draws)
    votes = np.zeros(len(rows), dtype=np.int64)
    for k in range(samples):
        if need is None:
            open_ = np.arange(len(rows))
        else:
            open_ = np.flatnonzero((votes < need) & (votes + samples - k >= need))
        if len(open_) == 0:
            break
        votes[open_] += predict(rows.iloc[open_], draws[k, open_])
    return votes


def cloud_grasp_predictor(
    evaluator: Any, clouds: dict[str, NDArray[np.float32]], workers: int = 1
) -> CloudGrader:
    """The Fig. 10 hook of ``evaluator`` on ``clouds`` (by trial id): :class:`CloudGrader`."""
    return CloudGrader(evaluator, clouds, workers)


def evaluated(cv: pd.DataFrame, predict: Callable[..., NDArray[np.bool_]]) -> pd.DataFrame:
    """The predicted rows of ``cv`` that carry a grasp label, with ``predicted_graspable`` (by
    ``predict`` at each row's predicted state) and ``observed_graspable`` beside them."""
    rows = cv[cv["predicted"].astype(bool) & cv["graspable_after"].notna()].copy()
    rows["predicted_graspable"] = predict(rows, predicted_states(rows))
    rows["observed_graspable"] = rows["graspable_after"].astype(bool)
    return rows


class ObservedState:
    """The perfect state predictor of a combination's trials: each before cloud moved to the
    state the camera observed after the action and graded as a model's prediction is
    (:func:`evaluated`). Its accuracy is what the rigid move of the before cloud and the grasp
    boundary cost by themselves, the reference for every model's. Each trial is graded once,
    whichever kinds ask for it (the kinds of a combination predict the same trials)."""

    def __init__(
        self, predict: Callable[..., NDArray[np.bool_]], trials: Sequence[pd.DataFrame]
    ) -> None:
        """``trials``: the trial tables the rows come from (their after states, by trial id)."""
        self.predict = predict
        after = pd.concat([t.set_index("trial_id")[list(AFTER_FIELDS)] for t in trials])
        self._after = after[~after.index.duplicated()]
        self._graspable: dict[str, bool] = {}

    def accuracy(self, rows: pd.DataFrame) -> tuple[float, pd.DataFrame]:
        """The perfect state predictor's accuracy on the trials of ``rows`` (an
        :func:`evaluated` frame), and those rows judged by it."""
        after = self._after.loc[rows["trial_id"]].to_numpy(dtype=float)
        todo = ~rows["trial_id"].isin(self._graspable).to_numpy()
        if todo.any():
            got = self.predict(rows[todo], after[todo])
            self._graspable.update(zip(rows["trial_id"][todo], map(bool, got), strict=True))
        judged = rows.assign(predicted_graspable=rows["trial_id"].map(self._graspable))
        for i, f in enumerate(STATE_FIELDS):  # its prediction: s' itself, without a spread
            judged[f"ps_{f}"] = after[:, i]
            judged[f"sd_{f}"] = np.nan
        judged["confidence"] = np.nan
        right = judged["predicted_graspable"].to_numpy(bool) == judged["observed_graspable"]
        return (round(float(right.mean()), 4) if len(judged) else float("nan")), judged


OBSERVED_STATE_KIND = "observed state"
"""The kind of the perfect state predictor's rows in ``fig10_predictions.csv``."""

P_GRASP_DECISION = 0.5
"""With grasp samples, a trial is predicted graspable when more than half of the states drawn
from the predictive distribution are (the more likely outcome; not tuned)."""


def sampled_graspable(
    rows: pd.DataFrame,
    predict: Callable[..., NDArray[np.bool_]],
    samples: int,
    seed: int = 0,
    decision: float = P_GRASP_DECISION,
) -> NDArray[np.bool_]:
    """Whether more than ``decision`` of ``samples`` states drawn from each row's predictive
    distribution (the effect from ``N(pe, sd^2)`` per output, as the planner's ``p_grasp`` draws
    it) are graspable by ``predict``: the ``p_grasp`` decision of a one-step plan (N,).

    Every row's draws are made (the same random stream as grading them all), but a row is
    graded only until its decision is settled: once more than ``decision`` of all its samples
    have a grasp, or so many have none that the rest cannot lift it above. Why: each grade is the
    grasp pipeline on a moved cloud, and most trials are settled after half their samples.
    """
    need = math.floor(decision * samples) + 1  # votes that make "more than decision"
    return grasp_votes(rows, predict, samples, seed, need=need) >= need


def grasp_votes(
    rows: pd.DataFrame,
    predict: Callable[..., NDArray[np.bool_]],
    samples: int,
    seed: int = 0,
    *,
    need: int | None = None,
) -> NDArray[np.int64]:
    """How many of ``samples`` states drawn from each row's predictive distribution are
    graspable by ``predict`` (N,): ``votes / samples`` is the row's ``p_grasp`` estimate.
    With ``need``, a row is graded only until it has ``need`` votes or can no longer reach
    them (:func:`sampled_graspable`); the draws are the same either way."""
    from toolgrasp_cli.state import apply_difference

    before = rows[list(STATE_FIELDS)].to_numpy(dtype=float)
    mean = rows[[f"pe_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)
    sd = rows[[f"sd_{f}" for f in STATE_FIELDS]].to_numpy(dtype=float)
    rng = np.random.default_rng([seed, 20261216])
    draws = np.empty((samples, *mean.shape))
    for k in range(samples):
        draws[k] = apply_difference(before, mean + sd * rng.standard_normal(mean.shape))
    draws[:, :, 3:] = np.maximum(draws[:, :, 3:], 1e-3)  # as the planner's samples
    if isinstance(predict, CloudGrader):
        return predict.votes(rows, draws, need)
    return count_votes(rows, draws, predict, need)


def accuracy_row(
    train: pd.DataFrame,
    test: pd.DataFrame,
    kind: str,
    predict: Callable[..., NDArray[np.bool_]],
    seed: int = 0,
    n_jobs: int = 1,
) -> dict[str, Any]:
    """One summary row: ``kind`` trained on ``train``, grasp prediction judged on ``test``
    (``n_jobs``: joblib workers of each fit, as :class:`~toolgrasp_cli.models.ActionModel`)."""
    cv = cross_validated_predictions(kind, train_test(train, test), seed, n_jobs=n_jobs)
    return _summary(evaluated(cv, predict), f"train {_name(train)} / test {_name(test)}", kind)


def _summary(rows: pd.DataFrame, combo: str, kind: str) -> dict[str, Any]:
    p, o = rows["predicted_graspable"].to_numpy(), rows["observed_graspable"].to_numpy()
    n = len(rows)
    return {
        "combination": combo,
        "kind": kind,
        "n": n,
        "accuracy": round(float((p == o).mean()), 4) if n else float("nan"),
        "tp": int((p & o).sum()),
        "fp": int((p & ~o).sum()),
        "fn": int((~p & o).sum()),
        "tn": int((~p & ~o).sum()),
        # None where undefined (nothing predicted / observed graspable): JSON has no NaN.
        "precision": round(float((p & o).sum() / p.sum()), 4) if p.sum() else None,
        "recall": round(float((p & o).sum() / o.sum()), 4) if o.sum() else None,
        "baseline_same_as_before": round(
            float((rows["graspable"].astype(bool).to_numpy() == o).mean()), 4
        )
        if n
        else float("nan"),
    }


IN_SAMPLE_MAX_TRIALS = 2000
"""Above this many training trials, the in-sample and 5-fold rows are left out: on large
random-configuration data the held-out rows (test set, leave one object out) say the same and
the grasp evaluations of the extra rows would cost minutes."""


def _name(df: pd.DataFrame) -> str:
    return "+".join(sorted(str(d).upper() for d in df["dataset"].unique())) or "?"


def accuracy_from_frames(
    train: pd.DataFrame,
    test: pd.DataFrame | None,
    clouds: dict[str, NDArray[np.float32]],
    evaluator: Any,
    out_dir: Path,
    *,
    kinds: Sequence[str] = KINDS,
    leave_one_object_out_only: bool = False,
    seed: int = 0,
    grasp_samples: int = 0,
    n_jobs: int = 1,
    cache_dir: Path | None = None,
    on_progress: ProgressHook | None = None,
    workers: int = 1,
    observed_state: bool = False,
) -> dict[str, Any]:
    """Fig. 10 over train/test combinations for every model kind, with precision, recall, the
    'no change' baseline and the calibration of the predicted uncertainty; writes PNG, CSV and
    markdown into ``out_dir``. ``observed_state``: every held-out row also gets the accuracy of
    the perfect state predictor on its trials (:class:`ObservedState`), and
    ``fig10_predictions.csv`` that predictor's judgement of each trial (kind
    ``observed state``). ``grasp_samples`` > 0: each kind also gets a row
    ``<kind> p_grasp``, graspable where more than half of that many states drawn from the
    predictive distribution are (:func:`sampled_graspable`). ``n_jobs``: joblib workers of
    each fit (the (action, output) regressions side by side; the predictions do not depend
    on it). ``workers``: processes that grade the predicted states (:class:`CloudGrader`;
    the grades do not depend on it). ``cache_dir``: as
    :func:`~toolgrasp_cli.crossval.cross_validated_predictions`.
    ``on_progress(done, total)``: after each fitted split of each kind, and after the grasp
    predictions of each combination and kind."""
    if grasp_samples < 0:
        raise ValueError(f"grasp_samples must be >= 0, got {grasp_samples}")
    out_dir.mkdir(parents=True, exist_ok=True)
    a = _name(train)
    combos: list[tuple[str, Callable[[], Iterable[Split]]]] = []
    if not leave_one_object_out_only and len(train) <= IN_SAMPLE_MAX_TRIALS:
        combos.append((f"train {a} / test {a} (training)", lambda: [(a, train, train)]))
        combos.append((f"{a} grouped 5-fold CV", lambda: grouped_kfold(train, 5, seed)))
    if not leave_one_object_out_only and test is not None:
        combos.append((f"train {a} / test {_name(test)}", lambda: train_test(train, test)))
    combos.append((f"leave one object out ({a})", lambda: leave_one_object_out(train)))
    predict = cloud_grasp_predictor(evaluator, clouds, workers)
    perfect = (
        ObservedState(predict, [train] if test is None else [train, test])
        if observed_state
        else None
    )
    split_lists = [(combo, list(splits())) for combo, splits in combos]
    n_splits = sum(len(these) for _, these in split_lists)
    step = step_counter((n_splits + len(split_lists)) * len(kinds), on_progress)
    rows, details, calib = [], [], []
    for combo, these in split_lists:
        for kind in kinds:
            cv = cross_validated_predictions(
                kind, these, seed, n_jobs=n_jobs, on_split=step, cache_dir=cache_dir
            )
            ev = evaluated(cv, predict)
            step()
            ev["combination"], ev["kind"] = combo, kind
            details.append(ev)
            rows.append(_summary(ev, combo, kind))
            if perfect is not None and "(training)" not in combo:
                rows[-1]["observed_state_accuracy"], judged = perfect.accuracy(ev)
                if kind == kinds[0]:
                    details.append(judged.assign(kind=OBSERVED_STATE_KIND))
            if "(training)" not in combo:
                calib.append(calibration(cv).assign(combination=combo))
            if grasp_samples:
                sampled = ev.assign(
                    predicted_graspable=sampled_graspable(ev, predict, grasp_samples, seed),
                    kind=f"{kind} p_grasp",
                )
                details.append(sampled)
                rows.append(_summary(sampled, combo, f"{kind} p_grasp"))
                if "observed_state_accuracy" in rows[-2]:
                    rows[-1]["observed_state_accuracy"] = rows[-2]["observed_state_accuracy"]
    table = pd.DataFrame(rows)
    table.to_csv(out_dir / "fig10_accuracy.csv", index=False)
    cal = pd.concat(calib, ignore_index=True) if calib else pd.DataFrame()
    cal.to_csv(out_dir / "calibration.csv", index=False)
    detail = pd.concat(details, ignore_index=True) if details else pd.DataFrame()
    keep = [
        "combination",
        "kind",
        "fold",
        "trial_id",
        "object",
        "action",
        "graspable",
        "observed_graspable",
        "predicted_graspable",
        "confidence",
        *(f"ps_{f}" for f in STATE_FIELDS),
        *(f"sd_{f}" for f in STATE_FIELDS),
    ]
    detail[[c for c in keep if c in detail]].to_csv(out_dir / "fig10_predictions.csv", index=False)
    _figure(table, out_dir / "fig10_accuracy.png")
    loo = table[table.combination.str.startswith("leave one object out")]
    result = {
        "table": rows,
        "loo_accuracy": {r.kind: r.accuracy for r in loo.itertuples()},
        "paper_loo_accuracy": PAPER_LOO_ACCURACY,
        "calibration": cal.to_dict("records"),
    }
    if perfect is not None and len(loo):  # the same for every kind of the combination
        result["loo_observed_state_accuracy"] = float(loo.observed_state_accuracy.iloc[0])
    (out_dir / "accuracy.json").write_text(json.dumps(result, indent=1))
    (out_dir / "accuracy.md").write_text(_markdown(table, cal))
    return result


def _figure(table: pd.DataFrame, path: Path) -> None:
    combos = list(dict.fromkeys(table.combination))
    kinds = list(dict.fromkeys(table.kind))
    fig, ax = plt.subplots(figsize=(max(6, 2.4 * len(combos)), 4))
    x = np.arange(len(combos))
    width = 0.8 / max(1, len(kinds))
    for i, k in enumerate(kinds):
        vals = [
            float(table[(table.combination == c) & (table.kind == k)].accuracy.iloc[0]) * 100
            for c in combos
        ]
        ax.bar(x + (i - (len(kinds) - 1) / 2) * width, vals, width, label=k)
    if "observed_state_accuracy" in table:
        perfect = [table[table.combination == c].observed_state_accuracy.iloc[0] for c in combos]
        shown = [(xi, float(v) * 100) for xi, v in zip(x, perfect, strict=True) if pd.notna(v)]
        if shown:
            ax.hlines(
                [v for _, v in shown],
                [xi - 0.45 for xi, _ in shown],
                [xi + 0.45 for xi, _ in shown],
                color="k",
                lw=2,
                label="observed s' (perfect state predictor)",
            )
    ax.axhline(
        PAPER_LOO_ACCURACY * 100, color="k", ls="--", lw=1, label="paper, leave one object out"
    )
    ax.set_xticks(x, [c.replace(" / ", "\n") for c in combos], fontsize=8)
    ax.set_ylabel("grasp-prediction accuracy (%)")
    ax.set_ylim(0, 100)
    ax.set_title("Fig. 10: predicted vs observed graspability after the action")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


_ACCURACY_COLUMNS = (
    "combination", "model", "n", "accuracy", "paper", "baseline", "precision", "recall",
    "TP", "FP", "FN", "TN",
)  # fmt: skip
_CALIBRATION_COLUMNS = (
    "combination", "model", "within 1 sd", "within 2 sd", "median abs(error)/sd",
)  # fmt: skip


def _markdown(table: pd.DataFrame, cal: pd.DataFrame) -> str:
    perfect = "observed_state_accuracy" in table
    lines = [
        "# Grasp-prediction accuracy (paper Sec. IV-B2, Fig. 10)\n",
        "The before cloud of each held-out ok trial is moved rigidly to the predicted state and "
        "the grasp evaluator decides graspability; it is compared with the graspability observed "
        "after the real action. `baseline` is the accuracy of predicting 'no change' "
        "(graspable after = graspable before); precision and recall are those of 'graspable'. "
        f"Paper: {GRASP_ACCURACY_LOO.value:g}% leave-one-object-out.\n",
        *(
            [
                "`observed s'` is the accuracy, on the same trials, of a perfect state "
                "predictor: the before cloud moved to the state the camera observed after the "
                "action and judged the same way. What separates it from 100% is the cost of "
                "the rigid move and of the grasp boundary, and what separates a model from it is "
                "the model's own error.\n"
            ]
            if perfect
            else []
        ),
        "![Fig. 10](fig10_accuracy.png)\n",
    ]
    rows = [
        (
            r.combination,
            r.kind,
            r.n,
            f"{r.accuracy:.1%}",
            # the paper's D1 number
            f"{GRASP_ACCURACY_LOO.value:g}%"
            if str(r.combination) == "leave one object out (D1)"
            else "",
            f"{r.baseline_same_as_before:.1%}",
            *([percent(getattr(r, "observed_state_accuracy", None))] if perfect else []),
            percent(r.precision),
            percent(r.recall),
            r.tp,
            r.fp,
            r.fn,
            r.tn,
        )
        for r in table.itertuples()
    ]
    columns = list(_ACCURACY_COLUMNS)
    if perfect:
        columns.insert(columns.index("baseline") + 1, "observed s'")
    lines.append(markdown_table(rows, columns))
    if len(cal):
        lines += [
            "\n## Calibration of the predicted uncertainty\n",
            "Share of held-out effect errors within 1 and 2 predictive standard deviations "
            "(observation noise included), over the six outputs (min-max); a calibrated Gaussian "
            "gives 68.3% and 95.4%.\n",
        ]
        spans = [
            (
                combo,
                kind,
                f"{g.within_1sd.min():.1%}-{g.within_1sd.max():.1%}",
                f"{g.within_2sd.min():.1%}-{g.within_2sd.max():.1%}",
                f"{g.median_z.min():.2f}-{g.median_z.max():.2f}",
            )
            for (combo, kind), g in cal.groupby(["combination", "kind"], sort=False)
        ]
        lines.append(markdown_table(spans, _CALIBRATION_COLUMNS))
    return "\n".join(lines) + "\n"


def run_accuracy(
    train_paths: Sequence[Path],
    test_paths: Sequence[Path],
    out_dir: Path,
    *,
    config_dir: Path = Path("configs"),
    kinds: Sequence[str] = KINDS,
    leave_one_object_out_only: bool = False,
    seed: int = 0,
    grasp_samples: int = 0,
    n_jobs: int = -1,
    cache_dir: Path | None = None,
    on_progress: ProgressHook | None = None,
    workers: int | None = None,
    observed_state: bool = False,
) -> dict[str, Any]:
    """CLI entry: load datasets and clouds, build the evaluator with the arm, run Fig. 10 (the
    fits on every core by default, as ``evaluate errors``; the grading in ``workers``
    processes, 0 or None: one a core; ``observed_state``: as :func:`accuracy_from_frames`)."""
    from toolgrasp_cli.config import load_config
    from toolgrasp_cli.dataset.table import load_trials_and_clouds, require_grasp_labels
    from toolgrasp_cli.grasping import GraspEvaluator
    from toolgrasp_cli.world.robot import ArmModel

    cfg = load_config(config_dir)
    train, clouds = load_trials_and_clouds(list(train_paths))
    require_grasp_labels(train, ", ".join(map(str, train_paths)), "evaluate accuracy")
    test = None
    if test_paths:
        test, test_clouds = load_trials_and_clouds(list(test_paths))
        require_grasp_labels(test, ", ".join(map(str, test_paths)), "evaluate accuracy")
        clouds.update(test_clouds)  # (a test file's cloud wins, as it always did)
    with ArmModel(cfg.world) as arm:
        evaluator = GraspEvaluator(cfg.world, arm)
        return accuracy_from_frames(
            train,
            test,
            clouds,
            evaluator,
            out_dir,
            kinds=kinds,
            leave_one_object_out_only=leave_one_object_out_only,
            seed=seed,
            grasp_samples=grasp_samples,
            n_jobs=n_jobs,
            cache_dir=cache_dir,
            on_progress=on_progress,
            workers=worker_count(workers),
            observed_state=observed_state,
        )
