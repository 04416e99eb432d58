"""The ten tool actions (paper Sec. III-E, Fig. 3) as data: tool pose sequences relative to the
object's bounding box, plus one executor (``World.run_tool_path``) for all of them.

Conventions (docs/design.md):
- Poses are built in the box's :class:`~toolgrasp_cli.state.ActionFrame` (x into the shelf, front
  surface at ``-ext_x/2``, right surface (robot's right) at ``-ext_y/2``) and mapped to the shelf.
- The tool points along the frame's ``+x``, pitched down (``push_pitch_deg``, ``pull_pitch_deg``:
  the arm has to reach into the cell over the floor's front edge). Pushes hold it on its edge (roll pi/2): the
  hand, which grips the tool across its 30 mm width, is then upright and only 63 mm thick
  sideways, so it fits beside objects in the 38 cm cell; the contact is the tip's 30 mm end face
  (front pushes) or the tool's side face (side pushes). Pulls hold it flat (roll 0) so the
  silicone tip presses on the top.
- R/L: for front side pushes (a2, a3) the part of the front face that is pushed (right: -y); for
  the side pushes and side pulls (a4-a7, a9, a10) the direction the object is moved
  (right: towards -y). So a2/a3 turn the object in opposite directions, and each pair a4/a5,
  a6/a7, a9/a10 moves it in opposite directions along y, as in the paper's Fig. 6.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from toolgrasp_cli.config import ACTION_PARAM_FIELDS, ActionParams, WorldConfig
from toolgrasp_cli.geometry import ToolPose
from toolgrasp_cli.state import ActionFrame, ObjectState

if TYPE_CHECKING:
    from toolgrasp_cli.world.robot import ArmModel, Reach


@dataclass(frozen=True)
class ActionSpec:
    id: str
    name: str
    kind: str  # "push" or "pull"
    description: str


ACTIONS: dict[str, ActionSpec] = {
    s.id: s
    for s in (
        ActionSpec("a1", "front_center_push", "push", "push the front face at its centre, +x"),
        ActionSpec("a2", "front_side_push_r", "push", "push the right part of the front face, +x"),
        ActionSpec("a3", "front_side_push_l", "push", "push the left part of the front face, +x"),
        ActionSpec(
            "a4", "side_corner_push_r", "push", "push the left side near its front edge, -y"
        ),
        ActionSpec(
            "a5", "side_corner_push_l", "push", "push the right side near its front edge, +y"
        ),
        ActionSpec("a6", "side_surface_push_r", "push", "push the whole left side surface, -y"),
        ActionSpec("a7", "side_surface_push_l", "push", "push the whole right side surface, +y"),
        ActionSpec("a8", "top_pull", "pull", "press on the top and pull towards the robot, -x"),
        ActionSpec("a9", "top_side_pull_r", "pull", "press on the top and pull to the right, -y"),
        ActionSpec("a10", "top_side_pull_l", "pull", "press on the top and pull to the left, +y"),
    )
}


class ToolPathBuilder:
    """Builds the tool path of an action for a perceived state; pure geometry, no simulation."""

    def __init__(self, world: WorldConfig, params: ActionParams) -> None:
        self.p = params
        self.world = world
        self.tool = world.tool
        self._levelled: dict[float, ToolPathBuilder] = {}
        self.push_pitch = math.radians(params.push_pitch_deg)
        self.pull_pitch = math.radians(params.pull_pitch_deg)
        # Lowest point of the tip end face below the tip centre: on edge (pushes) / flat (pulls).
        self.drop_edge = self.tool.width / 2 * math.cos(self.push_pitch)
        self.drop_flat = self.tool.thickness / 2 * math.cos(self.pull_pitch)
        self._builders: dict[str, Callable[[ActionFrame, ActionParams], list[ToolPose]]] = {
            "a1": lambda f, p: self._front_push(f, p, 0.0),
            "a2": lambda f, p: self._front_push(f, p, -1.0),
            "a3": lambda f, p: self._front_push(f, p, +1.0),
            "a4": lambda f, p: self._side_push(f, p, -1.0, corner=True),
            "a5": lambda f, p: self._side_push(f, p, +1.0, corner=True),
            "a6": lambda f, p: self._side_push(f, p, -1.0, corner=False),
            "a7": lambda f, p: self._side_push(f, p, +1.0, corner=False),
            "a8": lambda f, p: self._pull(f, p, (-1.0, 0.0), self._a8_drag(f, p)),
            "a9": lambda f, p: self._pull(f, p, (0.0, -1.0), p.side_pull_distance),
            "a10": lambda f, p: self._pull(f, p, (0.0, +1.0), p.side_pull_distance),
        }

    def path(
        self, action: str, state: ObjectState, params: Mapping[str, float] | None = None
    ) -> list[ToolPose]:
        """Waypoints of ``action`` on the box of ``state``, in the shelf frame; ``params``
        overrides nominal parameters the action reads (a parameterized action)."""
        if action not in self._builders:
            raise KeyError(f"unknown action {action!r} (known: {', '.join(ACTIONS)})")
        p = self.p
        if params:
            wrong = sorted(set(params) - ACTION_PARAM_FIELDS[action])
            if wrong:
                raise KeyError(f"{action} does not read parameter(s) {', '.join(wrong)}")
            update = {k: float(v) for k, v in params.items()}
            if "pull_distance" in update:  # a chosen drag is the drag
                update["pull_overhang"] = 0.0
            p = p.model_copy(update=update)
        return self._builders[action](ActionFrame.from_state(state), p)

    def fixed_values(self, action: str, state: ObjectState) -> dict[str, float]:
        """The values a *fixed* action's path uses at ``state`` for the parameters that depend
        on the state (a8's drag, ``_a8_drag``); ``{}`` where every value is the nominal one.
        A model that takes parameters predicts the fixed action at these."""
        if action != "a8":
            return {}
        return {"pull_distance": self._a8_drag(ActionFrame.from_state(state), self.p)}

    def fits(
        self, action: str, state: ObjectState, params: Mapping[str, float] | None = None
    ) -> list[list[ToolPose]]:
        """The fitted paths to try, in order, where the action's own path has no collision-free
        way (:func:`plan_tool_paths`): the least change first.

        A push turns its tool about the tip (whose path stays on the box's axes) from the box's
        axis towards the shelf's, ``fit_yaw_step_deg`` at a time and up to
        ``fit_yaw_past_deg`` past it: the hand trails the tool by 13-31 cm, so a tool along a
        box turned 45 degrees puts it into a side wall. Not where ``params`` chooses
        ``push_yaw``. A pull lowers its tool's pitch ``fit_pitch_step_deg`` at a time down to
        level (the hand above a tall object's top then stays under the ceiling), then, at its
        own pitch, presses ``fit_shift_step`` at a time nearer the cell's middle along the
        box's y (the hand above a box against a side wall clears it). Deterministic in the
        state, so collection, planning and execution fit a path alike."""
        spec = ACTIONS.get(action)
        if spec is None:
            raise KeyError(f"unknown action {action!r} (known: {', '.join(ACTIONS)})")
        p = self.p
        if spec.kind == "pull":
            out: list[list[ToolPose]] = []
            step = p.fit_pitch_step_deg
            if step > 0:
                n = math.ceil(p.pull_pitch_deg / step - 1e-9)  # the last step reaches level
                pitches = [max(p.pull_pitch_deg - k * step, 0.0) for k in range(1, n + 1)]
                out += [self._levelled_builder(d).path(action, state, params) for d in pitches]
            if p.fit_shift_step > 0:
                f = ActionFrame.from_state(state)
                room = min(p.fit_shift_max, f.ext_y / 2 - 0.01) + 1e-9
                toward = -1.0 if f.y > 0 else 1.0  # the frame's y is within 45 deg of the shelf's
                own = self.path(action, state, params)
                for k in range(1, int(room / p.fit_shift_step) + 1):
                    d = toward * k * p.fit_shift_step
                    dx, dy = -math.sin(f.yaw) * d, math.cos(f.yaw) * d
                    out.append([replace(q, x=q.x + dx, y=q.y + dy) for q in own])
            return out
        step = math.radians(p.fit_yaw_step_deg)
        if step <= 0 or (params and "push_yaw" in params):
            return []
        fy = ActionFrame.from_state(state).yaw
        past = math.radians(p.fit_yaw_past_deg)
        # up to ``past`` beyond the shelf's axis, never farther from it than the box's axis
        lo, hi = (-past, max(fy, past)) if fy >= 0 else (min(fy, -past), past)
        yaws = [
            t
            for k in range(1, int((hi - lo) / step) + 2)
            for t in (fy - k * step, fy + k * step)
            if lo - 1e-9 <= t <= hi + 1e-9
        ]
        yaws.sort(key=lambda t: (abs(t - fy), abs(t), t))
        base = dict(params or {})
        return [self.path(action, state, {**base, "push_yaw": t - fy}) for t in yaws]

    def _levelled_builder(self, pitch_deg: float) -> ToolPathBuilder:
        b = self._levelled.get(pitch_deg)
        if b is None:
            b = ToolPathBuilder(self.world, self.p.model_copy(update={"pull_pitch_deg": pitch_deg}))
            self._levelled[pitch_deg] = b
        return b

    # ------------------------------------------------------------------ helpers
    def _pose(
        self,
        f: ActionFrame,
        lx: float,
        ly: float,
        z: float,
        roll: float,
        *,
        yaw: float | None = None,
        **kw: bool,
    ) -> ToolPose:
        p = f.to_shelf([lx, ly, z])
        yaw = f.yaw if yaw is None else yaw
        pitch = self.pull_pitch if roll == 0.0 else self.push_pitch
        return ToolPose(float(p[0]), float(p[1]), float(p[2]), yaw, pitch, roll, **kw)

    def _push_z(self, f: ActionFrame, p: ActionParams, drop: float) -> float:
        """Tip height for a push: a fraction of the box height, capped, clear of the floor."""
        z = min(p.push_height, p.push_height_fraction * f.h)
        return max(z, drop + p.clearance + 0.001)

    @staticmethod
    def _a8_drag(f: ActionFrame, p: ActionParams) -> float:
        """How far a top pull drags (along the frame's -x): ``pull_distance``, or for a flat box
        the drag that leaves its front overhanging the shelf's edge (x = 0) by ``pull_overhang``
        (at most ``pull_overhang_fraction`` of its extent along x), if farther, up to
        ``max_pull_distance``."""
        if p.pull_overhang <= 0 or f.h >= p.pull_overhang_max_height:
            return p.pull_distance
        c = math.cos(f.yaw)  # the frame's x is turned by at most 45 degrees from the shelf's
        half_x = c * f.ext_x / 2 + abs(math.sin(f.yaw)) * f.ext_y / 2
        overhang = min(p.pull_overhang, p.pull_overhang_fraction * 2 * half_x)
        to_edge = (f.x - half_x + overhang) / c
        return max(p.pull_distance, min(p.max_pull_distance, to_edge))

    # ------------------------------------------------------------------ families
    def _front_push(self, f: ActionFrame, p: ActionParams, side: float) -> list[ToolPose]:
        """a1-a3: approach the front face, push past it along x (a1 by ``push_distance``, a2/a3
        by ``front_side_push_distance``), revert."""
        r = math.pi / 2
        z = self._push_z(f, p, self.drop_edge)
        ly = side * max(f.ext_y / 2 - p.side_inset, f.ext_y / 4)
        x0 = -f.ext_x / 2 - p.approach_gap
        x1 = -f.ext_x / 2 + (p.front_side_push_distance if side else p.push_distance)
        yaw = f.yaw + p.push_yaw
        return [
            self._pose(f, x0, ly, z, r, yaw=yaw),
            self._pose(f, x1, ly, z, r, yaw=yaw, contact=True),
            self._pose(f, x0, ly, z, r, yaw=yaw),
        ]

    def _side_push(
        self, f: ActionFrame, p: ActionParams, direction: float, *, corner: bool
    ) -> list[ToolPose]:
        """a4-a7: the tool, beside the box on the side opposite ``direction``, moves along y past
        the side surface by ``push_distance``; near the front edge (corner) or reaching past the
        back edge (surface), then reverts."""
        z = self._push_z(f, p, self.drop_edge)
        half_t = self.tool.thickness / 2
        start_side = -direction  # the tool starts on the side it pushes from
        y0 = start_side * (f.ext_y / 2 + p.side_approach_gap + half_t)
        dist = p.corner_push_distance if corner else p.push_distance
        y1 = start_side * (f.ext_y / 2 + half_t - dist)
        lx = (-f.ext_x / 2 + p.corner_inset) if corner else (f.ext_x / 2 + p.beyond_back)
        r = math.pi / 2
        yaw = f.yaw + p.push_yaw
        return [
            self._pose(f, lx, y0, z, r, yaw=yaw),
            self._pose(f, lx, y1, z, r, yaw=yaw, contact=True),
            self._pose(f, lx, y0, z, r, yaw=yaw),
        ]

    def _pull(
        self, f: ActionFrame, p: ActionParams, direction: tuple[float, float], dist: float
    ) -> list[ToolPose]:
        """a8-a10: hover above the top at the centre in y, press down until contact, drag along
        ``direction`` (box-frame axes) by ``dist``, lift off."""
        lx = p.pull_contact_offset if direction[0] < 0 else 0.0
        lx = min(lx, f.ext_x / 2 - 0.01)
        top = f.h + self.drop_flat
        hover = top + p.hover
        # The force limit stops the descent on contact, above this; never aim into the floor
        # (a 1.5 cm book would put the tip's lower edge below the clearance).
        press_to = max(f.h - 0.01, self.drop_flat + p.clearance + 0.001)
        ex, ey = lx + direction[0] * dist, direction[1] * dist
        # Only the tip touches the top, so the tool points straight into the shelf (yaw 0)
        # whatever the box's yaw: the wide, flat-gripping hand then stays in the cell's middle.
        return [
            self._pose(f, lx, 0.0, hover, 0.0, yaw=0.0),
            self._pose(f, lx, 0.0, press_to, 0.0, yaw=0.0, contact=True, press=True),
            self._pose(f, ex, ey, press_to, 0.0, yaw=0.0, contact=True, press=True),
            self._pose(f, ex, ey, hover, 0.0, yaw=0.0),
        ]


def plan_tool_path(
    paths: ToolPathBuilder,
    arm: ArmModel,
    action: str,
    state: ObjectState,
    params: Mapping[str, float] | None = None,
) -> tuple[list[ToolPose], Reach]:
    """The action's tool path on ``state`` and whether the arm can follow it without collision
    (paper Sec. III-E: otherwise the action is unavailable). Geometry only, no physics step, so
    collection, planning (on predicted states) and execution share this one check."""
    return plan_tool_paths(paths, arm, [(action, state, params)])[0]


def plan_tool_paths(
    paths: ToolPathBuilder,
    arm: ArmModel,
    queries: Sequence[tuple[str, ObjectState, Mapping[str, float] | None]],
) -> list[tuple[list[ToolPose], Reach]]:
    """:func:`plan_tool_path` of several (action, state, params) queries, with the same answers,
    the arm's IK batched over them (:meth:`ArmModel.reach_tool_paths`): a planner checks every
    action at every node of a level at once.

    Where a path has no collision-free way, its fits (:meth:`ToolPathBuilder.fits`) are tried
    in rounds, every query still open at once, and the first that has one is the action's
    path; where none has, the action is unavailable for the reason of its own path."""
    from toolgrasp_cli.world.robot import ObjectBox, Reach

    out: list[tuple[list[ToolPose], Reach] | None] = [None] * len(queries)
    todo: list[int] = []
    built: list[list[ToolPose]] = []
    for i, (action, state, params) in enumerate(queries):
        if state.h <= 0 or state.w <= 0 or state.d <= 0:
            out[i] = [], Reach(False, "the box has a non-positive dimension")
            continue
        todo.append(i)
        built.append(paths.path(action, state, params))
    boxes = {i: ObjectBox.from_state(queries[i][1]) for i in todo}
    reached = arm.reach_tool_paths([(path, boxes[i]) for i, path in zip(todo, built, strict=True)])
    fits: dict[int, list[list[ToolPose]]] = {}
    for i, path, reach in zip(todo, built, reached, strict=True):
        out[i] = path, reach
        if not reach.ok:
            fits[i] = paths.fits(*queries[i])
    k = 0
    while True:
        open_ = [i for i, alt in fits.items() if len(alt) > k]
        if not open_:
            break
        tried = arm.reach_tool_paths([(fits[i][k], boxes[i]) for i in open_])
        for i, reach in zip(open_, tried, strict=True):
            if reach.ok:
                out[i] = fits[i][k], reach
                del fits[i]
        k += 1
    return [r for r in out if r is not None]
