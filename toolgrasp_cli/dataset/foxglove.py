"""Foxglove messages for a trial (JSON-encoded): point clouds, the scene (shelf, boxes, tool path,
grasps) and frame transforms, so a dataset opens in Foxglove and shows each trial."""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from toolgrasp_cli.dataset.records import TrialRecord

_NS_PER_S = 1_000_000_000


def _jsonable(v: Any) -> Any:
    """Plain JSON values: numpy scalars and arrays unwrapped, non-finite floats as ``None``."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _numpy_value(v: Any) -> Any:
    """``json`` hook for what it cannot encode itself: numpy scalars and arrays."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"{type(v).__name__} is not JSON serializable")


def dumps(obj: Any) -> bytes:
    """Compact JSON; numpy values unwrapped; NaN and infinities as ``null`` (JSON has neither).

    The C encoder handles the common case; only a message that holds a non-finite number is
    walked in Python to replace it.
    """
    try:
        text = json.dumps(obj, separators=(",", ":"), allow_nan=False, default=_numpy_value)
    except ValueError:  # a NaN or infinity somewhere
        text = json.dumps(_jsonable(obj), separators=(",", ":"), allow_nan=False)
    return text.encode()


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // _NS_PER_S, "nsec": ns % _NS_PER_S}


def pose(xyz: Sequence[float], quat: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> dict[str, Any]:
    x, y, z = (float(v) for v in xyz)
    qx, qy, qz, qw = (float(q) for q in quat)
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def color(r: float, g: float, b: float, a: float) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _packed(cloud: NDArray[np.float32]) -> NDArray[np.float32]:
    pts = np.ascontiguousarray(np.asarray(cloud, dtype="<f4"))
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"a cloud must have shape (N, 3), got {pts.shape}")
    return pts


def _cloud_header(ns: int) -> dict[str, Any]:
    return {
        "timestamp": _stamp(ns),
        "frame_id": "shelf",
        "pose": pose((0.0, 0.0, 0.0)),
        "point_stride": 12,
        "fields": [{"name": n, "offset": 4 * i, "type": 7} for i, n in enumerate("xyz")],
    }


def cloud_msg(cloud: NDArray[np.float32], ns: int) -> dict[str, Any]:
    """A ``foxglove.PointCloud`` of packed float32 x, y, z (bytes as base64, as in JSON)."""
    data = base64.b64encode(_packed(cloud).tobytes()).decode("ascii")
    return {**_cloud_header(ns), "data": data}


def cloud_json(cloud: NDArray[np.float32], ns: int) -> bytes:
    """``dumps(cloud_msg(cloud, ns))``, with the base64 text spliced in rather than scanned by the
    JSON encoder: its alphabet needs no escaping, and the scan of a 30 kB string cost 0.1 ms."""
    data = base64.b64encode(_packed(cloud).tobytes())
    return dumps(_cloud_header(ns))[:-1] + b',"data":"' + data + b'"}'


def decode_cloud(data: bytes) -> NDArray[np.float32]:
    msg = json.loads(data)
    offsets = {f["name"]: (f["offset"], f["type"]) for f in msg["fields"]}
    if msg["point_stride"] != 12 or [offsets.get(k) for k in "xyz"] != [(0, 7), (4, 7), (8, 7)]:
        raise ValueError("cloud is not packed float32 x, y, z")
    raw = np.frombuffer(base64.b64decode(msg["data"]), dtype="<f4")
    return raw.reshape(-1, 3).astype(np.float32)


def _entity(eid: str, ns: int, **prims: list[dict[str, Any]]) -> dict[str, Any]:
    ent: dict[str, Any] = {
        "timestamp": _stamp(ns),
        "frame_id": "shelf",
        "id": eid,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        ent[kind] = prims.get(kind, [])
    ent["models"] = []
    return ent


def _state_cube(s: dict[str, Any], color: dict[str, float]) -> list[dict[str, Any]]:
    vals = [s.get(k) for k in ("x", "y", "theta", "h", "w", "d")]
    if any(v is None or not math.isfinite(float(v)) for v in vals):
        return []
    x, y, th, h, w, d = (float(v) for v in vals)  # type: ignore[arg-type]
    return [
        {
            "pose": pose((x, y, h / 2), _yaw_quat(th)),
            "size": {"x": d, "y": w, "z": h},
            "color": color,
        }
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


def _grasp_arrows(grasps: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Arrows along each grasp's approach (the TCP frame's +z), the head ending at its position."""
    arrows = []
    length = 0.08
    for g in grasps:
        try:
            p = np.asarray(g["position"], dtype=float).reshape(3)
            q = np.asarray(g["quat"], dtype=float).reshape(4)
        except (KeyError, TypeError, ValueError):
            continue
        qx, qy, qz, qw = q / (np.linalg.norm(q) or 1.0)
        approach = np.array(
            [2 * (qx * qz + qy * qw), 2 * (qy * qz - qx * qw), 1 - 2 * (qx**2 + qy**2)]
        )
        tail = p - length * approach
        arrows.append(
            {
                "pose": pose(tail.tolist(), _quat_mul((qx, qy, qz, qw), _X_TO_Z)),
                "shaft_length": 0.6 * length,
                "shaft_diameter": 0.004,
                "head_length": 0.4 * length,
                "head_diameter": 0.01,
                "color": color(0.1, 0.8, 0.2, 0.9),
            }
        )
    return arrows


def scene_msg(
    rec: TrialRecord, ns: int, shelf: list[dict[str, Any]], after: bool
) -> dict[str, Any]:
    ents = [_entity("shelf", ns, cubes=shelf)]
    before_color = color(0.2, 0.45, 1.0, 0.25 if after else 0.6)
    if rec.state is not None:
        ents.append(_entity("box_before", ns, cubes=_state_cube(rec.state, before_color)))
    if after and rec.state_after is not None:
        ents.append(
            _entity("box_after", ns, cubes=_state_cube(rec.state_after, color(1.0, 0.5, 0.1, 0.6)))
        )
    pts = [
        {"x": float(r[0]), "y": float(r[1]), "z": float(r[2])} for r in rec.tool_path if len(r) >= 3
    ]
    line = {
        "type": 0,
        "pose": pose((0.0, 0.0, 0.0)),
        "thickness": 0.004,
        "scale_invariant": False,
        "points": pts,
        "color": color(0.9, 0.1, 0.1, 1.0),
        "colors": [],
        "indices": [],
    }
    ents.append(_entity("tool_path", ns, lines=[line] if pts else []))
    grasps = rec.grasp_list_after if after else rec.grasp_list
    ents.append(_entity("grasps", ns, arrows=_grasp_arrows(grasps)))
    return {"deletions": [{"timestamp": _stamp(ns), "type": 1, "id": ""}], "entities": ents}


def scene_json(rec: TrialRecord, ns: int, shelf_cubes: bytes, after: bool) -> bytes:
    """``dumps(scene_msg(rec, ns, shelf, after))`` given the shelf's cubes already encoded
    (``dumps(shelf)``): the shelf is the same in every scene, and encoding its floats again
    was half the cost of a scene."""
    text = dumps(scene_msg(rec, ns, [], after))
    # The shelf entity comes first, so the first empty cube list is its own.
    return text.replace(b'"cubes":[]', b'"cubes":' + shelf_cubes, 1)


def tf_msgs(state: dict[str, Any] | None, ns: int) -> list[dict[str, Any]]:
    def tf(parent: str, child: str, xyz: Sequence[float], yaw: float) -> dict[str, Any]:
        p = pose(xyz, _yaw_quat(yaw))
        return {
            "timestamp": _stamp(ns),
            "parent_frame_id": parent,
            "child_frame_id": child,
            "translation": p["position"],
            "rotation": p["orientation"],
        }

    # The simulation's world frame is the shelf frame (toolgrasp_cli.state): identity.
    out = [tf("world", "shelf", (0.0, 0.0, 0.0), 0.0)]
    if state is not None and _state_cube(state, color(0, 0, 0, 0)):
        xyz = (float(state["x"]), float(state["y"]), float(state["h"]) / 2)
        out.append(tf("shelf", "object", xyz, float(state["theta"])))
    return out
