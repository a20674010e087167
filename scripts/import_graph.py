"""Print every dacsac_lite module's dacsac_lite imports, then the import cycles and the data -> eval arrows.

Usage: `python scripts/import_graph.py [PACKAGE_DIR]` (default: the `dacsac_lite` next to this folder); exit
status 1 when there is a cycle or an arrow. The graph is read from the source (ast), imports inside functions
included (marked `*`): `from pkg import name` is an arrow to `pkg.name` when that is a module, else to `pkg`.
Names handed to `importlib.import_module` (the CLI's `COMMANDS`) are not imports here.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGE = "dacsac_lite"


def module_name(path: Path, package_dir: Path) -> str:
    """Dotted name of a source file under the package folder (`pkg/a/__init__.py` -> `pkg.a`)."""
    parts = path.relative_to(package_dir.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def list_modules(package_dir: Path) -> dict[str, Path]:
    """{dotted name: source file} of every module of the package."""
    return {module_name(p, package_dir): p for p in sorted(package_dir.rglob("*.py"))}


def _top_level(tree: ast.Module) -> set[int]:
    """ids of the import statements run when the module is imported (not inside a function)."""
    found, stack = set(), list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.add(id(node))
        elif not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            stack.extend(ast.iter_child_nodes(node))
    return found


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> dict[str, bool]:
    """{imported package module: imported at module level} of one module."""
    tree = ast.parse(path.read_text(), str(path))
    top, found = _top_level(tree), {}
    is_package = path.name == "__init__.py"
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = name.split(".")[: len(name.split(".")) - node.level + (1 if is_package else 0)]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        for target in targets:
            while target and target not in modules:  # `import pkg.a.b` of a name inside `pkg.a`
                target = target.rpartition(".")[0]
            if target.startswith(PACKAGE) and target != name:
                found[target] = found.get(target, False) or id(node) in top
    return found


def import_graph(package_dir: Path) -> dict[str, dict[str, bool]]:
    """{module: {imported package module: imported at module level}} of the whole package."""
    modules = list_modules(package_dir)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def find_cycles(graph: dict[str, dict[str, bool]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in graph.get(node, {}):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(components)


def data_to_eval(graph: dict[str, dict[str, bool]]) -> list[tuple[str, str]]:
    """Every (data module, eval module) arrow: the data layer may not import the evaluation."""
    return [(a, b) for a, deps in sorted(graph.items()) if a.startswith(f"{PACKAGE}.data")
            for b in sorted(deps) if b.startswith(f"{PACKAGE}.eval")]  # fmt: skip


def main(argv: list[str]) -> int:
    """Print the listing; 1 when a cycle or a data -> eval arrow is found."""
    package_dir = Path(argv[0]) if argv else Path(__file__).resolve().parents[1] / PACKAGE
    graph = import_graph(package_dir)
    for name, deps in sorted(graph.items()):
        listed = ", ".join(d.removeprefix(f"{PACKAGE}.") + ("" if top else "*") for d, top in sorted(deps.items()))
        print(f"{name.removeprefix(f'{PACKAGE}.') or PACKAGE:24s} -> {listed or '-'}")
    cycles, arrows = find_cycles(graph), data_to_eval(graph)
    print("\ncycles:", "none" if not cycles else "")
    for component in cycles:
        print("  " + " <-> ".join(component))
    print("data -> eval:", "none" if not arrows else ", ".join(f"{a} -> {b}" for a, b in arrows))
    return 1 if cycles or arrows else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
