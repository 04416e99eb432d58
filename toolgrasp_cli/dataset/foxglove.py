"""Foxglove messages for a trial: point clouds, the scene (shelf, boxes, tool path, grasps) and
frame transforms, so a dataset opens in Foxglove and shows each trial.

They are built with the Foxglove SDK's message types (``foxglove.messages``) and encoded as
protobuf by it; their schemas are the SDK's own (``get_schema()``: a protobuf
``FileDescriptorSet``), so no copy of Foxglove's schemas lives here. Reading back uses the
``protobuf`` runtime with those descriptors. Datasets written before used JSON-encoded messages
(``foxglove.PointCloud`` and the rest as ``jsonschema``): their clouds are still read
(:func:`decode_cloud`) and their messages re-encoded when a merge takes them in
(:func:`json_to_protobuf`).
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from functools import cache
from typing import TYPE_CHECKING, Any

import foxglove.messages as fm
import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from google.protobuf.message import Message as ProtoMessage
from numpy.typing import NDArray

if TYPE_CHECKING:
    from toolgrasp_cli.dataset.records import TrialRecord
    from toolgrasp_cli.geometry import BoxGeom

_NS_PER_S = 1_000_000_000
FRAME = "shelf"
"""Frame of every point, cube, line and arrow (the simulation's world frame)."""


def _stamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(ns // _NS_PER_S, ns % _NS_PER_S)


def _pose(xyz: Sequence[float], quat: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> fm.Pose:
    x, y, z = (float(v) for v in xyz)
    qx, qy, qz, qw = (float(q) for q in quat)
    return fm.Pose(
        position=fm.Vector3(x=x, y=y, z=z), orientation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw)
    )


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def _color(r: float, g: float, b: float, a: float) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


# ------------------------------------------------------------------------------- point clouds
_XYZ = [
    fm.PackedElementField(name=n, offset=4 * i, type=fm.PackedElementFieldNumericType.Float32)
    for i, n in enumerate("xyz")
]
_ORIGIN = _pose((0.0, 0.0, 0.0))


def _packed(cloud: NDArray[np.float32]) -> NDArray[np.float32]:
    pts = np.ascontiguousarray(np.asarray(cloud, dtype="<f4"))
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"a cloud must have shape (N, 3), got {pts.shape}")
    return pts


def cloud_msg(cloud: NDArray[np.float32], ns: int) -> fm.PointCloud:
    """A ``foxglove.PointCloud`` of packed little-endian float32 x, y, z in the shelf frame."""
    return fm.PointCloud(
        timestamp=_stamp(ns),
        frame_id=FRAME,
        pose=_ORIGIN,
        point_stride=12,
        fields=_XYZ,
        data=_packed(cloud).tobytes(),
    )


def _xyz_points(
    data: bytes, stride: int, fields: dict[str, tuple[int, int]]
) -> NDArray[np.float32]:
    """The (N, 3) float32 points of a cloud's data, which must be packed float32 x, y, z."""
    if stride != 12 or [fields.get(k) for k in "xyz"] != [(0, 7), (4, 7), (8, 7)]:
        raise ValueError("cloud is not packed float32 x, y, z")
    return np.frombuffer(data, dtype="<f4").reshape(-1, 3).astype(np.float32)


def decode_cloud(data: bytes, encoding: str = "protobuf") -> NDArray[np.float32]:
    """The (N, 3) float32 points of an encoded ``foxglove.PointCloud``: ``protobuf`` as written
    now, or ``json`` as datasets written before hold it (the bytes base64 text)."""
    if encoding == "json":
        d = json.loads(data)
        fields = {f["name"]: (f["offset"], f["type"]) for f in d["fields"]}
        return _xyz_points(base64.b64decode(d["data"]), d["point_stride"], fields)
    msg: Any = protobuf_class(fm.PointCloud).FromString(data)
    fields = {f.name: (f.offset, f.type) for f in msg.fields}
    return _xyz_points(msg.data, msg.point_stride, fields)


# ------------------------------------------------------------------------------- the scene
def shelf_cubes(shelf: Iterable[BoxGeom]) -> list[fm.CubePrimitive]:
    """The shelf's boards as cubes, built once a writer and put in every scene."""
    return [
        fm.CubePrimitive(
            pose=_pose(b.center),
            size=fm.Vector3(x=2 * b.half[0], y=2 * b.half[1], z=2 * b.half[2]),
            color=_color(0.72, 0.6, 0.45, 0.35),
        )
        for b in shelf
    ]


_FOREVER = fm.Duration(0, 0)
"""An entity's lifetime: zero, shown until the next scene deletes it."""


def _entity(eid: str, stamp: fm.Timestamp, **prims: Any) -> fm.SceneEntity:
    return fm.SceneEntity(timestamp=stamp, frame_id=FRAME, id=eid, lifetime=_FOREVER, **prims)


def _state_cube(s: dict[str, Any], color: fm.Color) -> list[fm.CubePrimitive]:
    """The box of a perceived state, or nothing when the state has a missing or non-finite value."""
    vals = [s.get(k) for k in ("x", "y", "theta", "h", "w", "d")]
    if any(v is None or not math.isfinite(float(v)) for v in vals):
        return []
    x, y, th, h, w, d = (float(v) for v in vals)  # type: ignore[arg-type]
    return [
        fm.CubePrimitive(
            pose=_pose((x, y, h / 2), _yaw_quat(th)), size=fm.Vector3(x=d, y=w, z=h), color=color
        )
    ]


def _quat_mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product of quaternions (x, y, z, w): the rotation ``a`` then ``b`` in its frame."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


_X_TO_Z = (0.0, -math.sqrt(0.5), 0.0, math.sqrt(0.5))
"""A quarter turn about y that takes an arrow's +x (Foxglove draws arrows along it) to +z."""
_ARROW_LENGTH = 0.08
_GRASP_COLOR = _color(0.1, 0.8, 0.2, 0.9)


def _grasp_arrows(grasps: Iterable[dict[str, Any]]) -> list[fm.ArrowPrimitive]:
    """Arrows along each grasp's approach (the TCP frame's +z), the head ending at its position.

    Plain floats, not numpy: a trial has about twenty grasps, and numpy's per-call overhead made
    the arrows three quarters of a scene's cost."""
    arrows = []
    length = _ARROW_LENGTH
    for g in grasps:
        try:
            px, py, pz = (float(v) for v in g["position"])
            qx, qy, qz, qw = (float(v) for v in g["quat"])
        except (KeyError, TypeError, ValueError):
            continue
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw) or 1.0
        qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
        ax, ay, az = 2 * (qx * qz + qy * qw), 2 * (qy * qz - qx * qw), 1 - 2 * (qx**2 + qy**2)
        tail = (px - length * ax, py - length * ay, pz - length * az)
        arrows.append(
            fm.ArrowPrimitive(
                pose=_pose(tail, _quat_mul((qx, qy, qz, qw), _X_TO_Z)),
                shaft_length=0.6 * length,
                shaft_diameter=0.004,
                head_length=0.4 * length,
                head_diameter=0.01,
                color=_GRASP_COLOR,
            )
        )
    return arrows


def scene_msg(
    rec: TrialRecord, ns: int, shelf: list[fm.CubePrimitive], after: bool
) -> fm.SceneUpdate:
    """The scene before (``after=False``) or after the action: it replaces every entity shown
    before it (a deletion of all), so scrubbing the timeline shows one trial at a time."""
    stamp = _stamp(ns)
    ents = [_entity("shelf", stamp, cubes=shelf)]
    before_color = _color(0.2, 0.45, 1.0, 0.25 if after else 0.6)
    if rec.state is not None:
        ents.append(_entity("box_before", stamp, cubes=_state_cube(rec.state, before_color)))
    if after and rec.state_after is not None:
        after_color = _color(1.0, 0.5, 0.1, 0.6)
        ents.append(_entity("box_after", stamp, cubes=_state_cube(rec.state_after, after_color)))
    pts = [
        fm.Point3(x=float(r[0]), y=float(r[1]), z=float(r[2])) for r in rec.tool_path if len(r) >= 3
    ]
    line = fm.LinePrimitive(
        type=fm.LinePrimitiveLineType.LineStrip,
        pose=_ORIGIN,
        thickness=0.004,
        points=pts,
        color=_color(0.9, 0.1, 0.1, 1.0),
    )
    ents.append(_entity("tool_path", stamp, lines=[line] if pts else []))
    grasps = rec.grasp_list_after if after else rec.grasp_list
    ents.append(_entity("grasps", stamp, arrows=_grasp_arrows(grasps)))
    everything = fm.SceneEntityDeletion(timestamp=stamp, type=fm.SceneEntityDeletionType.All)
    return fm.SceneUpdate(deletions=[everything], entities=ents)


def tf_msgs(state: dict[str, Any] | None, ns: int) -> list[fm.FrameTransform]:
    """``world -> shelf`` (the identity) and, when the state is known, ``shelf -> object``."""
    stamp = _stamp(ns)

    def tf(parent: str, child: str, xyz: Sequence[float], yaw: float) -> fm.FrameTransform:
        qx, qy, qz, qw = _yaw_quat(yaw)
        return fm.FrameTransform(
            timestamp=stamp,
            parent_frame_id=parent,
            child_frame_id=child,
            translation=fm.Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
            rotation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw),
        )

    # The simulation's world frame is the shelf frame (toolgrasp_cli.state): identity.
    out = [tf("world", FRAME, (0.0, 0.0, 0.0), 0.0)]
    if state is not None and _state_cube(state, _color(0, 0, 0, 0)):
        xyz = (float(state["x"]), float(state["y"]), float(state["h"]) / 2)
        out.append(tf(FRAME, "object", xyz, float(state["theta"])))
    return out


# ------------------------------------------------------------------------------- decoding
@cache
def protobuf_class(sdk_type: type) -> type[ProtoMessage]:
    """The ``protobuf`` message class of an SDK message type, built from the SDK's own schema
    (its ``FileDescriptorSet``), in a pool of its own."""
    schema = sdk_type.get_schema()  # type: ignore[attr-defined]
    pool = descriptor_pool.DescriptorPool()
    files = {f.name: f for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file}

    def add(name: str) -> None:  # each file after the files it imports
        if (f := files.pop(name, None)) is not None:
            for dep in f.dependency:
                add(dep)
            pool.Add(f)

    while files:
        add(next(iter(files)))
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _as_proto_json(v: Any, key: str = "") -> Any:
    """Foxglove's JSON encoding as protobuf's JSON mapping: a ``{sec, nsec}`` time is a string
    there (RFC 3339 for a timestamp, ``"1.5s"`` for the one duration, an entity's lifetime)."""
    if isinstance(v, list):
        return [_as_proto_json(x) for x in v]
    if not isinstance(v, dict):
        return v
    if set(v) == {"sec", "nsec"}:
        sec, nsec = int(v["sec"]), int(v["nsec"])
        if key == "lifetime":
            return f"{sec}.{nsec:09d}s"
        return datetime.fromtimestamp(sec, UTC).strftime("%Y-%m-%dT%H:%M:%S") + f".{nsec:09d}Z"
    return {k: _as_proto_json(x, k) for k, x in v.items()}


def json_to_protobuf(sdk_type: type, data: bytes) -> bytes:
    """A JSON-encoded Foxglove message (as datasets written before hold them) re-encoded as
    protobuf with the SDK's schema; a field the schema does not know is an error."""
    msg = protobuf_class(sdk_type)()
    json_format.ParseDict(_as_proto_json(json.loads(data)), msg)
    return msg.SerializeToString()
