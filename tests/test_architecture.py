"""The layering holds: the method (search3d_rec/ outside cli/) never imports rerun, recorders or loaders,
not even inside a function, and no module of search3d_rec/, loaders/ or recorders/ takes part in an
import cycle. Both checks read the source (AST), so lazy imports count too."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("search3d_rec", "loaders", "recorders")
FORBIDDEN_IN_CORE = ("rerun", "recorders", "loaders")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(package: str) -> dict[str, Path]:
    return {module_name(p): p for p in sorted((ROOT / package).rglob("*.py"))}


def imported_names(path: Path) -> list[str]:
    """Every module an `import`/`from … import` anywhere in the file names, relative imports resolved;
    `from a import b` yields both `a` and `a.b` (b may be a submodule)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            out.append(target)
            out += [f"{target}.{alias.name}" for alias in node.names]
    return out


def test_core_never_imports_rerun_recorders_or_loaders():
    core = {m: p for m, p in modules("search3d_rec").items() if not m.startswith("search3d_rec.cli")}
    assert len(core) > 30  # the walk really sees the package
    offenders = []
    for mod, path in core.items():
        for target in imported_names(path):
            if target.split(".")[0] in FORBIDDEN_IN_CORE:
                offenders.append(f"{mod} imports {target}")
    assert not offenders, "\n".join(offenders)


def import_graph(packages=PACKAGES) -> dict[str, set[str]]:
    """Edges module → module among the packages' modules; importing `a.b.c` also imports the packages
    `a` and `a.b` (their __init__ runs first), so those count as edges too."""
    known: dict[str, Path] = {}
    for package in packages:
        known.update(modules(package))
    graph: dict[str, set[str]] = {m: set() for m in known}
    for mod, path in known.items():
        for target in imported_names(path):
            parts = target.split(".")
            for i in range(1, len(parts) + 1):
                prefix = ".".join(parts[:i])
                if prefix in known and prefix != mod and not mod.startswith(prefix + "."):
                    graph[mod].add(prefix)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle (as a path that returns to its start), or None."""
    WHITE, GREY, BLACK = 0, 1, 2
    colour = dict.fromkeys(graph, WHITE)
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        colour[node] = GREY
        stack.append(node)
        for nxt in sorted(graph[node]):
            if colour[nxt] == GREY:
                return stack[stack.index(nxt) :] + [nxt]
            elif colour[nxt] == WHITE:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        colour[node] = BLACK
        return None

    for node in sorted(graph):
        if colour[node] == WHITE:
            found = visit(node)
            if found:
                return found
    return None


def test_the_cycle_finder_finds_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_in_the_method_or_recorders():
    graph = import_graph()
    outside_loaders = {
        m: {t for t in e if not t.startswith("loaders")}
        for m, e in graph.items()
        if not m.startswith("loaders")
    }
    cycle = find_cycle(outside_loaders)
    assert cycle is None, " → ".join(cycle)


def test_no_import_cycle_anywhere():
    cycle = find_cycle(import_graph())
    assert cycle is None, " → ".join(cycle)
