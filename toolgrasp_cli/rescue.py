"""The rescue benchmark (``toolgrasp evaluate rescue``): what the planner achieves on
configurations no grid contains, against a simulation oracle.

Configurations are drawn by a scrambled Sobol sequence over each object's free footprint in the
cell (:func:`draw_configurations`). For each one, :class:`SequenceOracle` executes action
sequences in the simulated world from the configuration's seed and grades them by a physical
grasp: the smallest rescuing depth is the oracle's answer. The planner (closed loop and open
loop) and two baselines are run under the same step budget and graded the same way. All of
them, the oracle's sequences included, follow the executor's grasp rule: grasp at every state
with ``g > 0``, and after a grasp that does not hold go on from where it left the object.

Execution is deterministic for a (seed, configuration, action sequence) (see
:mod:`toolgrasp_cli.execution`), so the oracle may share the physics of a common prefix between
sequences: it keeps the object's snapshot after each executed step and rebuilds the world
around it for the next continuation (``World.restore``), as the executor rebuilds it before each
of its own steps, so a prefix shared or executed again gives the same state (tests check it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from toolgrasp_cli.config import Config, ConfigError
from toolgrasp_cli.execution import Execution, Executor, Placement, placement_at
from toolgrasp_cli.grasp_check import execute_best_grasp
from toolgrasp_cli.perception import Perception
from toolgrasp_cli.planning import Metric, parse_step, step_text
from toolgrasp_cli.sampling import sobol_poses
from toolgrasp_cli.world.client import ObjectSnapshot, PhysicsBlowup

RANDOM_SEEDS = 3
"""Seeds of the "one random available action" baseline per configuration."""

_RANDOM_KEY = 1_000_000
"""Offset of the random baseline's seed words (step indices never reach it)."""


# --------------------------------------------------------------------------- configurations
@dataclass(frozen=True)
class RescueConfiguration:
    """One drawn configuration: an object's nominal box-centre pose (m, deg) in the cell."""

    index: int
    object: str
    x: float
    y: float
    theta_deg: float

    def placement(self, cfg: Config) -> Placement:
        """The placement (with the default variation), keyed by this configuration's index."""
        pl = placement_at(cfg, self.object, self.x, self.y, self.theta_deg)
        return replace(pl, label=f"rescue:{self.index}:{pl.label}", index=self.index)


def draw_configurations(
    cfg: Config, n: int, seed: int, objects: Sequence[str] = ()
) -> list[RescueConfiguration]:
    """``n`` configurations, objects cycled in order (all of the config's by default), each
    object's poses from its own seeded Sobol sequence; every one inside the cell."""
    if n < 1:
        raise ConfigError(f"--n: need at least one configuration, got {n}")
    objs = list(dict.fromkeys(objects)) or list(cfg.objects)  # an object named twice: once
    for o in objs:
        if o not in cfg.objects:
            raise ConfigError(f"--objects: unknown object {o!r} (known: {', '.join(cfg.objects)})")
    counts = {o: len(range(k, n, len(objs))) for k, o in enumerate(objs)}
    draws = {o: sobol_poses(cfg, o, c, seed) for o, c in counts.items() if c}
    out = []
    for i in range(n):
        o = objs[i % len(objs)]
        x, y, th = draws[o][i // len(objs)]
        out.append(RescueConfiguration(i, o, x, y, th))
    return out


# --------------------------------------------------------------------------- the oracle
@dataclass
class SequenceNode:
    """The outcome of executing one action sequence from the configuration's start."""

    actions: tuple[str, ...]
    status: str
    """ok (executed, object seen), unavailable, invalid (physics), lost (not seen after)."""
    reason: str
    perception: Perception
    grasps: int = 0
    """g of the observation after the sequence (0 unless ``status`` is ok)."""
    snapshot: ObjectSnapshot | None = None
    """The object at rest after the sequence (None unless ``status`` is ok)."""
    grasped: bool | None = None
    """The physical grasp's result; None until attempted (never attempted when ``grasps`` is 0)."""
    grasp_reason: str = ""
    after_failed: tuple[ObjectSnapshot | None, Perception] | None = None
    """Where a grasp that did not hold left the object (its snapshot, None if it was lost, and
    the new observation): the sequence's continuations start there, as a run's do."""

    def then(self) -> tuple[ObjectSnapshot | None, Perception]:
        """What a continuation of this sequence starts from: the object after the sequence, or
        after its failed grasp."""
        return (
            self.after_failed if self.after_failed is not None else (self.snapshot, self.perception)
        )


@dataclass
class OracleStats:
    sequences: int = 0
    """Action executions simulated (each step of the tree once)."""
    grasps: int = 0
    """Physical grasps attempted (only where g > 0)."""
    grasps_held: int = 0
    """Of those, grasps that lifted the object: the precision of g > 0 is held / attempted."""
    act_s: float = 0.0
    grasp_s: float = 0.0


class SequenceOracle:
    """Executes and grades action sequences from one (seed, configuration) in an Executor's
    world; each sequence's outcome is computed once and cached.

    Each executed node keeps the object's snapshot (``World.snapshot``: the object at rest);
    a continuation, and a physical grasp, start from the world rebuilt around the parent's
    snapshot (``World.restore``), as the executor's own steps do, so an outcome is a function
    of the sequence, not of what the world ran before. Another user of the world (the planner's
    runs) changes nothing the oracle needs.
    """

    def __init__(self, ex: Executor, pl: Placement, seed: int) -> None:
        self.ex = ex
        self.pl = pl
        self.seed = seed
        self.actions: tuple[str, ...] = tuple(ex.planner.actions)
        self.nodes: dict[tuple[str, ...], SequenceNode] = {}
        self.stats = OracleStats()
        self._root()

    # ------------------------------------------------------------------ world states
    def _root(self) -> SequenceNode:
        t0 = time.perf_counter()
        per = self.ex.place(self.pl, self.seed)
        self.stats.act_s += time.perf_counter() - t0
        root = self._node((), "ok", "", per)
        root.snapshot = self.ex.session.world.snapshot()
        self.nodes[()] = root
        return root

    def _node(
        self, actions: tuple[str, ...], status: str, reason: str, per: Perception
    ) -> SequenceNode:
        if status == "ok" and per.state is None:
            status, reason = "lost", per.reason
        g = self.ex.session.grasps.evaluate(per.cloud).count if status == "ok" else 0
        return SequenceNode(actions, status, reason, per, g)

    def _restore(self, snapshot: ObjectSnapshot | None) -> None:
        """Rebuild the world around the object as a sequence left it."""
        assert snapshot is not None, "only an executed, ok node has a world to go back to"
        self.ex.session.world.restore(snapshot)

    def _execute(self, actions: tuple[str, ...]) -> SequenceNode:
        """Execute the last action of ``actions`` from the current world (its parent's state)."""
        parent = self.nodes[actions[:-1]]
        k = len(actions) - 1
        t0 = time.perf_counter()
        action, params = parse_step(actions[-1])  # a word: a parameterized step has its values
        res = self.ex.step(action, parent.then()[1], k, params)  # a blow-up: "invalid"
        status, reason, per = res.status, res.reason, res.perception
        self.stats.act_s += time.perf_counter() - t0
        known = self.nodes.get(actions)
        if known is None:
            self.stats.sequences += 1
            known = self._node(actions, status, reason, per)
            self.nodes[actions] = known
        if known.status == "ok":
            known.snapshot = self.ex.session.world.snapshot()
        return known

    # ------------------------------------------------------------------ outcomes
    def node(self, actions: Sequence[str]) -> SequenceNode:
        """The outcome of executing ``actions`` from the start, as a run executes them (cached):
        where a prefix has a grasp, it is attempted first, and the sequence goes on from where
        a failed one left the object. A sequence whose prefix was not executed (unavailable,
        invalid, lost) or ended in a grasp that held shares that prefix's node."""
        actions = tuple(actions)
        known = self.nodes.get(actions)
        if known is not None:
            return known
        parent = self.node(actions[:-1])
        if parent.status != "ok" or parent.actions != actions[:-1]:
            return parent
        if parent.grasps > 0 and self.grasped(parent.actions):
            return parent  # a run stops at a grasp that holds
        snapshot, per = parent.then()
        if snapshot is None or per.state is None:
            return parent  # the failed grasp lost the object
        self._restore(snapshot)
        return self._execute(actions)

    def grasped(self, actions: Sequence[str]) -> bool:
        """Whether a physical grasp after ``actions`` lifts the object (attempted once, only
        where ``g > 0``: with no grasp candidate there is nothing to execute)."""
        n = self.node(actions)
        if n.actions != tuple(actions) or n.status != "ok" or n.grasps == 0:
            return False
        if n.grasped is None:
            self._restore(n.snapshot)
            t0 = time.perf_counter()
            out = execute_best_grasp(
                self.ex.session.world, self.ex.session.grasps, n.perception.cloud
            )
            if not out.success:
                per = self.ex.after_failed_grasp(len(n.actions))
                snap = self.ex.session.world.snapshot() if per.state is not None else None
                n.after_failed = (snap, per)
            self.stats.grasp_s += time.perf_counter() - t0
            self.stats.grasps += 1
            self.stats.grasps_held += bool(out.success)
            n.grasped, n.grasp_reason = out.success, out.reason
        return bool(n.grasped)

    def search(self, max_depth: int) -> tuple[int | None, tuple[str, ...]]:
        """The smallest depth (0..``max_depth``) at which some action sequence ends in a
        successful physical grasp, and one such sequence; ``(None, ())`` if none does.

        Early exits: a depth is searched only if the smaller ones rescue nothing, and within a
        depth the search stops at the first rescue. Within a depth, prefixes are expanded in
        order of the grasps observed after them (closest to graspable first) and, under each,
        the continuations with grasps are tried physically in the same order; which rescue is
        found first depends on that order, not whether one is.
        """
        if self.grasped(()):
            return 0, ()
        frontier: list[tuple[str, ...]] = [()]
        for depth in range(1, max_depth + 1):
            executed: list[SequenceNode] = []
            for prefix in frontier:
                children = [self.node((*prefix, a)) for a in self.actions]
                ok = [c for c in children if c.status == "ok" and c.actions[:-1] == prefix]
                for c in sorted(ok, key=self._order):
                    if c.grasps > 0 and self.grasped(c.actions):
                        return depth, c.actions
                executed += ok
            frontier = [c.actions for c in sorted(executed, key=self._order)]
        return None, ()

    def _order(self, n: SequenceNode) -> tuple[int, tuple[int, ...]]:
        return -n.grasps, tuple(self.actions.index(parse_step(a)[0]) for a in n.actions)

    def run_fixed(self, plan: Sequence[str]) -> tuple[bool, tuple[str, ...]]:
        """The executor's loop with a fixed plan: at each step, if the object has a grasp
        (``g > 0``) grasp it, and stop if it holds; else (or after a failed grasp) execute the
        plan's next action. Returns whether a grasp lifted the object and the actions executed."""
        seq: tuple[str, ...] = ()
        for k in range(len(plan) + 1):
            n = self.node(seq)
            if n.actions != seq or n.status != "ok":
                return False, seq
            if n.grasps > 0 and self.grasped(seq):
                return True, seq
            if k == len(plan):
                return False, seq
            seq = (*seq, plan[k])
        return False, seq  # pragma: no cover - the loop returns

    def available_at_start(self) -> list[str]:
        """The actions the geometric check allows at the perceived start, or where a failed grasp
        there left the object (executes them)."""
        return [
            a
            for a in self.actions
            if (n := self.node((a,))).actions == (a,) and n.status != "unavailable"
        ]


# --------------------------------------------------------------------------- one configuration
RESCUE_COLUMNS = (
    "object",
    "x",
    "y",
    "theta_deg",
    "start_graspable",
    "oracle_depth",
    "oracle_plan",
    "planner_plan",
    "planner_grasped",
    "planner_open_loop_grasped",
    "a8_grasped",
    "random_grasped",
)
"""The columns of ``rescue.csv``, in order (one row per configuration)."""
PARAM_COLUMNS = (
    "param_planner_plan",
    "param_planner_grasped",
    "param_planner_open_loop_grasped",
)
"""The columns a parameterized run adds (``--parameterized``): the parameterized planner's
plan (each step with its chosen values) and outcomes, re-planning and open loop."""


@dataclass
class ConfigurationResult:
    """The benchmark's row for one configuration, with its diagnostics and timings."""

    row: dict[str, Any]
    diagnostics: dict[str, Any] = field(default_factory=dict)


def _plan_text(actions: Sequence[str]) -> str:
    return " ".join(actions)


def _attempted(run: Execution) -> tuple[str, ...]:
    """The steps the planner chose and tried, in order, as words (:func:`step_text`: a
    parameterized step carries its values); the last may have been unavailable or have failed
    in the physics: the run then ended."""
    return tuple(step_text(s.action, s.params) for s in run.steps)


def _consistent(oracle: SequenceOracle, run: Execution) -> bool:
    """Whether the planner's run ended as the oracle says its executed sequence ends: each of
    its grasps gave the oracle's result after the same actions, a step the planner could not
    execute fails the same way there, and where the planner stopped short of a grasp the oracle
    sees no grasp (or no object)."""
    seq = _attempted(run)
    attempts = dict.fromkeys(run.failed_grasps, False)
    if run.grasp_success:
        attempts[len(seq)] = True
    for k, held in attempts.items():
        n = oracle.node(seq[:k])
        if n.actions != seq[:k] or n.status != "ok" or n.grasps == 0:
            return False
        if oracle.grasped(seq[:k]) != held:
            return False
    if run.steps and run.steps[-1].status != "ok":
        n = oracle.node(seq)
        return n.actions == seq and n.status == run.steps[-1].status
    if len(seq) in attempts:
        return True
    n = oracle.node(seq)
    return n.actions == seq and (n.status == "lost" or n.grasps == 0)


def evaluate_configuration(
    ex: Executor,
    conf: RescueConfiguration,
    seed: int,
    depth: int,
    *,
    verify: bool = True,
    metric: Metric = "u",
) -> ConfigurationResult:
    """Start graspability, the oracle, the planner (re-plan and open loop, ranking plans by
    ``metric``) and the baselines for one configuration, all within ``depth`` steps; ``verify``:
    also check that the planner's executed sequences end as the oracle says they do (may cost a
    physical grasp)."""
    t0 = time.perf_counter()
    pl = conf.placement(ex.cfg)
    row: dict[str, Any] = {
        "object": conf.object,
        "x": conf.x,
        "y": conf.y,
        "theta_deg": conf.theta_deg,
    }
    diag: dict[str, Any] = {"index": conf.index, "label": pl.label}
    try:
        oracle = SequenceOracle(ex, pl, seed)
    except PhysicsBlowup as e:  # the placed object did not settle: nothing can be executed
        row |= {"start_graspable": False, "oracle_depth": "none", "oracle_plan": ""}
        row |= {"planner_plan": "", "planner_grasped": False, "planner_open_loop_grasped": False}
        row |= {"a8_grasped": False, "random_grasped": 0.0}
        if ex.parameterized:
            row |= dict.fromkeys(PARAM_COLUMNS, False) | {"param_planner_plan": ""}
        diag |= {"error": f"settling: {e}", "seconds": round(time.perf_counter() - t0, 3)}
        return ConfigurationResult({c: row[c] for c in _columns(ex)}, diag)
    start = oracle.grasped(())
    row["start_graspable"] = start
    if start:
        # Every method checks g at step 0 and grasps the same cloud in the same world: success.
        row |= {
            "oracle_depth": "0",
            "oracle_plan": "",
            "planner_plan": "",
            "planner_grasped": True,
            "planner_open_loop_grasped": True,
            "a8_grasped": True,
            "random_grasped": 1.0,
        }
        if ex.parameterized:
            row |= dict.fromkeys(PARAM_COLUMNS, True) | {"param_planner_plan": ""}
        t_oracle = time.perf_counter() - t0
        t_base = t_plan = t_verify = 0.0
        diag["planner_consistent"] = True
    else:
        d, plan = oracle.search(depth)
        row["oracle_depth"] = "none" if d is None else str(d)
        row["oracle_plan"] = _plan_text(plan)
        t1 = time.perf_counter()
        t_oracle = t1 - t0
        a8, a8_seq = oracle.run_fixed(["a8"] * depth)
        row["a8_grasped"] = a8
        diag["a8_executed"] = _plan_text(a8_seq)
        avail = oracle.available_at_start()
        wins = []
        for r in range(RANDOM_SEEDS):
            rng = np.random.default_rng([seed, conf.index, _RANDOM_KEY + r])
            if avail:
                wins.append(oracle.run_fixed([str(rng.choice(avail))])[0])
            else:
                wins.append(False)
        row["random_grasped"] = round(float(np.mean(wins)), 4)
        t2 = time.perf_counter()
        t_base = t2 - t1
        runs: dict[Any, Execution] = dict(
            _planner_runs(ex, pl, metric, depth, seed, row, diag, parameterized=False)
        )
        t3 = time.perf_counter()
        t_plan = t3 - t2
        if ex.parameterized:
            param_runs = _planner_runs(ex, pl, metric, depth, seed, row, diag, parameterized=True)
            diag["param_planner_s"] = round(time.perf_counter() - t3, 3)
            runs |= {("param", r): v for r, v in param_runs.items()}
        t4 = time.perf_counter()
        if verify:
            diag["planner_consistent"] = all(_consistent(oracle, r) for r in runs.values())
        t_verify = time.perf_counter() - t4
    st = oracle.stats
    diag |= {
        "sequences_executed": st.sequences,
        "physical_grasps": st.grasps,
        "physical_grasps_held": st.grasps_held,
        "oracle_s": round(t_oracle, 3),
        "baselines_s": round(t_base, 3),
        "planner_s": round(t_plan, 3),
        "verify_s": round(t_verify, 3),
        "act_s": round(st.act_s, 3),
        "grasp_s": round(st.grasp_s, 3),
        "seconds": round(time.perf_counter() - t0, 3),
    }
    return ConfigurationResult({c: row[c] for c in _columns(ex)}, diag)


def _planner_runs(
    ex: Executor,
    pl: Placement,
    metric: Metric,
    depth: int,
    seed: int,
    row: dict[str, Any],
    diag: dict[str, Any],
    *,
    parameterized: bool,
) -> dict[bool, Execution]:
    """The fixed or the parameterized planner run with re-planning and open loop, their plans
    and outcomes written into ``row`` and ``diag`` (``param_`` columns for the latter)."""
    runs = {
        replan: ex.run(
            pl,
            metric=metric,
            replan=replan,
            max_steps=depth,
            seed=seed,
            parameterized=parameterized,
        )
        for replan in (True, False)
    }
    pre = "param_" if parameterized else ""
    row[f"{pre}planner_plan"] = _plan_text(_attempted(runs[True]))
    row[f"{pre}planner_grasped"] = bool(runs[True].grasp_success)
    row[f"{pre}planner_open_loop_grasped"] = bool(runs[False].grasp_success)
    diag[f"{pre}planner_outcome"] = runs[True].outcome
    diag[f"{pre}planner_failed_grasps"] = len(runs[True].failed_grasps)
    diag[f"{pre}planner_open_loop_failed_grasps"] = len(runs[False].failed_grasps)
    diag[f"{pre}planner_open_loop_plan"] = _plan_text(_attempted(runs[False]))
    diag[f"{pre}planner_open_loop_outcome"] = runs[False].outcome
    return runs


def _columns(ex: Executor) -> tuple[str, ...]:
    return (*RESCUE_COLUMNS, *PARAM_COLUMNS) if ex.parameterized else RESCUE_COLUMNS


def run_chunk(
    config_dir: str | Path,
    model_path: str | Path,
    confs: Sequence[RescueConfiguration],
    seed: int,
    depth: int,
    verify: bool = True,
    metric: Metric = "u",
    parameterized: bool = False,
) -> list[ConfigurationResult]:
    """A worker's task: its own config, model and world for a chunk of configurations
    (``parameterized``: the parameterized planner runs too)."""
    from threadpoolctl import threadpool_limits

    from toolgrasp_cli.config import load_config
    from toolgrasp_cli.predictor import load_predictor

    # One BLAS thread per worker: with several processes, more threads only fight.
    with threadpool_limits(limits=1):
        cfg = load_config(config_dir)
        model = load_predictor(model_path)
        with Executor(cfg, model, depth=depth, parameterized=parameterized) as ex:
            return [
                evaluate_configuration(ex, c, seed, depth, verify=verify, metric=metric)
                for c in confs
            ]
