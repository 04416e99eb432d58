"""Fault tests that need a process of their own (issue 13): a second collection against a
running one, kill -9 of a driver with loky workers, Ctrl-C, a model save killed half-way.
Kept apart from ``test_faults.py`` so that the two files run on separate test workers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from toolgrasp_cli.collect import collect
from toolgrasp_cli.dataset import load_trials
from toolgrasp_cli.dataset.mcap_io import DatasetError, completed_ids, parts_dir

from .test_faults import CONFIGS, KW, ROOT, _cli_cmd, _env, _run


# ------------------------------------------------------------------ 2. lock on --out
def test_second_collection_on_the_same_out_is_refused_and_a_killed_lock_is_not_stale(
    tmp_path: Path,
) -> None:
    out = tmp_path / "c.mcap"
    # D1's 120 trials of one object: still running when the second collection is refused
    # (D2's 20 may finish within a second)
    cmd = _cli_cmd(
        "collect", "d1", "--objects", "crayons", "--out", str(out),
        "--config-dir", str(CONFIGS), "--workers", "1", "--no-progress",
    )  # fmt: skip
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and len(completed_ids(out)) < 2:
            time.sleep(0.05)
        t0 = time.perf_counter()
        with pytest.raises(DatasetError, match=f"pid {proc.pid}"):
            collect("d1", out, actions=["a1"], **KW)
        assert time.perf_counter() - t0 < 3.0
        assert proc.poll() is None, "the first collection should still be running"
    finally:
        proc.kill()
        proc.wait()
    stored = completed_ids(out)
    assert stored  # kept by the killed run
    res = collect("d1", out, **KW)
    assert res.skipped == len(stored) and res.total_in_file == 120
    assert load_trials(out).trial_id.is_unique
    assert not Path(f"{out}.lock").exists() and not parts_dir(out).exists()


# ------------------------------------------------------------------ 5. the model pair
_SAVE_AND_DIE = """
import os, sys
sys.path.insert(0, {root!r})
from tests.test_models import make_trials, nonlinear
import toolgrasp_cli.models as m
path, kill_at = sys.argv[1], sys.argv[2]
df = make_trials(nonlinear, actions=("a1", "a2", "a8"), n_configs=6)
m.save_model(m.ActionModel("linear", actions=["a1", "a2"]).fit(df), path)  # the old pair
real_replace, real_write = os.replace, m._write_new
calls = []
def replace(a, b):
    calls.append(b)
    if kill_at == f"rename{{len(calls)}}":
        os._exit(9)
    real_replace(a, b)
def write_new(p, write):
    if kill_at == "sidecar" and str(p).endswith(".json.new"):
        p.write_text('{{"format": "toolgrasp.Act')  # half of it, then killed
        os._exit(9)
    real_write(p, write)
m.os.replace, m._write_new = replace, write_new
m.save_model(m.ActionModel("linear", actions=["a1", "a2", "a8"]).fit(df), path)
"""


@pytest.mark.parametrize(
    ("kill_at", "survivor"),
    [("sidecar", ["a1", "a2"]), ("rename1", ["a1", "a2", "a8"]), ("rename2", ["a1", "a2", "a8"])],
)
def test_model_pair_survives_a_kill_during_save(
    tmp_path: Path, kill_at: str, survivor: list[str]
) -> None:
    """Killed while writing the new pair: the old pair loads. Killed after it was complete
    (before or between the two renames): the new pair loads. Never "tampered"."""
    from toolgrasp_cli.models import load_model, model_info

    path = tmp_path / "m.skops"
    script = _SAVE_AND_DIE.format(root=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", script, str(path), kill_at], env=_env())
    assert proc.returncode == 9
    assert model_info(path)["model_sha256_ok"]
    assert list(load_model(path).actions_) == survivor
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.skops", "m.skops.json"]


# ------------------------------------------------------------------ 10. Ctrl-C
def test_ctrl_c_says_what_was_kept_and_how_to_resume(tmp_path: Path) -> None:
    # D1's 240 trials of two objects, so that the interrupt lands mid-collection (D2's 40 once
    # finished in 3 s, before the third trial was seen stored)
    out = tmp_path / "c.mcap"
    cmd = _cli_cmd(
        "collect", "d1", "--objects", "crayons,book", "--out", str(out),
        "--config-dir", str(CONFIGS), "--workers", "1", "--no-progress",
    )  # fmt: skip
    # A shell without job control starts its background jobs with SIGINT ignored, and the
    # child would inherit that (and ignore the Ctrl-C): it gets the default disposition.
    proc = subprocess.Popen(
        cmd,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 60
    while time.time() < deadline and len(completed_ids(out)) < 3:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=30)
    text = stderr.decode()
    assert proc.returncode == 130, text
    n = len(completed_ids(out))
    assert (
        f"interrupted: {n} trials are stored in " in text and "run the same command again" in text
    )
    # it names where they are: the parts folder (the file itself is written when it finishes)
    stored = text.split("stored in ")[1].split(";")[0].split(" and ")
    assert stored and all(Path(p).exists() for p in stored), text
    assert f"{out}.parts" in stored, text
    assert "Traceback" not in text and "build time" not in text
    # The unfinished collection's warning names a real command, not "finalize".
    res = _run("inspect", str(out))
    assert res.exit_code == 0 and "finalize" not in res.output
    assert "run the same `toolgrasp collect` command again" in res.output


# ------------------------------------------------------------------ 8. workers die with the driver
def _alive(pids: list[int]) -> list[int]:
    import psutil

    alive = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                alive.append(pid)
        except psutil.NoSuchProcess:
            pass
    return alive


def test_loky_workers_and_trackers_exit_when_the_driver_is_killed_and_no_build_time(
    tmp_path: Path,
) -> None:
    import psutil

    out = tmp_path / "c.mcap"
    cmd = _cli_cmd(
        "collect", "d1", "--objects", "crayons,book", "--out", str(out),
        "--config-dir", str(CONFIGS), "--workers", "2", "--no-progress",
    )  # fmt: skip
    log = tmp_path / "stderr.txt"  # a file, not a pipe: orphans must not keep the test waiting
    with log.open("wb") as f:
        proc = subprocess.Popen(cmd, env=_env(), stdout=f, stderr=subprocess.STDOUT)
    children: list[int] = []
    try:
        deadline = time.time() + 90
        while time.time() < deadline and len(completed_ids(out)) < 2:
            time.sleep(0.05)
        children = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
        names = " ".join(" ".join(psutil.Process(c).cmdline()) for c in children)
        assert names.count("LokyProcess") == 2 and "resource_tracker" in names, names
    finally:
        proc.kill()
        proc.wait()
    deadline = time.time() + 5.0
    while time.time() < deadline and _alive(children):
        time.sleep(0.1)
    left = _alive(children)
    for pid in left:  # do not leave them running if the test fails
        os.kill(pid, signal.SIGKILL)
    assert not left, f"still alive 5 s after the driver's kill -9: {left}"
    # Every process imported PyBullet (the driver and two workers that ran trials): none of
    # them printed its build time (issue 13.10).
    assert "build time" not in log.read_text()
