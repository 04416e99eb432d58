"""The five objects as compound collision/visual shapes (sizes and masses from configs/objects.toml).

Each object's base frame is the centre of its bounding box in its resting pose, so that a grid's
``(x, y, theta)`` places the box centre exactly. The pouch and the duck card are not prisms: their
perceived bounding boxes are loose, as in the paper (Sec. IV-B).
"""

from __future__ import annotations

from dataclasses import dataclass

import pybullet as pb
from pybullet_utils.bullet_client import BulletClient

from toolgrasp_cli.config import ObjectConfig, SimConfig

Part = tuple[str, tuple[float, float, float], tuple[float, float, float]]
"""(kind, dims, offset): kind "box" (dims = half extents) or "sphere" (dims[0] = radius)."""

COLORS = {
    "box": (0.85, 0.45, 0.15, 1.0),
    "pouch": (0.30, 0.55, 0.30, 1.0),
    "duck_card": (0.95, 0.85, 0.20, 1.0),
}


def object_parts(obj: ObjectConfig) -> list[Part]:
    """The shape primitives of an object, offsets from its bounding-box centre."""
    dx, dy, dz = obj.size
    if obj.shape == "box":
        return [("box", (dx / 2, dy / 2, dz / 2), (0.0, 0.0, 0.0))]
    if obj.shape == "pouch":
        return _pouch_parts(dx, dy, dz)
    if obj.shape == "duck_card":
        return _duck_parts(dx, dy, dz)
    raise ValueError(f"unknown object shape {obj.shape!r}")


def _pouch_parts(dx: float, dy: float, dz: float) -> list[Part]:
    """A standing pouch: lens-shaped footprint (thick in the middle, thin at the sides), thickest
    at the gusseted bottom and thinning towards the zipper at the top."""
    parts: list[Part] = []
    layers = (1.0, 0.75, 0.45)  # thickness fraction per layer, bottom to top
    strips = ((0.0, 0.30, 1.0), (0.30, 0.42, 0.62), (0.42, 0.50, 0.30))  # |y|/dy ranges, thickness
    lz = dz / len(layers)
    for k, tz in enumerate(layers):
        zc = -dz / 2 + (k + 0.5) * lz
        for lo, hi, ty in strips:
            t = dx * tz * ty
            if lo == 0.0:
                parts.append(("box", (t / 2, hi * dy, lz / 2), (0.0, 0.0, zc)))
                continue
            half = (t / 2, (hi - lo) * dy / 2, lz / 2)
            yc = (lo + hi) / 2 * dy
            for sgn in (-1.0, 1.0):
                parts.append(("box", half, (0.0, sgn * yc, zc)))
    return parts


def _duck_parts(dx: float, dy: float, dz: float) -> list[Part]:
    """A rubber duck in a blister in front of (towards -x) its backing card."""
    card_t = 0.004
    r_body = min(dx - card_t, dy) / 2 * 0.95
    r_head = r_body * 0.62
    x_card = dx / 2 - card_t / 2
    x_body = x_card - card_t / 2 - r_body
    z_body = -dz / 2 + r_body
    return [
        ("box", (card_t / 2, dy / 2, dz / 2), (x_card, 0.0, 0.0)),
        ("sphere", (r_body, 0.0, 0.0), (x_body, 0.0, z_body)),
        (
            "sphere",
            (r_head, 0.0, 0.0),
            (x_body + 0.2 * r_body, 0.0, z_body + r_body + 0.6 * r_head),
        ),
        # the blister's flat base, so the package stands on the shelf as the real one does
        ("box", (r_body * 0.8, r_body * 0.8, 0.003), (x_body, 0.0, -dz / 2 + 0.003)),
    ]


@dataclass(frozen=True)
class SpawnedObject:
    body: int
    name: str
    mass: float
    friction: float


def spawn_object(
    client: BulletClient,
    name: str,
    obj: ObjectConfig,
    x: float,
    y: float,
    yaw: float,
    *,
    mass: float,
    friction: float,
    sim: SimConfig,
) -> SpawnedObject:
    """Create the object resting on the cell floor with its bounding-box centre at (x, y);
    damping and spinning/rolling friction from ``sim``."""
    parts = object_parts(obj)
    kinds = [pb.GEOM_BOX if k == "box" else pb.GEOM_SPHERE for k, _, _ in parts]
    half = [list(d) if k == "box" else [0.0, 0.0, 0.0] for k, d, _ in parts]
    radii = [d[0] if k == "sphere" else 0.0 for k, d, _ in parts]
    offs = [list(o) for _, _, o in parts]
    col = client.createCollisionShapeArray(
        shapeTypes=kinds, halfExtents=half, radii=radii, collisionFramePositions=offs
    )
    rgba = COLORS[obj.shape]
    vis = client.createVisualShapeArray(
        shapeTypes=kinds,
        halfExtents=half,
        radii=radii,
        visualFramePositions=offs,
        rgbaColors=[rgba] * len(parts),
    )
    z = obj.size[2] / 2 + 1e-4
    body = client.createMultiBody(
        baseMass=mass,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=[x, y, z],
        baseOrientation=client.getQuaternionFromEuler([0.0, 0.0, yaw]),
    )
    client.changeDynamics(
        body,
        -1,
        lateralFriction=friction,
        spinningFriction=sim.object_spinning_friction,
        rollingFriction=sim.object_rolling_friction,
        restitution=0.0,
        linearDamping=sim.object_linear_damping,
        angularDamping=sim.object_angular_damping,
    )
    return SpawnedObject(body, name, mass, friction)
