"""Forward planning over tool actions (paper Sec. III-G).

The tree has the perceived state at its root; each node's children are the states the learned
models predict after each action that is *available* at the node's predicted state (the same
geometric tool-path and arm check as in collection). Every node carries its confidence
``p(s_t) = prod_i p(s_i)`` along the path, its graspability ``g(s_t)`` (grasps on the root cloud
moved rigidly to the predicted state) and the utility ``u = p * g``; the plan is the path to the
node that maximises the chosen metric (``u``, ``g`` or ``p``) among the nodes predicted graspable.

Parameterized planning (beyond the paper, its Sec. V extension): an action whose model takes
parameters gets, at every node, ``candidates`` parameter vectors (the nominal one first, then a
scrambled Sobol sequence over the ranges of ``actions.toml`` ``[parameters]``), predicted in one
batched call for all the nodes of a depth; each is ranked by its confidence, times the chance
that it does not fail, times the model's learned probability that the predicted state is
graspable (cheap, unlike ``g``), times its learned chance that the candidate's tool path is
available (:func:`~toolgrasp_cli.models.fit_unavailability`), the nominal vector first when no
candidate is likely graspable; availability (the arm's check on the tool path at those
parameters) is checked in that order for the best few, and the first available one becomes the
child. ``g`` is then evaluated on the chosen children only, as for fixed actions.

Beyond the paper, every predicted state (a node's, a candidate's, a ``p_grasp`` sample's) is
kept inside the cell's walls (:class:`~toolgrasp_cli.grasping.CellWalls`): a model pushed
towards a wall may predict the box inside it, where the real object stops at the wall.

Beyond the paper, a model may know how likely an action is to fail in the physics at a state
(:func:`~toolgrasp_cli.models.fit_failures`: above all a pull that takes the object off the
open front of the shelf): a step's ``p(s_i)`` is its confidence times the chance that it does
not fail, and ``p_ok`` the product of those chances along the path.

Beyond the paper, ``p_grasp`` is the probability that a node's state is graspable under the
models' predictive distribution: states are sampled along the path (each step's effect from a
Gaussian of the predicted mean and standard deviation, at the sampled state of the step before),
``g`` is evaluated on each, and ``p_grasp`` is the share with a grasp times ``p_ok``. It ranks
the nodes whose ``p_grasp`` is above zero, ties going to ``u``. The executor, which needs the
best node only, has the samples graded by branch and bound (:meth:`Planner._grade_samples`): a
node stops being graded once others surely rank above it, and the best node is the same; its
``g`` (the arm's stage) is counted only where ``u`` decides a tie that matters, the other
nodes keeping the bound of the stages before the arm's.

The arm's work is batched, with the answers of one query at a time: a depth's availability
checks for every (node, action) pair at once (:meth:`Planner.available_many`, in rounds of each
pair's next-best candidate), ``g`` of every node in one
:func:`~toolgrasp_cli.grasping.grasps_at_many` call after the tree is grown, and whether each
``p_grasp`` sample has a grasp in one :func:`~toolgrasp_cli.grasping.graspable_at_many` call a
round of grading (the arm asked only until a sample has a reachable grasp: the same answers, a
reach query or two a sample instead of one a ray).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.actions import ToolPathBuilder, plan_tool_paths
from toolgrasp_cli.config import Range
from toolgrasp_cli.state import STATE_FIELDS, ObjectState

if TYPE_CHECKING:
    from toolgrasp_cli.grasping import CellWalls, GraspEvaluator
    from toolgrasp_cli.grasping.evaluator import Staged
    from toolgrasp_cli.predictor import EffectModel, Prediction
    from toolgrasp_cli.world.robot import ArmModel

Metric = Literal["u", "g", "p", "p_grasp"]
METRICS: tuple[Metric, ...] = ("u", "g", "p", "p_grasp")
PAPER_METRICS: tuple[Metric, ...] = ("u", "g", "p")
"""The paper's three (Fig. 12), which every tree supports."""
GRASP_SAMPLES = 16
"""States sampled per node for ``p_grasp``."""
CANDIDATES = 32
"""Parameter vectors tried per node and parameterized action (the nominal one included)."""
AVAILABILITY_CHECKS = 3
"""Best-ranked candidates whose availability is checked per node and action before the action
counts as unavailable there."""
LIKELY_GRASPABLE = 0.05
"""Below this learned graspability for every candidate, a node's action keeps its nominal
parameters (no candidate is known to be better)."""
Step = tuple[str, dict[str, float]]
"""One step of a plan: the action and its parameters (empty: the nominal action)."""


def step_text(action: str, params: dict[str, float] | None = None) -> str:
    """A step as one word: ``a8`` or ``a8[pull_distance=0.132,pull_contact_offset=0.012]``."""
    if not params:
        return action
    return action + "[" + ",".join(f"{k}={v:.6g}" for k, v in params.items()) + "]"


def parse_step(word: str) -> Step:
    """The inverse of :func:`step_text` (``ValueError`` for a malformed word)."""
    if "[" not in word:
        return word, {}
    action, _, rest = word.partition("[")
    if not rest.endswith("]"):
        raise ValueError(f"malformed plan step {word!r}")
    params = {}
    for item in rest[:-1].split(","):
        name, eq, value = item.partition("=")
        if not eq:
            raise ValueError(f"malformed plan step {word!r}")
        params[name] = float(value)
    return action, params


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
    p_grasp_exact: bool = True
    """False: ``p_grasp`` is an upper bound, not the estimate: the node's samples were graded
    only until they showed it cannot rank among the best asked for (``Planner.expand``'s
    ``p_grasp_top``)."""
    g_exact: bool = True
    """False: ``g`` is an upper bound (the grasps before the arm's stage), not the count: the
    node cannot rank among the best by ``u`` asked for (``Planner.expand``'s ``u_top``), or,
    ranked by ``p_grasp`` (``p_grasp_top``), its ``u`` breaks no tie that decides them."""
    params: tuple[dict[str, float], ...] = ()
    """The chosen parameters of each step (parameterized planning; ``{}``: nominal)."""
    step_failure: float = 0.0
    """The model's probability that this node's last action fails in the physics (the object
    pulled off the shelf, ...): ``p`` is discounted by it, and ``p_grasp`` by every step's."""
    p_ok: float = 1.0
    """The probability that every step of the plan executes: the product of ``1 -
    step_failure`` along the path."""

    @property
    def depth(self) -> int:
        return len(self.actions)

    @property
    def steps(self) -> list[Step]:
        """The plan to this node: (action, parameters) per step."""
        params = self.params or tuple({} for _ in self.actions)
        return [(a, dict(p)) for a, p in zip(self.actions, params, strict=True)]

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
    pruned: int = 0
    """(node, action) pairs of the last level left unexpanded by ``Planner.expand``'s
    ``u_top``: even with the most grasps a state can have, they could not rank among the best."""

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
        """The ``k`` best nodes by ``metric``, best first (ties as :meth:`best`). By ``p_grasp``
        on a tree expanded with ``p_grasp_top`` below ``k``, only that many are sure to be in
        their place: the others carry upper bounds (``Node.p_grasp_exact``)."""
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
        """The tree as JSON (every node, the unavailable actions, the timings), written to
        ``path`` too if given: a name ending in ``.json`` (``ValueError`` otherwise, before
        anything is written: ``plan --tree-json`` given a dataset's name replaced it)."""
        if path is not None and Path(path).suffix.lower() != ".json":
            raise ValueError(f"{path}: a plan tree is written to a .json file (not overwriting it)")
        blob = json.dumps(
            {
                "nodes": [n.to_dict() for n in self.nodes],
                "unavailable": [
                    {"node": i, "action": a, "reason": r} for i, a, r in self.unavailable
                ],
                "pruned": self.pruned,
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


def _moves(
    nodes: Sequence[Node], cloud: NDArray[np.float64], state: ObjectState
) -> list[tuple[NDArray[np.float64], ObjectState, ObjectState | None]]:
    """The (cloud, before, after) move of each node for the grasp evaluator: the perceived
    cloud at the root's state, moved to the node's (the root's: as seen)."""
    return [
        (cloud, state, None if n.depth == 0 else ObjectState.from_array(n.state)) for n in nodes
    ]


class _GraspCounter:
    """``g`` by branch and bound over a growing tree (``Planner.expand``'s ``u_top``; ranked by
    ``p_grasp``, ``p_grasp_top`` uses its staging and :meth:`count` alone, for ties).

    Why: ``u = p g``, and ``g`` is the grasps that survive every stage, the arm's last (IK and
    collision queries for a ray of every node), while the planner executes the best node
    only. Every node goes through the stages before the arm's (:meth:`stage`), which bound its
    count (:meth:`GraspEvaluator.count_bound <toolgrasp_cli.grasping.GraspEvaluator.count_bound>`)
    and so its ``u``. :meth:`settle` counts the root, then the other nodes in falling order of
    their bound, ``top`` first and then 4, 8, 16, ... a round (each round one IK batch); a node
    is left once ``top`` counted nodes rank above it even at its bound (its ``u`` and the tie
    rule of :meth:`PlanTree.ranked`: the higher ``u``, then the shorter plan, then the lower
    id). The bar only rises as nodes are added, so a node once left stays left. :meth:`finish`
    gives each node left its bound as ``g``, with ``g_exact`` False. The ``top`` best and their
    order are those of counting every node: a pose's reach does not depend on which others
    are asked."""

    def __init__(
        self,
        grasps: GraspEvaluator,
        cloud: NDArray[np.float64],
        state: ObjectState,
        top: int,
    ) -> None:
        self.grasps, self.cloud, self.state, self.top = grasps, cloud, state, top
        self.nodes: dict[int, Node] = {}
        self.staged: dict[int, Staged] = {}
        self.bound: dict[int, int] = {}
        self.counted: set[int] = set()
        self.cap = int(grasps.params.max_reach_checks)
        """The most grasps any state can have (:meth:`GraspEvaluator.count_bound`)."""

    def stage(self, nodes: Sequence[Node]) -> None:
        """The stages before the arm's of the nodes not staged yet (one batch)."""
        from toolgrasp_cli.grasping import GraspResult, staged_at_many

        new = [n for n in nodes if n.id not in self.nodes]
        moves = _moves(new, self.cloud, self.state)
        for n, st in zip(new, staged_at_many(self.grasps, moves), strict=True):
            self.nodes[n.id], self.staged[n.id] = n, st
            self.bound[n.id] = self.grasps.count_bound(st)
            if isinstance(st, GraspResult):  # a stage before the arm's left no grasp
                n.g, n.grasp_reason = st.count, st.reason
                self.counted.add(n.id)

    @staticmethod
    def _key(n: Node, g: int) -> tuple[float, int, int]:
        return (n.p * g, -n.depth, -n.id)

    def bar(self) -> tuple[float, int, int] | None:
        """The ``top``-th best counted node's rank key (None while fewer have a grasp)."""
        best = sorted(
            self._key(n, n.g) for i, n in self.nodes.items() if i in self.counted and i > 0 and n.g
        )
        return best[-self.top] if len(best) >= self.top else None

    def settle(self) -> None:
        """Count, by branch and bound, the staged nodes that may still rank among the best."""
        if 0 in self.nodes:
            self.count([0])
        rest = [i for i in self.nodes if i not in self.counted]
        rest.sort(key=lambda i: self._key(self.nodes[i], self.bound[i]), reverse=True)
        sizes = itertools.chain([self.top], (4 * 2**r for r in itertools.count()))
        while rest:
            bar = self.bar()
            if bar is not None:
                rest = [i for i in rest if self._key(self.nodes[i], self.bound[i]) > bar]
            size = next(sizes)
            self.count(rest[:size])
            rest = rest[size:]

    def count(self, which: Sequence[int]) -> None:
        """Count ``g`` exactly (the arm's stage, one IK batch) for the staged nodes ``which``
        not counted yet."""
        which = [i for i in which if i not in self.counted]
        if not which:
            return
        results = self.grasps.reached_many([self.staged[i] for i in which])
        for i, res in zip(which, results, strict=True):
            self.nodes[i].g, self.nodes[i].grasp_reason = res.count, res.reason
            self.counted.add(i)

    def finish(self, metric: str = "u") -> None:
        """Give every node left uncounted its bound as ``g`` (``g_exact`` False)."""
        for i, n in self.nodes.items():
            if i not in self.counted:
                n.g, n.g_exact = self.bound[i], False
                n.grasp_reason = f"not counted: it cannot rank among the best by {metric}"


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
        parameters: Mapping[str, Mapping[str, Range]] | None = None,
        candidates: int = CANDIDATES,
    ) -> None:
        """``grasp_samples`` > 0: estimate every node's ``p_grasp`` from that many sampled states
        (drawn from ``seed`` and the root state, so a tree is reproducible). ``parameters``
        (``actions.toml`` ``[parameters]``): plan with parameterized actions, choosing among
        ``candidates`` vectors per node and action (module docstring); the model must take the
        parameters and have a learned graspability. Without it, an action whose model takes
        parameters runs at the nominal ones."""
        if grasp_samples < 0:
            raise ValueError(f"grasp_samples must be >= 0, got {grasp_samples}")
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        self.model = model
        self.grasps = grasps
        self.arm = arm
        self.paths = paths
        self.actions = tuple(actions or model.actions_)
        self.grasp_samples = grasp_samples
        self.seed = seed
        self.model_params: dict[str, tuple[str, ...]] = dict(getattr(model, "params_", {}) or {})
        self.parameterized = parameters is not None
        self._candidates: dict[str, tuple[tuple[str, ...], NDArray[np.float64]]] = {}
        for i, a in enumerate(self.actions):
            self._candidates[a] = self._candidate_set(a, i, parameters, candidates)

    def _candidate_set(
        self,
        action: str,
        index: int,
        parameters: Mapping[str, Mapping[str, Range]] | None,
        count: int,
    ) -> tuple[tuple[str, ...], NDArray[np.float64]]:
        """The action's parameter names (the model's order) and its candidate vectors (K, P):
        the nominal vector, then (parameterized planning) ``count - 1`` scrambled Sobol points
        over the configured ranges, from the planner's seed and the action."""
        names = self.model_params.get(action, ())
        nominal = np.array([[float(getattr(self.paths.p, n)) for n in names]])
        if not names or parameters is None or count == 1:
            return names, nominal.reshape(1, len(names))
        ranges = parameters.get(action, {})
        missing = [n for n in names if n not in ranges]
        if missing:
            raise ValueError(
                f"action {action}: the model takes parameter(s) {', '.join(missing)} that "
                "actions.toml [parameters] gives no range for"
            )
        if not hasattr(self.model, "graspable_probability") or (
            getattr(self.model, "graspability_", True) is None
        ):
            raise ValueError(
                "parameterized planning needs a model with a learned graspability (train it on "
                "a parameterized dataset with grasp labels)"
            )
        from toolgrasp_cli.sampling import sobol_points

        u = sobol_points(len(names), count - 1, (self.seed, 5, index))
        lo = np.array([ranges[n].lo for n in names])
        hi = np.array([ranges[n].hi for n in names])
        return names, np.vstack([nominal, lo + (hi - lo) * u])

    def available(
        self, action: str, state: NDArray[np.float64], params: Mapping[str, float] | None = None
    ) -> tuple[bool, str]:
        """Whether the action's tool path is feasible at a (predicted) state: geometry only."""
        return self.available_many([(action, state, params)])[0]

    def available_many(
        self, queries: Sequence[tuple[str, NDArray[np.float64], Mapping[str, float] | None]]
    ) -> list[tuple[bool, str]]:
        """:meth:`available` of several (action, state, params) queries, the arm's IK batched."""
        found = plan_tool_paths(
            self.paths,
            self.arm,
            [(a, ObjectState.from_array(s), params) for a, s, params in queries],
        )
        return [(reach.ok, reach.reason) for _, reach in found]

    def _choose(
        self,
        frontier: list[Node],
        tree: PlanTree,
        walls: CellWalls,
        skip: frozenset[tuple[str, int]] = frozenset(),
    ) -> dict[str, list[tuple[Node, int]]]:
        """Per action and frontier node, the candidate (index into the action's set) that
        becomes the node's child, or none (the action is unavailable there: recorded in
        ``tree``). Each action's candidates at all nodes are predicted in one batched call; then
        availability is checked in rounds, every (node, action) pair still open at once
        (:func:`~toolgrasp_cli.actions.plan_tool_paths`): first each pair's best candidate,
        then the next best where that was unavailable (module docstring). The pairs in ``skip``
        (action, frontier index) are neither checked nor recorded."""
        orders: dict[str, NDArray[np.int64]] = {}
        for action in self.actions:
            cand = self._candidates[action][1]
            k = len(cand)
            if k == 1:
                orders[action] = np.zeros((len(frontier), 1), dtype=np.int64)
                continue
            states = np.repeat(np.array([n.state for n in frontier]), k, axis=0)
            pred = self.model.predict(action, states, np.tile(cand, (len(frontier), 1)))
            likely = self.model.graspable_probability(  # type: ignore[attr-defined]
                walls.project(pred.state)
            )
            theta = np.tile(cand, (len(frontier), 1))
            fails = self._failure(action, states, theta)
            reachable = 1.0 - self._unavailable(action, states, theta)
            score = (pred.confidence * (1.0 - fails) * likely * reachable).reshape(len(frontier), k)
            order = np.argsort(-score, axis=1, kind="stable")
            hopeless = likely.reshape(len(frontier), k).max(axis=1) < LIKELY_GRASPABLE
            order[hopeless] = np.arange(k)  # nominal first where nothing is likely graspable
            orders[action] = order
        pairs = [(a, i) for a in self.actions for i in range(len(frontier)) if (a, i) not in skip]
        chosen: dict[tuple[str, int], int] = {}
        first_why: dict[tuple[str, int], str] = {}
        for r in range(AVAILABILITY_CHECKS):
            open_ = [(a, i) for a, i in pairs if (a, i) not in chosen and orders[a].shape[1] > r]
            if not open_:
                break
            picks = [int(orders[a][i, r]) for a, i in open_]
            answers = self.available_many(
                [
                    (a, np.asarray(frontier[i].state), self._params(a, j))
                    for (a, i), j in zip(open_, picks, strict=True)
                ]
            )
            for pair, j, (ok, why) in zip(open_, picks, answers, strict=True):
                if ok:
                    chosen[pair] = j
                elif pair not in first_why:
                    first_why[pair] = why
        out: dict[str, list[tuple[Node, int]]] = {a: [] for a in self.actions}
        for a, i in pairs:
            if (a, i) in chosen:
                out[a].append((frontier[i], chosen[a, i]))
            else:
                tree.unavailable.append((frontier[i].id, a, first_why[a, i]))
        return out

    def _predict(
        self, action: str, states: NDArray[np.float64], theta: NDArray[np.float64] | None
    ) -> Prediction:
        """The model's prediction, with parameters only for an action that takes them."""
        if theta is None:
            return self.model.predict(action, states)
        return self.model.predict(action, states, theta)

    def _failure(
        self, action: str, states: NDArray[np.float64], theta: NDArray[np.float64] | None
    ) -> NDArray[np.float64]:
        """The model's failure probability of the action at the states (0 for a model without
        one)."""
        fail = getattr(self.model, "failure_probability", None)
        if fail is None:
            return np.zeros(len(states))
        return np.asarray(fail(action, states, theta), dtype=float)

    def _unavailable(
        self, action: str, states: NDArray[np.float64], theta: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The model's learned probability that the action's tool path at the states and
        parameters is unavailable (0 for a model without one): it orders the candidates whose
        availability is checked, and the check decides."""
        unavailable = getattr(self.model, "unavailable_probability", None)
        if unavailable is None:
            return np.zeros(len(states))
        return np.asarray(unavailable(action, states, theta), dtype=float)

    def _params(self, action: str, j: int) -> dict[str, float]:
        """Candidate ``j`` of an action as parameters (``{}`` for the nominal vector of fixed
        planning, so fixed plans read as the paper's)."""
        names, cand = self._candidates[action]
        if not names or (j == 0 and not self.parameterized):
            return {}
        return {n: round(float(v), 4) for n, v in zip(names, cand[j], strict=True)}

    def _theta(
        self, action: str, j: NDArray[np.int64], states: NDArray[np.float64]
    ) -> NDArray[np.float64] | None:
        """The model input of candidates ``j`` at ``states`` (None: the action takes no
        parameters). Fixed planning executes the fixed action, whose values may depend on the
        state (a8 drags a flat box to the front edge): the model is asked at those."""
        names, cand = self._candidates[action]
        if not names:
            return None
        theta = cand[j]
        if not self.parameterized:
            theta = theta.copy()
            for i, s in enumerate(states):
                for n, v in self.paths.fixed_values(action, ObjectState.from_array(s)).items():
                    if n in names:
                        theta[i, names.index(n)] = v
        return theta

    def expand(
        self,
        state: ObjectState,
        cloud: NDArray[np.floating],
        depth: int = 2,
        *,
        grasp_samples: int | None = None,
        p_grasp_top: int | None = None,
        u_top: int | None = None,
    ) -> PlanTree:
        """Breadth-first expansion to ``depth``; children of one depth are predicted in one
        batched call per action; ``g`` is evaluated on the root cloud moved to each state
        (:func:`~toolgrasp_cli.grasping.grasps_at`), and ``p_grasp`` on ``grasp_samples``
        sampled states of each (``None``: the planner's own number; 0: not estimated).

        ``p_grasp_top``: estimate ``p_grasp`` only where it decides the ``p_grasp_top`` best
        nodes (:meth:`_grade_samples`), and count ``g`` (which ranks only ties of
        ``p_grasp``, through ``u``) only at the root, at those best and where a tie decides
        them; ``tree.ranked("p_grasp", k)`` for ``k`` up to it is then the same, ``g``
        included, as with every node estimated and counted (``None``, the default).

        ``u_top``: count ``g`` exactly only where it decides the ``u_top`` best nodes by ``u``
        (:meth:`_count_grasps`; the root's always); ``tree.ranked("u", k)`` for ``k`` up to it
        is then the same as with every node counted (``None``, the default)."""
        import time

        from toolgrasp_cli.grasping import CellWalls, grasps_at_many

        if depth < 0:
            raise ValueError(f"depth must be >= 0, got {depth}")
        t0 = time.perf_counter()
        root = Node(0, None, (), tuple(state.as_array()), 1.0, 1.0)
        walls = CellWalls(cloud, state, self.grasps.world.shelf, hull=True)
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
        root_cloud = np.asarray(cloud, dtype=float)
        counter = (
            _GraspCounter(self.grasps, root_cloud, state, u_top)
            if u_top is not None and u_top >= 1
            else None
        )
        t_count = 0.0
        for level_index in range(depth):
            children: list[tuple[Node, NDArray[np.float64] | None]] = []
            skip: frozenset[tuple[str, int]] = frozenset()
            if counter is not None and level_index == depth - 1 and level_index > 0 and frontier:
                tc = time.perf_counter()
                skip = self._beyond_bar(frontier, tree, counter)
                tree.pruned += len(skip)
                t_count += time.perf_counter() - tc
            ta = time.perf_counter()
            level = self._choose(frontier, tree, walls, skip) if frontier else {}
            t_avail += time.perf_counter() - ta
            for a in self.actions:
                chosen = level.get(a, [])
                tp = time.perf_counter()
                if not chosen:
                    continue
                ok_nodes = [n for n, _ in chosen]
                picks = np.array([j for _, j in chosen], dtype=np.int64)
                at = np.array([n.state for n in ok_nodes])
                theta = self._theta(a, picks, at)
                pred = self._predict(a, at, theta)
                after = walls.project(pred.state)
                fails = self._failure(a, at, theta)
                drawn = (
                    self._sampled(a, [samples[n.id] for n in ok_nodes], rng, walls, theta)
                    if k
                    else None
                )
                t_pred += time.perf_counter() - tp
                for i, (n, s2, c, f) in enumerate(
                    zip(ok_nodes, after, pred.confidence, fails, strict=True)
                ):
                    child = Node(
                        0,
                        n.id,
                        (*n.actions, a),
                        tuple(float(v) for v in s2),
                        float(c),
                        n.p * float(c) * (1.0 - float(f)),
                        params=(*(n.params or ({},) * n.depth), self._params(a, int(picks[i]))),
                        step_failure=float(f),
                        p_ok=n.p_ok * (1.0 - float(f)),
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
        # Every node's state as one batch of moves, then (for p_grasp) every sampled state as
        # another, of which only whether it has a grasp counts. Ranked by p_grasp for its
        # best only, g is counted where it breaks a tie that decides them (and the root's).
        tie_counter = (
            _GraspCounter(self.grasps, root_cloud, state, p_grasp_top)
            if counter is None and k and p_grasp_top is not None and p_grasp_top >= 1
            else None
        )
        if counter is not None:
            self._count_grasps(tree.nodes, counter)
        elif tie_counter is not None:
            tie_counter.stage(tree.nodes)
            tie_counter.count([0])
        else:
            moves = _moves(tree.nodes, root_cloud, state)
            for n, res in zip(tree.nodes, grasps_at_many(self.grasps, moves), strict=True):
                n.g, n.grasp_reason = res.count, res.reason
        sampled = [n for n in tree.nodes if k and n.depth > 0]
        if sampled:
            self._grade_samples(sampled, samples, root_cloud, state, p_grasp_top, tie_counter)
        if tie_counter is not None:
            tie_counter.finish("p_grasp")
        tree.timings = {
            "availability_s": t_avail,
            "prediction_s": t_pred,
            "grasp_s": time.perf_counter() - tg + t_count,
            "total_s": time.perf_counter() - t0,
        }
        return tree

    def _beyond_bar(
        self, frontier: list[Node], tree: PlanTree, counter: _GraspCounter
    ) -> frozenset[tuple[str, int]]:
        """The (action, frontier index) pairs of the last level that cannot rank among the
        ``counter.top`` best by ``u``, whatever their state: the nodes so far counted by branch
        and bound give the bar, and a child's ``u`` is at most its ``p`` (known from the
        prediction, before any check of its tool path) times the most grasps a state can have.
        Only fixed planning (one candidate an action): a parameterized child's ``p`` depends on
        which candidate turns out available."""
        if any(len(self._candidates[a][1]) != 1 for a in self.actions):
            return frozenset()
        counter.stage(tree.nodes)
        counter.settle()
        bar = counter.bar()
        if bar is None:
            return frozenset()
        at = np.array([n.state for n in frontier])
        picks = np.zeros(len(frontier), dtype=np.int64)
        skip: set[tuple[str, int]] = set()
        for a in self.actions:
            theta = self._theta(a, picks, at)
            pred = self._predict(a, at, theta)
            fails = self._failure(a, at, theta)
            for i, (n, c, f) in enumerate(zip(frontier, pred.confidence, fails, strict=True)):
                p = n.p * float(c) * (1.0 - float(f))
                # the child's u can at most reach p * cap; a hair of margin, as the batch that
                # predicts the child later may differ in the last bits
                if p * counter.cap * (1.0 + 1e-9) < bar[0]:
                    skip.add((a, i))
        return frozenset(skip)

    def _count_grasps(self, nodes: list[Node], counter: _GraspCounter) -> None:
        """Set ``g`` of every node, exactly where it decides the ``counter.top`` best by ``u``
        (:class:`_GraspCounter`): stage the nodes not yet staged, count by branch and bound,
        and leave the others their bounds."""
        counter.stage(nodes)
        counter.settle()
        counter.finish()

    def _grade_samples(
        self,
        nodes: list[Node],
        samples: dict[int, NDArray[np.float64]],
        cloud: NDArray[np.float64],
        state: ObjectState,
        top: int | None,
        counter: _GraspCounter | None = None,
    ) -> None:
        """Set every node's ``p_grasp``: the share of its sampled states with a grasp, times
        ``p_ok``; whether each sample has a grasp comes from batched
        :func:`~toolgrasp_cli.grasping.graspable_at_many` calls.

        With ``top``, branch and bound (why: grading a sample costs the grasp pipeline, some
        2-3 ms, and a tree has over a thousand; the planner needs the best node only). First
        the ``top`` nodes the cheap ranking puts first (``g > 0``, then ``u``) are graded in
        full. Then the others, one sample a round (the likeliest best, by the share of its
        graded samples, in full), each node keeping its bounds: all its ungraded samples
        missing, or all having a grasp. A node is graded no further once ``top`` others surely
        rank above it: the lower bound of each is above the node's upper bound, or equal to it
        with the tie going to the other (to the higher ``u``, as :meth:`PlanTree.ranked` breaks
        ties, which no grading changes). It keeps its upper bound, with ``p_grasp_exact``
        False. Every other node is graded in full, so the ``top`` best and their order are
        those of the full estimate.

        With ``counter`` (:class:`_GraspCounter`, the nodes staged), ``g`` is not known yet:
        a node's ``u`` lies between 0 and ``p`` times its bound until counted, and a tie is
        sure only when those bounds decide it. Where a tie the bounds cannot decide is all
        that keeps a node in (or out of) the running, ``g`` is counted, first of the nodes it
        ties with (few, at the bar), then of the node itself; at the end, every node that may
        rank among the ``top`` is counted, so their ``g`` and order are exact."""
        from toolgrasp_cli.grasping import graspable_at_many

        K = len(samples[nodes[0].id])
        hits = np.zeros(len(nodes))
        graded = np.zeros(len(nodes), dtype=np.int64)
        p_ok = np.array([n.p_ok for n in nodes])

        def grade(which: list[int], upto: NDArray[np.int64]) -> None:
            moves = [
                (cloud, state, ObjectState.from_array(x))
                for i in which
                for x in samples[nodes[i].id][graded[i] : upto[i]]
            ]
            answers = iter(graspable_at_many(self.grasps, moves))
            for i in which:
                hits[i] += sum(bool(next(answers)) for _ in range(int(upto[i] - graded[i])))
                graded[i] = upto[i]

        full = np.full(len(nodes), K, dtype=np.int64)
        if top is None or top < 1 or top >= len(nodes):
            grade(list(range(len(nodes))), full)
            if counter is not None:  # every node may rank: every tie decided by u
                counter.count([n.id for n in nodes])
            return self._set_p_grasp(nodes, hits, graded, K)
        # each node's place among equal p_grasp and u (PlanTree.ranked: the shorter plan,
        # then the lower id), and the bounds of its u (exact once its g is counted)
        sec = np.array(sorted(range(len(nodes)), key=lambda i: (-nodes[i].depth, -nodes[i].id)))
        sec = sec.argsort()
        u_lo, u_hi = self._u_bounds(nodes, counter)

        def surely_above(a: NDArray[np.intp]) -> NDArray[np.bool_]:
            """(len(a), N): node j surely ranks above node a[r]: its worst p_grasp beats the
            other's best, or equals it and j surely wins the tie (by u, then as ``sec``)."""
            lower = hits / K * p_ok
            upper = (hits + K - graded) / K * p_ok
            wins = (u_lo[None, :] > u_hi[a, None]) | (
                (u_lo[None, :] == u_hi[a, None]) & (sec[None, :] > sec[a, None])
            )
            ge = lower[None, :] >= upper[a, None]
            sure = (lower[None, :] > upper[a, None]) | (ge & wins)
            if counter is None:
                return sure
            # ties u cannot decide yet: count g where deciding one could drop a node
            loses = (u_hi[None, :] < u_lo[a, None]) | (
                (u_hi[None, :] == u_lo[a, None]) & (sec[None, :] < sec[a, None])
            )
            open_ = ge & ~sure & ~loses
            open_[np.arange(len(a)), a] = False
            n_sure = sure.sum(axis=1)
            need = (n_sure < top) & (n_sure + open_.sum(axis=1) >= top) & (upper[a] > 0)
            if not need.any():
                return sure
            # the others first (a few nodes at the bar, whose u may settle many ties against
            # bounds), then the nodes themselves
            rows = np.flatnonzero(need)
            ask = {int(j) for j in np.nonzero(open_[rows])[1] if nodes[j].id not in counter.counted}
            counter.count([nodes[i].id for i in sorted(ask or set(a[rows].tolist()))])
            u_lo[:], u_hi[:] = self._u_bounds(nodes, counter)
            return surely_above(a)

        g_hi = [
            n.g if counter is None or n.id in counter.counted else counter.bound[n.id]
            for n in nodes
        ]
        order = sorted(range(len(nodes)), key=lambda i: (g_hi[i] > 0, u_hi[i]), reverse=True)
        grade(order[:top], full)
        alive = order[top:]
        while alive:
            a = np.array(alive)
            keep = (surely_above(a).sum(axis=1) < top) & (graded[a] < K)
            alive = [int(i) for i in a[keep]]
            if alive:
                # the likeliest best in full (the bar rises soonest), the others one sample
                # on: most leave at their first miss, once the bar is near the best's (the
                # rounds of 1, 2, 4, 8 samples before 2026-12-24 graded 1.3 times as many)
                mean = (hits + 1) / (graded + 2) * p_ok
                upto = np.minimum(graded + 1, K)
                upto[max(alive, key=lambda i: (mean[i], u_hi[i], sec[i]))] = K
                grade(alive, upto)
        if counter is not None:
            # the nodes that may rank among the best: their g counted, their order exact
            everyone = np.arange(len(nodes))
            left = everyone[surely_above(everyone).sum(axis=1) < top]
            counter.count([nodes[i].id for i in left if hits[i] > 0])
        self._set_p_grasp(nodes, hits, graded, K)

    @staticmethod
    def _u_bounds(
        nodes: list[Node], counter: _GraspCounter | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The least and the most each node's ``u`` can be: ``u`` itself where ``g`` is
        counted (every node without a ``counter``), else 0 and ``p`` times its bound."""
        u = np.array([n.u for n in nodes])
        if counter is None:
            return u, u.copy()
        done = np.array([n.id in counter.counted for n in nodes])
        hi = np.array([n.p * counter.bound[n.id] for n in nodes])
        return np.where(done, u, 0.0), np.where(done, u, hi)

    @staticmethod
    def _set_p_grasp(
        nodes: list[Node], hits: NDArray[np.float64], graded: NDArray[np.int64], K: int
    ) -> None:
        for i, n in enumerate(nodes):
            # graded in full: the share, and no step failed on the way; else the upper bound
            n.p_grasp = float((hits[i] + K - graded[i]) / K) * n.p_ok
            n.p_grasp_exact = bool(graded[i] == K)

    def _sampled(
        self,
        action: str,
        parents: list[NDArray[np.float64]],
        rng: np.random.Generator,
        walls: CellWalls,
        theta: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Sampled states after ``action`` (P, K, 6): at each parent's K sampled states, the
        effect drawn from the predicted Gaussian (mean, predictive standard deviation), at the
        parent's chosen parameters ``theta`` (P, n) where the action takes some."""
        from toolgrasp_cli.state import apply_difference

        at = np.concatenate(parents)  # (P * K, 6)
        rows = None if theta is None else np.repeat(theta, [len(x) for x in parents], axis=0)
        pred = self._predict(action, at, rows)
        effect = pred.effect + pred.effect_std * rng.standard_normal(pred.effect.shape)
        out = apply_difference(at, effect)
        out[:, 3:] = np.maximum(out[:, 3:], 1e-3)  # h, w, d: a draw past zero is a flat box
        out = walls.project(out)  # as the node's own state: never through a wall
        return out.reshape(len(parents), -1, at.shape[1])
