"""Failure modes found by fault injection (issue 13): nothing collected is lost, nothing foreign
is overwritten, and bad input or a broken environment gives one line and a non-zero exit code,
never a traceback. Small grids only (D2's crayons: 2 trials an action, ~0.1 s each)."""

from __future__ import annotations

import errno
import os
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


# ------------------------------------------------------------------ 3. disk full
class _Disk:
    """A disk with ``free`` bytes left for the dataset's files: a write past it fails with ENOSPC
    (as a full file system does), the bytes before it are written."""

    def __init__(self, free: int) -> None:
        self.free = free


class _FullFile:
    def __init__(self, f: Any, disk: _Disk) -> None:
        self._f, self._disk = f, disk

    def write(self, b: Any) -> int:
        n = len(b)
        if n > self._disk.free:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._disk.free -= n
        return int(self._f.write(b))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


def _fill_disk(monkeypatch: pytest.MonkeyPatch, free: int) -> _Disk:
    import toolgrasp_cli.dataset.mcap_io as mcap_io

    disk, real = _Disk(free), mcap_io._open_out
    monkeypatch.setattr(mcap_io, "_open_out", lambda p, fl: _FullFile(real(p, fl), disk))
    return disk


def _leftovers(out: Path) -> list[str]:
    """Partial files: a merge's ``.mcap.tmp`` and shards without a trial."""
    left = [p.name for p in out.parent.glob("*.tmp")]
    for shard in parts_dir(out).glob("shard-*"):
        if not completed_ids_of_shard(shard):
            left.append(shard.name)
    return left


def completed_ids_of_shard(shard: Path) -> set[str]:
    from toolgrasp_cli.dataset.mcap_io import _scan_file

    return {g.trial["trial_id"] for g in _scan_file(shard, frozenset()).groups}


def test_disk_full_while_collecting_one_line_nothing_lost_then_resume(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "d.mcap"
    collect("d2", out, actions=["a1", "a8"], **KW)  # a finished dataset: 4 trials
    before = out.read_bytes()
    _fill_disk(monkeypatch, 120_000)  # room for about two more trials (~40 kB each)
    cmd = ["collect", "d2", "--objects", "crayons", "--actions", "a1,a8,a2,a3,a4,a5"]
    cmd += ["--out", str(out), "--config-dir", str(CONFIGS), "--workers", "1", "--no-progress"]
    res = _run(*cmd)
    _one_line_error(res, "No space left on device", "free space", "resume")
    assert out.read_bytes() == before
    stored = completed_ids(out)
    assert 4 < len(stored) < 12 and not _leftovers(out)
    monkeypatch.undo()
    res = _run(*cmd)
    assert res.exit_code == 0, res.output
    df = load_trials(out)
    assert len(df) == 12 and df.trial_id.is_unique and stored <= set(df.trial_id)
    assert not parts_dir(out).exists() and not _leftovers(out)


def test_disk_full_at_the_merge_is_checked_first_and_cleaned(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import toolgrasp_cli.dataset.mcap_io as mcap_io

    out = tmp_path / "d.mcap"
    collect("d2", out, actions=["a1"], **KW)
    # Not enough free space for the merge: refused before writing anything.
    monkeypatch.setattr(mcap_io, "_free_bytes", lambda folder: 1000)
    with pytest.raises(DatasetError, match="merging the 4 trials needs about"):
        collect("d2", out, actions=["a1", "a8"], **KW)
    assert len(completed_ids(out)) == 4 and not _leftovers(out)
    # The check passed, but the disk fills during the merge: the partial merge is removed.
    monkeypatch.undo()
    _fill_disk(monkeypatch, 50_000)
    with pytest.raises(DatasetError, match="cannot write the merged file"):
        collect("d2", out, actions=["a1", "a8"], **KW)
    assert len(completed_ids(out)) == 4 and not _leftovers(out)
    monkeypatch.undo()
    res = collect("d2", out, actions=["a1", "a8"], **KW)
    assert res.ran == 0 and res.total_in_file == 4 and not parts_dir(out).exists()


# ------------------------------------------------------------------ 4. damaged metadata
def _config_record_offset(data: bytes) -> int:
    """Where the ``toolgrasp.config`` metadata record starts (opcode, then its u64 length)."""
    name = b"toolgrasp.config"
    at = data.index(len(name).to_bytes(4, "little") + name)
    assert data[at - 9] == 0x0C  # the METADATA opcode
    return at - 9


def test_resume_checks_every_trials_seed_when_the_metadata_length_is_damaged(
    tmp_path: Path,
) -> None:
    out = tmp_path / "x.mcap"
    collect("d2", out, actions=["a1", "a8"], **KW)
    data = bytearray(out.read_bytes())
    data[_config_record_offset(data) + 1] ^= 0x01  # one byte of the record's length
    out.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="config metadata"):
        with pytest.raises(ConfigError, match="not collected with --seed 5"):
            collect("d2", out, actions=["a1", "a8", "a2"], seed=5, **KW)
    assert len(completed_ids(out)) == 4 and not parts_dir(out).exists()


def test_a_damaged_metadata_record_is_detected_by_its_checksum(tmp_path: Path) -> None:
    from toolgrasp_cli.dataset import read_metadata
    from toolgrasp_cli.dataset.inspect import summarize

    out = tmp_path / "x.mcap"
    collect("d2", out, actions=["a1"], **KW)
    data = out.read_bytes()
    seed_entry = b"\x04\x00\x00\x00seed\x01\x00\x00\x000"
    assert data.count(seed_entry) == 1
    out.write_bytes(data.replace(seed_entry, seed_entry[:-1] + b"5"))  # it now says seed 5
    assert any("checksum" in p for p in summarize(out).problems)
    with pytest.warns(UserWarning, match="damaged"):
        with pytest.raises(ConfigError, match="--seed 5"):
            collect("d2", out, actions=["a1", "a8"], seed=5, **KW)
    with pytest.warns(UserWarning, match="damaged"):
        res = collect("d2", out, actions=["a1", "a8"], seed=0, **KW)
    assert res.ran == 2 and res.total_in_file == 4
    assert read_metadata(out)["seed"] == "0" and not summarize(out).problems


# ------------------------------------------------------------------ 5. the model pair
def test_a_failed_save_keeps_the_old_pair_and_no_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import toolgrasp_cli.models as models

    from .test_models import make_trials, nonlinear

    df = make_trials(nonlinear, actions=("a1", "a2"), n_configs=6)
    path = models.save_model(
        models.ActionModel("linear", actions=["a1", "a2"]).fit(df), tmp_path / "m.skops"
    )
    before = path.read_bytes()

    def full(p: Path, write: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(models, "_write_new", full)
    with pytest.raises(OSError, match="No space left") as caught:
        models.save_model(models.ActionModel("linear", 1, actions=["a1"]).fit(df), path)
    assert caught.value.errno == errno.ENOSPC
    assert path.read_bytes() == before and models.load_model(path).kind == "linear"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.skops", "m.skops.json"]


# ------------------------------------------------------------------ 6. tracebacks
@pytest.mark.parametrize("theta", ["inf", "nan", "-inf"])
def test_plan_refuses_a_non_finite_pose_in_one_line(tmp_path: Path, theta: str) -> None:
    fake = tmp_path / "m.skops"
    fake.write_bytes(b"garbage")
    res = _run("plan", "--model", str(fake), "--object", "book", "--theta-deg", theta)
    _one_line_error(res, f"--theta-deg: {theta} is not a finite number")
    res = _run("plan", "--model", str(fake), "--object", "book", "--x", theta)
    _one_line_error(res, "--x:", "not a finite number")


def test_evaluate_dataset_on_a_dataset_without_trials(tmp_path: Path) -> None:
    from toolgrasp_cli.dataset.mcap_io import DatasetWriter, finalize

    empty = tmp_path / "e.mcap"
    with DatasetWriter(empty, metadata={"seed": "0"}):
        pass
    assert finalize(empty) == 0
    res = _run("evaluate", "dataset", str(empty), "--out-dir", str(tmp_path / "r"))
    _one_line_error(res, "e.mcap", "no trials")


def test_unreachable_dask_scheduler_is_one_line_within_seconds(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:  # a port where nothing listens
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "x.mcap"
    t0 = time.perf_counter()
    res = _run(
        "collect", "d2", "--objects", "crayons", "--actions", "a1", "--out", str(out),
        "--config-dir", str(CONFIGS), "--backend", "dask",
        "--scheduler", f"tcp://127.0.0.1:{port}", "--no-progress",
    )  # fmt: skip
    assert time.perf_counter() - t0 < 10.0
    _one_line_error(res, "cannot reach the Dask scheduler", f"127.0.0.1:{port}")
    assert not out.exists() and not parts_dir(out).exists()


# ------------------------------------------------------------------ 7. configs that cannot work
def _grid(tmp_path: Path, old: str, new: str) -> Path:
    text = (CONFIGS / "datasets" / "d1.toml").read_text()
    assert old in text
    path = tmp_path / "g.toml"
    path.write_text(text.replace(old, new))
    return path


def test_a_huge_grid_is_refused_before_expanding_with_its_size_and_time(tmp_path: Path) -> None:
    spots = ", ".join(["[0.17, 0.0]"] * 100)
    yaws = ", ".join(str(float(i)) for i in range(20))
    grid = tmp_path / "huge.toml"
    grid.write_text(
        (CONFIGS / "datasets" / "d1.toml")
        .read_text()
        .replace('name = "d1"', 'name = "huge"')
        .replace("repeats = 1", "repeats = 100")
        .replace("positions = [[0.10, 0.0], [0.24, 0.0], [0.17, 0.06], [0.17, -0.06]]", f"positions = [{spots}]")
        .replace("orientations_deg = [0.0, 45.0, 90.0]", f"orientations_deg = [{yaws}]")
    )  # fmt: skip
    out = tmp_path / "h.mcap"
    t0 = time.perf_counter()
    res = _run("collect", str(grid), "--out", str(out), "--config-dir", str(CONFIGS),
               "--workers", "2", "--no-progress")  # fmt: skip
    assert time.perf_counter() - t0 < 5.0
    _one_line_error(res, "10,000,000 trials", "days on 2 workers", "limit of 50,000", "--yes")
    assert not out.exists() and not parts_dir(out).exists()


def test_yes_lifts_the_grid_size_limit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import toolgrasp_cli.collect as collect_mod

    monkeypatch.setattr(collect_mod, "MAX_TRIALS", 3)  # what the CLI passes without --yes
    out = tmp_path / "y.mcap"
    cmd = ["collect", "d2", "--objects", "crayons", "--actions", "a1,a8", "--out", str(out),
           "--config-dir", str(CONFIGS), "--workers", "1", "--no-progress"]  # fmt: skip
    _one_line_error(_run(*cmd), "4 trials", "limit of 3")
    res = _run(*cmd, "--yes")
    assert res.exit_code == 0 and len(completed_ids(out)) == 4, res.output


@pytest.mark.parametrize(
    ("file", "old", "new", "needle"),
    [
        ("world.toml", "near = 0.3", "near = 3.5", "'camera': near (3.5 m) must be below far"),
        ("world.toml", "tip_length = 0.03", "tip_length = 0.2", "'tool': tip_length (0.2 m) is longer"),
        ("objects.toml", "mass = 0.30", "mass = 3.0", "'crayons': mass 3.0 is outside its own mass_range"),
        ("objects.toml", "size = [0.038, 0.12, 0.145]", "size = [0.00001, 0.12, 0.145]",
         "'crayons.size': extent 1e-05 m is below 5 mm"),
    ],
)  # fmt: skip
def test_configs_that_cannot_work_are_refused(
    tmp_path: Path, file: str, old: str, new: str, needle: str
) -> None:
    import shutil

    from toolgrasp_cli.config import load_config

    cdir = tmp_path / "configs"
    shutil.copytree(CONFIGS, cdir)
    p = cdir / file
    assert old in p.read_text()
    p.write_text(p.read_text().replace(old, new, 1))
    with pytest.raises(ConfigError) as info:
        load_config(cdir)
    msg = str(info.value)
    assert f"{file}: field {needle}" in msg and "\n" not in msg, msg


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ('objects = ["crayons", "pencils", "book", "cat_food", "bath_toy"]', "objects = []", "objects"),
        ('name = "d1"', 'name = "../x"', "plain word"),
    ],
)  # fmt: skip
def test_grids_that_cannot_work_are_refused(
    tmp_path: Path, old: str, new: str, needle: str
) -> None:
    from toolgrasp_cli.collect import plan_trials

    with pytest.raises(ConfigError, match=needle):
        plan_trials(str(_grid(tmp_path, old, new)), CONFIGS)


# ------------------------------------------------------------------ 10. small ones
def test_inspect_and_evaluate_plans_refuse_a_foreign_or_wrong_file(tmp_path: Path) -> None:
    foreign = tmp_path / "other.mcap"
    _foreign_mcap(foreign)
    _one_line_error(_run("inspect", str(foreign)), "other.mcap", "not a toolgrasp dataset")
    fake = tmp_path / "m.skops"
    fake.write_bytes(b"garbage")
    res = _run("evaluate", "plans", "--model", str(fake), "--d1", str(foreign),
               "--out-dir", str(tmp_path / "r"), "--config-dir", str(CONFIGS))  # fmt: skip
    _one_line_error(res, "other.mcap", "not a toolgrasp dataset")
    d2 = tmp_path / "d2.mcap"
    collect("d2", d2, actions=["a1"], **KW)
    res = _run("evaluate", "plans", "--model", str(fake), "--d1", str(d2),
               "--out-dir", str(tmp_path / "r"), "--config-dir", str(CONFIGS))  # fmt: skip
    _one_line_error(res, "--d1", "d2.mcap", "no trials of grid d1", "holds d2")


def test_a_directory_as_model_says_so(tmp_path: Path) -> None:
    res = _run("plan", "--model", str(tmp_path), "--object", "book",
               "--config-dir", str(CONFIGS))  # fmt: skip
    _one_line_error(res, "is a directory, not a model file")


# ------------------------------------------------------------------ 9. objects from the config
def test_dataset_report_has_rows_for_an_object_beyond_the_papers_five(tmp_path: Path) -> None:
    import pandas as pd

    from toolgrasp_cli.analysis.dataset import dataset_report, fig5a_table

    from .synthetic import synthetic_trials
    from .tables import has_row

    df = synthetic_trials("d1", objects=["crayons", "book"])
    sixth = df[df.object == "crayons"].assign(
        object="shoebox", trial_id=lambda d: d.trial_id.str.replace("crayons", "shoebox")
    )
    df = pd.concat([sixth, df], ignore_index=True)  # a grid that lists it first
    assert list(fig5a_table(df).index) == ["shoebox", "crayons", "book"]
    res = dataset_report(df, tmp_path)
    report = (tmp_path / "dataset.md").read_text()
    # the shoebox's trials are the crayon box's: as many unrescuable, and no paper figure
    un = res["unrescuable"]
    assert (
        un["shoebox"] == un["crayons"] and un["total"] == un["shoebox"] + un["crayons"] + un["book"]
    )
    assert has_row(report, "unrescuable: shoebox", "–", str(un["shoebox"]))
    assert has_row(report, "unrescuable: pencils", "6", "–")  # the paper's row, not ours
