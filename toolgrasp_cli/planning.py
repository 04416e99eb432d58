"""Forward planning over tool actions (paper Sec. III-G).

The tree has the perceived state at its root; each node's children are the states the learned
models predict after each action that is *available* at the node's predicted state (the same
geometric tool-path and arm check as in collection). Every node carries its confidence
``p(s_t) = prod_i p(s_i)`` along the path, its graspability ``g(s_t)`` (grasps on the root cloud
moved rigidly to the predicted state) and the utility ``u = p * g``; the plan is the path to the
node that maximises the chosen metric (``u``, ``g`` or ``p``) among the nodes predicted graspable.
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

Metric = Literal["u", "g", "p"]
METRICS: tuple[Metric, ...] = ("u", "g", "p")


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

    def best(self, metric: Metric = "u") -> Node | None:
        """The node maximising ``metric`` among non-root nodes predicted graspable (``g > 0``);
        ties go to the shorter plan, then to the earlier action order. None if no such node."""
        cands = [n for n in self.nodes if n.depth > 0 and n.g > 0]
        if not cands:
            return None
        return max(cands, key=lambda n: (_score(n, metric), -n.depth, -n.id))

    def ranked(self, metric: Metric = "u", k: int = 5) -> list[Node]:
        cands = [n for n in self.nodes if n.depth > 0 and n.g > 0]
        cands.sort(key=lambda n: (_score(n, metric), -n.depth, -n.id), reverse=True)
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
    ) -> None:
        self.model = model
        self.grasps = grasps
        self.arm = arm
        self.paths = paths
        self.actions = tuple(actions or model.actions_)

    def available(self, action: str, state: NDArray[np.float64]) -> tuple[bool, str]:
        """Whether the action's tool path is feasible at a (predicted) state: geometry only."""
        _, reach = plan_tool_path(self.paths, self.arm, action, ObjectState.from_array(state))
        return reach.ok, reach.reason

    def expand(self, state: ObjectState, cloud: NDArray[np.floating], depth: int = 2) -> PlanTree:
        """Breadth-first expansion to ``depth``; children of one depth are predicted in one
        batched call per action; ``g`` is evaluated on the root cloud moved to each state
        (:func:`~toolgrasp_cli.grasping.grasps_at`)."""
        import time

        from toolgrasp_cli.grasping import grasps_at

        if depth < 0:
            raise ValueError(f"depth must be >= 0, got {depth}")
        t0 = time.perf_counter()
        root = Node(0, None, (), tuple(state.as_array()), 1.0, 1.0)
        tree = PlanTree([root])
        frontier = [root]
        t_avail = t_pred = 0.0
        for _ in range(depth):
            children: list[Node] = []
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
                t_pred += time.perf_counter() - tp
                for n, s2, c in zip(ok_nodes, pred.state, pred.confidence, strict=True):
                    children.append(
                        Node(
                            0,
                            n.id,
                            (*n.actions, a),
                            tuple(float(v) for v in s2),
                            float(c),
                            n.p * float(c),
                        )
                    )
            # Number children in the paper's order: by parent, then action.
            children.sort(key=lambda n: (n.parent or 0, self.actions.index(n.actions[-1])))
            for c in children:
                c.id = len(tree.nodes)
                tree.nodes.append(c)
            frontier = children
        tg = time.perf_counter()
        root_cloud = np.asarray(cloud, dtype=float)
        for n in tree.nodes:
            after = None if n.depth == 0 else ObjectState.from_array(n.state)
            res = grasps_at(self.grasps, root_cloud, state, after)
            n.g, n.grasp_reason = res.count, res.reason
        tree.timings = {
            "availability_s": t_avail,
            "prediction_s": t_pred,
            "grasp_s": time.perf_counter() - tg,
            "total_s": time.perf_counter() - t0,
        }
        return tree
