"""Pictures of the world for the report: the robot holding the tool at a push and at a pull
(the paper's Figs. 1 and 3, ``reports/world/``) and one image strip per executed D2 plan (its
Fig. 13: start, after each action, the grasp, a check mark where the grasp held).

Every picture is a render of the real simulated state (:mod:`toolgrasp_cli.analysis.render`): the
arm's pose is the arm model's joint solution for the tool pose, never drawn by hand.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.actions import ACTIONS
from toolgrasp_cli.analysis.render import (
    FRONT_RIGHT,
    OBLIQUE,
    View,
    held_tool_at_contact,
    pose_arm,
    render_rgb,
    to_png,
)
from toolgrasp_cli.config import Config
from toolgrasp_cli.session import Session
from toolgrasp_cli.world.client import World

STRIP_VIEW = View(FRONT_RIGHT.eye, FRONT_RIGHT.target, FRONT_RIGHT.fov_deg, 480, 360)
"""Strip panels: from the front right (the D2 objects stand against the left wall, which hides
them from the left), 480 x 360 (under a tenth of a second a frame on one core)."""


@dataclass
class StripRecorder:
    """An ``Executor.run`` frame hook that renders the world at every frame it is called for."""

    view: View = STRIP_VIEW
    frames: list[tuple[str, NDArray[np.uint8]]] = field(default_factory=list)
    render_s: float = 0.0

    def __call__(self, label: str, world: World) -> None:
        t0 = time.perf_counter()
        self.frames.append((label, render_rgb(world, self.view)))
        self.render_s += time.perf_counter() - t0


@dataclass(frozen=True)
class StripRow:
    """One executed plan: its title, frames in order, and whether the grasp held (None: no
    grasp was executed)."""

    title: str
    frames: Sequence[tuple[str, NDArray[np.uint8]]]
    held: bool | None


def _mark(ax: Any, ok: bool) -> None:
    """A check mark (green) or a cross (red) in the panel's top right corner, drawn as lines
    (no font needs the glyph)."""
    kw = {"transform": ax.transAxes, "linewidth": 6, "solid_capstyle": "round"}
    if ok:
        ax.plot([0.76, 0.83, 0.95], [0.84, 0.75, 0.95], color="#1a9641", **kw)
    else:
        ax.plot([0.78, 0.94], [0.78, 0.95], color="#d7191c", **kw)
        ax.plot([0.78, 0.94], [0.95, 0.78], color="#d7191c", **kw)


def write_strip(
    path: Path, rows: Sequence[StripRow], *, title: str = "", panel_px: int = 320
) -> Path:
    """One row of panels per executed plan (start, each action, the grasp), a mark on the last
    panel of every row that executed a grasp: a check where it held, a cross where it did not.
    Laid out in pixels (panels ``panel_px`` wide, the frames' aspect), so rows line up."""
    path.parent.mkdir(parents=True, exist_ok=True)
    n_cols = max([1, *(len(r.frames) for r in rows)])
    first = next((r.frames[0][1] for r in rows if r.frames), None)
    aspect = first.shape[0] / first.shape[1] if first is not None else 0.75
    pw, ph = panel_px, round(panel_px * aspect)
    gap, head, row_head, label = 6, 30 if title else 6, 22, 18
    row_h = row_head + label + ph + gap
    W = n_cols * pw + (n_cols + 1) * gap
    H = head + max(1, len(rows)) * row_h
    dpi = 100
    fig = plt.figure(figsize=(W / dpi, H / dpi), dpi=dpi)
    if title:
        fig.text(0.5, 1 - 8 / H, title, ha="center", va="top", fontsize=11)
    for i, row in enumerate(rows):
        top = head + i * row_h  # pixels from the top
        fig.text(gap / W, 1 - (top + 3) / H, row.title, ha="left", va="top", fontsize=9)
        for j, (name, img) in enumerate(row.frames):
            x0 = gap + j * (pw + gap)
            y0 = top + row_head + label  # the panel's top edge
            ax = fig.add_axes((x0 / W, 1 - (y0 + ph) / H, pw / W, ph / H))
            ax.imshow(img, interpolation="antialiased")
            ax.set_axis_off()
            shown = name if name in ("start", "grasp") else f"after {name}"
            fig.text(
                (x0 + pw / 2) / W, 1 - (y0 - 3) / H, shown, ha="center", va="bottom", fontsize=9
            )
            if j == len(row.frames) - 1 and row.held is not None:
                _mark(ax, row.held)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------- Figs. 1 and 3
WORLD_SCENES: tuple[tuple[str, float, float, float, tuple[str, ...]], ...] = (
    ("crayons", 0.10, 0.0, 0.0, ("a1", "a6", "a4")),
    ("crayons", 0.10, 0.0, 0.0, ("a8",)),
    ("book", 0.16, 0.0, 0.3, ("a6", "a1", "a7")),
    ("book", 0.16, 0.0, 0.3, ("a8",)),
)
"""Object, box-centre x, y (m), yaw (rad) and the actions to try in order: the first one the
arm can reach at its first contact is shown (a push, then a pull, per object)."""


def world_figure(cfg: Config, out_dir: Path, *, view: View = OBLIQUE) -> dict[str, Any]:
    """``world.png`` (2 x 2: a push and a pull on the crayon box and on the book) and one PNG per
    panel in ``out_dir``; returns what each panel shows (``world.json``). A panel whose actions
    all lack an arm solution says so instead of showing a pose."""
    out_dir.mkdir(parents=True, exist_ok=True)
    panels: list[tuple[str, NDArray[np.uint8] | None, str]] = []
    info: dict[str, Any] = {"view": view.__dict__, "panels": []}
    with Session(cfg) as r:
        for obj, x, y, yaw, actions in WORLD_SCENES:
            o = cfg.objects[obj]
            drawn = {"x": x, "y": y, "yaw": yaw, "mass": o.mass, "friction": o.friction}
            why: list[str] = []
            for action in actions:
                w = r.place(obj, drawn)
                w.settle()
                per = w.perceive(None, 0)
                if per.state is None:
                    why.append(f"{obj} not perceived: {per.reason}")
                    break
                held = held_tool_at_contact(w, r.arm, r.paths, action, per.state)
                if isinstance(held, str):
                    why.append(held)
                    continue
                pose_arm(w, held)
                t0 = time.perf_counter()
                img = render_rgb(w, view)
                dt = time.perf_counter() - t0
                spec = ACTIONS[action]
                title = f"{obj}: {action} {spec.name.replace('_', ' ')}"
                to_png(str(out_dir / f"{obj}_{action}.png"), img)
                panels.append((title, img, ""))
                info["panels"].append(
                    {
                        "object": obj,
                        "action": action,
                        "kind": spec.kind,
                        "state": per.state.to_dict(),
                        "tool_pose": held.pose.as_list(),
                        "joints": list(held.joints),
                        "render_s": round(dt, 3),
                        "skipped": why,
                    }
                )
                break
            else:
                panels.append((f"{obj}: {', '.join(actions)}", None, "; ".join(why)))
                info["panels"].append({"object": obj, "actions": list(actions), "skipped": why})
    fig, axes = plt.subplots(2, 2, figsize=(12, 9.4), squeeze=False)
    for ax, (title, shown, why_s) in zip(axes.flat, panels, strict=False):
        ax.set_axis_off()
        ax.set_title(title, fontsize=11)
        if shown is not None:
            ax.imshow(shown)
        else:
            ax.text(0.5, 0.5, f"no arm solution:\n{why_s}", ha="center", va="center", wrap=True)
    fig.suptitle(
        "The PR2 holding the tool at its first contact with the object (Figs. 1 and 3)",
        fontsize=12,
    )
    fig.tight_layout()
    fig.savefig(out_dir / "world.png", dpi=100)
    plt.close(fig)
    (out_dir / "world.json").write_text(json.dumps(info, indent=1))
    return info
