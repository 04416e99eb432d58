"""State conventions: theta wraps to (-pi/2, pi/2], differences wrap, the action frame names the
surfaces by the box's leftmost/rightmost edges (paper Sec. III-E)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from toolgrasp_cli.state import ActionFrame, ObjectState, apply_difference, state_difference


def test_wrap_and_differences() -> None:
    s = ObjectState.from_array([0.1, 0.0, math.radians(100), 0.02, 0.1, 0.2])
    assert s.theta == pytest.approx(math.radians(-80))
    e = state_difference([0, 0, math.radians(-89), 0, 0, 0], [0, 0, math.radians(89), 0, 0, 0])
    assert math.degrees(e[2]) == pytest.approx(2.0)
    back = apply_difference([0, 0, math.radians(89), 0, 0, 0], e)
    assert math.degrees(back[2]) == pytest.approx(-89.0)


@pytest.mark.parametrize(
    ("theta_deg", "yaw_deg", "front_extent"),
    [(0, 0, "d"), (30, 30, "d"), (60, -30, "w"), (90, 0, "w"), (-60, 30, "w")],
)
def test_action_frame_x_is_the_axis_closest_to_into_the_shelf(
    theta_deg: float, yaw_deg: float, front_extent: str
) -> None:
    s = ObjectState(0.2, 0.0, math.radians(theta_deg), 0.05, 0.08, 0.2)
    f = ActionFrame.from_state(s)
    assert math.degrees(f.yaw) == pytest.approx(yaw_deg)
    assert f.ext_x == pytest.approx(s.d if front_extent == "d" else s.w)
    front = f.to_shelf(np.array([-f.ext_x / 2, 0.0, 0.0]))
    assert front[0] < s.x  # the front face is towards the robot
    right = f.to_shelf(np.array([0.0, -f.ext_y / 2, 0.0]))
    assert right[1] < s.y  # the right face is towards -y
