"""Synthetic trial tables for the model tests: a known, noisy effect per action in the schema
of :func:`toolgrasp_cli.dataset.load_trials`. Test data only: it exercises the regressors and the
analyses on inputs whose answer is known; every product path uses simulated trials.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from toolgrasp_cli.config import ACTION_IDS
from toolgrasp_cli.state import STATE_FIELDS, wrap_half_turn

# --------------------------------------------------------------------------- synthetic data
# Object footprints in their resting pose: (d, w, h) metres, whether a prism, a top to pull on.
_OBJECTS: dict[str, tuple[float, float, float, bool, float]] = {
    "crayons": (0.120, 0.038, 0.145, True, 0.7),
    "pencils": (0.195, 0.050, 0.018, True, 1.0),
    "book": (0.210, 0.130, 0.015, True, 1.0),
    "cat_food": (0.215, 0.140, 0.040, False, 0.3),
    "bath_toy": (0.135, 0.085, 0.100, False, 0.1),
}
_HALF_W, _DEPTH = 0.19, 0.38
_D1_POSITIONS = ((0.13, -0.06), (0.13, 0.06), (0.23, -0.06), (0.23, 0.06))
_D1_ORIENTATIONS = (0.0, np.pi / 4, np.pi / 2)
_D2_ORIENTATIONS = (np.pi / 6, np.pi / 3)
# Per action, in the box frame: (dx, dy, dtheta) nominal, and whether it is a pull.
_NOMINAL: dict[str, tuple[float, float, float, bool]] = {
    "a1": (0.05, 0.0, 0.0, False),
    "a2": (0.03, 0.0, 0.35, False),
    "a3": (0.03, 0.0, -0.35, False),
    "a4": (0.0, -0.03, 0.3, False),
    "a5": (0.0, 0.03, -0.3, False),
    "a6": (0.0, -0.05, 0.0, False),
    "a7": (0.0, 0.05, 0.0, False),
    "a8": (-0.03, 0.0, 0.0, True),
    "a9": (0.0, 0.045, 0.0, True),
    "a10": (0.0, -0.045, 0.0, True),
}


def _half_extents(theta: float, d: float, w: float) -> tuple[float, float]:
    c, s = abs(np.cos(theta)), abs(np.sin(theta))
    return 0.5 * (d * c + w * s), 0.5 * (d * s + w * c)


def _simulate(
    rng: np.random.Generator, obj: str, x: float, y: float, th: float, action: str
) -> tuple[str, NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """One synthetic trial: status, perceived state before and after (true dims, noisy)."""
    d, w, h, prism, grip = _OBJECTS[obj]
    th = float(wrap_half_turn(th))
    yaw = th
    ext_x, ext_y = d, w
    if yaw > np.pi / 4:
        yaw, ext_x, ext_y = yaw - np.pi / 2, w, d
    elif yaw <= -np.pi / 4:
        yaw, ext_x, ext_y = yaw + np.pi / 2, w, d
    _, hy = _half_extents(th, d, w)
    gap_right, gap_left = y - hy + _HALF_W, _HALF_W - y - hy
    dx_n, dy_n, dth_n, pull = _NOMINAL[action]
    if (action in ("a4", "a7") and gap_right < 0.035) or (
        action in ("a5", "a6") and gap_left < 0.035
    ):
        return "unavailable", np.array([x, y, th, h, w, d]), None
    if rng.random() < 0.01:
        return "invalid", np.array([x, y, th, h, w, d]), None
    gain = rng.uniform(0.8, 1.15) if prism else rng.uniform(0.3, 1.2)
    if not prism and rng.random() < 0.25:
        gain = rng.uniform(0.0, 0.15)  # the tool misses the loose bounding box
    if pull:
        gain *= grip
    dth = dth_n * gain * (min(1.0, ext_y / 0.1) if action in ("a2", "a3") else 1.0)
    dx_l, dy_l = dx_n * gain, dy_n * gain
    new_h, new_w, new_d = h, w, d
    # Tipping: a tall object pushed across its thin side falls over (Sec. IV-B1).
    push_ext = ext_x if action in ("a1", "a2", "a3") else ext_y
    if not pull and h > 1.8 * push_ext and rng.random() < 0.7:
        sgn = 1.0 if action in ("a1", "a2", "a3", "a5", "a7") else -1.0
        if action in ("a1", "a2", "a3"):
            dx_l += sgn * 0.5 * h
            axis = yaw
        else:
            dy_l = sgn * (abs(dy_l) + 0.5 * h)
            axis = yaw + np.pi / 2
        other = ext_y if action in ("a1", "a2", "a3") else ext_x
        new_h, new_d, new_w = push_ext, max(h, other), min(h, other)
        th_new = axis if h >= other else axis + np.pi / 2
        dth = float(wrap_half_turn(th_new - th)) + rng.normal(0, 0.05)
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = c * dx_l - s * dy_l, s * dx_l + c * dy_l
    dx += rng.normal(0, 0.003)
    dy += rng.normal(0, 0.003)
    dth += rng.normal(0, 0.035 if prism else 0.1)
    th2 = float(wrap_half_turn(th + dth))
    hx2, hy2 = _half_extents(th2, new_d, new_w)
    y2, x2 = y + dy, x + dx
    lo, hi = -_HALF_W + hy2, _HALF_W - hy2
    if y2 < lo or y2 > hi:  # a side wall stops the object and turns it towards the wall
        blocked = (lo - y2) if y2 < lo else (y2 - hi)
        y2 = float(np.clip(y2, lo, hi))
        x2 = x + 0.4 * dx
        th2 = float(wrap_half_turn(th2 - np.sign(wrap_half_turn(th2)) * min(abs(th2), 8 * blocked)))
    x2 = float(min(x2, _DEPTH - hx2))
    x2 = float(max(x2, -0.3 * hx2))
    return "ok", np.array([x, y, th, h, w, d]), np.array([x2, y2, th2, new_h, new_w, new_d])


def _perceive(rng: np.random.Generator, s: NDArray[np.float64], prism: bool) -> NDArray[np.float64]:
    k = 1.0 if prism else 2.5
    noise = rng.normal(0, [0.002 * k, 0.002 * k, 0.02 * k, 0.0015, 0.002 * k, 0.002 * k])
    out = s + noise
    out[2] = float(wrap_half_turn(out[2]))
    return out


def _graspable(s: NDArray[np.float64] | None) -> tuple[bool | None, int | None]:
    """A crude stand-in for the grasp evaluator: room beside a thin, tall-enough object, or overhang."""
    if s is None:
        return None, None
    x, y, th, h, w, d = s
    hx, hy = _half_extents(th, d, w)
    clearance = min(y - hy + _HALF_W, _HALF_W - y - hy)
    side = w < 0.08 and h >= 0.03 and clearance > 0.045 and x - hx < 0.12
    overhang = x - hx < -0.02
    ok = bool(side or overhang)
    return ok, int(ok) * (1 + int(100 * max(clearance, 0.0)) + int(overhang) * 3)


SMALL = {"objects": ("book", "crayons", "bath_toy"), "actions": ("a1", "a8")}
"""The subset of the ``d1`` and ``d2`` fixtures (tests/conftest.py): a box standing, a box lying
flat and a non-prism; a push and a pull."""


def synthetic_trials(
    dataset: str = "d1",
    *,
    seed: int = 0,
    repeats: int = 1,
    objects: Sequence[str] | None = None,
    actions: Sequence[str] = ACTION_IDS,
) -> pd.DataFrame:
    """A trial table with the dataset schema and a known, physically shaped ground truth.

    ``"d1"``: every object at 4 positions x 3 orientations (0, 45, 90 deg), as Fig. 4a;
    ``"d2"``: every object against the left wall in 2 intermediate orientations (30, 60 deg), Fig.
    4b. Effects are nominal box-frame pushes/pulls scaled by a random gain, blocked and turned by the
    side walls, tipping for tall thin objects, frequent misses on the two non-prism objects, plus
    placement and perception noise. Deterministic for a seed.
    """
    if dataset not in ("d1", "d2"):
        raise ValueError(f"synthetic dataset must be 'd1' or 'd2', got {dataset!r}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1 if dataset == "d1" else 2]))
    rows = []
    for obj in objects or list(_OBJECTS):
        d, w, _, prism, _ = _OBJECTS[obj]
        if dataset == "d1":
            configs = [
                (p, o, px, py, th)
                for p, (px, py) in enumerate(_D1_POSITIONS)
                for o, th in enumerate(_D1_ORIENTATIONS)
            ]
        else:
            configs = []
            for o, th in enumerate(_D2_ORIENTATIONS):
                _, hy = _half_extents(th, d, w)
                configs.append((0, o, 0.17, _HALF_W - hy - 0.004, th))
        for p, o, px, py, th in configs:
            for a in actions:
                for r in range(repeats):
                    seed_trial = int(rng.integers(2**31))
                    trng = np.random.default_rng(seed_trial)
                    x = px + trng.normal(0, 0.004)
                    y = py + trng.normal(0, 0.004)
                    t = th + trng.normal(0, 0.035)
                    status, s_true, s2_true = _simulate(trng, obj, x, y, t, a)
                    s = _perceive(trng, s_true, prism) if s_true is not None else None
                    s2 = _perceive(trng, s2_true, prism) if s2_true is not None else None
                    g, n = _graspable(s_true)
                    g2, n2 = _graspable(s2_true)
                    row = {
                        "trial_id": f"{dataset}/{obj}/p{p}/o{o}/{a}/r{r}",
                        "dataset": dataset,
                        "object": obj,
                        "position": p,
                        "orientation": o,
                        "action": a,
                        "repeat": r,
                        "status": status,
                        "seed": seed_trial,
                    }
                    for i, f in enumerate(STATE_FIELDS):
                        row[f] = np.nan if s is None else float(s[i])
                        row[f"{f}_after"] = np.nan if s2 is None else float(s2[i])
                    row.update(graspable=g, graspable_after=g2, grasps=n, grasps_after=n2)
                    rows.append(row)
    columns = [
        *("trial_id", "dataset", "object", "position", "orientation", "action", "repeat"),
        *("status", "seed", *STATE_FIELDS, *(f"{f}_after" for f in STATE_FIELDS)),
        *("graspable", "graspable_after", "grasps", "grasps_after"),
    ]
    return pd.DataFrame(rows, columns=columns)


DISTANCE_PARAMETER: dict[str, str] = {
    **dict.fromkeys(("a1", "a6", "a7"), "push_distance"),
    **dict.fromkeys(("a2", "a3"), "front_side_push_distance"),
    **dict.fromkeys(("a4", "a5"), "corner_push_distance"),
    "a8": "pull_distance",
    **dict.fromkeys(("a9", "a10"), "side_pull_distance"),
}
"""The parameter that scales each action's move in :func:`with_parameters`."""


def with_parameters(
    df: pd.DataFrame, parameters: dict[str, dict[str, object]], seed: int = 0
) -> pd.DataFrame:
    """A parameterized copy of a synthetic table: every trial's action parameters drawn
    uniformly over ``parameters`` (``Config.actions.parameters``: ranges with ``lo``/``hi``)
    as ``param_<name>`` columns, and the move of each executed trial scaled by its distance
    parameter over the range's middle, so a longer push or pull moves the object further (the
    relation a parameterized model must learn). Graspability follows the moved state."""
    rng = np.random.default_rng(seed)
    out = df.copy()
    for i, row in out.iterrows():
        ranges = parameters.get(str(row["action"]), {})
        for name, r in ranges.items():
            lo, hi = float(r.lo), float(r.hi)  # type: ignore[attr-defined]
            out.loc[i, f"param_{name}"] = round(float(rng.uniform(lo, hi)), 4)
        dist = DISTANCE_PARAMETER.get(str(row["action"]))
        if row["status"] != "ok" or dist not in ranges:
            continue
        r = ranges[dist]
        ratio = float(out.loc[i, f"param_{dist}"]) / ((float(r.lo) + float(r.hi)) / 2)  # type: ignore[attr-defined]
        for f in ("x", "y"):
            out.loc[i, f"{f}_after"] = row[f] + (row[f"{f}_after"] - row[f]) * ratio
        moved = out.loc[i, [f"{f}_after" for f in STATE_FIELDS]].to_numpy(dtype=float)
        g2, n2 = _graspable(moved)
        out.loc[i, "graspable_after"], out.loc[i, "grasps_after"] = g2, n2
    return out
