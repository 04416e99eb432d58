"""Configurations drawn instead of enumerated: a scrambled Sobol sequence over each object's free
footprint in the cell. Sampled grids (``[sampling]`` in a grid file) and the rescue benchmark
draw their poses here, from separate streams of the same seed, so a grid's training
configurations are never the benchmark's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.config import ACTION_IDS, Config, ConfigError

if TYPE_CHECKING:
    from scipy.stats.qmc import Sobol

__all__ = ["fits_in_cell", "sobol_parameters", "sobol_points", "sobol_poses"]


def fits_in_cell(cfg: Config, obj: str, x: float, y: float, theta_deg: float) -> bool:
    """Whether ``obj``'s footprint, centred at ``(x, y)`` and turned ``theta_deg``, lies in the
    cell (touching a wall counts as inside)."""
    shelf = cfg.world.shelf
    hx, hy = cfg.objects[obj].footprint_half(math.radians(theta_deg))
    return hx <= x <= shelf.cell_depth - hx and abs(y) + hy <= shelf.cell_width / 2


def _sobol(d: int, rng: np.random.Generator) -> Sobol:
    """A scrambled Sobol engine of dimension ``d`` (``scipy.stats.qmc``), imported here: the
    ``scipy.stats`` package takes half a second to import, and ``toolgrasp plan``, which imports
    this module through the executor, never draws."""
    from scipy.stats import qmc

    return qmc.Sobol(d=d, scramble=True, seed=rng)


def sobol_poses(
    cfg: Config, obj: str, count: int, seed: int, stream: Sequence[int] = ()
) -> list[tuple[float, float, float]]:
    """The first ``count`` valid Sobol draws ``(x, y, theta_deg)`` of one object.

    The Sobol points cover the box of centres where some yaw fits (x within the smaller half
    extent of the walls, likewise y) and yaw in [-90, 90) deg; a point whose footprint leaves the
    cell at its yaw is skipped and the next one taken. The engine is scrambled from ``seed``, the
    object's position in the config and ``stream`` (the rescue benchmark's is empty, a sampled
    grid's is its own), so an object's draws do not depend on which other objects a run has, and
    a longer run extends a shorter one. Positions are rounded to 0.1 mm, yaws to 0.01 deg.
    """
    shelf = cfg.world.shelf
    half_min = min(cfg.objects[obj].size[:2]) / 2
    x_lo, x_hi = half_min, shelf.cell_depth - half_min
    y_max = shelf.cell_width / 2 - half_min
    key = list(cfg.objects).index(obj)
    m = max(3, math.ceil(math.log2(max(4 * count, 1))))
    while True:
        rng = np.random.default_rng(np.random.SeedSequence([seed, key, *stream]))
        pts = _sobol(3, rng).random_base2(m)
        out = []
        for u in pts:
            x = round(x_lo + (x_hi - x_lo) * float(u[0]), 4)
            y = round(-y_max + 2 * y_max * float(u[1]), 4)
            th = round(-90.0 + 180.0 * float(u[2]), 2)
            if fits_in_cell(cfg, obj, x, y, th):
                out.append((x, y, th))
                if len(out) == count:
                    return out
        m += 1  # too few valid points: a longer prefix of the same sequence
        if m > 24:
            raise ConfigError(f"{obj}: no valid placement found in the cell")


def sobol_points(d: int, count: int, words: Sequence[int]) -> NDArray[np.float64]:
    """The first ``count`` points (count, d) in [0, 1) of a ``d``-dimensional Sobol sequence
    scrambled from ``SeedSequence(words)`` (drawn as the shortest power-of-two prefix)."""
    rng = np.random.default_rng(np.random.SeedSequence(list(words)))
    m = max(1, math.ceil(math.log2(max(count, 1))))
    return _sobol(d, rng).random_base2(m)[:count]


def sobol_parameters(
    cfg: Config, obj: str, action: str, count: int, seed: int
) -> list[dict[str, float]]:
    """The action parameters of ``count`` trials of one object and action: a scrambled Sobol
    sequence over the action's ranges (``actions.toml`` ``[parameters]``), point ``k`` for the
    object's pose ``k``; ``{}`` each for an action without parameters.

    The engine is scrambled from ``seed``, the object's place in the config, the action's among
    a1..a10 and a stream of its own (3), so it is independent of the pose draw; values are
    rounded to 0.1 mm.
    """
    names = cfg.actions.free_parameters(action)
    if not names or count <= 0:
        return [{} for _ in range(max(count, 0))]
    ranges = cfg.actions.parameters[action]
    key = list(cfg.objects).index(obj)
    akey = ACTION_IDS.index(action)  # stable whatever else [parameters] declares
    pts = sobol_points(len(names), count, (seed, key, 3, akey))
    return [
        {
            n: round(ranges[n].lo + (ranges[n].hi - ranges[n].lo) * float(u[i]), 4)
            for i, n in enumerate(names)
        }
        for u in pts
    ]
