"""The command line: one face for every command (names, help, flags, a last line with the
time); bad input gives one line on stderr naming what is wrong and exit code 2; nothing is
simulated when the config is refused; ``plan`` starts without the heavy libraries."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from toolgrasp_cli.cli import app
from toolgrasp_cli.config import Config

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
runner = CliRunner()


def _run(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args))


def _commands() -> dict[str, Any]:
    """Every command (typer's click objects) by its path, e.g. ``"evaluate errors"``."""
    found: dict[str, Any] = {}

    def walk(cmd: Any, path: str) -> None:
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                walk(sub, f"{path} {name}".strip())
        else:
            found[path] = cmd

    walk(typer.main.get_command(app), "")
    return found


def test_version_is_the_packages_and_a_flag() -> None:
    res = _run("--version")
    want = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert res.exit_code == 0 and res.output == f"toolgrasp {want}\n"
    help_text = _run("--help").output
    line = next(ln for ln in help_text.splitlines() if "--version" in ln)
    assert "Print the version" in line and "<bool>" not in line


def test_help_lists_every_command_and_every_option_says_what_it_is() -> None:
    commands = _commands()
    assert set(commands) == {
        "collect", "train", "inspect", "plan", "report", "evaluate dataset", "evaluate errors",
        "evaluate accuracy", "evaluate plans", "evaluate world", "evaluate rescue",
        "evaluate learning-curve", "evaluate parameters", "evaluate spread",
    }  # fmt: skip
    top = _run("--help").output
    assert all(name.split()[0] in top for name in commands)
    for name, cmd in commands.items():
        for param in cmd.params:
            assert getattr(param, "help", None), f"{name}: {param.name} has no help"
        res = _run(*name.split(), "--help")
        assert res.exit_code == 0 and "<bool>" not in res.output, (name, res.output)
        # a paragraph of the help is one line, for the console to wrap (the source's line
        # breaks, mid-sentence, would show as they are)
        assert cmd.help and all("\n" not in para for para in cmd.help.split("\n\n")), name


def test_each_option_name_means_one_thing() -> None:
    """``--kind``/``--kinds``: model kinds; ``--model``: a model file; ``--out``: an output file;
    ``--out-dir``: an output folder (defaulting to where ``toolgrasp report`` looks)."""
    seen: set[str] = set()
    for name, cmd in _commands().items():
        for p in cmd.params:
            if p.param_type_name != "option":
                continue
            opt = p.opts[0]
            seen.add(opt)
            if opt == "--model":
                assert p.required and "model file" in (p.help or ""), name
            elif opt in ("--kind", "--kinds"):
                assert "kind" in (p.help or "") and isinstance(p.default, str), name
            elif opt == "--out":
                assert p.default is None and "file" in (p.help or ""), name
            elif opt == "--out-dir":
                assert "Folder" in (p.help or "") and str(p.default).startswith("reports"), name
    assert {"--model", "--kind", "--kinds", "--out", "--out-dir"} <= seen
    assert "--models" not in seen


@pytest.mark.parametrize(
    "args",
    [
        ["train", "d.mcap", "--model", "gp"],
        ["evaluate", "errors", "--train", "d.mcap", "--models", "gp"],
        ["evaluate", "dataset", "d.mcap", "--out", "r"],
    ],
)
def test_old_spellings_are_refused(args: list[str]) -> None:
    res = _run(*args)
    assert res.exit_code == 2 and "No such option" in res.output, res.output


@pytest.mark.parametrize(
    ("command", "args", "message"),
    [
        ("collect", ["d1", "--workers", "-1"], "Invalid value for '--workers'"),
        ("evaluate rescue", ["--model", "m.skops", "--workers", "-2"], "'--workers'"),
        ("evaluate learning-curve", ["--train", "a", "--rescue-n", "-1"], "'--rescue-n'"),
        ("plan", ["--model", "m.skops", "--depth", "7"], "Invalid value for '--depth'"),
        ("plan", ["--model", "m.skops", "--depth", "two"], "valid integer"),
        ("plan", ["--depth", "2"], "Missing option '--model'"),
        ("train", [], "Missing argument 'datasets'"),
        ("evaluate dataset", ["d.mcap", "--out", "r"], "No such option: --out"),
    ],
)
def test_the_command_lines_own_refusals_are_one_line_too(
    command: str, args: list[str], message: str
) -> None:
    """A refusal of typer's (an option out of its range, missing, unknown or of the wrong type)
    is printed like the project's own: one line on stderr, ``error:`` first, the option named
    and the command's help pointed at, exit code 2 (typer would frame it in a panel below the
    usage)."""
    res = _run(*command.split(), *args)
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert lines[0].startswith("error:") and message in lines[0], res.output
    assert lines[0].endswith(f"(see 'toolgrasp {command} --help')"), res.output


def test_an_error_prints_a_bracket_in_a_path_as_it_is(tmp_path: Path) -> None:
    """The error line is not read as markup: a path with ``[...]`` in it is shown whole."""
    res = _run("train", str(tmp_path / "[run 3]" / "d.mcap"), "--out", str(tmp_path / "m.skops"))
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1 and "[run 3]/d.mcap" in lines[0], res.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["train", "d.mcap", "--kind", "svm"],
            "--kind: 'svm' is not one model kind (known: linear",
        ),
        (["train", "d.mcap", "--kind", "gp,linear"], "--kind: 'gp,linear' is not one model"),
        (["train", "d.mcap", "--kind", "gp", "--min-samples-leaf", "2"], "applies to et_box's"),
        (["evaluate", "errors", "--train", "d.mcap", "--kinds", "gp,svm"], "--kinds: 'gp,svm'"),
        (["evaluate", "accuracy", "--train", "d.mcap", "--kinds", ""], "--kinds: ''"),
    ],
)
def test_bad_kinds_are_refused_before_anything_is_read(args: list[str], message: str) -> None:
    res = _run(*args)
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1 and message in lines[0], res.output


def test_train_sets_the_leaves_of_et_box_trees(small_dataset: Path, tmp_path: Path) -> None:
    """``--min-samples-leaf`` reaches the trees and the metadata, and a leaf of no trial is
    refused by the option itself."""
    from toolgrasp_cli.models import load_model, sidecar_path

    out = tmp_path / "et.skops"
    res = _run("train", str(small_dataset), "--out", str(out), "--min-samples-leaf", "3")
    assert res.exit_code == 0, res.output
    meta = json.loads(sidecar_path(out).read_text())
    assert meta["params"]["min_samples_leaf"] == 3
    forest = load_model(out).models_["a1"]["regressors"][0]
    assert min(e.tree_.n_node_samples[e.tree_.children_left < 0].min() for e in forest) >= 3
    res = _run("train", str(small_dataset), "--out", str(out), "--min-samples-leaf", "0")
    assert res.exit_code == 2 and "--min-samples-leaf" in res.output, res.output


def test_train_sets_the_share_of_inputs_et_box_splits_choose_among(
    small_dataset: Path, tmp_path: Path
) -> None:
    """``--max-features`` reaches the trees and the metadata (by default, None: half of a
    fixed action's six inputs, three), and a share of none, or the option for another kind,
    is refused in one line."""
    from toolgrasp_cli.models import load_model, sidecar_path

    out = tmp_path / "et.skops"
    for given, share, inputs in ((None, None, 3), ("0.34", 0.34, 2), ("1", 1.0, 6)):
        extra = [] if given is None else ["--max-features", given]
        res = _run("train", str(small_dataset), "--out", str(out), "--actions", "a1", *extra)
        assert res.exit_code == 0, res.output
        assert json.loads(sidecar_path(out).read_text())["params"]["max_features"] == share
        forest = load_model(out).models_["a1"]["regressors"][0]
        assert {e.max_features_ for e in forest.estimators_} == {inputs}
    for args in (["--max-features", "0"], ["--max-features", "1.5"]):
        res = _run("train", str(small_dataset), "--out", str(out), *args)
        assert res.exit_code == 2 and "--max-features" in res.output, res.output
    res = _run(
        "train", str(small_dataset), "--out", str(out), "--kind", "linear", "--max-features", "0.5"
    )
    lines = res.output.strip().splitlines()
    assert res.exit_code != 0 and len(lines) == 1 and "--max-features applies to" in lines[0]


@pytest.fixture(scope="module")
def linear_model(small_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``toolgrasp train --kind linear`` with the default ``--out``, in a folder of its own."""
    folder = tmp_path_factory.mktemp("train")
    cmd = [sys.executable, "-m", "toolgrasp_cli.cli", "train", str(small_dataset)]
    res = subprocess.run(
        [*cmd, "--kind", "linear", "--no-progress"],
        cwd=folder,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    path = folder / "models" / "linear.skops"
    assert res.stdout.strip() == f"linear model: {Path('models') / 'linear.skops'}"
    assert res.stderr.strip().splitlines()[-1].startswith("toolgrasp train: done in ")
    return path


def test_plan_starts_without_heavy_libraries_and_plans_as_the_full_model(
    linear_model: Path, tmp_path: Path, cfg: Config
) -> None:
    """``plan`` reads the model's prediction arrays (no scikit-learn, skops, pandas or
    matplotlib is imported) and its tree is the one the full model gives, node for node."""
    from toolgrasp_cli.execution import Executor, placement_at
    from toolgrasp_cli.models import load_model

    tree_json = tmp_path / "tree.json"
    code = (
        "import sys; from toolgrasp_cli.cli import app\n"
        "try:\n    app(sys.argv[1:])\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "heavy = {n.split('.')[0] for n in sys.modules} & {'sklearn', 'skops', 'pandas', "
        "'matplotlib', 'dask'}\nprint('heavy:', ','.join(sorted(heavy)) or 'none')"
    )
    args = ["plan", "--model", str(linear_model), "--object", "book", "--x", "0.12"]
    args += ["--theta-deg", "20", "--tree-json", str(tree_json), "--config-dir", str(CONFIGS)]
    res = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "heavy: none" in res.stdout and "plans by u" in res.stdout, res.stdout
    # the result line (longer than the 80 columns of a pipe) stays whole for a log or grep
    line = next(ln for ln in res.stdout.splitlines() if "perceived" in ln)
    assert len(line) > 80 and " mm; " in line and "g(now)=" in line, res.stdout
    assert res.stderr.strip().splitlines()[-1].startswith("toolgrasp plan: done in ")
    got = json.loads(tree_json.read_text())
    with Executor(cfg, load_model(linear_model)) as ex:
        tree, _ = ex.plan(placement_at(cfg, "book", 0.12, 0.0, 20.0), seed=0)
    want = json.loads(tree.to_json())
    assert got["nodes"] == want["nodes"] and got["unavailable"] == want["unavailable"]


def test_plan_says_when_every_action_is_unavailable_and_why(
    linear_model: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from toolgrasp_cli.planning import Planner

    def nothing(self: Planner, queries: list[tuple[str, object, object]]) -> list[tuple[bool, str]]:
        return [
            (False, "no arm solution" if a == "a8" else "tool path collides with a wall")
            for a, _, _ in queries
        ]

    monkeypatch.setattr(Planner, "available_many", nothing)
    res = _run("plan", "--model", str(linear_model), "--object", "book", "--x", "0.12")
    assert res.exit_code == 0, res.output
    assert "every action is unavailable at the perceived state" in res.output
    assert "a1, a2, a3, a4, a5, a6, a7, a9, a10: tool path collides with a wall" in res.output
    assert "a8: no arm solution" in res.output and "predicted graspable" not in res.output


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


def test_a_command_refused_before_any_work_prints_its_error_alone(tmp_path: Path) -> None:
    """No progress bar of a step that never started: the one line says what is wrong."""
    out = tmp_path / "x.mcap"
    res = _run("collect", "d1", "--out", str(out), "--config-dir", str(tmp_path / "nope"))
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "config directory not found" in lines[0], res.output
    res = _run("train", str(tmp_path / "none.mcap"), "--out", str(tmp_path / "m.skops"))
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "no such dataset" in lines[0], res.output


def test_an_output_folder_that_is_a_file_is_one_line(tmp_path: Path) -> None:
    """A file given where a report folder goes: one line naming it, not a traceback, and
    the file is left as it was."""
    taken = tmp_path / "taken"
    taken.write_text("keep me")
    d1 = ROOT / "tests" / "data" / "legacy-json.mcap"
    for args in (
        ("evaluate", "dataset", str(d1), "--out-dir", str(taken)),
        ("evaluate", "dataset", str(d1), "--out-dir", str(taken / "sub")),
    ):
        res = _run(*args)
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert res.exit_code == 2 and len(lines) == 1, res.output
        assert "taken" in lines[0] and "Traceback" not in res.output
    assert taken.read_text() == "keep me"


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
    # the grids there are, by name, so that a mistyped one is easy to mend
    assert res.exit_code == 2 and "no grid 'd9'" in res.output and "no d9.toml" in res.output
    assert "d1, d2, r10k" in " ".join(res.output.split())
    assert len(res.output.strip().splitlines()) == 1
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    res = _run("inspect", str(junk))
    assert res.exit_code == 2 and "junk.mcap: not an MCAP file" in res.output
    assert "Traceback" not in res.output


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
    assert res.exit_code == 2 and "m.skops.json not found" in res.output


def test_train_takes_a_subset_of_actions_and_plan_refuses_it_in_a_world_of_ten(
    tmp_path: Path, small_dataset: Path
) -> None:
    """``train --actions a1,a8`` trains those two (the metadata lists them); a list with an
    unknown action is refused before the data is read; ``plan`` and ``evaluate rescue`` refuse
    the model in the default world, which enables all ten, and say what to change."""
    path = tmp_path / "two.skops"
    res = _run("train", str(small_dataset), "--kind", "linear", "--actions", "a8,a1",
               "--out", str(path), "--no-progress")  # fmt: skip
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "two.skops.json").read_text())["actions"] == ["a1", "a8"]
    for bad in ("a1,a11", ",", "some"):
        res = _run("train", "none.mcap", "--actions", bad, "--out", str(tmp_path / "x.skops"))
        lines = res.output.strip().splitlines()
        assert res.exit_code == 2 and len(lines) == 1 and "--actions:" in lines[0], res.output
    rescue = ["evaluate", "rescue", "--n", "1", "--out-dir", str(tmp_path / "r")]
    for cmd in (["plan", "--object", "book"], rescue):
        res = _run(*cmd, "--model", str(path))
        lines = res.output.strip().splitlines()
        assert res.exit_code == 2 and len(lines) == 1, res.output
        assert "missing a2" in lines[0] and "actions.toml" in lines[0], res.output


def test_an_out_dir_that_is_a_file_and_an_os_error_are_one_plain_line(tmp_path: Path) -> None:
    """``--out-dir`` naming a file is refused by the option (the analysis failed on its first
    write with ``[Errno 17] File exists``); an error of the operating system reads ``path:
    reason``, without Python's ``[Errno N]``."""
    afile = tmp_path / "notes.txt"
    afile.write_text("mine\n")
    res = _run("evaluate", "dataset", "d.mcap", "--out-dir", str(afile))
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert f"{afile} is a file, not a folder" in lines[0] and afile.read_text() == "mine\n"
    res = _run("train", "d.mcap", "--out", str(afile / "m.skops"))  # its folder is a file
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert lines[0] == f"error: {afile}: File exists", res.output

    from toolgrasp_cli.cli.face import _message

    e = FileNotFoundError(2, "No such file or directory", "/proc/x")
    assert _message(e) == "/proc/x: No such file or directory"
    assert _message(FileNotFoundError("d.mcap: no such dataset")) == "d.mcap: no such dataset"


def test_plan_warns_of_a_model_trained_in_another_world(linear_model: Path, tmp_path: Path) -> None:
    """A model records the world configs of its trials (``config_digests``); ``plan`` in a
    world whose config differs (here the tool tip's friction) warns in one line and plans all
    the same, and in the model's own world says nothing."""
    meta = json.loads(linear_model.with_name(linear_model.name + ".json").read_text())
    assert meta["config_digests"] == [_digest(CONFIGS)]
    changed = tmp_path / "configs"
    shutil.copytree(CONFIGS, changed)
    world = changed / "world.toml"
    world.write_text(world.read_text().replace("tip_friction = 1.6", "tip_friction = 1.2"))
    assert _digest(changed) != meta["config_digests"][0]
    plan = ["plan", "--model", str(linear_model), "--object", "book", "--depth", "1"]
    res = _run(*plan, "--config-dir", str(changed))
    warnings = [ln for ln in res.output.splitlines() if ln.startswith("warning:")]
    assert res.exit_code == 0 and len(warnings) == 1, res.output
    assert "another world config" in warnings[0] and "book@" in res.output
    res = _run(*plan)
    assert res.exit_code == 0 and "warning:" not in res.output, res.output


def _digest(folder: Path) -> str:
    from toolgrasp_cli.config import load_config

    return load_config(folder).digest()


def test_inspect_summarizes_a_model_and_says_when_its_file_is_damaged(
    linear_model: Path, small_dataset: Path, tmp_path: Path
) -> None:
    """``inspect`` of a model: what it was trained on (the dataset and its hash, the world
    config), its actions and trials, and whether its files match their hashes; ``--json`` gives
    the whole metadata. A model whose file was changed after saving says so, and ``inspect``
    exits with 1 (a script checking models sees it)."""
    res = _run("inspect", str(linear_model))
    assert res.exit_code == 0, res.output
    meta = json.loads(linear_model.with_name(linear_model.name + ".json").read_text())
    flat = re.sub(r"[\s│┃┌┐└┘├┤┬┴┼─━]", "", res.output)  # the table's cells fold long paths
    for text in ("linear", str(small_dataset), meta["datasets"][0]["sha256"][:12],
                 meta["config_digests"][0], "a10", "modelfile", "matchesitsmetadata"):  # fmt: skip
        assert text.replace(" ", "") in flat, (text, res.output)
    res = _run("inspect", str(linear_model), "--json")
    info = json.loads(res.output[: res.output.rindex("}") + 1])
    assert info["model_sha256_ok"] is True and info["training_scores"]
    damaged = tmp_path / "m.skops"
    shutil.copy(linear_model, damaged)
    shutil.copy(linear_model.with_name(linear_model.name + ".json"), tmp_path / "m.skops.json")
    with damaged.open("ab") as f:
        f.write(b"\0")
    res = _run("inspect", str(damaged))
    assert res.exit_code == 1 and "DOES NOT MATCH" in res.output, res.output
    last = res.output.strip().splitlines()[-1]  # the failed check, after the whole summary
    assert last.startswith("error: ") and "the model file does not match the hashes" in last


def test_report_refuses_a_folder_without_results(tmp_path: Path) -> None:
    """``toolgrasp report`` on a missing folder, or on one no analysis wrote into, says so in
    one line and writes no report of empty tables."""
    for folder, message in ((tmp_path / "none", "no such reports folder"),
                            (tmp_path, "no analysis results in it")):  # fmt: skip
        res = _run("report", str(folder))
        lines = res.output.strip().splitlines()
        assert res.exit_code == 2 and len(lines) == 1 and message in lines[0], res.output
    assert not list(tmp_path.rglob("REPORT.md"))


def test_an_output_never_replaces_a_dataset(small_dataset: Path, tmp_path: Path) -> None:
    """A dataset's name given by mistake as ``train --out``, ``plan --log`` or ``plan
    --tree-json`` is refused in one line before any work, and the dataset is left as it was
    (each used to replace it), as is a model's name as ``collect --out``; so are a ``--log``
    without ``--execute`` (it logged nothing) and a ``--tree-json`` in a missing folder
    (refused only once the tree was grown)."""
    data = tmp_path / "d.mcap"
    shutil.copy(small_dataset, data)
    before = data.read_bytes()
    plan = ["plan", "--model", "m.skops", "--object", "book"]
    for args, message in (
        (["train", str(data), "--out", str(data)], "a model file must end in .skops"),
        (["collect", "d2", "--out", str(tmp_path / "d2.skops")], "its name ends in .mcap"),
        ([*plan, "--execute", "--log", str(data)], "is not an execution log"),
        ([*plan, "--log", str(tmp_path / "new.mcap")], "give --execute too"),
        ([*plan, "--tree-json", str(tmp_path / "none" / "t.json")], "does not exist"),
        ([*plan, "--tree-json", str(data)], "to a .json file"),
    ):
        res = _run(*args)
        lines = res.output.strip().splitlines()
        assert res.exit_code == 2 and len(lines) == 1 and message in lines[0], res.output
    assert data.read_bytes() == before and not (tmp_path / "new.mcap").exists()
    assert not list(tmp_path.glob("d2.skops*"))  # no dataset under a model's name


@pytest.mark.parametrize("cmd", [["train"], ["evaluate", "dataset"]])
def test_missing_dataset(cmd: list[str], tmp_path: Path) -> None:
    res = _run(*cmd, str(tmp_path / "none.mcap"))
    assert res.exit_code == 2 and "none.mcap: no such dataset" in res.output


def test_analyses_of_grasps_refuse_a_dataset_without_labels(tmp_path: Path) -> None:
    """A dynamics-only dataset (``grasp_labels=False``) trains models but cannot feed the
    graspability analyses: they say so in one line instead of failing inside."""
    from toolgrasp_cli.collect import collect

    data = tmp_path / "dyn.mcap"
    kw = {"config_dir": ROOT / "configs", "workers": 1, "objects": ["book"], "actions": ["a1"]}
    collect("d2", data, grasp_labels=False, **kw)  # type: ignore[arg-type]
    for cmd in (
        ["evaluate", "dataset", str(data), "--out-dir", str(tmp_path / "r")],
        ["evaluate", "accuracy", "--train", str(data), "--out-dir", str(tmp_path / "a")],
    ):
        res = _run(*cmd)
        assert res.exit_code == 2, res.output
        assert "no grasp labels" in res.output and cmd[1] in res.output


def test_inspect_writes_the_trials_as_csv_and_refuses_to_overwrite_a_dataset(
    small_dataset: Path, linear_model: Path, tmp_path: Path
) -> None:
    """``inspect --csv`` writes one row per trial with the columns of ``load_trials``, the
    same values once read back; a target that is not a .csv file (the dataset itself, passed
    by mistake) is refused in one line and left as it was, as is a model given as the input."""
    import pandas as pd

    from toolgrasp_cli.dataset import load_trials

    out = tmp_path / "trials.csv"
    res = _run("inspect", str(small_dataset), "--csv", str(out))
    assert res.exit_code == 0, res.output
    table, back = load_trials(small_dataset), pd.read_csv(out, keep_default_na=True)
    assert list(back.columns) == list(table.columns) and len(back) == len(table) == 180
    assert list(back.trial_id) == list(table.trial_id) and list(back.status) == list(table.status)
    for col in ("x", "theta", "x_after", "d_after"):
        assert np.allclose(back[col], table[col].astype(float), equal_nan=True), col
    assert (back.graspable.astype("boolean") == table.graspable).all()
    assert f"180 trials, {len(table.columns)} columns" in res.output
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary left beside it
    before = small_dataset.read_bytes()
    for target, message in (
        (small_dataset, "a CSV export must end in .csv"),
        (tmp_path, "a CSV export must end in .csv"),
        (tmp_path / "none" / "t.csv", "does not exist"),
    ):
        res = _run("inspect", str(small_dataset), "--csv", str(target))
        lines = res.output.strip().splitlines()  # refused before the dataset is read
        assert res.exit_code == 2 and len(lines) == 1 and message in lines[0], res.output
        assert lines[0].startswith("error:")
    assert small_dataset.read_bytes() == before
    res = _run("inspect", str(linear_model), "--csv", str(out))
    assert res.exit_code == 2 and "a model has no trials to write" in res.output
