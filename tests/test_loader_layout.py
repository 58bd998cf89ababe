"""The layout of `loaders/`: no import cycles (imports inside functions and the registry's by-name imports
included), and only `loaders/export/` writes files."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WRITER_PACKAGE = "loaders.export"


def module_names(root: Path, package: str = "loaders") -> dict[str, Path]:
    """Dotted module name → file for every module of `package` (a package's name is its __init__)."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Modules of `modules` that `name` imports anywhere in its file: top level, inside functions, relative
    imports resolved, `from pkg import sub` read as the submodule, and `import_module("...")` calls and
    `*_MODULES` tuples of constant module names (by-name imports) included."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if _is_package(path) else name.rpartition(".")[0]
    found: set[str] = set()

    def add(target: str) -> None:
        while target and target not in modules:  # `import a.b.c` of a non-module attribute: its module
            target = target.rpartition(".")[0]
        if target:
            found.add(target)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                add(sub if sub in modules else base)
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
        ):
            if node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                add(node.args[0].value)
        elif isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id.endswith("_MODULES") for t in node.targets
        ):
            if isinstance(node.value, ast.Tuple | ast.List):
                for item in node.value.elts:
                    if isinstance(item, ast.Constant) and isinstance(item.value, str):
                        add(item.value)
    found.discard(name)
    return found


def import_graph(root: Path, package: str = "loaders") -> dict[str, set[str]]:
    modules = module_names(root, package)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


# Calls that write files: builtin open with a writing mode, pathlib writes, image/array writers, the
# project's atomic writers.
_WRITE_ATTRS = {
    "write_text",
    "write_bytes",
    "imwrite",
    "save",
    "savez",
    "savez_compressed",
    "mkdir",
    "mkdtemp",
}
_WRITE_NAMES = {"atomic_output", "atomic_dir"}


def file_writes(path: Path) -> list[str]:
    """Where a module writes files (a rough AST check): `line: call`."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Call):
            continue
        func = node.func
        called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
        if called in _WRITE_ATTRS or called in _WRITE_NAMES:
            found.append(f"{node.lineno}: {called}")
        elif called == "open":
            mode = (
                node.args[1]
                if len(node.args) > 1
                else next((k.value for k in node.keywords if k.arg == "mode"), None)
            )
            if (
                isinstance(mode, ast.Constant)
                and isinstance(mode.value, str)
                and set(mode.value) & set("wax+")
            ):
                found.append(f"{node.lineno}: open(..., {mode.value!r})")
    return found


def test_the_graph_sees_function_level_relative_and_by_name_imports(tmp_path):
    pkg = tmp_path / "loaders"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "a.py").write_text("def f():\n    from . import b\n")
    (pkg / "sub" / "b.py").write_text("from ..reg import x\n")
    (pkg / "reg.py").write_text("LOADER_MODULES = ('loaders.sub.a',)\n")
    graph = import_graph(tmp_path)
    assert graph["loaders.sub.a"] == {"loaders.sub.b"} and graph["loaders.sub.b"] == {"loaders.reg"}
    assert find_cycle(graph) == ["loaders.reg", "loaders.sub.a", "loaders.sub.b", "loaders.reg"]
    (pkg / "reg.py").write_text("from importlib import import_module\nimport_module('loaders.sub')\n")
    assert find_cycle(import_graph(tmp_path)) is None


def test_loaders_have_no_import_cycle():
    graph = import_graph(ROOT)
    assert "loaders.mcap.reader" in graph["loaders.registry"]  # by-name imports are edges
    assert "loaders.scan_folder.common" in graph["loaders.scan_folder.tum"]
    assert find_cycle(graph) is None, " → ".join(find_cycle(graph))


def test_pose_estimation_reads_no_format():
    graph = import_graph(ROOT)
    assert not {m for m in graph["loaders.kiss_icp"] if m.startswith(("loaders.mcap", "loaders.scan_folder"))}


@pytest.mark.parametrize("name", sorted(n for n in module_names(ROOT) if not n.startswith(WRITER_PACKAGE)))
def test_only_the_export_package_writes_files(name):
    modules = module_names(ROOT)
    readers_importing_writers = {
        m for m in imports_of(name, modules[name], modules) if m.startswith(WRITER_PACKAGE)
    }
    assert not readers_importing_writers, f"{name} imports writer modules {readers_importing_writers}"
    assert not file_writes(modules[name]), f"{name} writes files: {file_writes(modules[name])}"


def test_the_write_check_finds_the_writers():
    modules = module_names(ROOT)
    assert file_writes(modules["loaders.export.scan_folder"]) and file_writes(modules["loaders.export.mcap"])
