"""Perception of objects added by configuration only (issue 13, item 9): the box of any object
that fits the cell is right where the camera sees it, and a box with a face the camera could not
see is marked, from the camera and the shelf alone, so the trial stays out of training."""

from __future__ import annotations

import math
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from toolgrasp_cli.config import Config, ObjectConfig
from toolgrasp_cli.models import usable_trials
from toolgrasp_cli.perception import fit_box, hidden_faces
from toolgrasp_cli.state import ObjectState, wrap_half_turn
from toolgrasp_cli.world.client import World

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
EYE = np.array([-0.75, 0.0, 0.52])
TALL = ObjectConfig(shape="box", size=(0.07, 0.19, 0.25), mass=0.3, friction=1.0)
MID = ObjectConfig(shape="box", size=(0.07, 0.19, 0.18), mass=0.3, friction=1.0)


@pytest.fixture(scope="module")
def boxes_cfg(cfg: Config) -> Config:
    return cfg.model_copy(update={"objects": {**cfg.objects, "tall": TALL, "mid": MID}})


@pytest.fixture(scope="module")
def boxes_world(boxes_cfg: Config) -> Iterator[World]:
    with World(boxes_cfg) as w:
        yield w


def _perceive(w: World, cfg: Config, obj: str, x: float, y: float, yaw_deg: float):
    w.reset()
    w.add_object(obj, x, y, math.radians(yaw_deg), mass=cfg.objects[obj].mass, friction=1.0)
    w.settle()
    per = w.perceive(np.random.default_rng(3))
    pos, quat = w.object_pose()
    return per, pos, w.c.getEulerFromQuaternion(quat)[2]


def _front_face(x: float, top: float, cut_at_sight_line: bool) -> np.ndarray:
    """Points of a vertical face 0.19 m wide at depth ``x``, up to ``top`` or, if cut, up to
    where the ceiling board's front edge hides it from ``EYE``."""
    if cut_at_sight_line:  # the ray through the edge (0, 0.26) reaches depth x at this height
        top = 0.26 + (0.26 - EYE[2]) * x / -EYE[0]
    y, z = np.meshgrid(np.linspace(-0.095, 0.095, 48), np.arange(0.004, top, 0.004))
    return np.column_stack([np.full(y.size, x), y.ravel(), z.ravel()])


def test_a_face_cut_by_the_sight_line_is_hidden_and_one_below_it_is_not(cfg: Config) -> None:
    kw = {"band": 0.004, "edge": 0.006, "share": 0.5}
    cut = _front_face(0.25, 0.0, cut_at_sight_line=True)
    assert hidden_faces(cut, fit_box(cut), EYE, cfg.world.shelf, **kw) == ("top",)
    seen = _front_face(0.25, 0.15, cut_at_sight_line=False)  # 2.3 cm below the sight line
    assert hidden_faces(seen, fit_box(seen), EYE, cfg.world.shelf, **kw) == ()
    # A camera below the ceiling's height cannot have the top cut by the ceiling's edge.
    low = EYE + np.array([0.0, 0.0, -0.30])
    assert hidden_faces(cut, fit_box(cut), low, cfg.world.shelf, **kw) == ()


def test_the_top_face_seen_up_to_its_back_edge_is_not_hidden(cfg: Config) -> None:
    """A flat top seen whole, its back edge 4 cm in front of the sight line: nothing hidden;
    the same top running on behind the sight line: its back end is hidden. (The sight line
    grazes a top at 15 degrees, so 6 mm at the opening is 2.4 cm along the top: a back edge
    closer than that to the sight line cannot be told from a cut one.)"""
    u, v = np.meshgrid(np.arange(0.10, 0.30, 0.004), np.linspace(-0.06, 0.06, 31))
    top = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, 0.16)])
    x_sight = (0.26 - 0.16) * -EYE[0] / (EYE[2] - 0.26)  # where the sight line is at 0.16 m
    whole = top[top[:, 0] < x_sight - 0.04]
    s = fit_box(whole)
    kw = {"band": 0.004, "edge": 0.006, "share": 0.5}
    assert hidden_faces(whole, s, EYE, cfg.world.shelf, **kw) == ()
    clipped = top[top[:, 0] < x_sight]  # the rest of it is behind the ceiling board
    faces = hidden_faces(clipped, fit_box(clipped), EYE, cfg.world.shelf, **kw)
    assert len(faces) == 1 and faces[0][1] in "dw"  # the back end, along whichever axis


@pytest.mark.parametrize(("x", "yaw_deg"), [(0.20, 0.0), (0.24, 45.0), (0.16, 90.0)])
def test_a_tall_box_whose_top_is_behind_the_ceiling_edge_is_marked(
    boxes_world: World, boxes_cfg: Config, x: float, yaw_deg: float
) -> None:
    per, _, _ = _perceive(boxes_world, boxes_cfg, "tall", x, 0.0, yaw_deg)
    assert per.state is not None and per.state.h < 0.25 - 0.01  # what the camera sees of it
    assert "top" in per.hidden


@pytest.mark.parametrize(
    ("x", "y", "yaw_deg"), [(0.10, 0.05, 0.0), (0.14, -0.06, 45.0), (0.12, 0.08, 30.0)]
)
def test_a_box_added_by_configuration_is_right_where_the_camera_sees_it(
    boxes_world: World, boxes_cfg: Config, x: float, y: float, yaw_deg: float
) -> None:
    per, pos, true_yaw = _perceive(boxes_world, boxes_cfg, "mid", x, y, yaw_deg)
    s = per.state
    assert s is not None and per.hidden == ()
    assert math.hypot(s.x - pos[0], s.y - pos[1]) < 0.005
    assert abs(s.h - 0.18) < 0.005 and abs(s.w - 0.07) < 0.005 and abs(s.d - 0.19) < 0.006
    assert abs(float(wrap_half_turn(s.theta - (true_yaw + math.pi / 2)))) < math.radians(3)


@pytest.mark.parametrize(
    ("x", "y", "yaw_deg"), [(0.10, 0.0, 0.0), (0.17, 0.06, 4.0), (0.17, -0.06, 1.3)]
)
def test_the_duck_cards_yaw_is_its_cards_not_the_pairs_principal_axis(
    world: World, cfg: Config, x: float, y: float, yaw_deg: float
) -> None:
    """The duck stands in front of its card: the principal axis of the pair's cloud is up to
    25 degrees off the card, beyond a search near that axis; the smallest rectangle over every
    yaw lies along the card."""
    per, _, true_yaw = _perceive(world, cfg, "bath_toy", x, y, yaw_deg)
    assert per.state is not None
    off = float(wrap_half_turn(per.state.theta - true_yaw)) % (math.pi / 2)
    assert min(off, math.pi / 2 - off) < math.radians(3)  # 8 degrees within 12 of the axis


def test_trials_with_a_hidden_face_do_not_reach_training() -> None:
    s = ObjectState(0.2, 0.0, 0.0, 0.1, 0.05, 0.1).to_dict()
    rows = [
        {"status": "ok", "hidden": "", "hidden_after": "", **s, **_after(s)},
        {"status": "ok", "hidden": "top", "hidden_after": "", **s, **_after(s)},
        {"status": "ok", "hidden": "", "hidden_after": "+d,top", **s, **_after(s)},
        {"status": "unavailable", "hidden": "", "hidden_after": "", **s, **_after(s)},
    ]
    df = pd.DataFrame(rows)
    assert list(usable_trials(df).index) == [0]
    # Tables of datasets collected before the check have no such columns: all ok rows count.
    assert list(usable_trials(df.drop(columns=["hidden", "hidden_after"])).index) == [0, 1, 2]


def _after(s: dict[str, float]) -> dict[str, float]:
    return {f"{k}_after": v for k, v in s.items()}


def test_a_collected_trial_records_the_hidden_face_and_stays_out_of_training(
    tmp_path: Path,
) -> None:
    """End to end, by configuration only: a sixth object, 25 cm tall, in a grid of its own."""
    from toolgrasp_cli.analysis.dataset import dataset_report
    from toolgrasp_cli.collect import collect
    from toolgrasp_cli.dataset import load_trials
    from toolgrasp_cli.models import ActionModel, ModelError

    cdir = tmp_path / "configs"
    shutil.copytree(CONFIGS, cdir)
    with (cdir / "objects.toml").open("a") as f:
        f.write('\n[tall]\nshape = "box"\nsize = [0.07, 0.19, 0.25]\nmass = 0.3\nfriction = 1.0\n')
    grid = tmp_path / "tall.toml"
    grid.write_text(
        'name = "tall"\nobjects = ["tall", "crayons"]\nactions = ["a1"]\nrepeats = 1\n'
        "[layout.default]\npositions = [[0.22, 0.0]]\norientations_deg = [0.0]\n"
    )
    out = tmp_path / "tall.mcap"
    collect(str(grid), out, config_dir=cdir, workers=1)
    df = load_trials(out).set_index("object")
    assert "top" in df.loc["tall", "hidden"].split(",")
    assert df.loc["crayons", "hidden"] == "" and df.loc["crayons", "status"] == "ok"
    report = dataset_report(df.reset_index(), tmp_path / "report")
    assert report["hidden_faces"]["tall"]["hidden before"] == 1
    assert report["hidden_faces"]["crayons"]["kept out of training"] == 0
    with pytest.raises(ModelError, match="none of its 1 trials is usable"):
        ActionModel("linear", 0, actions=["a1"], min_trials=1).fit(df.loc[["tall"]].reset_index())
