"""The dataset characterization (paper Sec. IV-A, Figs. 5 and 6) on hand-built trial tables."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from toolgrasp_cli.analysis.dataset import (
    configuration_table,
    dataset_report,
    effects_table,
    fig5a_table,
    fig5b_table,
    normalize_reason,
    run_dataset_report,
)
from toolgrasp_cli.state import STATE_FIELDS

from .tables import has_row

D1 = Path(__file__).resolve().parents[1] / "datasets" / "d1.mcap"
NA = pd.NA


def _trial(
    obj: str,
    pos: int,
    act: str,
    status: str,
    g0: Any,
    g1: Any = NA,
    before: tuple[float, float, float] = (0.1, 0.0, 0.0),
    after: tuple[float, float, float] | None = None,
) -> dict[str, Any]:
    """One trial row; ``after`` defaults to ``before`` for ok trials, missing otherwise."""
    row: dict[str, Any] = {
        "trial_id": f"d1/{obj}/p{pos}/o0/{act}/r0",
        "dataset": "d1",
        "object": obj,
        "position": pos,
        "orientation": 0,
        "action": act,
        "repeat": 0,
        "status": status,
        "reason": "" if status == "ok" else f"pose 1: tool hits {status}",
        "graspable": g0,
        "graspable_after": g1 if status == "ok" else NA,
    }
    if after is None and status == "ok":
        after = before
    dims = (0.05, 0.04, 0.1)
    s1 = (np.nan,) * 6 if after is None else (*after, *dims)
    for k, v0, v1 in zip(STATE_FIELDS, (*before, *dims), s1, strict=True):
        row[k], row[f"{k}_after"] = v0, v1
    return row


def _frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    df = pd.DataFrame(rows)
    return df.astype({"graspable": "boolean", "graspable_after": "boolean"})


@pytest.fixture
def small() -> pd.DataFrame:
    """Five configurations with known Fig. 5 categories (see the comments)."""
    T, F = True, False
    return _frame(
        [
            # crayons p0: 3/4 start graspable -> graspable configuration
            _trial("crayons", 0, "a1", "ok", T, T),
            _trial("crayons", 0, "a2", "ok", T, F),
            _trial("crayons", 0, "a3", "unavailable", T),
            _trial("crayons", 0, "a4", "ok", F, F),
            # crayons p1: not graspable, a1 rescues it
            _trial("crayons", 1, "a1", "ok", F, T),
            _trial("crayons", 1, "a2", "unavailable", F),
            # book p0: not graspable, the one executed action fails
            _trial("book", 0, "a1", "ok", F, F),
            _trial("book", 0, "a2", "invalid", F),
            # book p1: not graspable, no action executed
            _trial("book", 1, "a1", "unavailable", F),
            _trial("book", 1, "a2", "unavailable", F),
            # book p2: a tie (1 of 2) is not graspable; rescued only by a graspable-start trial
            _trial("book", 2, "a1", "ok", T, T),
            _trial("book", 2, "a2", "ok", F, F),
        ]
    )


def test_fig5a_counts(small: pd.DataFrame) -> None:
    a = fig5a_table(small)
    assert list(a.index) == ["crayons", "book"]  # the paper's object order
    assert a.loc["crayons"].to_dict() == {
        "graspable -> graspable": 1, "graspable -> not": 1, "not -> graspable": 1,
        "not -> not": 1, "unavailable": 2, "invalid": 0, "unknown": 0, "total": 6,
    }  # fmt: skip
    assert a.loc["book", "graspable -> graspable"] == 1 and a.loc["book", "not -> not"] == 2
    assert a.loc["book", "unavailable"] == 2 and a.loc["book", "invalid"] == 1


def test_fig5b_majority_and_rescue(small: pd.DataFrame) -> None:
    c = configuration_table(small).set_index(["object", "position"])["category"]
    assert c[("crayons", 0)] == "graspable"
    assert c[("crayons", 1)] == "not graspable, rescued"
    assert c[("book", 0)] == "not graspable, no action rescues"
    assert c[("book", 1)] == "not graspable, no action executed"
    assert c[("book", 2)] == "not graspable, rescued"
    b = fig5b_table(configuration_table(small))
    assert b.loc["book", "unrescuable"] == 2 and b.loc["crayons", "unrescuable"] == 0
    assert b["total"].sum() == 5


def test_summary_fractions_and_files(small: pd.DataFrame, tmp_path: Path) -> None:
    s = dataset_report(small, tmp_path)
    assert s["n_trials"] == 12 and s["status"] == {"ok": 7, "unavailable": 4, "invalid": 1}
    assert s["start_graspable"]["over_all"] == {"count": 4, "total": 12, "fraction": 4 / 12}
    assert s["start_graspable"]["over_ok"]["fraction"] == pytest.approx(3 / 7)
    assert s["rescued"]["over_all"] == {"count": 1, "total": 8, "fraction": 1 / 8}
    assert s["rescued"]["over_ok"] == {"count": 1, "total": 4, "fraction": 1 / 4}
    assert s["destroyed"]["over_all"]["fraction"] == pytest.approx(1 / 12)
    assert s["destroyed"]["over_ok"]["fraction"] == pytest.approx(1 / 7)
    assert s["destroyed"]["over_ok_graspable_starts"]["fraction"] == pytest.approx(1 / 3)
    assert s["unrescuable"] == {"crayons": 0, "book": 2, "total": 2}
    assert s["unrescuable_no_action_executed"] == 1
    assert s["rescued_only_by_graspable_start_trials"] == 1
    assert s["top_reasons"]["unavailable"] == [["tool hits unavailable", 4]]
    for name in (
        "dataset.md", "dataset.json", "fig5a_trials_by_graspability.png",
        "fig5a_trials_by_graspability.csv", "fig5a_trials_by_graspability.md",
        "fig5b_configurations.png", "fig5b_configurations.csv", "fig6_action_effects.png",
        "fig6_action_effects.csv", "actions_status.csv", "configurations.csv",
    ):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 0, name
    assert json.loads((tmp_path / "dataset.json").read_text())["n_trials"] == 12
    md = (tmp_path / "dataset.md").read_text()
    assert has_row(md, "quantity", "paper (D1)", "ours") and "48.5% (291/600)" in md
    assert pd.read_csv(tmp_path / "fig5a_trials_by_graspability.csv").shape[0] == 2


def test_fig6_means_std_and_theta_wrap() -> None:
    deg = math.radians
    df = _frame(
        [
            _trial(
                "book", 0, "a1", "ok", False, False, (0.10, 0.0, deg(89)), (0.11, 0.0, deg(-89))
            ),
            _trial("book", 1, "a1", "ok", False, False, (0.10, 0.0, 0.0), (0.13, 0.002, deg(4))),
            _trial("book", 2, "a1", "unavailable", False),
            _trial("book", 0, "a8", "ok", False, False, (0.10, 0.0, 0.0), (0.05, 0.0, 0.0)),
        ]
    )
    e = effects_table(df)
    assert list(e.index) == ["a1", "a8"] and e.loc["a1", "n"] == 2
    assert e.loc["a1", "dtheta_deg_mean"] == pytest.approx(3.0)  # +2 (wrapped) and +4 degrees
    assert e.loc["a1", "dtheta_deg_std"] == pytest.approx(math.sqrt(2.0))
    assert e.loc["a1", "dx_mm_mean"] == pytest.approx(20.0)
    assert e.loc["a1", "dx_mm_std"] == pytest.approx(math.sqrt(200.0))
    assert e.loc["a1", "dy_mm_mean"] == pytest.approx(1.0)
    assert e.loc["a8", "dx_mm_mean"] == pytest.approx(-50.0)
    assert e["dx_mm_std"].isna()["a8"]  # one trial: no sample std
    assert e.loc["a1", "name"] == "front center push"


def test_missing_after_states_and_one_object(small: pd.DataFrame, tmp_path: Path) -> None:
    after = [f"{f}_after" for f in STATE_FIELDS]
    bare = small[small["object"] == "book"].drop(columns=[*after, "graspable_after", "reason"])
    s = dataset_report(bare, tmp_path / "bare")
    assert s["fig5a"]["book"]["unknown"] == 3 and list(s["fig5a"]) == ["book"]
    assert s["rescued"]["over_ok"]["total"] == 0 and s["rescued"]["over_ok"]["fraction"] is None
    assert all(v["n"] == 0 for v in s["fig6"].values())
    assert s["fig5b"]["book"]["not graspable, no action executed"] == 3
    assert (tmp_path / "bare" / "fig6_action_effects.png").exists()
    nan_after = small.copy()
    nan_after[after] = np.nan
    assert dataset_report(nan_after, tmp_path / "nan")["fig6"]["a1"]["n"] == 0


def test_empty_and_reasons(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="empty"):
        dataset_report(pd.DataFrame(columns=["object", "action", "status"]), tmp_path)
    with pytest.raises(ValueError, match="no dataset given"):
        run_dataset_report([], tmp_path)
    assert (
        normalize_reason("pose 12: link panda_hand hits ceiling") == "link panda_hand hits ceiling"
    )
    assert normalize_reason("segment 0-1: tool hits wall_left at 91%") == "tool hits wall_left"
    assert normalize_reason("the object fell off the shelf") == "the object fell off the shelf"


@pytest.mark.skipif(not D1.exists(), reason="datasets/d1.mcap not collected")
def test_real_d1_end_to_end(tmp_path: Path) -> None:
    s = run_dataset_report([D1], tmp_path)
    # D1's grid: 5 objects x 4 positions x 3 orientations x 10 actions
    assert s["n_trials"] == sum(s["status"].values()) == 600 and s["configurations"] == 60
    assert sum(v["total"] for v in s["fig5a"].values()) == s["n_trials"]
    start = s["start_graspable"]["over_all"]
    assert start["total"] == 600 and 0 < start["count"] < 600  # some start graspable, not all
    assert 0 < s["unrescuable"]["total"] < 60
    assert (tmp_path / "dataset.md").exists() and (tmp_path / "fig6_action_effects.png").exists()
