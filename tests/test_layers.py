"""The package imports one way (docs/design.md, "The package imports one way"): the world and
the robot know nothing of the tool actions, the grids or the analyses, and no modules import
each other in a loop, counting the imports made inside functions, but the one kept on purpose.
Read from the source (``ast``), so a loop that only an unusual call would close is found too."""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "toolgrasp_cli"

WORLD_MAY_IMPORT = {"config", "geometry", "state", "perception", "world"}
"""What ``toolgrasp_cli.world`` stands on (first name under ``toolgrasp_cli``)."""

KEPT_LOOP = ("toolgrasp_cli.predictor", "toolgrasp_cli.models")
"""``load_predictor`` loads a model file older than its prediction arrays through the full
``load_model``: an import inside that branch, so that ``plan`` starts without scikit-learn."""


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Every module of the package -> the package's modules it imports, anywhere in its code. A
    name taken from a package's ``__init__`` counts as an import of the module that defines it
    (the ``__init__`` only hands it on)."""
    trees = {m: ast.parse(p.read_text()) for m, p in modules.items()}
    handed_on: dict[str, dict[str, str]] = {}  # package -> {name: module it comes from}
    for m, tree in trees.items():
        if modules[m].name == "__init__.py":
            handed_on[m] = {
                a.asname or a.name: n.module
                for n in tree.body
                if isinstance(n, ast.ImportFrom) and n.module
                for a in n.names
            }
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for m, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                graph[m] |= {a.name for a in node.names if a.name in modules}
            elif isinstance(node, ast.ImportFrom) and node.module in modules:
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    if sub in modules:
                        graph[m].add(sub)
                    else:
                        graph[m].add(handed_on.get(node.module, {}).get(a.name, node.module))
        graph[m].discard(m)
    return graph


def test_the_world_imports_nothing_above_it() -> None:
    graph = _imports(_modules())
    above = {
        (m, t)
        for m, targets in graph.items()
        if m.startswith("toolgrasp_cli.world")
        for t in targets
        if t.split(".")[1] not in WORLD_MAY_IMPORT
    }
    assert not above, f"toolgrasp_cli.world imports above itself: {sorted(above)}"


def test_no_modules_import_each_other_in_a_loop_but_the_kept_one() -> None:
    graph = _imports(_modules())
    a, b = KEPT_LOOP
    assert b in graph[a], "the kept loop is gone: drop it from KEPT_LOOP"
    graph[a].discard(b)
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as exc:
        raise AssertionError(f"modules import each other in a loop: {exc.args[1]}") from None
