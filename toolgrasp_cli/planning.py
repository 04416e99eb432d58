"""Forward planning over tool actions (paper Sec. III-G).

The tree has the perceived state at its root; each node's children are the states the learned
models predict after each action that is *available* at the node's predicted state (the same
geometric tool-path and arm check as in collection). Every node carries its confidence
``p(s_t) = prod_i p(s_i)`` along the path, its graspability ``g(s_t)`` (grasps on the root cloud
moved rigidly to the predicted state) and the utility ``u = p * g``; the plan is the path to the
node that maximises the chosen metric (``u``, ``g`` or ``p``) among the nodes predicted graspable.

Beyond the paper, ``p_grasp`` is the probability that a node's state is graspable under the
models' predictive distribution: states are sampled along the path (each step's effect from a
Gaussian of the predicted mean and standard deviation, at the sampled state of the step before),
``g`` is evaluated on each, and ``p_grasp`` is the share with a grasp. It ranks the nodes whose
``p_grasp`` is above zero, ties going to ``u``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.actions import ToolPathBuilder, plan_tool_path
from toolgrasp_cli.state import STATE_FIELDS, ObjectState

if TYPE_CHECKING:
    from toolgrasp_cli.grasping import GraspEvaluator
    from toolgrasp_cli.predictor import EffectModel
    from toolgrasp_cli.world.robot import ArmModel

Metric = Literal["u", "g", "p", "p_grasp"]
METRICS: tuple[Metric, ...] = ("u", "g", "p", "p_grasp")
PAPER_METRICS: tuple[Metric, ...] = ("u", "g", "p")
"""The paper's three (Fig. 12), which every tree supports."""
GRASP_SAMPLES = 16
"""States sampled per node for ``p_grasp``."""


def grasp_samples_for(metric: Metric) -> int | None:
    """The samples a node a tree needs to be ranked by ``metric`` (``None``: the planner's own
    number): ``p_grasp`` needs sampled states, the paper's metrics none."""
    return GRASP_SAMPLES if metric == "p_grasp" else None


@dataclass
class Node:
    """One node of the plan tree."""

    id: int
    parent: int | None
    actions: tuple[str, ...]
    state: tuple[float, ...]
    step_confidence: float
    p: float
    g: int = 0
    grasp_reason: str = ""
    p_grasp: float | None = None
    """Probability of a grasp under the predictive distribution (``None``: not estimated)."""

    @property
    def depth(self) -> int:
        return len(self.actions)

    @property
    def u(self) -> float:
        return self.p * self.g

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["state"] = dict(zip(STATE_FIELDS, self.state, strict=True))
        d["u"] = self.u
        d["depth"] = self.depth
        return d


@dataclass
class PlanTree:
    """The expanded tree, with what was skipped as unavailable (node id, action, reason)."""

    nodes: list[Node]
    unavailable: list[tuple[int, str, str]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    def _candidates(self, metric: Metric) -> list[Node]:
        """Non-root nodes predicted graspable: ``g > 0``, or ``p_grasp > 0`` for that metric."""
        if metric == "p_grasp":
            if any(n.p_grasp is None for n in self.nodes[1:]):
                raise ValueError("metric p_grasp: this tree was expanded without grasp samples")
            return [n for n in self.nodes if n.depth > 0 and (n.p_grasp or 0.0) > 0]
        return [n for n in self.nodes if n.depth > 0 and n.g > 0]

    def best(self, metric: Metric = "u") -> Node | None:
        """The node maximising ``metric`` among non-root nodes predicted graspable (``g > 0``;
        ``p_grasp > 0`` for that metric); ties go to the shorter plan, then to the earlier
        action order (for ``p_grasp``, first to the higher ``u``). None if no such node."""
        ranked = self.ranked(metric, 1)
        return ranked[0] if ranked else None

    def ranked(self, metric: Metric = "u", k: int = 5) -> list[Node]:
        cands = self._candidates(metric)
        tie = (lambda n: n.u) if metric == "p_grasp" else (lambda n: 0.0)
        cands.sort(key=lambda n: (_score(n, metric), tie(n), -n.depth, -n.id), reverse=True)
        return cands[:k]

    def best_partial(self) -> Node | None:
        """When nothing is predicted graspable: the most confident non-root node."""
        cands = [n for n in self.nodes if n.depth > 0]
        return max(cands, key=lambda n: (n.p, -n.depth, -n.id)) if cands else None

    def unavailable_at(self, node: int = 0) -> dict[str, list[str]]:
        """Why actions were not expanded at one node: each reason and the actions it ruled out
        (in action order)."""
        out: dict[str, list[str]] = {}
        for i, a, why in self.unavailable:
            if i == node:
                out.setdefault(why or "unavailable", []).append(a)
        return out

    def count_with_grasp(self, depth: int) -> int:
        return sum(1 for n in self.nodes if n.depth == depth and n.g > 0)

    def mean(self, attr: str, depth: int) -> float:
        """Mean of a node attribute over the nodes of ``depth`` predicted graspable (Fig. 12)."""
        vals = [float(getattr(n, attr)) for n in self.nodes if n.depth == depth and n.g > 0]
        return float(np.mean(vals)) if vals else float("nan")

    def to_json(self, path: str | Path | None = None) -> str:
        blob = json.dumps(
            {
                "nodes": [n.to_dict() for n in self.nodes],
                "unavailable": [
                    {"node": i, "action": a, "reason": r} for i, a, r in self.unavailable
                ],
                "timings": self.timings,
            },
            indent=1,
        )
        if path is not None:
            Path(path).write_text(blob)
        return blob


def _score(n: Node, metric: Metric) -> float:
    if metric == "p_grasp":
        return float(n.p_grasp or 0.0)
    return {"u": n.u, "g": float(n.g), "p": n.p}[metric]


class Planner:
    """Expands plan trees with a model, a grasp evaluator and the arm's feasibility checks."""

    def __init__(
        self,
        model: EffectModel,
        grasps: GraspEvaluator,
        arm: ArmModel,
        paths: ToolPathBuilder,
        actions: Sequence[str] | None = None,
        *,
        grasp_samples: int = 0,
        seed: int = 0,
    ) -> None:
        """``grasp_samples`` > 0: estimate every node's ``p_grasp`` from that many sampled states
        (drawn from ``seed`` and the root state, so a tree is reproducible)."""
        if grasp_samples < 0:
            raise ValueError(f"grasp_samples must be >= 0, got {grasp_samples}")
        self.model = model
        self.grasps = grasps
        self.arm = arm
        self.paths = paths
        self.actions = tuple(actions or model.actions_)
        self.grasp_samples = grasp_samples
        self.seed = seed

    def available(self, action: str, state: NDArray[np.float64]) -> tuple[bool, str]:
        """Whether the action's tool path is feasible at a (predicted) state: geometry only."""
        _, reach = plan_tool_path(self.paths, self.arm, action, ObjectState.from_array(state))
        return reach.ok, reach.reason

    def expand(
        self,
        state: ObjectState,
        cloud: NDArray[np.floating],
        depth: int = 2,
        *,
        grasp_samples: int | None = None,
    ) -> PlanTree:
        """Breadth-first expansion to ``depth``; children of one depth are predicted in one
        batched call per action; ``g`` is evaluated on the root cloud moved to each state
        (:func:`~toolgrasp_cli.grasping.grasps_at`), and ``p_grasp`` on ``grasp_samples``
        sampled states of each (``None``: the planner's own number; 0: not estimated)."""
        import time

        from toolgrasp_cli.grasping import grasps_at

        if depth < 0:
            raise ValueError(f"depth must be >= 0, got {depth}")
        t0 = time.perf_counter()
        root = Node(0, None, (), tuple(state.as_array()), 1.0, 1.0)
        tree = PlanTree([root])
        frontier = [root]
        t_avail = t_pred = 0.0
        k = self.grasp_samples if grasp_samples is None else grasp_samples
        if k < 0:
            raise ValueError(f"grasp_samples must be >= 0, got {k}")
        rng = np.random.default_rng(
            np.random.SeedSequence([self.seed, *np.abs(state.as_array() * 1e6).astype(np.int64)])
        )
        samples: dict[int, NDArray[np.float64]] = {0: np.tile(state.as_array(), (max(k, 1), 1))}
        for _ in range(depth):
            children: list[tuple[Node, NDArray[np.float64] | None]] = []
            for a in self.actions:
                ta = time.perf_counter()
                ok_nodes = []
                for n in frontier:
                    ok, why = self.available(a, np.asarray(n.state))
                    if ok:
                        ok_nodes.append(n)
                    else:
                        tree.unavailable.append((n.id, a, why))
                tp = time.perf_counter()
                t_avail += tp - ta
                if not ok_nodes:
                    continue
                pred = self.model.predict(a, np.array([n.state for n in ok_nodes]))
                drawn = self._sampled(a, [samples[n.id] for n in ok_nodes], rng) if k else None
                t_pred += time.perf_counter() - tp
                for i, (n, s2, c) in enumerate(
                    zip(ok_nodes, pred.state, pred.confidence, strict=True)
                ):
                    child = Node(
                        0,
                        n.id,
                        (*n.actions, a),
                        tuple(float(v) for v in s2),
                        float(c),
                        n.p * float(c),
                    )
                    children.append((child, None if drawn is None else drawn[i]))
            # Number children in the paper's order: by parent, then action.
            children.sort(key=lambda cs: (cs[0].parent or 0, self.actions.index(cs[0].actions[-1])))
            for c, drawn_c in children:
                c.id = len(tree.nodes)
                tree.nodes.append(c)
                if drawn_c is not None:
                    samples[c.id] = drawn_c
            frontier = [c for c, _ in children]
        tg = time.perf_counter()
        root_cloud = np.asarray(cloud, dtype=float)
        for n in tree.nodes:
            after = None if n.depth == 0 else ObjectState.from_array(n.state)
            res = grasps_at(self.grasps, root_cloud, state, after)
            n.g, n.grasp_reason = res.count, res.reason
            if k and n.depth > 0:
                hits = [
                    grasps_at(self.grasps, root_cloud, state, ObjectState.from_array(x)).graspable
                    for x in samples[n.id]
                ]
                n.p_grasp = float(np.mean(hits))
        tree.timings = {
            "availability_s": t_avail,
            "prediction_s": t_pred,
            "grasp_s": time.perf_counter() - tg,
            "total_s": time.perf_counter() - t0,
        }
        return tree

    def _sampled(
        self, action: str, parents: list[NDArray[np.float64]], rng: np.random.Generator
    ) -> NDArray[np.float64]:
        """Sampled states after ``action`` (P, K, 6): at each parent's K sampled states, the
        effect drawn from the predicted Gaussian (mean, predictive standard deviation)."""
        from toolgrasp_cli.state import apply_difference

        at = np.concatenate(parents)  # (P * K, 6)
        pred = self.model.predict(action, at)
        effect = pred.effect + pred.effect_std * rng.standard_normal(pred.effect.shape)
        out = apply_difference(at, effect)
        out[:, 3:] = np.maximum(out[:, 3:], 1e-3)  # h, w, d: a draw past zero is a flat box
        return out.reshape(len(parents), -1, at.shape[1])
