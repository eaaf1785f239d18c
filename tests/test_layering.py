"""The import graph follows the layer order written in docs/contracts.md.

Every ``import`` of a needlesim or training module counts, at module level and inside
functions alike (a lazy import is still a dependency); only ``if TYPE_CHECKING:`` blocks
are left out (type hints, never run). A module may import modules of its own layer or of
lower layers, never of a higher one, and the graph has no cycles.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("needlesim", "training")  # training: the checkout shortcuts (python -m training.sac)


def read_layers() -> list[list[str]]:
    """The layer list of docs/contracts.md (lowest first): one ```layers block, one layer a
    line, patterns separated by spaces; ``pkg.*`` matches ``pkg`` and everything under it."""
    text = (ROOT / "docs" / "contracts.md").read_text(encoding="utf-8")
    match = re.search(r"```layers\n(.*?)```", text, re.S)
    assert match, "docs/contracts.md has no ```layers block"
    layers = []
    for line in match.group(1).splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            layers.append(line.split())
    return layers


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def all_modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            found[module_name(path)] = path
    return found


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the nodes under ``if TYPE_CHECKING:`` blocks."""
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else getattr(test, "attr", None)
            if name == "TYPE_CHECKING":
                for child in node.body:
                    skipped.update(id(n) for n in ast.walk(child))
    return skipped


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> dict[str, int]:
    """Package modules ``name`` imports (module -> first line), anywhere in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skipped = _type_checking_nodes(tree)
    is_package = path.name == "__init__.py"
    found: dict[str, int] = {}

    def add(target: str, line: int) -> None:
        if target.split(".")[0] in PACKAGES and target != name:
            found.setdefault(target, line)

    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                submodule = f"{source}.{alias.name}"
                add(submodule if submodule in modules else source, node.lineno)
    return found


def layer_of(module: str, layers: list[list[str]]) -> int | None:
    """Index of the layer whose exact pattern names ``module``, else of the longest ``pkg.*``."""
    best: tuple[int, int] | None = None  # (specificity, layer)
    for index, patterns in enumerate(layers):
        for pattern in patterns:
            if pattern == module:
                return index
            if pattern.endswith(".*"):
                prefix = pattern[:-2]
                if module == prefix or module.startswith(prefix + "."):
                    if best is None or len(prefix) > best[0]:
                        best = (len(prefix), index)
    return None if best is None else best[1]


FACADES = {("needlesim", "needlesim.models")}
"""Declared lazy re-exports (docs/contracts.md): ``needlesim.load_policy`` imports the policy
loader inside the function, for users; no module below the root calls it."""


@pytest.fixture(scope="module")
def graph() -> dict[str, dict[str, int]]:
    modules = all_modules()
    found = {name: imports_of(name, path, modules) for name, path in modules.items()}
    for name, target in FACADES:
        assert target in found[name], f"facade {name} -> {target} is declared but not imported: remove it"
        del found[name][target]
    return found


def test_every_module_has_a_layer(graph):
    layers = read_layers()
    missing = sorted(name for name in graph if layer_of(name, layers) is None)
    assert not missing, f"modules without a layer in docs/contracts.md (add them to the layers block): {missing}"


def test_every_imported_package_module_exists(graph):
    """Catches imports a move left behind (e.g. ``from .camera import`` in a moved file)."""
    modules = all_modules()
    missing = sorted(
        f"{modules[name].relative_to(ROOT)}:{line}: {target}"
        for name, targets in graph.items() for target, line in targets.items() if target not in modules
    )
    assert not missing, "imports of modules that do not exist:\n" + "\n".join(missing)


def test_no_module_imports_a_higher_layer(graph):
    layers = read_layers()
    modules = all_modules()
    upward = []
    for name, targets in graph.items():
        own = layer_of(name, layers)
        for target, line in targets.items():
            other = layer_of(target, layers)
            if own is not None and other is not None and other > own:
                upward.append(
                    f"{modules[name].relative_to(ROOT)}:{line}: {name} (layer {own}) imports {target} (layer {other})"
                )
    assert not upward, "upward imports:\n" + "\n".join(sorted(upward))


def test_import_graph_has_no_cycles(graph):
    # A package's __init__ importing its own submodules is how packages re-export; a
    # submodule importing its own package back would close a cycle and is reported.
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for target in graph.get(node, {}):
            if target not in graph:
                continue
            if state.get(target) == 1:
                cycles.append(stack[stack.index(target):] + [target])
            elif target not in state:
                visit(target)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(cycle) for cycle in cycles)


def test_the_layer_check_sees_function_level_and_upward_imports(tmp_path):
    """The checker itself: a lazy import inside a function is an edge, TYPE_CHECKING is not."""
    source = (
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from needlesim.cli import main\n"
        "def f():\n    from needlesim.planners.base import Planner\n    return Planner\n"
    )
    path = tmp_path / "probe.py"
    path.write_text(source)
    found = imports_of("needlesim.kinematics", path, {"needlesim.planners.base": path})
    assert set(found) == {"needlesim.planners.base"}
    layers = read_layers()
    assert layer_of("needlesim.planners.base", layers) > layer_of("needlesim.kinematics", layers)
    assert layer_of("needlesim.cli.plan", layers) == len(layers) - 1


def read_layout_table() -> dict[str, str]:
    """docs/contracts.md's package-layout table: root-level module name -> its "where" cell."""
    text = (ROOT / "docs" / "contracts.md").read_text(encoding="utf-8")
    match = re.search(r"## Package layout[^\n]*\n(.*?)\n## ", text, re.S)
    assert match, "docs/contracts.md has no '## Package layout' section"
    where: dict[str, str] = {}
    for line in match.group(1).splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not cells[0].startswith("`"):
            continue
        for name in re.findall(r"`([a-z_]+)`", cells[0]):
            where[name] = cells[2]
    return where


def test_the_layout_table_names_every_root_module():
    """The root holds what the table says it holds: every root module has a row saying
    "root", and every row saying "root" names a module that exists at the root."""
    table = read_layout_table()
    root = {path.stem for path in (ROOT / "needlesim").glob("*.py")} - {"__init__", "__main__"}
    kept = {name for name, where in table.items() if where.startswith("root")}
    assert root - kept == set(), f"root modules without a 'root' row in docs/contracts.md's layout table: {sorted(root - kept)}"
    assert kept - root == set(), f"layout table rows saying 'root' for modules not at the root: {sorted(kept - root)}"
    moved = {name: where for name, where in table.items() if not where.startswith("root")}
    for name, where in moved.items():
        target = re.search(r"`(needlesim[\w./]*)`", where)
        assert target, f"layout table row {name!r}: 'where' names no module ({where!r})"
        path = ROOT / target.group(1).strip("/").replace(".", "/")
        assert path.with_suffix(".py").is_file() or (path / "__init__.py").is_file(), f"{name} -> {target.group(1)}: no such module"
