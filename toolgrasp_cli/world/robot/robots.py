"""The robots the arm model knows, by the name ``[robot] model`` gives them (``world.toml``):
``"pr2"`` (the default, the paper's robot) or ``"panda"``."""

from __future__ import annotations

import functools

from toolgrasp_cli.config import WorldConfig
from toolgrasp_cli.world.robot.panda_spec import panda
from toolgrasp_cli.world.robot.pr2_spec import pr2
from toolgrasp_cli.world.robot.spec import HandBoxes, RobotSpec


def robot_spec(world: WorldConfig) -> RobotSpec:
    """The spec of ``world.robot.model`` (cached per configuration)."""
    r = world.robot
    return _spec(r.model, float(r.torso_height))


@functools.cache
def _spec(model: str, torso_height: float) -> RobotSpec:
    if model == "panda":
        return panda()
    if model == "pr2":
        return pr2(torso_height)
    raise ValueError(f"robot.model must be 'pr2' or 'panda', not {model!r}")


def hand_geometry(world: WorldConfig, opening: float) -> HandBoxes:
    """Boxes of the configured robot's hand in the TCP frame at ``opening`` (m)."""
    return robot_spec(world).hand_boxes(opening)
