"""Joint-space motion planning: OMPL's RRT-Connect with a Python validity checker."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray


def rrt_connect(
    valid: Callable[[NDArray[np.float64]], bool],
    q_start: NDArray[np.float64],
    q_goal: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    *,
    deadline: float,
    seed: int,
    resolution: float,
    extension: float = 0.0,
) -> list[tuple[float, ...]] | None:
    """A simplified RRT-Connect path from ``q_start`` to ``q_goal`` within the joint bounds.

    ``valid(q)`` tells whether a configuration is free; motions are checked every
    ``resolution`` (rad, L2); ``extension`` is RRT-Connect's range (0: OMPL's default, a fifth of
    the extent). OMPL's generator is seeded with ``seed`` and the path is simplified to
    convergence, not for a time budget, so the same query gives the same path unless the search
    itself runs into ``deadline`` (``time.perf_counter`` seconds). None when no path was found.
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    budget = deadline - time.perf_counter()
    if budget <= 0:
        return None
    n = len(q_start)
    ou.setLogLevel(ou.LOG_NONE)  # setSeed complains once sampling has started; harmless
    ou.RNG.setSeed(int(seed) % (2**31 - 2) + 1)
    ou.setLogLevel(ou.LOG_WARN)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)

    def check(state: Any) -> bool:
        return valid(np.fromiter((state[i] for i in range(n)), float, n))

    ss.setStateValidityChecker(check)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(resolution / space.getMaximumExtent())
    s0, s1 = space.allocState(), space.allocState()
    for i in range(n):
        s0[i] = float(q_start[i])
        s1[i] = float(q_goal[i])
    ss.setStartAndGoalStates(s0, s1)
    planner = og.RRTConnect(si)
    if extension > 0:
        planner.setRange(extension)
    ss.setPlanner(planner)
    out: list[tuple[float, ...]] | None = None
    if ss.solve(budget) and ss.haveExactSolutionPath():
        path = ss.getSolutionPath()
        ss.getPathSimplifier().simplifyMax(path)
        out = [
            tuple(float(path.getState(k)[i]) for i in range(n)) for k in range(path.getStateCount())
        ]
        out[0], out[-1] = tuple(map(float, q_start)), tuple(map(float, q_goal))
        del path
    del ss, si, space, planner, s0, s1, bounds
    return out
