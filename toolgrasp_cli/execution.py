"""Closed-loop execution in simulation (paper Sec. IV-C, Fig. 13): perceive, plan, act, perceive
again, re-plan (or follow the first plan open-loop), until the object is graspable or the step
budget is spent; then grasp it for real with the arm. A grasp that does not hold leaves the
object where the fingers put it, and the run goes on from there with the steps it has left.

Determinism: the placement variation comes from ``trial_seed(seed, index)`` and the sensor noise
of the observation after ``step`` actions from ``SeedSequence([seed, index, step])``, where
``index`` is the placement's configuration index. The noise of a step therefore does not depend
on what was drawn before it, so an action sequence executed from a (seed, configuration) always
gives the same outcome, whoever executes it (the planner here, or the rescue benchmark's oracle,
:mod:`toolgrasp_cli.rescue`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from toolgrasp_cli.actions import plan_tool_path
from toolgrasp_cli.config import Config, ConfigError, GridConfig, Variation
from toolgrasp_cli.dataset.records import TrialRecord
from toolgrasp_cli.grasp_check import execute_best_grasp
from toolgrasp_cli.perception import Perception
from toolgrasp_cli.planning import (
    CANDIDATES,
    Metric,
    Planner,
    PlanTree,
    grasp_samples_for,
    step_text,
)
from toolgrasp_cli.planning import Step as PlanStep
from toolgrasp_cli.session import Session
from toolgrasp_cli.trials import trial_seed
from toolgrasp_cli.world.client import PhysicsBlowup, World

FrameHook = Callable[[str, World], None]
"""Called by :meth:`Executor.run` with ``"start"``, each executed action's id, and ``"grasp"``
and the world at that moment (e.g. to render the paper's Fig. 13 strips)."""

if TYPE_CHECKING:
    from toolgrasp_cli.predictor import EffectModel


@dataclass(frozen=True)
class Placement:
    """Where an execution starts: an object at a box-centre position and yaw (shelf frame)."""

    object: str
    x: float
    y: float | str
    yaw: float
    label: str
    variation: Variation = field(default_factory=Variation)
    index: int = 0
    """Configuration index within a run: with the seed, it keys the placement variation and the
    per-step sensor noise (see the module docstring)."""


def step_rng(seed: int, index: int, step: int) -> np.random.Generator:
    """The generator of the sensor noise of the observation after ``step`` actions: a function of
    (seed, configuration index, step) alone, not of the draws made before it."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, index, step])))


@dataclass
class StepResult:
    """What executing one action did: ``status`` ok / unavailable / invalid, and the observation
    after it (the observation before it when the action was not executed)."""

    status: str
    reason: str
    perception: Perception
    act_s: float = 0.0
    tool_path: list[list[float]] = field(default_factory=list)


def placement_from_grid(cfg: Config, grid: GridConfig, obj: str, index: int) -> Placement:
    """Configuration ``index`` of ``obj`` in a grid: positions x orientations in grid order."""
    if obj not in grid.objects:
        raise ConfigError(
            f"grid {grid.name}: unknown object {obj!r} (has {', '.join(grid.objects)})"
        )
    lay = grid.layout_of(obj)
    n = len(lay.positions) * len(lay.orientations_deg)
    if not 0 <= index < n:
        raise ConfigError(f"grid {grid.name}: {obj} has configurations 0..{n - 1}, not {index}")
    pi, oi = divmod(index, len(lay.orientations_deg))
    x, y = lay.positions[pi]
    return Placement(
        obj,
        x,
        y,
        math.radians(lay.orientations_deg[oi]),
        f"{grid.name}:{obj}:{index}",
        grid.variation,
    )


def placement_at(cfg: Config, obj: str, x: float, y: float, theta_deg: float) -> Placement:
    """An object at an explicit pose; refused if it is not in the config or not in the cell."""
    if obj not in cfg.objects:
        raise ConfigError(f"--object: unknown object {obj!r} (known: {', '.join(cfg.objects)})")
    for name, v in (("--x", x), ("--y", y), ("--theta-deg", theta_deg)):
        if not math.isfinite(v):
            raise ConfigError(f"{name}: {v} is not a finite number")
    shelf = cfg.world.shelf
    hx, hy = cfg.objects[obj].footprint_half(math.radians(theta_deg))
    if not (hx <= x <= shelf.cell_depth - hx and abs(y) + hy <= shelf.cell_width / 2):
        raise ConfigError(
            f"configuration: {obj} at x={x} m, y={y} m, turned {theta_deg} deg is outside the cell "
            f"(x in [{hx:.3f}, {shelf.cell_depth - hx:.3f}], |y| <= {shelf.cell_width / 2 - hy:.3f})"
        )
    return Placement(obj, x, y, math.radians(theta_deg), f"{obj}@{x:.3f},{y:.3f},{theta_deg:g}")


@dataclass
class Step:
    """One executed step: the plan made at its start and what the action did."""

    step: int
    state: dict[str, float]
    grasps: int
    plan: list[str]
    plan_p: float
    plan_g: int
    plan_u: float
    action: str
    params: dict[str, float] = field(default_factory=dict)
    """The action's parameters (parameterized planning; empty: nominal)."""
    state_after: dict[str, float] | None = None
    grasps_after: int | None = None
    status: str = "ok"
    reason: str = ""


@dataclass
class Execution:
    label: str
    metric: str
    replan: bool
    seed: int
    initial_plan: list[str] = field(default_factory=list)
    steps: list[Step] = field(default_factory=list)
    final_graspable: bool = False
    grasp_success: bool | None = None
    """The last grasp's result (None: no grasp was attempted)."""
    failed_grasps: list[int] = field(default_factory=list)
    """The steps (actions executed before) at which a grasp did not hold and the run went on."""
    outcome: str = ""
    trees: list[PlanTree] = field(default_factory=list, repr=False)
    records: list[TrialRecord] = field(default_factory=list, repr=False)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("trees")
        d.pop("records")
        return d


def check_model_actions(cfg: Config, model: EffectModel) -> None:
    """Refuse (``ConfigError``, one line) a model whose actions are not the world's enabled
    ones: before any world is built, in this process or in a worker's."""
    missing = [a for a in cfg.actions.enabled if a not in model.actions_]
    extra = [a for a in model.actions_ if a not in cfg.actions.enabled]
    if missing or extra:
        raise ConfigError(
            "model does not match the world's actions: "
            + (f"missing {', '.join(missing)}" if missing else "")
            + ("; " if missing and extra else "")
            + (f"unknown {', '.join(extra)}" if extra else "")
            + " (the world plans with the actions its actions.toml enables)"
        )


def check_model_parameters(model: EffectModel, source: str = "this model") -> None:
    """Refuse (``ConfigError``, one line) parameterized planning with a model whose actions
    take no parameters (``source`` names it in the message, e.g. the model file): before any
    world is built, in this process or in a worker's."""
    if not getattr(model, "params_", None):
        raise ConfigError(
            f"--parameterized: {source} takes no action parameters (trained on fixed-action "
            "trials); train a model on a parameterized dataset, e.g. r10k-params"
        )


class Executor:
    """Runs plans in one simulated world (a :class:`Session`: world, arm and evaluator)."""

    def __init__(
        self,
        cfg: Config,
        model: EffectModel,
        *,
        depth: int = 2,
        parameterized: bool = False,
        candidates: int = CANDIDATES,
        reach_workers: int = 1,
    ) -> None:
        """``parameterized``: plan with the actions' parameters (``planning`` module docstring),
        ``candidates`` vectors per node and action; refused (``ConfigError``) for a model whose
        actions take no parameters. ``reach_workers``: the processes the grasp evaluator's
        reach stage may use (:class:`~toolgrasp_cli.session.Session`; the same plans)."""
        check_model_actions(cfg, model)
        if parameterized:
            check_model_parameters(model)
        self.cfg = cfg
        self.session = Session(cfg, reach_workers=reach_workers)
        s = self.session
        self.planner = Planner(model, s.grasps, s.arm, s.paths)
        """The fixed-action planner (a model that takes parameters plans at the nominal ones)."""
        self.param_planner: Planner | None = None
        """With ``parameterized``: the planner that chooses parameters."""
        if parameterized:
            try:
                self.param_planner = Planner(
                    model,
                    s.grasps,
                    s.arm,
                    s.paths,
                    parameters=cfg.actions.parameters,
                    candidates=candidates,
                )
            except ValueError as e:
                self.session.close()
                raise ConfigError(str(e)) from None
        self.parameterized = parameterized
        self.depth = depth
        self._variation = Variation()  # the last placement's: whether observations are noisy

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def place(self, pl: Placement, seed: int) -> Perception:
        """Rebuild the world with the placement's object (variation drawn from
        ``trial_seed(seed, pl.index)``), let it settle and observe it (step 0)."""
        s = self.session
        rng = np.random.Generator(
            np.random.PCG64(np.random.SeedSequence(trial_seed(seed, pl.index)))
        )
        drawn = s.draw(pl.object, pl.x, pl.y, pl.yaw, pl.variation, rng)
        s.place(pl.object, drawn).settle()
        self._variation = pl.variation
        self._noise_key = (seed, pl.index)
        return self.observe(0)

    def observe(self, k: int) -> Perception:
        """Perceive the object after ``k`` actions, with that step's own noise (module doc)."""
        seed, index = self._noise_key
        noise = step_rng(seed, index, k) if self._variation.depth_noise else None
        return self.session.world.perceive(noise, k)

    def step(
        self, action: str, per: Perception, k: int, params: dict[str, float] | None = None
    ) -> StepResult:
        """Execute ``action`` (at ``params``, nominal if empty) as step ``k`` (0-based) on the
        perceived object ``per`` and observe the result: the one definition of a step, shared
        by :meth:`run` and the rescue oracle."""
        r = self.session
        assert per.state is not None  # only a perceived object is acted on
        path, reach = plan_tool_path(r.paths, r.arm, action, per.state, params)
        poses = [p.as_list() for p in path]
        if not reach.ok:
            return StepResult("unavailable", reach.reason, per, tool_path=poses)
        t0 = time.perf_counter()
        r.world.rebuild_at_rest()  # the step is a function of the object's pose alone
        try:
            r.world.run_tool_path(path, press_force=self.cfg.actions.params.press_force)
            r.world.settle()
        except PhysicsBlowup as e:
            return StepResult("invalid", str(e), per, time.perf_counter() - t0, poses)
        act_s = time.perf_counter() - t0
        return StepResult("ok", "", self.observe(k + 1), act_s, poses)

    def planner_for(self, parameterized: bool | None = None) -> Planner:
        """The parameterized planner (``parameterized``, default: as built) or the fixed one."""
        want = self.parameterized if parameterized is None else parameterized
        if want and self.param_planner is None:
            raise ConfigError("this executor was built without parameterized planning")
        return self.param_planner if want and self.param_planner is not None else self.planner

    def plan(
        self,
        pl: Placement,
        *,
        seed: int = 0,
        metric: Metric = "u",
        parameterized: bool | None = None,
        p_grasp_top: int | None = None,
        u_top: int | None = None,
    ) -> tuple[PlanTree, Any]:
        """Place the object, perceive it and expand the plan tree (no action executed);
        the tree can be ranked by ``metric`` (``p_grasp`` samples states at every node,
        estimated where it decides the ``p_grasp_top`` best, default every node; ``g`` is
        counted where it decides the ``u_top`` best by ``u``, default every node:
        :meth:`Planner.expand`)."""
        per = self.place(pl, seed)
        if per.state is None:
            raise ConfigError(f"{pl.label}: the object is not seen by the camera ({per.reason})")
        tree = self.planner_for(parameterized).expand(
            per.state,
            per.cloud,
            self.depth,
            grasp_samples=grasp_samples_for(metric),
            p_grasp_top=p_grasp_top,
            u_top=u_top,
        )
        return tree, per

    def run(
        self,
        pl: Placement,
        *,
        metric: Metric = "u",
        replan: bool = True,
        max_steps: int = 3,
        seed: int = 0,
        grasp: bool = True,
        on_frame: FrameHook | None = None,
        parameterized: bool | None = None,
    ) -> Execution:
        """Execute from a placement; every step is also a trial record (for the MCAP log).

        At every state the run reaches with ``g > 0`` the object is grasped (``grasp``); a grasp
        that does not hold leaves the object where the fingers put it (:meth:`after_failed_grasp`)
        and the run goes on from there with the actions it has left: re-planning (or, open
        loop, the rest of its one plan), never grasping twice between two actions.
        ``on_frame``: called after placing, after each executed action and after each grasp.
        ``parameterized``: plan with chosen parameters (default: as the executor was built)."""
        planner = self.planner_for(parameterized)
        ex = Execution(pl.label, metric, replan, seed)
        per = self.place(pl, seed)
        if on_frame is not None:
            on_frame("start", self.session.world)
        plan: list[PlanStep] = []
        planned = False  # open loop plans once
        grasped_here = False  # a grasp failed since the last action: act before grasping again
        k = 0
        while True:
            state = per.state
            if state is None:
                ex.outcome = f"object lost: {per.reason}"
                return ex
            now = self.session.grasps.evaluate(per.cloud)
            if now.graspable and not grasped_here:
                ex.final_graspable = True
                if not grasp:
                    ex.outcome = "graspable"
                    return ex
                outcome = execute_best_grasp(self.session.world, self.session.grasps, per.cloud)
                ex.grasp_success = outcome.success
                if on_frame is not None:
                    on_frame("grasp", self.session.world)
                if outcome.success:
                    ex.outcome = "grasped"
                    return ex
                ex.failed_grasps.append(k)
                if k == max_steps or (planned and not replan and not plan):
                    ex.outcome = f"grasp failed: {outcome.reason}"
                    return ex
                grasped_here = True
                per = self.after_failed_grasp(k)
                continue
            if planned and not replan and not plan:
                ex.outcome = "the plan ended and the object is not graspable"
                return ex
            if k == max_steps:
                ex.outcome = f"not graspable after {max_steps} steps"
                return ex
            if replan or not planned:
                # Plan within the steps left: a plan longer than the budget cannot be finished.
                tree = planner.expand(
                    state,
                    per.cloud,
                    min(self.depth, max_steps - k),
                    grasp_samples=grasp_samples_for(metric),
                    p_grasp_top=1,  # only the best node is executed
                    u_top=1 if metric == "u" else None,
                )
                ex.trees.append(tree)
                best = tree.best(metric)
                if best is None:
                    partial = tree.best_partial()
                    ex.outcome = "no plan is predicted to make the object graspable" + (
                        f" (most confident partial plan: {', '.join(partial.actions)}, "
                        f"p={partial.p:.2f})"
                        if partial
                        else ""
                    )
                    return ex
                plan = best.steps
                planned = True
                chosen = (best.p, best.g, best.u)
                if not ex.initial_plan:
                    ex.initial_plan = [step_text(a, th) for a, th in plan]
            action, params = plan.pop(0)
            step = Step(
                k,
                state.to_dict(),
                now.count,
                [step_text(action, params), *(step_text(a, th) for a, th in plan)],
                *chosen,
                action,
                params,
            )
            ex.steps.append(step)
            per = self._act(ex, step, per, action, seed, k)
            if step.status != "ok":
                ex.outcome = f"step {k} ({action}): {step.reason}"
                return ex
            if on_frame is not None:
                on_frame(action, self.session.world)
            k += 1
            grasped_here = False
            ex.final_graspable = False

    def after_failed_grasp(self, k: int) -> Perception:
        """The object after a grasp that did not hold, observed again as step ``k``: the arm
        withdrawn (the world rebuilt around the object where the fingers left it), the object
        settled, seen with the step's own noise. The executor's runs and the rescue oracle go
        on from here, so a run's sequence stays one the oracle executed."""
        w = self.session.world
        try:
            w.restore(w.snapshot())
            w.settle()
        except PhysicsBlowup as e:  # e.g. the fingers pushed it off the shelf
            return Perception(np.empty((0, 3), dtype=np.float32), None, f"after the grasp: {e}")
        return self.observe(k)

    def _act(
        self, ex: Execution, step: Step, per: Perception, action: str, seed: int, k: int
    ) -> Perception:
        r = self.session
        state = per.state
        assert state is not None  # the loop only acts on a perceived object
        rec = TrialRecord(
            trial_id=f"plan/{ex.label}/{'replan' if ex.replan else 'open'}/s{k}/{action}",
            dataset="plan",
            object=r.world.obj.name if r.world.obj else "",
            position=0,
            orientation=0,
            action=action,
            repeat=0,
            seed=seed,
            status="ok",
            index=k,
            state=state.to_dict(),
            params=dict(step.params),
            config_digest=r.digest,
            cloud=per.cloud,
            graspable=False,
            grasps=step.grasps,
        )
        ex.records.append(rec)
        res_step = self.step(action, per, k, step.params)
        rec.tool_path = res_step.tool_path
        if res_step.status == "unavailable":
            step.status, step.reason = "unavailable", res_step.reason
            rec.status, rec.available, rec.reason = "unavailable", False, res_step.reason
            return per
        if res_step.status == "invalid":
            step.status, step.reason = "invalid", res_step.reason
            rec.status, rec.reason = "invalid", res_step.reason
            return per
        rec.timings["act"] = res_step.act_s
        after = res_step.perception
        if after.state is not None:
            res = r.grasps.evaluate(after.cloud)
            step.state_after, step.grasps_after = after.state.to_dict(), res.count
            rec.state_after, rec.cloud_after = after.state.to_dict(), after.cloud
            rec.graspable_after, rec.grasps_after = res.graspable, res.count
            rec.grasp_list_after = [g.to_dict() for g in res.grasps]
        return after


LOG_KIND = "execution log"
"""The ``kind`` an execution log's metadata records: what :func:`log_target` may replace."""


def log_target(path: str | Path) -> Path:
    """``path`` as the file :func:`write_execution_log` writes, or a one-line
    :class:`ConfigError` saying why it cannot be one: it must end in ``.mcap``, and where a
    file is there already it must be an earlier execution log, which the new one replaces.
    Anything else there (a collected dataset, a file of another program, an unfinished
    collection's parts) is kept and the log refused: ``plan --log`` given a dataset's name by
    mistake replaced the dataset with one step's log.

    A log is known by its metadata: ``kind`` = :data:`LOG_KIND` since 2026-12-25, and before
    that by a toolgrasp config record without a grid (a collected dataset always records its
    grid), so that the logs ``evaluate plans`` wrote before are replaced as they were."""
    from toolgrasp_cli.dataset.mcap_io import DatasetError, parts_dir, read_metadata

    out = Path(path)
    if out.suffix.lower() != ".mcap":
        raise ConfigError(f"{out}: an execution log is an MCAP file, its name ends in .mcap")
    if out.is_dir():
        raise ConfigError(f"{out}: is a directory, not a file")
    if parts_dir(out).exists():
        raise ConfigError(f"{out}: an unfinished collection is there; not replacing it")
    if out.exists():
        try:
            meta = read_metadata(out)
        except DatasetError:
            meta = {}
        earlier_log = meta.get("kind") == LOG_KIND or (
            "config_digest" in meta and "grid" not in meta and "kind" not in meta
        )
        if not earlier_log:
            raise ConfigError(
                f"{out} exists and is not an execution log (a dataset?); not replacing it: "
                "give a new file"
            )
    return out


def write_execution_log(
    path: str | Path, cfg: Config, runs: Sequence[Execution], seed: int
) -> Path:
    """Log executions to MCAP like trials (one record per executed step), for Foxglove. An
    earlier log at ``path`` is replaced; any other file there is refused (:func:`log_target`)."""
    from toolgrasp_cli.collect import config_metadata
    from toolgrasp_cli.dataset.mcap_io import DatasetWriter, finalize
    from toolgrasp_cli.world.shelf import shelf_boxes

    path = log_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)  # an earlier log of the same name: the new run replaces it
    meta = {**config_metadata(cfg, seed), "kind": LOG_KIND}
    index = 0
    with DatasetWriter(path, metadata=meta, shelf=shelf_boxes(cfg.world.shelf)) as w:
        for run in runs:
            for rec in run.records:
                rec.index = index
                index += 1
                w.write(rec)
    finalize(path)
    return path
