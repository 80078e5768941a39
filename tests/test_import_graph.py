"""The package's module import graph has no cycle (imports anywhere in a module count:
top level, function-local and ``if TYPE_CHECKING:`` blocks alike)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import cclik_drake

PACKAGE = Path(cclik_drake.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> the cclik_drake modules it imports (a package import counts as its
    ``__init__``; ``from package import name`` as the submodule when one is named so)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[:len(base) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                for alias in node.names:
                    sub = f"{mod}.{alias.name}"
                    targets.add(sub if sub in modules else mod)
        graph[name] = {t for t in targets if t in modules and t != name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def _ancestors_removed(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Drop the edges from a module to its own parent packages: importing a submodule
    runs its parents' ``__init__`` first anyway, so those are not cycles of their own."""
    return {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in graph.items()}


def test_finder_sees_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_in_the_package():
    cycle = find_cycle(_ancestors_removed(import_graph()))
    assert cycle is None, " -> ".join(cycle)


def test_online_sits_above_systems():
    graph = import_graph()
    offenders = sorted(f"{m} -> {t}" for m, ts in graph.items()
                       if m.startswith("cclik_drake.systems") for t in ts
                       if t.startswith("cclik_drake.online"))
    assert not offenders, offenders


def test_configuration_modules_import_no_leaf_system():
    code = (
        "import sys\n"
        "import cclik_drake.scenario, cclik_drake.controller_config, cclik_drake.cli.common\n"
        "bad = sorted(m for m in sys.modules if m.startswith(('cclik_drake.systems',\n"
        "             'cclik_drake.online', 'cclik_drake.diagram_builder')))\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
