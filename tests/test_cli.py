"""The command line: bad input gives one line on stderr naming what is wrong and exit code 2;
nothing is simulated when the config is refused."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from toolgrasp_cli.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _run(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args))


def test_version_and_help() -> None:
    assert _run("--version").exit_code == 0
    res = _run("--help")
    assert res.exit_code == 0 and "collect" in res.output and "plan" in res.output


def test_bad_config_refused_before_simulation(tmp_path: Path) -> None:
    cdir = tmp_path / "configs"
    shutil.copytree(ROOT / "configs", cdir)
    p = cdir / "objects.toml"
    p.write_text(p.read_text().replace("mass = 0.20", "mass = -0.2"))
    out = tmp_path / "x.mcap"
    res = _run("collect", "d1", "--out", str(out), "--config-dir", str(cdir), "--no-progress")
    assert res.exit_code == 2
    assert "objects.toml: field 'book.mass'" in res.output
    assert not out.exists() and not Path(f"{out}.parts").exists()


def test_unknown_grid_and_damaged_dataset(tmp_path: Path) -> None:
    res = _run(
        "collect",
        "d9",
        "--out",
        str(tmp_path / "x.mcap"),
        "--no-progress",
        "--config-dir",
        str(ROOT / "configs"),
    )
    assert res.exit_code == 2 and "d9.toml: file not found" in res.output
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    res = _run("inspect", str(junk))
    assert res.exit_code == 2 and "junk.mcap" in res.output and "Traceback" not in res.output


def test_plan_refuses_bad_input(tmp_path: Path) -> None:
    fake = tmp_path / "m.skops"
    fake.write_bytes(b"garbage")
    res = _run("plan", "--model", str(fake), "--object", "book", "--x", "0.5")
    assert res.exit_code == 2 and "outside the cell" in res.output
    res = _run("plan", "--model", str(fake), "--object", "toaster")
    assert res.exit_code == 2 and "unknown object 'toaster'" in res.output
    res = _run("plan", "--model", str(fake), "--config", "d2:book")
    assert res.exit_code == 2 and "GRID:OBJECT:INDEX" in res.output
    res = _run("plan", "--model", str(fake), "--object", "book")
    assert res.exit_code == 2 and "m.skops" in res.output


def test_plan_refuses_a_model_without_the_worlds_actions(
    tmp_path: Path, small_dataset: Path
) -> None:
    from toolgrasp_cli.dataset import load_trials
    from toolgrasp_cli.models import ActionModel, save_model

    model = ActionModel("linear", actions=["a1", "a8"]).fit(load_trials(small_dataset))
    path = save_model(model, tmp_path / "two.skops")
    res = _run("plan", "--model", str(path), "--object", "book")
    assert res.exit_code == 2 and "missing a2" in res.output


@pytest.mark.parametrize("cmd", [["train"], ["evaluate", "dataset"]])
def test_missing_dataset(cmd: list[str], tmp_path: Path) -> None:
    res = _run(*cmd, str(tmp_path / "none.mcap"))
    assert res.exit_code == 2 and "none.mcap" in res.output


def test_analyses_of_grasps_refuse_a_dataset_without_labels(tmp_path: Path) -> None:
    """A dynamics-only dataset (``grasp_labels=False``) trains models but cannot feed the
    graspability analyses: they say so in one line instead of failing inside."""
    from toolgrasp_cli.collect import collect

    data = tmp_path / "dyn.mcap"
    kw = {"config_dir": ROOT / "configs", "workers": 1, "objects": ["book"], "actions": ["a1"]}
    collect("d2", data, grasp_labels=False, **kw)  # type: ignore[arg-type]
    for cmd in (
        ["evaluate", "dataset", str(data), "--out", str(tmp_path / "r")],
        ["evaluate", "accuracy", "--train", str(data), "--out", str(tmp_path / "a")],
    ):
        res = _run(*cmd)
        assert res.exit_code == 2, res.output
        assert "no grasp labels" in res.output and cmd[1] in res.output
