"""The layout of the package, read from its import statements (docs/architecture.md).

- imports point down only: a module imports modules of its own layer or of
  the layers below it (``LAYERS``), at the top of the file or inside a
  function alike; nothing imports the CLI;
- no import circle, between modules or between subpackages;
- each subpackage's ``__init__`` says what it holds and what it may import;
- no module grows past ``MAX_LINES`` unless it is one idea (``ONE_IDEA``).
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "socs_compiler"

# bottom to top; the package root holds only __version__ and lazy entry points
LAYERS = ("diagnostics", "symbolic", "frontend", "analysis", "codegen", "driver", "runtime", "cli")
MAX_LINES = 600
# modules allowed past MAX_LINES, with the one idea that keeps them whole
ONE_IDEA: dict[str, str] = {}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


@functools.cache
def _tree(path: Path) -> ast.AST:
    return ast.parse(path.read_text(encoding="utf-8"))


def _type_checking_only(tree: ast.AST) -> set[int]:
    """ids of the import nodes under 'if TYPE_CHECKING:' (annotations only, never run)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            out.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return out


def _imports(name: str, path: Path, annotations: bool = True) -> set[str]:
    """Every module of the package that ``name`` imports, anywhere in the file (with
    ``annotations=False``, not those imported for type annotations only)."""
    is_package = path.name == "__init__.py"
    here = name.split(".") if is_package else name.split(".")[:-1]
    found = set()
    tree = _tree(path)
    skip = set() if annotations else _type_checking_only(tree)
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            submodules = [f"{module}.{a.name}" for a in node.names if f"{module}.{a.name}" in MODULES]
            # 'from . import ast' depends on the submodule, not on the package's __init__
            targets = submodules if len(submodules) == len(node.names) else [module, *submodules]
        else:
            continue
        for target in targets:
            # the longest prefix that is a module of ours
            parts = target.split(".")
            while parts and ".".join(parts) not in MODULES:
                parts.pop()
            if parts and ".".join(parts) != name:
                found.add(".".join(parts))
    return found


@functools.cache
def graph(annotations: bool = True) -> dict[str, set[str]]:
    """module -> the modules of ours it imports; with ``annotations=False`` what runs (a
    module may name a class of a module that imports it in its annotations).  Built when
    a test first asks, not at import: every xdist worker imports this module to collect
    it, and parsing the package took 1.5 s there (issue 22)."""
    return {name: _imports(name, path, annotations) for name, path in MODULES.items()}


# one worker runs the module's tests: the graphs are built once
pytestmark = pytest.mark.xdist_group("layering")


def _layer(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:
        return -1                                  # the package root: __version__ only
    return LAYERS.index(parts[1])


def test_every_module_is_in_a_layer():
    unknown = sorted(m for m in MODULES if m.count(".") and m.split(".")[1] not in LAYERS)
    assert not unknown, f"modules outside the layers {LAYERS}: {unknown}"


def test_imports_point_down():
    upward = [f"{m} imports {t}" for m, targets in sorted(graph().items()) for t in sorted(targets)
              if _layer(t) > _layer(m)]
    assert not upward, "imports that point up:\n" + "\n".join(upward)


def test_the_package_root_imports_nothing_at_import_time():
    assert graph()["socs_compiler"] == set()


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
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


def test_no_import_circle_between_modules():
    cycle = _cycle(graph(annotations=False))
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_no_import_circle_between_subpackages():
    def room(m):
        return ".".join(m.split(".")[:2])
    rooms: dict[str, set[str]] = {}
    for m, targets in graph(annotations=False).items():
        rooms.setdefault(room(m), set()).update(room(t) for t in targets if room(t) != room(m))
    cycle = _cycle(rooms)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


@pytest.mark.parametrize("package", sorted(m for m, p in MODULES.items()
                                           if p.name == "__init__.py" and m.count(".") == 1))
def test_each_subpackage_says_what_it_holds_and_may_import(package):
    doc = ast.get_docstring(ast.parse(MODULES[package].read_text(encoding="utf-8"))) or ""
    assert "May import:" in doc, f"{package}/__init__.py: no 'May import:' in its docstring"
    below = set(LAYERS[:LAYERS.index(package.split(".")[1])])
    named = {layer for layer in LAYERS if f"socs_compiler.{layer}" in doc or f"``{layer}``" in doc}
    assert named <= below | {package.split(".")[1]}, \
        f"{package}: its docstring allows layers above it: {sorted(named - below)}"


def test_no_module_past_the_line_limit_unless_one_idea():
    long = {m: sum(1 for _ in p.open(encoding="utf-8")) for m, p in MODULES.items()}
    over = sorted(f"{m}: {n} lines" for m, n in long.items() if n > MAX_LINES and m not in ONE_IDEA)
    assert not over, f"modules past {MAX_LINES} lines (split them or say in ONE_IDEA why not):\n" + \
        "\n".join(over)
    stale = sorted(m for m in ONE_IDEA if m not in long or long[m] <= MAX_LINES)
    assert not stale, f"ONE_IDEA entries no longer needed: {stale}"


def test_the_layering_test_sees_imports_inside_functions():
    # the runtime imports the driver inside Spec.compilation: the graph has the edge
    assert "socs_compiler.driver" in graph()["socs_compiler.runtime.api"] | \
        set().union(*(graph()[m] for m in graph() if m.startswith("socs_compiler.runtime")))
