"""Joint-space motion planning: OMPL's RRT-Connect with a Python validity checker."""

from __future__ import annotations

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
    max_checks: int,
    seed: int,
    resolution: float,
    extension: float = 0.0,
) -> tuple[list[tuple[float, ...]] | None, int]:
    """A simplified RRT-Connect path from ``q_start`` to ``q_goal`` within the joint bounds.

    ``valid(q)`` tells whether a configuration is free; motions are checked every
    ``resolution`` (rad, L2); ``extension`` is RRT-Connect's range (0: OMPL's default, a fifth of
    the extent). OMPL's generator is seeded with ``seed`` and the path is simplified to
    convergence, not for a time budget. The search stops after ``max_checks`` validity checks,
    not after a time: a wall-clock budget made the answer depend on how busy the machine was
    (a search that succeeds after 2.1 s on quiet cores fails on loaded ones), and the same
    query must give the same path everywhere. Returns the path (None when none was found) and
    the checks spent.
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    if max_checks <= 0:
        return None, 0
    n = len(q_start)
    spent = [0]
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
        spent[0] += 1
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
    ptc = ob.PlannerTerminationCondition(lambda: spent[0] >= max_checks)
    if ss.solve(ptc) and ss.haveExactSolutionPath():
        path = ss.getSolutionPath()
        ss.getPathSimplifier().simplifyMax(path)
        out = [
            tuple(float(path.getState(k)[i]) for i in range(n)) for k in range(path.getStateCount())
        ]
        out[0], out[-1] = tuple(map(float, q_start)), tuple(map(float, q_goal))
        del path
    del ss, si, space, planner, s0, s1, bounds, ptc
    return out, spent[0]
