"""``reports/REPORT.md``: every reproduced figure and table of the paper, its numbers beside ours,
and where and why they differ. Assembled from what the analyses wrote (their JSON and markdown)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from toolgrasp_cli.analysis import paper as P
from toolgrasp_cli.analysis.markdown import markdown_table


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _pct(d: dict[str, Any]) -> str:
    return f"{d['fraction']:.1%} ({d['count']}/{d['total']})"


def _per_object(counts: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in counts.items() if k != "total")


def _paper(f: P.PaperFraction) -> str:
    """A fraction as the paper prints it: ``48.5% (291/600)``."""
    return f"{f.percent:g}% ({f.count}/{f.total})"


def _section(title: str, rel: str, reports: Path) -> str:
    path = reports / rel
    if not path.is_file():
        return f"\n## {title}\n\n(not produced: `{rel}` is missing)\n"
    body = path.read_text()
    # Re-root relative links (figures) into the sub-directory, drop the sub-report's own title.
    folder = Path(rel).parent.as_posix()
    lines = [ln for ln in body.splitlines() if not ln.startswith("# ")]
    text = "\n".join(lines).replace("](", f"]({folder}/").replace(f"]({folder}/http", "](http")
    return f"\n## {title}\n\nFrom [`{rel}`]({rel}).\n{text}\n"


def write_report(reports: Path) -> Path:
    """Write ``REPORT.md`` in ``reports`` and return its path. A folder that does not exist, or
    holds no analysis's results, is refused (``FileNotFoundError``, one line): a report of
    empty tables would still say its numbers came from this run."""
    if not reports.is_dir():
        raise FileNotFoundError(
            f"{reports}: no such reports folder (the evaluate commands write into it; make "
            "reproduce runs them all)"
        )
    if not any(p.is_file() for p in reports.glob("*/**/*")):  # what the analyses write
        raise FileNotFoundError(
            f"{reports}: no analysis results in it (toolgrasp evaluate ... --out-dir "
            f"{reports}/<analysis> writes them; make reproduce runs them all)"
        )
    ds = _load(reports / "dataset" / "dataset.json")
    acc = _load(reports / "accuracy" / "accuracy.json")
    plan = _load(reports / "planning" / "planning.json")
    reg = _load(reports / "errors" / "regression.json")
    rescue = _load(reports / "rescue" / "summary.json")
    plan_et = _load(reports / "planning-et_box" / "planning.json")
    head = [
        "# toolgrasp: reproduction of Elliott, Valente and Cakmak in simulation\n",
        f"Generated {time.strftime('%Y-%m-%d %H:%M')} by `make reproduce` from real simulated "
        "physics (PyBullet): every number below comes from trials collected in this run.\n",
        "## Headline numbers: paper vs ours\n",
    ]
    rows: list[tuple[str, str, str]] = []
    none = P.D1_CONFIGURATIONS_WITHOUT_ONE_STEP_RESCUE
    lin = P.LINEAR_D1_ERROR
    lo_hi = P.FIG12["two_step_plans_with_grasp_range"]
    assert isinstance(lo_hi, tuple)
    recovered = P.TWO_STEP_RECOVERY_D1["recovered"]
    assert isinstance(recovered, P.PaperFraction)
    if ds:
        rows += [
            (
                "D1 trials starting graspable",
                _paper(P.D1_START_GRASPABLE),
                _pct(ds["start_graspable"]["over_all"]),
            ),
            (
                "D1 ungraspable starts made graspable by one action",
                _paper(P.D1_RESCUED),
                f"{_pct(ds['rescued']['over_all'])} over all, "
                f"{_pct(ds['rescued']['over_ok'])} over executed",
            ),
            (
                "D1 trials graspable -> not graspable",
                _paper(P.D1_DESTROYED),
                _pct(ds["destroyed"]["over_all"]),
            ),
            (
                "D1 configurations no single action rescues",
                f"{none['total']} ("
                + ", ".join(
                    f"{k.replace('_', ' ')} {v}" for k, v in none.items() if k != "total" and v
                )
                + ")",
                f"{ds['unrescuable']['total']} ({_per_object(ds['unrescuable'])})",
            ),
            (
                "D1 trials whose action was unavailable (not executed)",
                str(P.D1_UNAVAILABLE.count),
                f"{ds['status'].get('unavailable', 0)} of {ds['n_trials']}",
            ),
        ]
    if reg:
        mae = reg.get("mae", {})
        for analysis, label in (
            ("train_d1", "D1 training error"),
            ("cv_d1", "D1 held-out (grouped CV) error"),
            ("d1_d2", "D1 -> D2 error"),
        ):
            if analysis in mae:
                cells = []
                for kind in ("linear", "gp", "et_box"):
                    m = mae[analysis].get(kind)
                    if m:
                        cells.append(
                            f"{kind}: x {m['x'][0]:.0f} mm, y {m['y'][0]:.0f} mm, "
                            f"theta {m['theta'][0]:.1f} deg"
                        )
                paper = (
                    f"linear about {lin['x'].value:g} mm in x, y and {lin['theta'].value:g} "
                    "deg; GP very small"
                    if "training" in label
                    else "GP larger than linear (over-fitting)"
                    if "D2" in label
                    else "(not reported)"
                )
                rows.append((label, paper, "; ".join(cells)))
    if acc:
        loo = ", ".join(f"{k} {v:.1%}" for k, v in acc["loo_accuracy"].items())
        perfect = acc.get("loo_observed_state_accuracy")  # where --observed-state graded it
        if perfect is not None:
            loo += f" (the observed state, a perfect state predictor: {perfect:.1%})"
        paper_loo = f"{P.GRASP_ACCURACY_LOO.value:g}%"
        rows.append(("grasp-prediction accuracy, leave one object out", paper_loo, loo))
    if plan:
        rows.append(
            (
                "D2 configurations without a one-step plan with a grasp",
                f"{P.FIG12['without_one_step_plan_with_grasp']} of {P.FIG12['configurations']}",
                f"{plan['d2_without_one_step_plan']} of 10",
            )
        )
        two = plan["d2_two_step_plans_with_grasp"]
        rows.append(
            (
                "D2 two-step plans with a predicted grasp",
                f"{lo_hi[0]} to {lo_hi[1]} of {P.FIG12['two_step_candidates']}",
                f"{min(two)} to {max(two)}",
            )
        )
        if "success_open-loop" in plan:
            rows.append(
                (
                    "executed u-plans ending in a grasp (open-loop / re-planning)",
                    f"{P.EXECUTION['succeeded_first_try']} / "
                    f"{P.EXECUTION['succeeded_with_replanning']} of "
                    f"{P.EXECUTION['plans_executed']}",
                    f"{plan['success_open-loop']} / {plan['success_re-plan']} of 10",
                )
            )
        if "d1_unrescuable" in plan:
            rows.append(
                (
                    "D1 unrescuable configurations recovered by two-step plans",
                    f"{recovered.count} of {recovered.total}",
                    f"{plan['d1_recovered']} of {plan['d1_unrescuable']}",
                )
            )
    if plan_et and "success_open-loop" in plan_et:
        rows.append(
            (
                "executed u-plans (open-loop / re-planning) with the recommended et_box "
                "trained on D1, not the paper's model",
                "-",
                f"{plan_et['success_open-loop']} / {plan_et['success_re-plan']} of 10"
                + (
                    f"; D1 two-step recovery {plan_et['d1_recovered']} of "
                    f"{plan_et['d1_unrescuable']}"
                    if "d1_unrescuable" in plan_et
                    else ""
                ),
            )
        )
    if rescue:
        from toolgrasp_cli.rescue import RANDOM_SEEDS  # what the random baseline averages over

        ratio = rescue.get("planner_over_oracle")
        rows.append(
            (
                "drawn configurations off the grids rescued, planner / oracle (not in the paper)",
                "-",
                f"{rescue['planner_rescued']} / {rescue['oracle_rescued']} of "
                f"{rescue['ungraspable']} ungraspable ({'n/a' if ratio is None else f'{ratio:.0%}'}); "
                f"always a8 {rescue['a8_rescued']}, one random action "
                f"{rescue['random_rescued']:.1f} (mean of {RANDOM_SEEDS} seeds)",
            )
        )
    head.append(markdown_table(rows, ["analysis", "paper", "ours"]))
    parts = ["\n".join(head) + "\n"]
    if (reports / "world" / "world.png").is_file():
        parts.append(
            "## The world\n\nThe PR2 in front of the shelf cell, holding the tool where it first "
            "touches the object in a push and in a pull (the paper's Figs. 1 and 3; rendered "
            "from the simulation by `toolgrasp evaluate world`).\n\n![the world](world/world.png)\n"
        )
    parts.append(DISCUSSION)
    parts.append(
        _section("Dataset characterization (Sec. IV-A, Figs. 5, 6)", "dataset/dataset.md", reports)
    )
    parts.append(
        _section(
            "Regression errors (Sec. IV-B1, Figs. 7, 8, 9)", "errors/regression_errors.md", reports
        )
    )
    parts.append(
        _section("Grasp-prediction accuracy (Sec. IV-B2, Fig. 10)", "accuracy/accuracy.md", reports)
    )
    parts.append(
        _section("Planning (Sec. IV-C, Table II, Figs. 12, 13)", "planning/planning.md", reports)
    )
    if (reports / "planning-et_box" / "planning.md").is_file():
        parts.append(
            _section(
                "Planning with the recommended model (et_box) trained on D1",
                "planning-et_box/planning.md",
                reports,
            )
        )
    parts.append(
        _section(
            "Rescue benchmark: the planner against a simulation oracle", "rescue/rescue.md", reports
        )
    )
    if (reports / "scale").is_dir():
        parts.append(
            _section(
                "Learning at scale: random-configuration data (beyond the paper)",
                "scale/accuracy/accuracy.md",
                reports,
            )
        )
        if (reports / "scale" / "accuracy-p_grasp" / "accuracy.md").is_file():
            parts.append(
                _section(
                    "Grasp prediction from the predictive distribution (p_grasp)",
                    "scale/accuracy-p_grasp/accuracy.md",
                    reports,
                )
            )
        parts.append(
            _section("Rescue with the model trained at scale", "scale/rescue/rescue.md", reports)
        )
        parts.append(
            _section(
                "Rescue with the model trained at scale, ranked by p_grasp",
                "scale/rescue-p_grasp/rescue.md",
                reports,
            )
        )
        if (reports / "scale" / "planning" / "planning.md").is_file():
            parts.append(
                _section(
                    "The paper's plans (Table II, Fig. 13) with the model trained at scale",
                    "scale/planning/planning.md",
                    reports,
                )
            )
        parts.append(_section("Learning curve", "scale/learning-curve/learning_curve.md", reports))
        if (reports / "scale" / "spread" / "spread.md").is_file():
            parts.append(
                _section(
                    "How much of an action's outcome its configuration decides (repeated trials)",
                    "scale/spread/spread.md",
                    reports,
                )
            )
    if (reports / "params").is_dir():
        parts.append(
            _section(
                "Parameterized actions (beyond the paper, its Sec. V extension)",
                "params/parameters.md",
                reports,
            )
        )
        parts.append(
            _section(
                "Accuracy of the parameterized model (leave one object out)",
                "params/accuracy/accuracy.md",
                reports,
            )
        )
        parts.append(
            _section(
                "Rescue with parameterized actions: chosen parameters against fixed ones",
                "params/rescue/rescue.md",
                reports,
            )
        )
        if (reports / "params" / "rescue-p_grasp").is_dir():
            parts.append(
                _section(
                    "Rescue with parameterized actions, ranked by p_grasp",
                    "params/rescue-p_grasp/rescue.md",
                    reports,
                )
            )
        if (reports / "params" / "planning" / "planning.md").is_file():
            parts.append(
                _section(
                    "The paper's plans (Table II, Fig. 13) with parameterized actions",
                    "params/planning/planning.md",
                    reports,
                )
            )
    path = reports / "REPORT.md"
    path.write_text("\n".join(parts))
    return path


DISCUSSION = """
## Where and why we differ from the paper

- **The robot** is the paper's kind, a PR2-class torso, 7-DOF arm and slim parallel gripper
  (8 cm opening, fingers 16.9 cm across at that opening, palm 4.85 cm thick), but generated by
  toolgrasp from published dimensions as boxes and cylinders, with parallel jaws instead of the
  PR2's linkage fingers (docs/robot-pr2.md). It stands 62 cm in front of the shelf and 28 cm to
  the left of the cell's axis, torso at 10 cm, so that its right arm can fold for tool poses at
  the front and still reach deep, low grasps (docs/design.md, "Robot").
- **Unavailable actions.** The paper's robot executed all 600 D1 trials. Ours checks every tool
  path against the shelf with the arm holding the tool (IK and collisions at the key poses, the
  tool swept between them). Where the action's own path is blocked, it is fitted first, as
  little as it needs: a push turns its tool about the tip towards the shelf's axis (the hand
  trails the tool by 13-31 cm along its axis, and a box turned 45 degrees points it into a
  wall), a pull levels its tool (the hand behind a pitched tool meets the ceiling above the 19
  cm pouch) and presses nearer the cell's middle beside a wall (docs/design.md, "Fitting a
  tool path to the cell"). What is still unavailable is almost all side pushes beside a wall:
  no room for the tool itself, or the hand still at the wall after every fit. Rates are
  reported over all trials (an unavailable action leaves the object as it was) and over
  executed trials.
- **Top pulls drag a flat object to the front edge.** The paper tuned its pulling distance
  empirically and shows a pulled book overhanging the edge (Fig. 11a); our fixed a8 drags a box
  lower than 5 cm until its front overhangs by 4.5 cm (at most 35% of its depth), and any box by
  at least 10 cm. Pulls hover 1.5 cm above the top.
- **Grasps.** Candidates follow the PR2 cluster grasp planner (front, side, overhead, and edge
  grasps on what overhangs the front edge). A standing box whose wide face (12-14 cm) faces the
  robot fits no parallel-jaw grasp in the cell: crayons and cat food at 0 degrees are never
  graspable until turned about 45 degrees. The side pushes (a4, a5) turn them by 15-30 degrees;
  the front side pushes (a2, a3) go 12 cm past the face, twice the authors' push distance,
  which turns the crayon box 56-67 degrees (docs/calibration.md).
- **The tool is pitched** 30 deg tip-down for pushes and 10 deg for pulls so that the arm reaches
  into the cell over the floor board's front edge; pushes on flat objects touch them only near
  the tip.
- **Perception departs slightly from the paper's box** (docs/design.md): the box's yaw is the
  smallest enclosing rectangle over every yaw, because the principal axes of the visible front
  and top faces can be far off (the duck's card by up to 25 degrees); and a box with a face the
  camera could not see (above all the cat-food pouch's top, behind the ceiling board's front
  edge when it stands deep) is marked and kept out of training (the dataset report counts them).
- **Our D2 stands 14 cm deep against the left wall**; the paper does not give the depth. The
  configurations t1..t10 are ours, not the paper's.
- The regressors, confidence, planner and utility follow the paper (one regressor per action and
  output, GP with a confidence from the posterior variance, tree of depth 2, u = p g), with two
  additions: each step's confidence is discounted by the model's learned probability that the
  action fails in the physics (D1's pulls took the object off the shelf 6 times), and an
  execution whose grasp does not hold goes on from where it left the object while it has steps
  left (the paper does not say what its robot did). A predicted box keeps the object's three
  extents (in another order where it tips): away from its data a regressor predicts each extent
  on its own, e.g. the D1 GP a 1 mm-thick cat-food pouch at the wall (docs/design.md,
  "Predicted boxes are rigid").
"""
