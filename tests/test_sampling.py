"""Sampled grids (issue 'learning at scale'): poses drawn by a seeded Sobol sequence over each
object's free footprint, every one inside the cell, never the rescue benchmark's, and the same
trial machinery (ids, seeds, sizes) as the enumerated grids."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from toolgrasp_cli.collect import plan_trials
from toolgrasp_cli.config import Config, ConfigError, load_grid
from toolgrasp_cli.rescue import draw_configurations
from toolgrasp_cli.sampling import fits_in_cell
from toolgrasp_cli.trials import expand_grid

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _grid(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "g.toml"
    path.write_text('name = "g"\nobjects = ["crayons", "book"]\n' + body)
    return path


def test_shipped_random_grids_are_10k_and_2k_inside_the_cell(cfg: Config) -> None:
    _, r10k, _, big = plan_trials("r10k", CONFIGS)
    _, _, _, small = plan_trials("r2k", CONFIGS)
    assert len(big) == r10k.size() == 10_000 and len(small) == 2_000
    assert len({s.trial_id for s in big}) == 10_000
    poses = {(s.object, s.position): (s.x, s.y, s.yaw) for s in big}
    assert len(poses) == 1_000
    assert all(
        fits_in_cell(cfg, o, x, y, math.degrees(yaw)) for (o, _), (x, y, yaw) in poses.items()
    )
    # r2k is drawn apart from r10k: a held-out test set of other configurations.
    assert not {(s.object, s.x, s.y) for s in small} & {(s.object, s.x, s.y) for s in big}
    # Spread over the cell, not clustered: every object's poses reach both halves in x and y,
    # and yaws cover [-90, 90).
    for obj in r10k.objects:
        xs = [p[0] for (o, _), p in poses.items() if o == obj]
        ys = [p[1] for (o, _), p in poses.items() if o == obj]
        yaws = [math.degrees(p[2]) for (o, _), p in poses.items() if o == obj]
        assert min(xs) < 0.12 and max(xs) > 0.26 and min(ys) < -0.08 and max(ys) > 0.08
        assert min(yaws) < -80 and max(yaws) > 80


def test_training_poses_are_never_the_rescue_benchmarks(cfg: Config) -> None:
    _, _, _, specs = plan_trials("r2k", CONFIGS)
    train = {(s.object, round(s.x, 4), round(s.y, 4)) for s in specs}
    for seed in (0, 1):
        bench = {(c.object, c.x, c.y) for c in draw_configurations(cfg, 50, seed)}
        assert not train & bench


def test_a_seeded_subset_of_actions_per_pose(tmp_path: Path, cfg: Config) -> None:
    path = _grid(
        tmp_path, "[sampling]\nconfigurations = 30\nseed = 4\nactions_per_configuration = 3\n"
    )
    g = load_grid(path, cfg, CONFIGS)
    specs = expand_grid(g, cfg)
    assert len(specs) == g.size() == 2 * 30 * 3
    per_pose: dict[tuple[str, int], list[str]] = {}
    for s in specs:
        per_pose.setdefault((s.object, s.position), []).append(s.action)
    assert all(len(v) == 3 and len(set(v)) == 3 for v in per_pose.values())
    assert len({tuple(v) for v in per_pose.values()}) > 10  # subsets differ from pose to pose
    # Every action is drawn about equally often (60 poses x 3 of 10 actions: 18 expected).
    counts = [sum(a in v for v in per_pose.values()) for a in g.actions]
    assert min(counts) >= 8 and max(counts) <= 30
    assert [s.trial_id for s in expand_grid(load_grid(path, cfg, CONFIGS), cfg)] == [
        s.trial_id for s in specs
    ]  # the same file, the same trials
    other = _grid(tmp_path, "[sampling]\nconfigurations = 30\nseed = 5\n")
    assert {s.x for s in expand_grid(load_grid(other, cfg, CONFIGS), cfg)} != {s.x for s in specs}


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("[sampling]\nconfigurations = 0\n", "configurations"),
        ('[sampling]\nconfigurations = 5\nmethod = "grid"\n', "method"),
        ("[sampling]\nconfigurations = 5\nactions_per_configuration = 11\n", "exceeds the 10"),
        (
            "[sampling]\nconfigurations = 5\n[layout.default]\npositions = [[0.1, 0.0]]\n"
            "orientations_deg = [0.0]\n",
            "not both",
        ),
        ("", "no 'layout'"),
    ],
)
def test_bad_sampling_is_refused_in_one_line(
    tmp_path: Path, cfg: Config, body: str, needle: str
) -> None:
    with pytest.raises(ConfigError, match=needle) as e:
        load_grid(_grid(tmp_path, body), cfg, CONFIGS)
    assert "\n" not in str(e.value)


def test_a_sampled_grid_collects_resumes_and_loads_like_d1(tmp_path: Path) -> None:
    from toolgrasp_cli.collect import collect
    from toolgrasp_cli.dataset import load_trials

    path = _grid(tmp_path, 'actions = ["a1", "a8"]\n[sampling]\nconfigurations = 2\nseed = 3\n')
    out = tmp_path / "g.mcap"
    first = collect(str(path), out, config_dir=CONFIGS, workers=1, objects=["book"])
    assert first.ran == 4 and first.total_in_file == 4
    again = collect(str(path), out, config_dir=CONFIGS, workers=1, objects=["book"])
    assert again.ran == 0 and again.skipped == 4
    df = load_trials(out)
    assert sorted(df["trial_id"]) == sorted(
        f"g/book/p{p}/o0/{a}/r0" for p in (0, 1) for a in ("a1", "a8")
    )
    # The drawn placement is the sampled pose plus the grid's variation (a few mm at most).
    _, _, _, specs = plan_trials(str(path), CONFIGS, objects=["book"])
    nominal = {s.trial_id: (s.x, s.y) for s in specs}
    for tid, x, y in zip(df["trial_id"], df["drawn_x"], df["drawn_y"], strict=True):
        assert math.hypot(x - nominal[tid][0], y - nominal[tid][1]) < 0.01


def test_the_planner_does_not_import_scipy_stats() -> None:
    """`toolgrasp plan` imports the executor, which imports this module; ``scipy.stats`` costs
    half a second to import and only a draw needs it (``docs/benchmarks.md``)."""
    code = (
        "import sys, toolgrasp_cli.execution, toolgrasp_cli.planning, toolgrasp_cli.sampling; "
        "print('scipy.stats' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stdout + out.stderr
