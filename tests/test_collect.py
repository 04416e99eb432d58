"""Collection end to end: real physics into MCAP, resume after kill -9, same seed same trials,
filters, refusals, and the Dask backend on a local cluster."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from toolgrasp_cli.collect import collect, plan_trials
from toolgrasp_cli.config import ConfigError
from toolgrasp_cli.dataset import load_trials, read_metadata
from toolgrasp_cli.dataset.mcap_io import completed_ids

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def test_small_collection_has_the_columns_and_real_effects(tmp_path: Path) -> None:
    out = tmp_path / "d1.mcap"
    acts = ["a1", "a6", "a8"]
    res = collect("d1", out, config_dir=CONFIGS, workers=1, objects=["book"], actions=acts)
    assert res.ran == 36 and res.total_in_file == 36
    df = load_trials(out)
    assert len(df) == 36 and set(df.action) == set(acts)
    for col in (
        "trial_id",
        "dataset",
        "object",
        "position",
        "orientation",
        "action",
        "status",
        "seed",
        "x",
        "y",
        "theta",
        "h",
        "w",
        "d",
        "x_after",
        "theta_after",
        "d_after",
        "graspable",
        "graspable_after",
        "grasps",
        "grasps_after",
    ):
        assert col in df.columns, col
    ok = df[df.status == "ok"]
    # a1 and a8 are available at every pose of D1; the side push a6 is not at every one
    # (beside the left wall its tool would start inside the wall)
    assert (ok.action != "a6").sum() == 24
    # Perceived, not ground truth: a1 pushes the book away, a8 pulls it forward.
    dx = (ok.x_after - ok.x).groupby(ok.action).mean()
    assert dx["a1"] > 0.02 and dx["a8"] < -0.04
    unavailable = df[df.status == "unavailable"]
    assert len(unavailable) > 0 and set(unavailable.action) == {"a6"}
    assert unavailable.reason.str.contains("tool hits wall_left").all()
    assert (unavailable.reason.str.len() > 0).all() and unavailable.x_after.isna().all()
    assert np.isfinite(unavailable.x.to_numpy(float)).all()  # the start was still perceived


def test_same_seed_same_trials_and_filters_draw_the_grid_seeds(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    collect("d2", a, config_dir=CONFIGS, workers=1, objects=["crayons"], actions=["a1"], seed=3)
    collect(
        "d2", b, config_dir=CONFIGS, workers=1, objects=["crayons"], actions=["a1", "a2"], seed=3
    )
    da, db = load_trials(a), load_trials(b)
    db = db[db.action == "a1"].reset_index(drop=True)
    cols = ["trial_id", "seed", "x", "y", "theta", "x_after", "y_after", "theta_after"]
    assert np.allclose(da[cols[2:]].to_numpy(float), db[cols[2:]].to_numpy(float), equal_nan=True)
    assert list(da.seed) == list(db.seed)


def test_resume_after_kill_runs_only_what_is_missing(tmp_path: Path) -> None:
    out = tmp_path / "d2.mcap"
    cmd = [
        sys.executable,
        "-m",
        "toolgrasp_cli.cli",
        "collect",
        "d2",
        "--out",
        str(out),
        "--config-dir",
        str(CONFIGS),
        "--workers",
        "1",
        "--objects",
        "crayons,book",
        "--no-progress",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(completed_ids(out)) < 5:
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    stored = completed_ids(out)
    assert 5 <= len(stored) < 40, len(stored)
    res = collect("d2", out, config_dir=CONFIGS, workers=1, objects=["crayons", "book"])
    assert res.skipped == len(stored) and res.ran == 40 - len(stored)
    df = load_trials(out)
    assert len(df) == 40 and df.trial_id.is_unique
    assert not Path(f"{out}.parts").exists()
    again = collect("d2", out, config_dir=CONFIGS, workers=1, objects=["crayons", "book"])
    assert again.ran == 0 and again.total_in_file == 40


def test_resume_refuses_another_seed(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    collect("d2", out, config_dir=CONFIGS, workers=1, objects=["book"], actions=["a1"], seed=1)
    with pytest.raises(ConfigError, match="--seed 1"):
        collect("d2", out, config_dir=CONFIGS, workers=1, objects=["book"], seed=2)


def test_without_grasp_labels_the_same_trials_and_no_labels(tmp_path: Path) -> None:
    """The dynamics-only collection (the benchmark's perception-and-logging run) perceives the
    same states from the same seeds and leaves graspability unevaluated; a resume that would mix
    labelled and unlabelled trials is refused."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    kw = {"config_dir": CONFIGS, "workers": 1, "objects": ["crayons"], "actions": ["a1", "a8"]}
    collect("d2", a, **kw)  # type: ignore[arg-type]
    collect("d2", b, grasp_labels=False, **kw)  # type: ignore[arg-type]
    da, db = load_trials(a), load_trials(b)
    cols = ["x", "y", "theta", "x_after", "y_after", "theta_after"]
    assert np.allclose(da[cols].to_numpy(float), db[cols].to_numpy(float), equal_nan=True)
    assert da.graspable.notna().all() and db.graspable.isna().all()
    with pytest.raises(ConfigError, match="without grasp labels"):
        collect("d2", b, config_dir=CONFIGS, workers=1, objects=["crayons", "book"])


def test_resume_by_other_code_warns(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Same config and seed but edited code: the resume goes on (the trials are still valid
    physics) and says that the dataset now mixes two codes."""
    import toolgrasp_cli.collect as collect_mod

    out = tmp_path / "x.mcap"
    collect("d2", out, config_dir=CONFIGS, workers=1, objects=["book"], actions=["a1"])
    assert read_metadata(out)["code_digest"] == collect_mod.code_digest()
    monkeypatch.setattr(collect_mod, "code_digest", lambda: "0123456789abcdef")
    with pytest.warns(UserWarning, match="collected by other code"):
        res = collect("d2", out, config_dir=CONFIGS, workers=1, objects=["book"], actions=["a2"])
    assert res.ran == 2
    # Nothing left to run: no trial would mix the two codes, so nothing to warn of.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = collect("d2", out, config_dir=CONFIGS, workers=1, objects=["book"], actions=["a2"])
    assert again.ran == 0


FRONT_BOOK_GRID = """
name = "front_book"
objects = ["book"]
actions = ["a1", "a8"]

[layout.default]
positions = [[0.12, 0.0]]  # at 0.10 the 10 cm pull can take it over the edge (invalid)
orientations_deg = [0.0]
"""


def test_grasp_check_records_the_executed_grasp_where_the_after_state_has_grasps(
    tmp_path: Path,
) -> None:
    """``collect --grasp-check`` on two trials of the book 12 cm deep: a8 pulls it over the
    edge (as for run seeds 0 to 3), its after-state has grasps and the arm's grasp of it held (no reason recorded, the
    check timed); a1 pushes it deeper, nothing to grasp, so no grasp is executed. A held grasp
    is only ever recorded where g > 0."""
    from typer.testing import CliRunner

    from toolgrasp_cli.cli import app

    grid, out = tmp_path / "front_book.toml", tmp_path / "front_book.mcap"
    grid.write_text(FRONT_BOOK_GRID)
    res = CliRunner().invoke(
        app,
        [
            *("collect", str(grid), "--out", str(out), "--config-dir", str(CONFIGS)),
            *("--workers", "1", "--grasp-check", "--no-progress"),
        ],
    )
    assert res.exit_code == 0, res.output
    df = load_trials(out).set_index("action")
    assert list(df.index) == ["a1", "a8"] and (df.status == "ok").all()
    pull, push = df.loc["a8"], df.loc["a1"]
    assert pull.graspable_after and pull.grasps_after > 0
    assert pull.grasp_success_after and pull.grasp_check_reason == ""
    assert pull.t_grasp_check > 0
    assert not push.graspable_after and push.grasps_after == 0
    assert pd.isna(push.grasp_success_after) and np.isnan(push.t_grasp_check)
    held = df.grasp_success_after.fillna(False).astype(bool)
    assert (df.grasps_after[held] > 0).all()


def test_bad_backend_is_refused_before_anything_runs(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    with pytest.raises(ConfigError, match="unknown backend 'spark'"):
        collect("d2", out, config_dir=CONFIGS, backend="spark")
    with pytest.raises(ConfigError, match="--scheduler"):
        collect("d2", out, config_dir=CONFIGS, backend="dask")
    assert not out.exists() and not Path(f"{out}.parts").exists()


def test_filters_are_checked() -> None:
    with pytest.raises(ConfigError, match="--objects: 'toaster'"):
        plan_trials("d1", CONFIGS, objects=["toaster"])
    with pytest.raises(ConfigError, match="--actions: 'a12'"):
        plan_trials("d1", CONFIGS, actions=["a12"])


def test_two_workers_give_the_same_trials_as_one(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    kw = dict(config_dir=CONFIGS, objects=["pencils"], actions=["a8", "a9"])
    collect("d2", a, workers=1, **kw)  # type: ignore[arg-type]
    collect("d2", b, workers=2, chunk_size=1, **kw)  # type: ignore[arg-type]
    da, db = load_trials(a), load_trials(b)
    assert list(da.trial_id) == list(db.trial_id) and len(da) == 4
    assert list(da.status) == list(db.status) and list(da.seed) == list(db.seed)
    for col in ("x", "y", "theta", "x_after", "y_after", "theta_after", "grasps_after"):
        assert np.allclose(da[col].to_numpy(float), db[col].to_numpy(float), equal_nan=True), col


def test_dask_backend_on_a_local_cluster(tmp_path: Path) -> None:
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        out = tmp_path / "dask.mcap"
        res = collect(
            "d2",
            out,
            config_dir=CONFIGS,
            objects=["book"],
            actions=["a1"],
            backend="dask",
            scheduler=cluster.scheduler_address,
        )
    assert res.ran == 2 and len(load_trials(out)) == 2
