"""Failure modes found by fault injection (issue 13): nothing collected is lost, nothing foreign
is overwritten, and bad input or a broken environment gives one line and a non-zero exit code,
never a traceback. Small grids only (D2's crayons: 2 trials an action, ~0.1 s each)."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from toolgrasp_cli.cli import app
from toolgrasp_cli.collect import collect
from toolgrasp_cli.config import ConfigError
from toolgrasp_cli.dataset import load_trials
from toolgrasp_cli.dataset.mcap_io import DatasetError, completed_ids, parts_dir

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
runner = CliRunner()
KW: dict[str, Any] = {"config_dir": CONFIGS, "workers": 1, "objects": ["crayons"]}


def _run(*args: str) -> Any:
    return runner.invoke(app, list(args))


def _one_line_error(res: Any, *needles: str) -> None:
    """Exit code 2, no traceback, and one ``error:`` line that contains every needle."""
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output, res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, res.output
    for n in needles:
        assert n in lines[0], (n, lines[0])


def _cli_cmd(*args: str) -> list[str]:
    return [sys.executable, "-c", "from toolgrasp_cli.cli import app; app()", *args]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}


def _foreign_mcap(path: Path) -> bytes:
    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="some-other-tool 1.0")
        sid = w.register_schema("foo.Msg", "jsonschema", b"{}")
        cid = w.register_channel("/foo", "json", sid)
        w.add_message(cid, 1, b'{"a": 1}', 1)
        w.finish()
    return path.read_bytes()


# ------------------------------------------------------------------ 1. foreign --out
def test_foreign_mcap_as_out_is_refused_and_kept(tmp_path: Path) -> None:
    out = tmp_path / "o.mcap"
    before = _foreign_mcap(out)
    res = _run(
        "collect", "d1", "--objects", "crayons", "--actions", "a1", "--out", str(out),
        "--config-dir", str(CONFIGS), "--workers", "1", "--no-progress",
    )  # fmt: skip
    _one_line_error(res, "o.mcap", "not a toolgrasp dataset")
    assert out.read_bytes() == before and not parts_dir(out).exists()


def test_dataset_of_another_grid_as_out_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    collect("d2", out, actions=["a1"], **KW)
    before = out.read_bytes()
    with pytest.raises(ConfigError, match="grid d2"):
        collect("d1", out, actions=["a1"], **KW)
    assert out.read_bytes() == before and not parts_dir(out).exists()


# ------------------------------------------------------------------ 2. lock on --out
def test_second_collection_on_the_same_out_is_refused_and_a_killed_lock_is_not_stale(
    tmp_path: Path,
) -> None:
    out = tmp_path / "c.mcap"
    cmd = _cli_cmd(
        "collect", "d2", "--objects", "crayons,book", "--out", str(out),
        "--config-dir", str(CONFIGS), "--workers", "1", "--no-progress",
    )  # fmt: skip
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and len(completed_ids(out)) < 2:
            time.sleep(0.05)
        t0 = time.perf_counter()
        with pytest.raises(DatasetError, match=f"pid {proc.pid}"):
            collect("d2", out, actions=["a1"], **KW)
        assert time.perf_counter() - t0 < 3.0
        assert proc.poll() is None, "the first collection should still be running"
    finally:
        proc.kill()
        proc.wait()
    stored = completed_ids(out)
    assert stored  # kept by the killed run
    res = collect("d2", out, config_dir=CONFIGS, workers=1, objects=["crayons", "book"])
    assert res.skipped == len(stored) and res.total_in_file == 40
    assert load_trials(out).trial_id.is_unique
    assert not Path(f"{out}.lock").exists() and not parts_dir(out).exists()
