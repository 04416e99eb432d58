"""Trials (paper Sec. IV-A): place an object, perceive ``s``, check and run an action, perceive ``s'``.

A grid (configs/datasets/*.toml) expands to :class:`TrialSpec` values in a fixed order; each trial's
seed derives from the run's seed and the trial's index in that order, so any trial can be run
again alone and gives the same record (and a filtered run draws the same seeds as a full one).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli import __version__
from toolgrasp_cli.actions import plan_tool_path
from toolgrasp_cli.config import Config, GridConfig
from toolgrasp_cli.dataset.records import TrialRecord, trial_id
from toolgrasp_cli.grasp_check import execute_best_grasp
from toolgrasp_cli.perception import Perception
from toolgrasp_cli.sampling import sobol_parameters, sobol_poses
from toolgrasp_cli.session import Session
from toolgrasp_cli.state import ObjectState
from toolgrasp_cli.world.client import PhysicsBlowup, World


@dataclass(frozen=True)
class TrialSpec:
    """One cell of a grid: which object where, which action; nominal placement (no variation)."""

    index: int
    dataset: str
    object: str
    position: int
    orientation: int
    action: str
    repeat: int
    x: float
    y: float | str
    """Box centre y, or "left"/"right": against that wall."""
    yaw: float
    wall_gap: float = 0.002
    params: tuple[tuple[str, float], ...] = ()
    """Action parameters drawn for this trial (name, value); empty: the nominal action."""

    @property
    def trial_id(self) -> str:
        return trial_id(
            self.dataset, self.object, self.position, self.orientation, self.action, self.repeat
        )


def expand_grid(grid: GridConfig, cfg: Config) -> list[TrialSpec]:
    """All trials of a grid in their canonical order (object, position, orientation, action,
    repeat). The grid was checked against the cell by ``load_grid``.

    A sampled grid's positions are its drawn poses (``position`` = the pose's index, one
    ``orientation`` 0), from the Sobol stream of the grid's own seed, never the rescue
    benchmark's; a seeded subset of actions per pose when the grid asks for one.
    """
    places: dict[str, list[tuple[int, int, float, float | str, float, float]]] = {}
    for obj in grid.objects:
        if grid.sampling is not None:
            poses = sobol_poses(cfg, obj, grid.sampling.configurations, grid.sampling.seed, (1,))
            places[obj] = [
                (k, 0, x, y, math.radians(th), 0.0) for k, (x, y, th) in enumerate(poses)
            ]
            continue
        lay = grid.layout_of(obj)
        places[obj] = [
            (pi, oi, x, y, math.radians(yaw_deg), lay.wall_gap)
            for pi, (x, y) in enumerate(lay.positions)
            for oi, yaw_deg in enumerate(lay.orientations_deg)
        ]
    specs: list[TrialSpec] = []
    for obj in grid.objects:
        drawn = _drawn_parameters(grid, cfg, obj, len(places[obj]))
        for pi, oi, x, y, yaw, gap in places[obj]:
            for action in _pose_actions(grid, cfg, obj, pi):
                params = tuple(drawn[action][pi].items()) if drawn else ()
                for r in range(grid.repeats):
                    specs.append(
                        TrialSpec(
                            len(specs), grid.name, obj, pi, oi, action, r, x, y, yaw, gap, params
                        )
                    )
    return specs


def _drawn_parameters(
    grid: GridConfig, cfg: Config, obj: str, poses: int
) -> dict[str, list[dict[str, float]]]:
    """Per action, the parameters of each pose of a grid that draws them (empty otherwise)."""
    if grid.sampling is None or not grid.sampling.parameters:
        return {}
    return {a: sobol_parameters(cfg, obj, a, poses, grid.sampling.seed) for a in grid.actions}


def _pose_actions(grid: GridConfig, cfg: Config, obj: str, pose: int) -> list[str]:
    """The grid's actions at one pose: all, or a subset drawn from the grid's seed, the object
    and the pose (in the grid's order)."""
    k = grid.sampling.actions_per_configuration if grid.sampling is not None else None
    if grid.sampling is None or k is None or k >= len(grid.actions):
        return list(grid.actions)
    obj_key = list(cfg.objects).index(obj)
    rng = np.random.default_rng(np.random.SeedSequence([grid.sampling.seed, obj_key, 2, pose]))
    keep = np.sort(rng.choice(len(grid.actions), size=k, replace=False))
    return [grid.actions[int(i)] for i in keep]


def trial_seed(run_seed: int, index: int) -> int:
    """The recorded seed of a trial: derived from the run's seed and the trial's grid index."""
    return int(np.random.SeedSequence([run_seed, index]).generate_state(1, np.uint64)[0] >> 1)


class TrialRunner:
    """Runs a grid's trials in one process, in one :class:`Session` (world, arm, evaluator)."""

    def __init__(
        self,
        cfg: Config,
        grid: GridConfig,
        *,
        grasp_check: bool = False,
        grasp_labels: bool = True,
        background_window: NDArray[np.float32] | None = None,
    ) -> None:
        """``background_window``: see :class:`World` (given by a collection's driver)."""
        self.cfg = cfg
        self.grid = grid
        self.session = Session(cfg, background_window=background_window)
        self.grasp_check = grasp_check
        self.grasp_labels = grasp_labels

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> TrialRunner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ one trial
    def _draw(self, spec: TrialSpec, rng: np.random.Generator) -> dict[str, float]:
        """The trial's placement with the grid's variation (see :meth:`Session.draw`)."""
        var = self.grid.variation
        return self.session.draw(
            spec.object, spec.x, spec.y, spec.yaw, var, rng, wall_gap=spec.wall_gap
        )

    def run(self, spec: TrialSpec, run_seed: int) -> TrialRecord:
        """Run one trial; never raises for physics or perception trouble (the record says)."""
        seed = trial_seed(run_seed, spec.index)
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))
        s = self.session
        drawn = self._draw(spec, rng)
        noise_rng = rng if self.grid.variation.depth_noise else None
        rec = TrialRecord(
            trial_id=spec.trial_id,
            dataset=spec.dataset,
            object=spec.object,
            position=spec.position,
            orientation=spec.orientation,
            action=spec.action,
            repeat=spec.repeat,
            seed=seed,
            status="ok",
            index=spec.index,
            drawn=drawn,
            params=dict(spec.params),
            config_digest=self.session.digest,
            code_version=__version__,
        )
        laps = _Laps(rec.timings)
        w = self.session.place(spec.object, drawn)
        try:
            w.settle()
        except PhysicsBlowup as e:
            laps.lap("build_settle")
            return self._invalid(rec, f"settling: {e}", laps)
        rec.true_pose = _pose_list(w)
        laps.lap("build_settle")
        before = w.perceive(noise_rng, seed)
        laps.lap("perceive")
        if before.state is None:
            return self._invalid(rec, f"before: {before.reason}", laps)
        rec.state = before.state.to_dict()
        rec.hidden = list(before.hidden)
        rec.cloud = before.cloud
        self._label(rec, before, after=False)
        laps.lap("grasp")

        path, reach = plan_tool_path(s.paths, s.arm, spec.action, before.state, dict(spec.params))
        rec.tool_path = [p.as_list() for p in path]
        laps.lap("availability")
        if not reach.ok:
            rec.status, rec.available, rec.reason = "unavailable", False, reach.reason
            laps.finish()
            return rec

        blowup = ""
        try:
            w.run_tool_path(path, press_force=self.cfg.actions.params.press_force)
            w.settle()
        except PhysicsBlowup as e:
            blowup = f"during the action: {e}"
        laps.lap("act")  # kept for invalid trials too
        rec.timings["sim_time"] = w.sim_time
        if blowup:
            return self._invalid(rec, blowup, laps)
        rec.true_pose_after = _pose_list(w)
        after = w.perceive(noise_rng, seed + 1)
        laps.lap("perceive")
        if after.state is None:
            return self._invalid(rec, f"after: {after.reason}", laps)
        rec.state_after = after.state.to_dict()
        rec.hidden_after = list(after.hidden)
        rec.cloud_after = after.cloud
        self._label(rec, after, after=True)
        laps.lap("grasp")
        if self.grasp_check and rec.graspable_after:
            outcome = execute_best_grasp(w, s.grasps, after.cloud)
            rec.grasp_success_after, rec.grasp_check_reason = outcome.success, outcome.reason
            laps.lap("grasp_check")
        laps.finish()
        return rec

    def run_physics_only(self, spec: TrialSpec, run_seed: int, *, act: bool = True) -> float:
        """The same trial without camera and logging, for the benchmark's overhead ratio: build,
        settle, the availability check on the true box (arm kinematics, no camera) and, if
        ``act`` (the full run's decision), the action. No perception, grasp labels or logging.
        Returns the simulated time."""
        seed = trial_seed(run_seed, spec.index)
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))
        s = self.session
        w = s.place(spec.object, self._draw(spec, rng))
        try:
            w.settle()
            dx, dy, dz = self.cfg.objects[spec.object].size
            pos, quat = w.object_pose()
            yaw = w.c.getEulerFromQuaternion(quat)[2]
            state = ObjectState(pos[0], pos[1], yaw, dz, dy, dx)
            path, _ = plan_tool_path(s.paths, s.arm, spec.action, state, dict(spec.params))
            if act:
                w.run_tool_path(path, press_force=self.cfg.actions.params.press_force)
                w.settle()
        except PhysicsBlowup:
            pass
        return w.sim_time

    def _label(self, rec: TrialRecord, per: Perception, *, after: bool) -> None:
        if not self.grasp_labels:  # the fields stay None: "not evaluated"
            return
        res = self.session.grasps.evaluate(per.cloud)
        if after:
            rec.graspable_after, rec.grasps_after = res.graspable, res.count
            rec.grasp_list_after = [g.to_dict() for g in res.grasps]
        else:
            rec.graspable, rec.grasps = res.graspable, res.count
            rec.grasp_list = [g.to_dict() for g in res.grasps]

    @staticmethod
    def _invalid(rec: TrialRecord, reason: str, laps: _Laps) -> TrialRecord:
        rec.status, rec.reason = "invalid", reason
        laps.finish()
        return rec


class _Laps:
    """A trial's stage timings (s) as laps of one clock, each from the end of the one before,
    so that the stages add up to ``total`` whatever runs between them (the bookkeeping of a
    stage is its own; a stage met twice, perception before and after, adds up)."""

    def __init__(self, timings: dict[str, float]) -> None:
        self.timings = timings
        self.start = self.last = time.perf_counter()

    def lap(self, stage: str) -> None:
        """Add the time since the last lap to ``stage``."""
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + (now - self.last)
        self.last = now

    def finish(self) -> None:
        """``total``: from the start to the last lap."""
        self.timings["total"] = self.last - self.start


def _pose_list(w: World) -> list[float]:
    pos, quat = w.object_pose()
    return [float(v) for v in (*pos, *quat)]


def run_chunk(
    cfg: Config,
    grid: GridConfig,
    specs: Sequence[TrialSpec],
    run_seed: int,
    grasp_check: bool,
    grasp_labels: bool = True,
    background_window: NDArray[np.float32] | None = None,
) -> list[TrialRecord]:
    """A worker's task: its own world for a chunk of trials; returns plain records."""
    with TrialRunner(
        cfg,
        grid,
        grasp_check=grasp_check,
        grasp_labels=grasp_labels,
        background_window=background_window,
    ) as runner:
        return [runner.run(s, run_seed) for s in specs]


def run_chunk_physics(
    cfg: Config, grid: GridConfig, specs: Sequence[TrialSpec], run_seed: int, act: Sequence[bool]
) -> float:
    """Benchmark task: the physics alone of a chunk of trials; returns simulated seconds."""
    with TrialRunner(cfg, grid) as runner:
        return sum(
            runner.run_physics_only(s, run_seed, act=a) for s, a in zip(specs, act, strict=True)
        )


def chunks(specs: Sequence[TrialSpec], size: int) -> Iterator[list[TrialSpec]]:
    for i in range(0, len(specs), size):
        yield list(specs[i : i + size])
