"""``World``: owns one PyBullet DIRECT client with the shelf, the tool on its gantry, one object and
the depth camera. Nothing here is module-level: two worlds in one process never interfere.

A trial rebuilds the world from scratch (``reset``): bit-for-bit the same trial from the same seed,
whatever trials the process ran before.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from numpy.typing import NDArray
from pybullet_utils.bullet_client import BulletClient

from toolgrasp_cli.config import Config, ObjectConfig
from toolgrasp_cli.geometry import ToolPose
from toolgrasp_cli.perception import CameraModel, Perceiver, Perception, cell_roi
from toolgrasp_cli.world.bullet import connect_direct
from toolgrasp_cli.world.objects import SpawnedObject, spawn_object
from toolgrasp_cli.world.shelf import shelf_boxes
from toolgrasp_cli.world.tool import PARK, Gantry, tool_pose


@dataclass(frozen=True)
class ObjectSnapshot:
    """The object of a world at rest: name, drawn mass (kg) and friction, pose (position in m,
    quaternion x, y, z, w)."""

    name: str
    mass: float
    friction: float
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


class PhysicsBlowup(RuntimeError):
    """The simulation left the physical regime (NaN, runaway speed, deep penetration)."""


class ObjectFell(PhysicsBlowup):
    """The object dropped off the shelf: physical, but the trial has no after-state."""


@dataclass
class Monitor:
    """Worst values seen while stepping, checked against the config's limits."""

    max_speed: float = 0.0
    max_penetration: float = 0.0


class World:
    """One simulated shelf world. Use as a context manager or call ``close``."""

    def __init__(
        self, cfg: Config, *, background_window: NDArray[np.float32] | None = None
    ) -> None:
        """``background_window``: the empty shelf's depth buffer in the cell's window, as
        :func:`empty_shelf_window` gives it for ``cfg`` (rendered on the first frame if not
        given; a collection renders it once for all its workers)."""
        self.cfg = cfg
        self.c = connect_direct()
        self._cid: int = self.c.client_id
        self._open = True
        self.camera = CameraModel.from_config(cfg.world.camera)
        self._view = _gl(self.camera.view)
        self._proj = _gl(self.camera.proj)
        self.shelf_ids: dict[int, str] = {}
        self.tool: Gantry | None = None
        self.obj: SpawnedObject | None = None
        self._visual_links: tuple[tuple[int, ...], list[tuple[int, int]]] | None = None
        self.monitor = Monitor()
        self.sim_time = 0.0
        self._rest: tuple[ObjectSnapshot, int] | None = None
        """The snapshot the world was last rebuilt from, and its number of bodies."""
        self.roi = cell_roi(self.camera, cfg.world.shelf)
        self._roi_proj = _gl(_window_projection(self.camera, self.roi))
        self._clip = self.camera.proj @ self.camera.view  # shelf frame -> clip coordinates
        self._background_window = background_window

    @functools.cached_property
    def perceiver(self) -> Perceiver:
        """The perception pipeline of this world's camera and shelf, made on the first frame (a
        world that never takes one, as in the benchmark's physics-only run, renders nothing)."""
        r0, r1, c0, c1 = self.roi
        window = self._background_window
        if window is None:
            window = self._render_background((c1 - c0, r1 - r0), self._roi_proj)
        wc = self.cfg.world
        return Perceiver(self.camera, wc.camera, wc.shelf, wc.perception, window, self.roi)

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        if self._open:
            self.c.disconnect()
            self._open = False

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _build_shelf(self, c: BulletClient, *, visible: bool) -> dict[int, str]:
        shelf = self.cfg.world.shelf
        ids: dict[int, str] = {}
        alpha = 1.0 if visible else 0.0  # invisible bodies are skipped by the renderer
        for box in shelf_boxes(shelf):
            col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=box.half)
            vis = c.createVisualShape(
                pb.GEOM_BOX, halfExtents=box.half, rgbaColor=[0.75, 0.6, 0.45, alpha]
            )
            bid = c.createMultiBody(0.0, col, vis, basePosition=box.center)
            c.changeDynamics(bid, -1, lateralFriction=shelf.friction, restitution=0.0)
            ids[bid] = box.name
        half = [3.0, 3.0, 0.05]  # the room floor
        ground = c.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
        gvis = c.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.5, 0.5, 0.5, alpha])
        pos = [0.0, 0.0, -shelf.floor_height - half[2]]
        ids[c.createMultiBody(0.0, ground, gvis, basePosition=pos)] = "ground"
        return ids

    @functools.cached_property
    def background(self) -> NDArray[np.float32]:
        """The empty shelf's depth buffer over the whole frame (``depth_buffer`` fills the frame
        outside the cell's window with it; perception itself needs only the window)."""
        cam = self.camera
        return self._render_background((cam.width_px, cam.height_px), self._proj)

    def _render_background(self, size: tuple[int, int], proj: list[float]) -> NDArray[np.float32]:
        """The empty shelf's depth buffer through ``proj``, rendered once in a scratch client.

        Frames are rendered with the shelf invisible and composed with this buffer by a per-pixel
        minimum: exactly the depth of rendering everything (a z-buffer is a minimum), at a tenth of
        the cost, since the tiny renderer spends its time filling the large boards.
        """
        scratch = connect_direct()
        try:
            self._build_shelf(scratch, visible=True)
            return _render_pixels(scratch, self._view, size, proj)
        finally:
            scratch.disconnect()

    def reset(self) -> None:
        """Empty the world and build the shelf and the parked tool."""
        c, sim = self.c, self.cfg.world.sim
        c.resetSimulation()
        c.setPhysicsEngineParameter(
            fixedTimeStep=sim.timestep,
            numSolverIterations=sim.solver_iterations,
            deterministicOverlappingPairs=1,
            numSubSteps=0,
        )
        c.setGravity(0, 0, sim.gravity)
        self.shelf_ids = self._build_shelf(c, visible=False)
        self.tool = Gantry(c, self.cfg.world.tool)
        self.obj = None
        self._visual_links = None  # ids restart after resetSimulation
        self.monitor = Monitor()
        self.sim_time = 0.0
        self._rest = None

    def add_object(
        self, name: str, x: float, y: float, yaw: float, *, mass: float, friction: float
    ) -> SpawnedObject:
        obj_cfg: ObjectConfig = self.cfg.objects[name]
        self.obj = spawn_object(
            self.c, name, obj_cfg, x, y, yaw, mass=mass, friction=friction, sim=self.cfg.world.sim
        )
        self._visual_links = None
        return self.obj

    def snapshot(self) -> ObjectSnapshot:
        """The object as it is now: what :meth:`restore` needs to rebuild this world."""
        assert self.obj is not None
        pos, quat = self.c.getBasePositionAndOrientation(self.obj.body)
        o = self.obj
        return ObjectSnapshot(o.name, o.mass, o.friction, tuple(pos), tuple(quat))

    def restore(self, snap: ObjectSnapshot) -> None:
        """Rebuild the world (shelf, parked tool) with the object of ``snap`` at rest where it was.

        What follows is a function of the snapshot alone, not of the world's history. Bullet's
        ``restoreState`` does not bring back the contact caches of compound shapes (all our
        objects are; bullet3 issue 4387), so an action after a restore differed, now and then,
        from the same action in a world that got there directly. The executor rebuilds before
        every action and grasp (:meth:`rebuild_at_rest`) and the rescue oracle restores
        snapshots, so a sequence has one outcome however it was reached.
        """
        t = self.sim_time
        self.reset()
        self.add_object(
            snap.name,
            snap.position[0],
            snap.position[1],
            0.0,
            mass=snap.mass,
            friction=snap.friction,
        )
        assert self.obj is not None
        self.c.resetBasePositionAndOrientation(self.obj.body, snap.position, snap.orientation)
        self.sim_time = t
        self._rest = (self.snapshot(), self.c.getNumBodies())

    def rebuild_at_rest(self) -> None:
        """:meth:`restore` the world's own :meth:`snapshot` (the object at rest where it is).

        Nothing to do when it is still the world last rebuilt (not stepped since, the object
        where it was put, no body added): a snapshot read back from Bullet can differ from the
        one restored in the last bits of the quaternion, and a second rebuild would move the
        object by that. (The physical arm steps the client itself, hence the pose check.)
        """
        now = self.snapshot()
        if self._rest is not None:
            rest, n_bodies = self._rest
            same = (
                now.name == rest.name
                and self.c.getNumBodies() == n_bodies
                and np.allclose(now.position, rest.position, rtol=0.0, atol=1e-12)
                and np.allclose(now.orientation, rest.orientation, rtol=0.0, atol=1e-12)
            )
            if same:
                return
        self.restore(now)

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1, *, check_every: int = 4) -> None:
        """Advance ``n`` steps, watching the object for a physics blow-up every ``check_every``
        steps and at the last (``check_every=0``: never)."""
        dt = self.cfg.world.sim.timestep
        self._rest = None  # stepped: no longer the world as rebuilt (contacts are warm now)
        for i in range(n):
            self.c.stepSimulation()
            self.sim_time += dt
            if self.obj is not None and check_every and (i % check_every == 0 or i == n - 1):
                self._check()

    def _check(self) -> None:
        assert self.obj is not None
        sim = self.cfg.world.sim
        pos, _ = self.c.getBasePositionAndOrientation(self.obj.body)
        if pos[2] < -0.02:  # below the cell floor: off the front edge (the cell has no lip)
            raise ObjectFell("the object fell off the shelf")
        lin, _ = self.c.getBaseVelocity(self.obj.body)
        speed = math.sqrt(lin[0] ** 2 + lin[1] ** 2 + lin[2] ** 2)
        if not math.isfinite(speed):
            raise PhysicsBlowup("object velocity is NaN")
        self.monitor.max_speed = max(self.monitor.max_speed, speed)
        if speed > sim.max_object_speed:
            raise PhysicsBlowup(f"object moved at {speed:.2f} m/s (limit {sim.max_object_speed})")
        # Tool-object penetration means the tool is pushing through the object; shelf contacts
        # may dip deeper for a moment when a tipping object lands, so they get twice the limit.
        tool_body = self.tool.body if self.tool is not None else -2
        for cp in self.c.getContactPoints(bodyA=self.obj.body):
            pen = -cp[8]
            self.monitor.max_penetration = max(self.monitor.max_penetration, pen)
            limit = sim.max_penetration if cp[2] == tool_body else 2 * sim.max_penetration
            if pen > limit:
                what = "tool" if cp[2] == tool_body else self.shelf_ids.get(cp[2], "body")
                raise PhysicsBlowup(
                    f"penetration {pen * 1000:.1f} mm into the {what} (limit {limit * 1000:.0f} mm)"
                )

    def settle(self, duration: float | None = None, *, until_still: bool = True) -> None:
        """Let the object come to rest (at most ``duration`` seconds)."""
        sim = self.cfg.world.sim
        n = round((duration if duration is not None else sim.settle_time) / sim.timestep)
        for k in range(0, n, 6):
            self.step(min(6, n - k))
            if until_still and self.obj is not None and k > 12:
                lin, ang = self.c.getBaseVelocity(self.obj.body)
                if np.linalg.norm(lin) < 2e-3 and np.linalg.norm(ang) < 2e-2:
                    break

    # ------------------------------------------------------------------ tool motion
    def run_tool_path(self, path: Sequence[ToolPose], *, press_force: float) -> None:
        """Drive the tool along waypoints: teleport to the first (free space), then move in straight
        lines at the tool speed; segments ending at a ``press`` waypoint descend under force
        control until contact (or the target depth), then hold that height while dragging."""
        assert self.tool is not None
        tool, tcfg, dt = self.tool, self.cfg.world.tool, self.cfg.world.sim.timestep
        tool.teleport(path[0])
        self.step(2)
        cur = np.array(path[0].as_list())
        pressing = False
        for wp in path[1:]:
            target = np.array(wp.as_list())
            if wp.press and not pressing:
                # Descend under force control: stop when the tip stalls on the object.
                tool.press(wp, press_force, tcfg.press_speed)
                max_steps = (
                    int(1.5 * max(abs(cur[2] - target[2]), 0.01) / tcfg.press_speed / dt) + 10
                )
                z_prev = tool.joint_values()[2]
                stalled = 0
                for _ in range(max_steps):
                    self.step(1)
                    z = tool.joint_values()[2]
                    stalled = stalled + 1 if abs(z - z_prev) < 0.2 * tcfg.press_speed * dt else 0
                    z_prev = z
                    if stalled >= 6 or z < target[2] - 0.02:
                        break
                pressing = True
                cur = np.concatenate([target[:2], [tool.joint_values()[2]], target[3:]])
                continue
            if pressing and wp.press:
                # Drag while pressing: x, y servo along the line, z stays force controlled.
                n = max(1, int(np.linalg.norm(target[:2] - cur[:2]) / tcfg.speed / dt))
                for k in range(1, n + 1):
                    q = cur + (target - cur) * k / n
                    tool.press(tool_pose(q), press_force, tcfg.press_speed)
                    self.step(1)
                cur = np.concatenate([target[:2], [tool.joint_values()[2]], target[3:]])
                continue
            if pressing:
                cur[2] = tool.joint_values()[2]
                pressing = False
            n = max(1, int(np.linalg.norm(target[:3] - cur[:3]) / tcfg.speed / dt))
            for k in range(1, n + 1):
                tool.hold(tool_pose(cur + (target - cur) * k / n))
                self.step(1)
            cur = target
        tool.hold(tool_pose(cur))
        self.step(int(0.1 / dt))
        tool.teleport(PARK)

    # ------------------------------------------------------------------ sensing
    def object_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Ground-truth position and quaternion (x, y, z, w) of the object (diagnostics only)."""
        assert self.obj is not None
        pos, quat = self.c.getBasePositionAndOrientation(self.obj.body)
        return np.array(pos), np.array(quat)

    def _render(self, c: BulletClient) -> NDArray[np.float32]:
        """A whole frame's depth buffer from client ``c`` (tests compare the window with it)."""
        cam = self.camera
        return _render_pixels(c, self._view, (cam.width_px, cam.height_px), self._proj)

    def perceive(self, rng: np.random.Generator | None = None, seed: int = 0) -> Perception:
        """Take a depth frame and run perception on it (``rng``: add sensor noise from it)."""
        zbuf, box = self._render_box()
        return self.perceiver.window(zbuf, rng, seed, box=box)

    def _render_window(self) -> NDArray[np.float32]:
        """The depth buffer of the cell's window, shelf included (see ``depth_buffer``)."""
        return self._render_box()[0]

    def _render_box(self) -> tuple[NDArray[np.float32], tuple[int, int, int, int] | None]:
        """The window's depth buffer and the box of it (rows a0:a1, columns b0:b1) that was
        rendered; outside the box the window is the empty shelf (``None``: all of it).

        The tiny renderer's cost is per pixel, and what stands in the cell covers a tenth of the
        window, so only the box of pixels around it is rendered, through an off-axis projection
        of exactly those pixels (the same samples as a full frame). The box is where the
        bounding boxes of the visible bodies project (:meth:`_visible_box`); it grows until no
        rendered pixel touches its border, so a shape that leaves its bounding box would still be
        rendered whole (tests/test_perception.py compares with a full frame).
        """
        r0, r1, c0, c1 = self.roi
        h, w = r1 - r0, c1 - c0
        out = self.perceiver.background_window.copy()
        box = self._visible_box()
        if box is None:
            return out, None
        m = 2 * MARGIN_PX
        while True:
            a0, a1, b0, b1 = box
            sub = _render_pixels(
                self.c,
                self._view,
                (b1 - b0, a1 - a0),
                _gl(_window_projection(self.camera, (r0 + a0, r0 + a1, c0 + b0, c0 + b1))),
            )
            hit = sub < _EMPTY
            grown = [
                max(0, a0 - m) if a0 > 0 and hit[0].any() else a0,
                min(h, a1 + m) if a1 < h and hit[-1].any() else a1,
                max(0, b0 - m) if b0 > 0 and hit[:, 0].any() else b0,
                min(w, b1 + m) if b1 < w and hit[:, -1].any() else b1,
            ]
            if grown == box:
                break
            box = grown
        out[a0:a1, b0:b1] = np.minimum(sub, out[a0:a1, b0:b1])
        return out, (a0, a1, b0, b1)

    def _visible_box(self) -> list[int] | None:
        """Rows a0:a1 and columns b0:b1 of the window where the visible bodies can appear (all
        but the shelf, whose depth is the background): the bounding boxes of the links that
        have a visual shape, projected, with a margin; ``None`` if none is in the window. A box
        reaching behind the camera gives the whole window. (Raw PyBullet calls: this runs every
        frame, where the client wrapper's per-call overhead counts; docs/benchmarks.md.)"""
        cid, cam = self._cid, self.camera
        r0, r1, c0, c1 = self.roi
        h, w = r1 - r0, c1 - c0
        n = pb.getNumBodies(physicsClientId=cid)
        bodies = tuple(pb.getBodyUniqueId(i, physicsClientId=cid) for i in range(n))
        if self._visual_links is None or self._visual_links[0] != bodies:  # e.g. an arm added
            links = [
                (body, link)
                for body in bodies
                if body not in self.shelf_ids
                for link in sorted({v[1] for v in self.c.getVisualShapeData(body)})
            ]
            self._visual_links = (bodies, links)
        links = self._visual_links[1]
        if not links:
            return None
        lohi = np.array([pb.getAABB(b, k, physicsClientId=cid) for b, k in links])
        corners = lohi[:, _CORNERS, [0, 1, 2]].reshape(-1, 3)  # (links * 8, 3)
        clip = corners @ self._clip[:, :3].T + self._clip[:, 3]
        if (clip[:, 3] < cam.near).any():
            return [0, h, 0, w]  # reaches behind the image plane: no projection
        u = (clip[:, 0] / clip[:, 3] + 1.0) * (cam.width_px / 2)  # as CameraModel.project
        v = (1.0 - clip[:, 1] / clip[:, 3]) * (cam.height_px / 2) - 1.0
        uv = np.stack([u, v]).reshape(2, len(links), 8)
        lo = np.floor(uv.min(axis=2)).astype(int) - MARGIN_PX  # (2, links): u, v
        hi = np.ceil(uv.max(axis=2)).astype(int) + MARGIN_PX + 1
        a0, a1 = np.maximum(lo[1] - r0, 0), np.minimum(hi[1] - r0, h)
        b0, b1 = np.maximum(lo[0] - c0, 0), np.minimum(hi[0] - c0, w)
        inside = (a0 < a1) & (b0 < b1)  # links outside the window are left out
        if not inside.any():
            return None
        return [
            int(a0[inside].min()),
            int(a1[inside].max()),
            int(b0[inside].min()),
            int(b1[inside].max()),
        ]

    def depth_buffer(self) -> NDArray[np.float32]:
        """The camera's OpenGL depth buffer in [0, 1], (H, W), noise-free, shelf included.

        Only the cell's image window is rendered (an off-axis projection of exactly those
        pixels: the same values as a full frame, a third of the cost); outside it the frame holds
        the empty shelf, since perception looks at nothing else.
        """
        r0, r1, c0, c1 = self.roi
        out = self.background.copy()
        out[r0:r1, c0:c1] = self._render_window()
        return out


def empty_shelf_window(cfg: Config) -> NDArray[np.float32]:
    """The empty shelf's depth buffer in the cell's image window: a property of the config
    alone, so a collection renders it once and hands it to every worker's :class:`World`."""
    with World(cfg) as w:
        return w.perceiver.background_window


MARGIN_PX = 4
"""Pixels added around a projected bounding box in :meth:`World._render_window` (the samples sit
at pixel corners); a box that must grow grows by twice this."""

_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
"""The eight corners of an axis-aligned box as (low or high) picks per axis."""

_EMPTY = np.float32(0.9999)
"""Depth-buffer values at or above this are empty (the renderer clears to just under 1)."""


def _render_pixels(
    c: BulletClient, view: list[float], size: tuple[int, int], proj: list[float]
) -> NDArray[np.float32]:
    """Depth buffer (rows, columns) of a ``size`` = (width, height) image through ``proj``."""
    img = c.getCameraImage(
        size[0], size[1], view, proj, renderer=pb.ER_TINY_RENDERER, flags=pb.ER_NO_SEGMENTATION_MASK
    )
    return np.asarray(img[3], dtype=np.float32).reshape(size[1], size[0])


def _gl(m: NDArray[np.float64]) -> list[float]:
    """A 4 x 4 matrix as the column-major list PyBullet takes."""
    return m.T.flatten().tolist()


def _window_projection(cam: CameraModel, roi: tuple[int, int, int, int]) -> NDArray[np.float64]:
    """The projection that renders only the pixels ``roi`` (rows r0:r1, columns c0:c1) of the
    camera's image: NDC of the window rescaled to [-1, 1] (pixel for pixel the same samples)."""
    r0, r1, c0, c1 = roi
    w, h = cam.width_px, cam.height_px
    x0, x1 = 2 * c0 / w - 1, 2 * c1 / w - 1
    y0, y1 = 1 - 2 * r1 / h, 1 - 2 * r0 / h
    scale = np.array(
        [
            [2 / (x1 - x0), 0, 0, -(x1 + x0) / (x1 - x0)],
            [0, 2 / (y1 - y0), 0, -(y1 + y0) / (y1 - y0)],
            [0, 0, 1, 0],
            [0, 0, 0, 1],
        ]
    )
    return scale @ cam.proj
