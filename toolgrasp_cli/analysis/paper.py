"""The paper's reported numbers, as data, for "paper vs ours" tables.

Elliott, Valente and Cakmak, "Making Objects Graspable in Confined Environments through Push and
Pull Manipulation with a Tool". Each value carries where in the paper it comes from. The paper prints few numbers: most of its results are bar charts
(Figs. 7-10, 12) without printed values; what it says about them in words is kept as ``note`` text
or as approximate values flagged ``approximate=True``.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Final

__all__ = [
    "D1_CONFIGURATIONS_WITHOUT_ONE_STEP_RESCUE",
    "D1_DESTROYED",
    "D1_RESCUED",
    "D1_START_GRASPABLE",
    "D1_UNAVAILABLE",
    "DATASETS",
    "EXECUTION",
    "FIG12",
    "GRASP_ACCURACY_LOO",
    "LINEAR_D1_ERROR",
    "REGRESSION_CLAIMS",
    "TABLE_II",
    "TWO_STEP_RECOVERY_D1",
    "PaperFraction",
    "PaperValue",
]


@dataclass(frozen=True)
class PaperValue:
    """One number reported by the paper."""

    value: float
    unit: str
    source: str
    """Section / figure / table of the paper."""
    approximate: bool = False
    """True when the paper gives it in words ("around 1cm") rather than as a printed value."""
    note: str = ""


@dataclass(frozen=True)
class PaperFraction:
    """A count out of a total, as the paper prints it (e.g. "48.5% (291/600)")."""

    count: int
    total: int
    percent: float
    """The percentage as printed (the paper rounds: 45/309 is 14.56%, printed 14.5%)."""
    source: str
    note: str = ""

    @property
    def fraction(self) -> float:
        return self.count / self.total


# --------------------------------------------------------------------------- datasets (Table I)
DATASETS: Final = MappingProxyType(
    {
        "d1": MappingProxyType(
            {"objects": 5, "positions": 4, "orientations": 3, "actions": 10, "total": 600}
        ),
        "d2": MappingProxyType(
            {"objects": 5, "positions": 1, "orientations": 2, "actions": 10, "total": 100}
        ),
    }
)
"""Table I (Sec. IV-A): D1 covers positions/orientations, D2 edge cases against a side wall."""

D1_START_GRASPABLE: Final = PaperFraction(
    291, 600, 48.5, "Sec. IV-A", "trials of D1 whose initial state is graspable"
)
D1_RESCUED: Final = PaperFraction(
    45, 309, 14.5, "Sec. IV-A", "ungraspable initial states made graspable by a single action"
)
D1_DESTROYED: Final = PaperFraction(
    54,
    600,
    9.0,
    "Sec. IV-A",
    "graspable initial states made ungraspable by the action (the paper says 'configurations' "
    "but counts over the 600 trials)",
)
D1_UNAVAILABLE: Final = PaperFraction(
    0, 600, 0.0, "Sec. IV-A", "the paper's robot executed every D1 trial (none unavailable)"
)
D1_CONFIGURATIONS_WITHOUT_ONE_STEP_RESCUE: Final = MappingProxyType(
    {"total": 18, "pencils": 6, "book": 11, "cat_food": 1, "crayons": 0, "bath_toy": 0}
)
"""Sec. IV-C and Fig. 5b: D1 configurations that no single action makes graspable."""

TWO_STEP_RECOVERY_D1: Final = MappingProxyType(
    {
        "recovered": PaperFraction(
            18, 18, 100.0, "Sec. IV-C", "all 18 recovered by two-step plans"
        ),
        "mean_two_step_plans": MappingProxyType(
            {"all": 7.4, "pencils": 14.0, "book": 5.0, "cat_food": 8.2}
        ),
        "mean_grasps": MappingProxyType(
            {"all": 2.7, "pencils": 11.5, "book": 3.3, "cat_food": 1.6}
        ),
        "note": "Sec. IV-C; the per-object means as printed (they do not average to 'all' with "
        "weights 6/11/1, so the paper's aggregation is unclear).",
    }
)

# --------------------------------------------------------------------------- regression (Figs. 7-9)
LINEAR_D1_ERROR: Final = MappingProxyType(
    {
        "x": PaperValue(10.0, "mm", "Sec. IV-B1 (Fig. 7 left)", True, "'around 1cm in x'"),
        "y": PaperValue(10.0, "mm", "Sec. IV-B1 (Fig. 7 left)", True, "'around 1cm in ... y'"),
        "theta": PaperValue(10.0, "deg", "Sec. IV-B1 (Fig. 7 left)", True, "'10 degrees in yaw'"),
    }
)
"""Linear regression mean absolute error, trained and tested on D1 (training error)."""

REGRESSION_CLAIMS: Final = MappingProxyType(
    {
        "fig7_left": "GP trained and tested on D1: very small error, much below linear regression "
        "(GP captures tipping and shelf-edge non-linearities). [Sec. IV-B1]",
        "fig7_right": "Trained on D1, tested on D2: GP error higher than on D1 (over-fitting); "
        "linear regression generalizes better, errors in a similar range as on D1. [Sec. IV-B1]",
        "fig8": "GP D1->D2 by action: a9 has a particularly high y error (objects hit the left "
        "wall); a2 a larger x error (rotation into the wall blocks the push). [Sec. IV-B1]",
        "fig9a": "GP D1->D2 by object: cat food and bath toy (not prisms) have larger errors. "
        "[Sec. IV-B1]",
        "fig9b": "Per-object GP (D1 of one object -> its D2): overall more accurate, especially in "
        "translation; errors still higher for the two irregular objects. [Sec. IV-B1]",
        "fig10": "Grasp prediction accuracy 'reasonable overall'; lower where regression error is "
        "larger. [Sec. IV-B2]",
    }
)

GRASP_ACCURACY_LOO: Final = PaperValue(
    89.0,
    "%",
    "Sec. IV-B2 (Fig. 10)",
    note="regressors trained on four objects, tested on the fifth (leave-one-object-out)",
)

# --------------------------------------------------------------------------- planning (Sec. IV-C)
FIG12: Final = MappingProxyType(
    {
        "configurations": 10,
        "without_one_step_plan_with_grasp": 3,
        "two_step_plans_with_grasp_range": (10, 30),
        "two_step_candidates": 100,
        "tree_nodes_depth2": 110,
        "note": "Fig. 12 (Sec. IV-C), D2 test configurations t1..t10: two-step plans tend to "
        "have slightly more grasps; confidence mostly lower for two steps. Depth 2 suffices.",
    }
)

TABLE_II: Final = MappingProxyType(
    {
        "t1": MappingProxyType({"u": ("a6",), "g": ("a4",), "p": ("a6",)}),
        "t2": MappingProxyType({"u": ("a10", "a4"), "g": ("a10", "a4"), "p": ("a10", "a6")}),
        "t3": MappingProxyType({"u": ("a8",), "g": ("a8",), "p": ("a8",)}),
        "t4": MappingProxyType({"u": ("a8", "a8"), "g": ("a8", "a8"), "p": ("a8", "a6")}),
        "t5": MappingProxyType({"u": ("a8",), "g": ("a8",), "p": ("a8",)}),
        "t6": MappingProxyType({"u": ("a8", "a8"), "g": ("a8", "a8"), "p": ("a8", "a8")}),
        "t7": MappingProxyType({"u": ("a6",), "g": ("a6",), "p": ("a6", "a4")}),
        "t8": MappingProxyType({"u": ("a3", "a6"), "g": ("a3", "a4"), "p": ("a3", "a6")}),
        "t9": MappingProxyType({"u": ("a6",), "g": ("a4",), "p": ("a6",)}),
        "t10": MappingProxyType({"u": ("a3", "a6"), "g": ("a6",), "p": ("a3", "a6")}),
    }
)
"""Table II (Sec. IV-C): plans chosen by utility u = p * g, by grasps g, by confidence p."""

EXECUTION: Final = MappingProxyType(
    {
        "plans_executed": 10,
        "succeeded_first_try": 8,
        "succeeded_with_replanning": 9,
        "failed_first_try": ("t1", "t4"),
        "t1": "a6 meant to rotate the crayons failed near the shelf; re-planning repeated a6 "
        "and succeeded",
        "t4": "two-step pull failed in the second step; re-planning chose another action, which "
        "failed too",
        "preferred_flat_objects": "a8 (pull forward) for book and pencils",
        "source": "Fig. 13 (Sec. IV-C)",
    }
)
