"""The trial record: what one ``(s, a, s')`` trial produces, as plain data.

Workers return :class:`TrialRecord` values; the driver writes them to MCAP. Everything except the
two point clouds is JSON-able (``to_json_dict``, written with :func:`dumps` as the ``/trial``
message); the clouds travel as float32 arrays and are written to their own Foxglove ``PointCloud``
channels.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

Status = Literal["ok", "unavailable", "invalid"]

TRIAL_SCHEMA_NAME = "toolgrasp.Trial"
TRIAL_SCHEMA_VERSION = 1
_CLOUDS = ("cloud", "cloud_after")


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


def trial_id(
    dataset: str, obj: str, position: int, orientation: int, action: str, repeat: int
) -> str:
    """A stable, human-readable id: the grid coordinates of the trial."""
    return f"{dataset}/{obj}/p{position}/o{orientation}/{action}/r{repeat}"


@dataclass
class TrialRecord:
    """One trial. States are perceived ``(x, y, theta, h, w, d)`` dicts (SI) or ``None``."""

    trial_id: str
    dataset: str
    object: str
    position: int
    orientation: int
    action: str
    repeat: int
    seed: int
    status: Status
    index: int = 0
    """Position of the trial in its grid's order (also its slot on the MCAP timeline)."""
    reason: str = ""
    """Why a trial is unavailable or invalid (empty when ok)."""
    drawn: dict[str, float] = field(default_factory=dict)
    """Per-trial variation drawn from the seed: placement, mass, friction, ..."""
    params: dict[str, float] = field(default_factory=dict)
    """The action's parameters where a parameterized grid drew them (``actions.toml``
    ``[parameters]``); empty: the nominal action."""
    state: dict[str, float] | None = None
    state_after: dict[str, float] | None = None
    hidden: list[str] = field(default_factory=list)
    """Faces of the perceived box before the action that the camera could not see (``top``,
    ``+d``, ``-d``, ``+w``, ``-w``; ``perception.hidden_faces``): a lower bound there, so the
    trial is kept out of training."""
    hidden_after: list[str] = field(default_factory=list)
    true_pose: list[float] | None = None
    """Ground-truth object pose before the action: x, y, z, qx, qy, qz, qw (for diagnostics only)."""
    true_pose_after: list[float] | None = None
    available: bool = True
    tool_path: list[list[float]] = field(default_factory=list)
    """Tool waypoints: x, y, z, yaw, pitch, roll of the tip (shelf frame)."""
    graspable: bool | None = None
    graspable_after: bool | None = None
    grasps: int | None = None
    grasps_after: int | None = None
    grasp_list: list[dict[str, Any]] = field(default_factory=list)
    grasp_list_after: list[dict[str, Any]] = field(default_factory=list)
    grasp_success_after: bool | None = None
    """Physical check (``collect --grasp-check``): did the best planned grasp lift the object?"""
    grasp_check_reason: str = ""
    timings: dict[str, float] = field(default_factory=dict)
    """Wall-clock seconds per stage (build, settle, act, perceive, grasp)."""
    config_digest: str = ""
    code_version: str = ""
    cloud: NDArray[np.float32] | None = field(default=None, repr=False)
    """Segmented object cloud before the action, (N, 3) float32, shelf frame."""
    cloud_after: NDArray[np.float32] | None = field(default=None, repr=False)

    def to_json_dict(self) -> dict[str, Any]:
        """Everything but the clouds, plus their point counts; JSON-able. A new top-level dict
        whose lists and dicts are the record's own (no deep copy: it is written at once)."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _CLOUDS}
        d["n_points"] = 0 if self.cloud is None else len(self.cloud)
        d["n_points_after"] = 0 if self.cloud_after is None else len(self.cloud_after)
        d["schema_version"] = TRIAL_SCHEMA_VERSION
        return d

    @classmethod
    def from_json_dict(
        cls,
        d: dict[str, Any],
        cloud: NDArray[np.float32] | None = None,
        cloud_after: NDArray[np.float32] | None = None,
    ) -> TrialRecord:
        known = {f for f in cls.__dataclass_fields__ if f not in ("cloud", "cloud_after")}
        rec = cls(**{k: v for k, v in d.items() if k in known})
        rec.cloud = cloud
        rec.cloud_after = cloud_after
        return rec
