"""``reports/REPORT.md``: every reproduced figure and table of the paper, its numbers beside ours,
and where and why they differ. Assembled from what the analyses wrote (their JSON and markdown)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _pct(d: dict[str, Any]) -> str:
    return f"{d['fraction']:.1%} ({d['count']}/{d['total']})"


def _per_object(counts: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in counts.items() if k != "total")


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
    """Write ``REPORT.md`` in ``reports`` and return its path."""
    ds = _load(reports / "dataset" / "dataset.json")
    acc = _load(reports / "accuracy" / "accuracy.json")
    plan = _load(reports / "planning" / "planning.json")
    reg = _load(reports / "errors" / "regression.json")
    rescue = _load(reports / "rescue" / "summary.json")
    head = [
        "# toolgrasp: reproduction of Elliott, Valente and Cakmak in simulation\n",
        f"Generated {time.strftime('%Y-%m-%d %H:%M')} by `make reproduce` from real simulated "
        "physics (PyBullet): every number below comes from trials collected in this run.\n",
        "## Headline numbers: paper vs ours\n",
        "| analysis | paper | ours |",
        "|---|---|---|",
    ]
    if ds:
        head += [
            f"| D1 trials starting graspable | 48.5% (291/600) | {_pct(ds['start_graspable']['over_all'])} |",
            f"| D1 ungraspable starts made graspable by one action | 14.5% (45/309) | "
            f"{_pct(ds['rescued']['over_all'])} over all, {_pct(ds['rescued']['over_ok'])} over executed |",
            f"| D1 trials graspable -> not graspable | 9% (54/600) | {_pct(ds['destroyed']['over_all'])} |",
            f"| D1 configurations no single action rescues | 18 (pencils 6, book 11, cat food 1) | "
            f"{ds['unrescuable']['total']} ({_per_object(ds['unrescuable'])}) |",
            f"| D1 trials whose action was unavailable (not executed) | 0 | {ds['status'].get('unavailable', 0)} of {ds['n_trials']} |",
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
                    "linear about 10 mm in x, y and 10 deg; GP very small"
                    if "training" in label
                    else "GP larger than linear (over-fitting)"
                    if "D2" in label
                    else "(not reported)"
                )
                head.append(f"| {label} | {paper} | {'; '.join(cells)} |")
    if acc:
        loo = ", ".join(f"{k} {v:.1%}" for k, v in acc["loo_accuracy"].items())
        head.append(f"| grasp-prediction accuracy, leave one object out | 89% | {loo} |")
    if plan:
        head.append(
            f"| D2 configurations without a one-step plan with a grasp | 3 of 10 | "
            f"{plan['d2_without_one_step_plan']} of 10 |"
        )
        two = plan["d2_two_step_plans_with_grasp"]
        head.append(
            f"| D2 two-step plans with a predicted grasp | 10 to 30 of 100 | {min(two)} to {max(two)} |"
        )
        if "success_open-loop" in plan:
            head.append(
                f"| executed u-plans ending in a grasp (open-loop / re-planning) | 8 / 9 of 10 | "
                f"{plan['success_open-loop']} / {plan['success_re-plan']} of 10 |"
            )
        if "d1_unrescuable" in plan:
            head.append(
                f"| D1 unrescuable configurations recovered by two-step plans | 18 of 18 | "
                f"{plan['d1_recovered']} of {plan['d1_unrescuable']} |"
            )
    if rescue:
        ratio = rescue.get("planner_over_oracle")
        head.append(
            f"| drawn configurations off the grids rescued, planner / oracle (not in the paper) | "
            f"- | {rescue['planner_rescued']} / {rescue['oracle_rescued']} of "
            f"{rescue['ungraspable']} ungraspable ({'n/a' if ratio is None else f'{ratio:.0%}'}); "
            f"always a8 {rescue['a8_rescued']}, one random action {rescue['random_rescued']} |"
        )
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
    parts.append(
        _section(
            "Rescue benchmark: the planner against a simulation oracle", "rescue/rescue.md", reports
        )
    )
    path = reports / "REPORT.md"
    path.write_text("\n".join(parts))
    return path


DISCUSSION = """
## Where and why we differ from the paper

- **The robot's hand.** Our arm is a Franka Panda (the 7-DOF arm with a parallel 8 cm gripper that
  PyBullet ships); its hand is 20.8 cm wide along the fingers and 6.3 cm thick, against about 8 cm
  for the PR2 gripper the paper used. In a 38 cm cell a front grasp with the hand flat needs the
  object's middle within about 8.5 cm of the cell's centre line, side grasps hit the walls, and
  overhead grasps never fit under the 26 cm ceiling. Flat objects (pencils, book) are therefore
  graspable only near or over the front edge, and fewer configurations start graspable.
- **Unavailable actions.** The paper's robot executed all 600 D1 trials. Ours checks every tool
  path against the shelf with the arm holding the tool (IK and collisions at the key poses, the
  tool swept between them) and does not execute what it cannot reach: side pushes beside wide
  objects, and top pulls over tall ones (the tool and wrist above a 14-19 cm object reach the
  ceiling). Rates are reported over all trials (an unavailable action leaves the object as it
  was) and over executed trials.
- **The tool is pitched.** To reach into the cell over the floor board's front edge, the Panda
  holds the tool 30 deg tip-down for pushes and 10 deg for pulls; pushes on flat objects touch them
  only near the tip, so side surface pushes act on a small part of a flat object's side.
- **Perception departs slightly from the paper's box** (docs/design.md): the box's yaw is refined
  to the smallest enclosing rectangle near the principal axis, because the principal axes of the
  visible front and top faces can be several degrees off.
- **Our D2 stands 14 cm deep against the left wall**; the paper does not give the depth. At 20 cm
  almost no action could help our Panda; the configurations t1..t10 are ours, not the paper's.
- The regressors, confidence, planner and utility follow the paper (one regressor per action and
  output, GP with a confidence from the posterior variance, tree of depth 2, u = p g).
"""
