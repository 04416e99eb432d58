"""A bad config is refused before any simulation, with one line naming file, field and problem."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from toolgrasp_cli.config import ConfigError, load_config, load_grid
from toolgrasp_cli.trials import expand_grid

ROOT = Path(__file__).resolve().parents[1]

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture()
def cdir(tmp_path: Path) -> Path:
    d = tmp_path / "configs"
    shutil.copytree(CONFIGS, d)
    return d


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, 1))


@pytest.mark.parametrize(
    ("file", "old", "new", "match"),
    [
        (
            "objects.toml",
            "size = [0.13, 0.21, 0.015]",
            "size = [-0.13, 0.21, 0.015]",
            r"objects.toml: field 'book.size.0'",
        ),
        (
            "objects.toml",
            "size = [0.13, 0.21, 0.015]",
            "",
            r"objects.toml: field 'book.size': missing required field",
        ),
        (
            "objects.toml",
            "size = [0.13, 0.21, 0.015]",
            "size = [0.13, 0.21, 0.35]",
            r"book.size.*does not fit",
        ),
        ("objects.toml", "mass = 0.20", "mass = nan", r"field 'book.mass': .*finite number"),
        (
            "world.toml",
            "cell_width = 0.38",
            "cell_width = 0",
            r"world.toml: field 'shelf.cell_width': .*greater than 0",
        ),
        ("world.toml", "cell_width = 0.38", "cell_widht = 0.38", r"shelf.cell_widht.*[Ee]xtra"),
        (  # 5 cm a step would pass through the book unseen
            "world.toml",
            "speed = 0.10",
            "speed = 6.0",
            r"world.toml: .*tool.speed 6.0 m/s moves the tool 50.0 mm a step.*contacts would be",
        ),
        (
            "actions.toml",
            'enabled = ["a1",',
            'enabled = ["a11", "a1",',
            r"actions.toml: field 'enabled'.*a11",
        ),
        (
            "actions.toml",
            "press_force = 6.0",
            "press_force = -1",
            r"field 'params.press_force': .*greater than 0",
        ),
        ("world.toml", "[sim]", "[sim\n", r"world.toml: not valid TOML"),
    ],
)
def test_bad_config_is_refused(cdir: Path, file: str, old: str, new: str, match: str) -> None:
    _edit(cdir / file, old, new)
    with pytest.raises(ConfigError, match=match) as exc:
        load_config(cdir)
    assert "\n" not in str(exc.value)


def test_missing_file_and_dir(cdir: Path, tmp_path: Path) -> None:
    (cdir / "actions.toml").unlink()
    with pytest.raises(ConfigError, match=r"actions\.toml: file not found"):
        load_config(cdir)
    with pytest.raises(ConfigError, match=r"config directory not found .*--config-dir"):
        load_config(tmp_path / "nope")


def test_bad_grids_are_refused(cdir: Path) -> None:
    cfg = load_config(cdir)
    g = cdir / "datasets" / "d1.toml"
    _edit(g, '"book", "cat_food"', '"book", "toaster", "cat_food"')
    with pytest.raises(ConfigError, match=r"d1.toml: field 'objects': unknown object 'toaster'"):
        load_grid("d1", cfg, cdir)
    _edit(g, '"book", "toaster", "cat_food"', '"book", "cat_food"')
    _edit(g, "[0.24, 0.0]", "[0.45, 0.0]")
    with pytest.raises(ConfigError, match=r"positions\[1\].*outside the cell"):
        load_grid("d1", cfg, cdir)
    _edit(g, "[0.45, 0.0]", "[0.34, 0.0]")
    with pytest.raises(
        ConfigError, match=r"d1.toml: field 'layout.default.positions\[1\]'.*does not fit"
    ):
        load_grid("d1", cfg, cdir)


def test_the_shipped_grids_have_the_papers_sizes(cdir: Path) -> None:
    cfg = load_config(cdir)
    assert len(expand_grid(load_grid("d1", cfg, cdir), cfg)) == 600
    assert len(expand_grid(load_grid("d2", cfg, cdir), cfg)) == 100


def test_code_defaults_are_the_shipped_toml() -> None:
    """A model built without a file (``WorldConfig()``, ``ActionsConfig()``) holds what the
    shipped TOML files say, field for field, so the two cannot tell different stories."""
    from pydantic import BaseModel

    from toolgrasp_cli.config import ActionsConfig, WorldConfig

    shipped = load_config(Path(__file__).resolve().parents[1] / "configs")

    def differ(a: object, b: object, path: str) -> list[str]:
        if isinstance(a, BaseModel) and isinstance(b, BaseModel):
            return [
                d
                for k in type(a).model_fields
                for d in differ(getattr(a, k), getattr(b, k), f"{path}.{k}")
            ]
        return [] if a == b else [f"{path}: code {a!r}, toml {b!r}"]

    found = differ(WorldConfig(), shipped.world, "world")
    found += differ(ActionsConfig(), shipped.actions, "actions")
    # The one exception: parameter ranges are opt-in (a config without them has only fixed
    # actions), so their code default is none; the shipped file declares them.
    assert found == [f for f in found if f.startswith("actions.parameters:")], found
    assert len(found) == 1 and shipped.actions.parameters, found


def test_every_moved_number_is_read_from_the_toml(tmp_path: Path) -> None:
    """The numbers that used to live in code (grasp evaluator, IK tolerances, planner step,
    gantry gains, object friction, clustering and outlier removal, the grasp-check lift) reach
    their users from the files: change each in a copy of the shipped configs and see it used."""
    import pybullet as pb

    from toolgrasp_cli.grasping import GraspEvaluator
    from toolgrasp_cli.perception import cluster, remove_outliers
    from toolgrasp_cli.world.client import World
    from toolgrasp_cli.world.robot import ArmModel

    cdir = tmp_path / "configs"
    shutil.copytree(ROOT / "configs", cdir)
    w = cdir / "world.toml"
    text = w.read_text()
    for old, new in (
        ("min_contact_area = 0.00025", "min_contact_area = 0.0005"),
        ("ik_position_tolerance = 0.005", "ik_position_tolerance = 0.002"),
        ("plan_resolution = 0.04", "plan_resolution = 0.02"),
        ("object_spinning_friction = 0.002", "object_spinning_friction = 0.004"),
        ("position_gain = 0.3", "position_gain = 0.4"),
        ("outlier_radius = 0.012", "outlier_radius = 0.002"),
        ("cluster_cell = 0.015", "cluster_cell = 0.001"),
        ("check_lift = 0.05", "check_lift = 0.04"),
    ):
        assert old in text, old
        text = text.replace(old, new)
    w.write_text(text)
    cfg = load_config(cdir)
    assert GraspEvaluator(cfg.world).min_points == 31  # 5 cm^2 at the 4 mm voxel
    with ArmModel(cfg.world) as arm:
        assert arm.pos_tol == 0.002 and arm.plan_resolution == 0.02
    with World(cfg) as world:
        world.reset()
        world.add_object("book", 0.2, 0.0, 0.0, mass=0.2, friction=1.0)
        assert world.obj is not None
        assert pb.getDynamicsInfo(world.obj.body, -1, physicsClientId=world.c._client)[7] == 0.004
        assert world.tool is not None
        gains: list[object] = []
        servo = world.tool.c.setJointMotorControlArray

        def spy(*args: object, **kw: object) -> object:
            gains.append(kw.get("positionGains"))
            return servo(*args, **kw)

        world.tool.c.setJointMotorControlArray = spy  # type: ignore[method-assign]
        world.tool.hold(world.tool.pose())
        assert gains == [[0.4] * 6]  # the gantry servos with the file's gain
    # The file's 2 mm outlier radius reaches perception (with the shipped clustering cell, not
    # the 1 mm one above, which splits the book into clusters too small to keep): below the
    # 4 mm voxels no point keeps a neighbour, and the book is not seen (said, not raised).
    perception = cfg.world.perception.model_copy(update={"cluster_cell": 0.015})
    seen = cfg.model_copy(update={"world": cfg.world.model_copy(update={"perception": perception})})
    with World(seen) as world:
        world.reset()
        world.add_object("book", 0.2, 0.0, 0.0, mass=0.2, friction=1.0)
        world.settle()
        per = world.perceive()
    assert per.state is None and "outlier removal (radius 2 mm" in per.reason, per.reason
    # Points 5 mm apart: each has neighbours within 12 mm (the shipped radius), none within 2 mm.
    grid = np.stack(np.meshgrid(*[np.arange(4) * 0.005] * 3), -1).reshape(-1, 3).astype(np.float32)
    assert len(remove_outliers(grid, 0.012, 3)) == len(grid)
    assert len(remove_outliers(grid, cfg.world.perception.outlier_radius, 3)) == 0
    # A 1 mm occupancy grid splits the same points into separate groups.
    assert len(cluster(grid, load_config(ROOT / "configs").world.perception)) == 1
    many = cfg.world.perception.model_copy(update={"min_cluster_points": 1})
    assert len(cluster(grid, many)) == cfg.world.perception.n_clusters_max
    assert cfg.world.grasping.check_lift == 0.04
