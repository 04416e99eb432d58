"""One config's simulation: the World, the arm model, the grasp evaluator and the tool paths.

Collection (:class:`toolgrasp_cli.trials.TrialRunner`), planning and execution
(:class:`toolgrasp_cli.execution.Executor`, and through it the rescue oracle) and the figures
all place an object the same way and act in the same world; a :class:`Session` is that world
and what is built once around it, so each of them holds one instead of borrowing another's.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.actions import ToolPathBuilder
from toolgrasp_cli.config import Config, Variation
from toolgrasp_cli.world.client import World


class Session:
    """Owns one :class:`World`, one arm model, one grasp evaluator and one tool-path builder for
    ``cfg``, and closes them."""

    def __init__(
        self,
        cfg: Config,
        *,
        background_window: NDArray[np.float32] | None = None,
        reach_workers: int = 1,
    ) -> None:
        """``background_window``: see :class:`World` (given by a collection's driver);
        ``reach_workers``: :class:`~toolgrasp_cli.grasping.GraspEvaluator`'s (1 where this
        process is one of several workers)."""
        from toolgrasp_cli.grasping import GraspEvaluator
        from toolgrasp_cli.world.robot import ArmModel

        self.cfg = cfg
        self.world = World(cfg, background_window=background_window)
        self.arm = ArmModel(cfg.world, tool_margin=cfg.actions.params.clearance)
        self.grasps = GraspEvaluator(cfg.world, self.arm, reach_workers=reach_workers)
        self.paths = ToolPathBuilder(cfg.world, cfg.actions.params)
        self.digest = cfg.digest()

    def close(self) -> None:
        self.world.close()
        self.arm.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def draw(
        self,
        obj: str,
        x: float,
        y: float | str,
        yaw: float,
        variation: Variation,
        rng: np.random.Generator,
        *,
        wall_gap: float = 0.002,
    ) -> dict[str, float]:
        """The placement actually made of a nominal one (box centre ``x``, ``y`` or "left" /
        "right": against that wall ``wall_gap`` away, ``yaw``): placement error, mass and
        friction drawn from ``rng`` (paper: real trials vary)."""
        o = self.cfg.objects[obj]
        yaw = yaw + math.radians(rng.normal(0.0, variation.orientation_error_deg))
        dx = rng.normal(0.0, variation.position_error)
        dy = rng.normal(0.0, variation.position_error)
        if isinstance(y, str):
            sign = 1.0 if y == "left" else -1.0
            wall = self.cfg.world.shelf.cell_width / 2
            y_at = sign * (wall - o.footprint_half(yaw)[1] - wall_gap - abs(dy))
        else:
            y_at = y + dy
        mass_lo, mass_hi = o.mass_range or (o.mass, o.mass)
        fr_lo, fr_hi = o.friction_range or (o.friction, o.friction)
        mass = rng.uniform(mass_lo, mass_hi) * rng.uniform(
            variation.mass_scale.lo, variation.mass_scale.hi
        )
        friction = rng.uniform(fr_lo, fr_hi) * rng.uniform(
            variation.friction_scale.lo, variation.friction_scale.hi
        )
        return {"x": x + dx, "y": y_at, "yaw": yaw, "mass": mass, "friction": friction}

    def place(self, obj: str, drawn: dict[str, float]) -> World:
        """Rebuild the world with the object placed as drawn (not yet settled)."""
        w = self.world
        w.reset()
        w.add_object(
            obj,
            drawn["x"],
            drawn["y"],
            drawn["yaw"],
            mass=drawn["mass"],
            friction=drawn["friction"],
        )
        return w
