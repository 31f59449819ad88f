"""The layout's rules (DESIGN section 3), checked on the code: which packages the run time may
import, and what loading a run-time backend pulls in."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

from tests.bus.helpers import ROOT

LIBRARY = ROOT / "shared" / "lrognav"
# Run-time packages: they never import the offline side (datasets, torch networks, training).
RUNTIME_PACKAGES: tuple[str, ...] = ("inference", "perception", "planning", "mapping")
OFFLINE_PACKAGES: tuple[str, ...] = ("lrognav.learning", "lrognav.models", "lrognav.training")
# What building the learned goal backend must not load: the dataset builder and what it reads.
DATASET_MODULES: tuple[str, ...] = (
    "lrognav.learning.dataset",
    "lrognav.learning.storage",
    "lrognav.learning.sample",
    "lrognav.world.house",
)


def module_name(path: Path) -> str:
    parts = path.relative_to(LIBRARY.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, at top level or inside a function, as dotted names (for
    ``from a import b`` both ``a`` and ``a.b``, since ``b`` may be a submodule)."""
    tree = ast.parse(path.read_text(), str(path))
    package = module_name(path)
    if path.name != "__init__.py":
        package = package.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module or ""
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def _within(name: str, packages: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in packages)


def test_runtime_packages_never_import_the_offline_side():
    files = [f for p in RUNTIME_PACKAGES for f in sorted((LIBRARY / p).rglob("*.py"))]
    assert files, "no run-time modules found"
    bad = {
        module_name(f): sorted(n for n in imported_modules(f) if _within(n, OFFLINE_PACKAGES))
        for f in files
    }
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_learned_goal_backend_loads_neither_the_dataset_builder_nor_torch():
    """Importing and building ``lrognav`` (the shipped model) and the ``gt`` rooms backend, in a
    fresh interpreter, leaves the dataset builder, the house and torch unloaded."""
    code = (
        "import json, sys\n"
        "import lrognav.planning.potential_policy\n"
        "from lrognav import stages\n"
        "goal = stages.build('goal', 'lrognav')\n"
        "stages.build('rooms', 'gt')\n"
        "print(json.dumps({'modules': sorted(sys.modules), 'fallback': goal.fallback_reason}))\n"
    )
    env = {"PYTHONPATH": f"{ROOT / 'shared'}:{ROOT}"}
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["fallback"] is None, report["fallback"]
    loaded = set(report["modules"])
    assert "lrognav.planning.potential_policy" in loaded
    assert sorted(loaded & set(DATASET_MODULES)) == []
    assert sorted(m for m in loaded if _within(m, ("torch",))) == []


def test_every_lrognav_error_has_the_one_root():
    """Each exception class the library or a service defines derives from LrognavError (and
    keeps its builtin base), so one ``except LrognavError`` catches every error we raise."""
    import importlib
    import pkgutil

    import lrognav
    import services
    from lrognav.errors import LrognavError

    skip = {"lrognav.cli.__main__"}  # runs the CLI on import
    found = []
    for package in (lrognav, services):
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            if info.name in skip or info.name.endswith(".__main__"):
                continue
            try:
                module = importlib.import_module(info.name)
            except ImportError:  # optional extras (torch backends) not installed here
                continue
            for value in vars(module).values():
                if (
                    isinstance(value, type)
                    and issubclass(value, Exception)
                    and value.__module__ == module.__name__
                ):
                    found.append(value)
    assert len(found) >= 40
    rootless = sorted(
        f"{c.__module__}.{c.__qualname__}" for c in found if not issubclass(c, LrognavError)
    )
    assert rootless == []


def _library_modules() -> dict[str, Path]:
    return {module_name(f): f for f in sorted(LIBRARY.rglob("*.py"))}


def _import_graph() -> dict[str, set[str]]:
    """Module -> the library modules it imports (top level or in a function). The package a
    module lives in is not an edge of its own: importing ``a.b.c`` runs ``a.b``'s ``__init__``,
    but that is Python's order of loading, not a dependency the module chose."""
    modules = _library_modules()
    return {
        name: {m for m in imported_modules(path) if m in modules and m != name}
        for name, path in modules.items()
    }


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_no_import_cycle_inside_lrognav():
    graph = _import_graph()
    assert len(graph) > 150
    assert _cycles(graph) == []


def test_no_library_file_over_1000_lines():
    long = {
        str(path.relative_to(ROOT)): n
        for path in sorted(LIBRARY.rglob("*.py"))
        if (n := len(path.read_text().splitlines())) > 1000
    }
    assert long == {}
