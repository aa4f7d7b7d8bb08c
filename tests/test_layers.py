"""The structure rules, as tests (DEVELOPERS.md, docs/architecture.md "Layers").

1. The science (``motionlearn/``) imports no service part: importing every one of its
   modules, in a fresh interpreter, loads none of the web, database or Ray packages
   and nothing of ``services``; and no import statement in its source (function-level
   ones included) names them.
2. The folders are layers: a module imports only from its own folder or from the folders below it
   (``LAYERS``: core <- arm <- search <- learning <- study <- report <- cli for the science; the store and the
   worker below the API, the studies and the CLI for the service), function-level imports included.
3. No folder holds a flat list of more than ``MAX_FLAT`` modules.
4. No import cycle in ``motionlearn/`` or ``services/``: an AST walk over the source
   builds the graph of project imports, function-level imports included (only the
   ones under ``if TYPE_CHECKING:`` are left out: they never run), and any strongly
   connected component of more than one module fails.

How an import becomes an edge: ``import a.b.c`` is an edge to ``a.b.c``;
``from a.b import n`` is an edge to the module ``a.b.n`` when there is one, else to
``a.b``. The implicit import of a parent package (``a.b``'s ``__init__`` runs before
``a.b.c``) is not an edge, as in pylint's and import-linter's graphs.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("motionlearn", "services")
SERVICE_ONLY = (
    "fastapi",
    "starlette",
    "uvicorn",
    "sqlalchemy",
    "alembic",
    "ray",
    "httpx",
    "pydantic_settings",
    "services",
)
"""Top-level packages the science must never load: the web, the database, Ray, the service's settings and code."""

ALLOWED_EDGES: dict[tuple[str, str], str] = {}
"""Import edges left out of the cycle check for now, each with its reason and who removes it."""

UNEXPLAINED_LAZY_IMPORTS_ALLOWED: dict[str, str] = {}

LAYERS: dict[str, tuple[str, ...]] = {
    "motionlearn": ("core", "arm", "search", "learning", "study", "report", "cli", "__main__"),
    "services": ("settings", "limits", "ids", "client", "store", "worker", "api", "serve_process", "studies", "cli"),
}
"""Each package's folders (or top-level modules), lowest first: the level of the model a module belongs to
(docs/architecture.md draws it). ``core`` is the contract (the run config, what a run returns, the free-text
rule); level 0 is ``arm``, level 1a ``search``, level 1b and 2 ``learning``; ``study`` runs experiments of
protocols; ``report`` turns finished studies into tables, statistics and documents."""

MAX_FLAT = 12
"""About ten modules a folder, as issue 26 asks; 12 leaves room for one more before a folder must split."""


# ------------------------------------------------------------------ the graph


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            out[module_name(path)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST):
    """Every Import / ImportFrom node, at any depth, except those under ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def _absolute(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def imported_names(module: str, path: Path, modules: dict[str, Path] | None = None) -> list[tuple[str, int]]:
    """(absolute dotted name, line) of everything the module imports.

    ``from a import n`` gives ``a.n`` when that is a module of the project, else ``a``.
    """
    modules = project_modules() if modules is None else modules
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in _imports(tree):
        if isinstance(node, ast.Import):
            out.extend((alias.name, node.lineno) for alias in node.names)
            continue
        base = _absolute(module, node, path.name == "__init__.py")
        for alias in node.names:
            name = f"{base}.{alias.name}"
            out.append((name if name in modules else base, node.lineno))
    return out


def import_graph() -> dict[str, dict[str, int]]:
    """module -> {imported project module: line of the first such import}."""
    modules = project_modules()
    graph: dict[str, dict[str, int]] = {}
    for module, path in modules.items():
        targets: dict[str, int] = {}
        for name, line in imported_names(module, path, modules):
            if name in modules and name != module:
                targets.setdefault(name, line)
        graph[module] = targets
    return graph


def cycles(graph: dict[str, dict[str, int]], allowed: dict[tuple[str, str], str]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), the allowed edges left out."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
    counter = [0]

    def edges(v: str) -> list[str]:
        return [w for w in graph[v] if (v, w) not in allowed]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in edges(v):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _describe(component: list[str], graph: dict[str, dict[str, int]]) -> str:
    members = set(component)
    lines = [f"import cycle among {len(component)} modules:"]
    for v in component:
        for w, line in sorted(graph[v].items()):
            if w in members:
                lines.append(f"  {v} -> {w}  ({project_modules()[v].relative_to(ROOT)}:{line})")
    return "\n".join(lines)


# ------------------------------------------------------------------ the tests


def layer_of(module: str) -> tuple[str, int] | None:
    """(package, rank) of a project module by its first folder under the package, None outside ``LAYERS``."""
    parts = module.split(".")
    if parts[0] not in LAYERS or len(parts) < 2:
        return None
    order = LAYERS[parts[0]]
    return (parts[0], order.index(parts[1])) if parts[1] in order else None


def layer_violations(graph: dict[str, dict[str, int]]) -> list[str]:
    out = []
    for module, targets in sorted(graph.items()):
        here = layer_of(module)
        for target, line in sorted(targets.items()):
            there = layer_of(target)
            if here and there and here[0] == there[0] and there[1] > here[1]:
                out.append(
                    f"{module} -> {target} (line {line}): {module.split('.')[1]} is below {target.split('.')[1]}"
                )
    return out


def test_every_module_belongs_to_a_layer():
    """A new folder or top-level module is placed in ``LAYERS`` (and in docs/architecture.md), not left out."""
    outside = [m for m in project_modules() if m not in LAYERS and layer_of(m) is None]
    assert not outside, f"not in tests/test_layers.py LAYERS: {outside}"


def test_imports_point_down_the_layers():
    found = layer_violations(import_graph())
    assert not found, "an import points up the layers:\n" + "\n".join(found)


def test_no_folder_is_a_long_flat_list():
    crowded = {}
    for package in PACKAGES:
        for folder in [ROOT / package, *(p for p in (ROOT / package).rglob("*") if p.is_dir())]:
            modules = [p for p in folder.glob("*.py") if p.name != "__init__.py"]
            if len(modules) > MAX_FLAT:
                crowded[str(folder.relative_to(ROOT))] = len(modules)
    assert not crowded, f"folders of more than {MAX_FLAT} modules: {crowded}"


def test_no_import_cycle():
    graph = import_graph()
    found = cycles(graph, ALLOWED_EDGES)
    assert not found, "\n\n".join(_describe(c, graph) for c in found)


@pytest.mark.parametrize("edge", sorted(ALLOWED_EDGES))
def test_allowed_edges_still_exist(edge):
    """An allowance whose edge is gone is stale: shown as a skip to remove it (never a failure of another branch)."""
    if edge[1] not in import_graph().get(edge[0], {}):
        pytest.skip(f"stale allowance in tests/test_layers.py: {edge[0]} no longer imports {edge[1]}; remove it")


def test_the_science_names_no_service_part_in_its_source():
    """No import statement of motionlearn/ (at any depth) names a service package."""
    offending = []
    for module, path in project_modules().items():
        if not module.startswith("motionlearn"):
            continue
        for name, line in imported_names(module, path):
            if name.split(".")[0] in SERVICE_ONLY:
                offending.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not offending, "the science imports service parts:\n" + "\n".join(sorted(set(offending)))


def test_only_the_store_and_the_migrations_name_sqlalchemy():
    """The database is the store's business: the worker, the API, the CLI and the science see its own types
    (NotFound, StaleLease, StoreUnavailable...), never SQLAlchemy's (issue 26)."""
    offending = []
    for module, path in project_modules().items():
        if module.startswith(("services.store", "migrations")):
            continue
        for name, line in imported_names(module, path):
            if name.split(".")[0] in ("sqlalchemy", "alembic"):
                offending.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not offending, "outside services/store:\n" + "\n".join(sorted(set(offending)))


def test_importing_every_science_module_loads_no_service_part():
    """In a fresh interpreter: import every module of motionlearn, then look at sys.modules."""
    science = [m for m in project_modules() if m.split(".")[0] == "motionlearn" and not m.endswith("__main__")]
    code = (
        "import importlib, json, sys\n"
        f"for name in {science!r}:\n"
        "    importlib.import_module(name)\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {SERVICE_ONLY!r})\n"
        "print(json.dumps(bad))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), "HOME": str(Path.home())},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    loaded = json.loads(proc.stdout.strip().splitlines()[-1])
    assert loaded == [], f"importing the science loaded service parts: {loaded}"


def _statement_lists(node: ast.AST):
    for field in ("body", "orelse", "finalbody"):
        block = getattr(node, field, None)
        if isinstance(block, list) and block and isinstance(block[0], ast.stmt):
            yield block
    for handler in getattr(node, "handlers", []) or []:
        yield handler.body


def lazy_imports_without_reason(path: Path) -> list[str]:
    """Groups of function-level imports of non-stdlib modules with no comment on their lines or the line above."""
    text = path.read_text()
    lines = text.splitlines()
    tree = ast.parse(text, str(path))
    found = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            for block in _statement_lists(node):
                groups: list[list[ast.stmt]] = []
                for stmt in block:
                    if isinstance(stmt, (ast.Import, ast.ImportFrom)):
                        if groups and groups[-1][-1] is block[block.index(stmt) - 1]:
                            groups[-1].append(stmt)
                        else:
                            groups.append([stmt])
                for group in groups:
                    names = [
                        (a.name if isinstance(s, ast.Import) else (s.module or "")) for s in group for a in s.names
                    ]
                    if all(n.split(".")[0] in sys.stdlib_module_names for n in names if n) or not any(names):
                        continue
                    above = lines[group[0].lineno - 2].strip() if group[0].lineno > 1 else ""
                    span = lines[group[0].lineno - 1 : group[-1].end_lineno]
                    if not above.startswith("#") and not any("#" in line for line in span):
                        found.append(
                            f"{path.relative_to(ROOT)}:{group[0].lineno}: {lines[group[0].lineno - 1].strip()}"
                        )
    return found


def test_function_level_imports_say_why():
    missing = []
    for path in project_modules().values():
        if str(path.relative_to(ROOT)) not in UNEXPLAINED_LAZY_IMPORTS_ALLOWED:
            missing.extend(lazy_imports_without_reason(path))
    assert not missing, (
        "function-level imports are for start-up time or Ray task bodies, with a one-line "
        "reason (a comment on the line, or the line above the group):\n" + "\n".join(missing)
    )


def test_the_spec_and_the_store_load_no_protocol():
    """Parsing a spec or opening the store needs RunResult, not the protocols (nor plug-ins)."""
    code = (
        "import json, sys\nimport motionlearn.core.spec, motionlearn.core.results, services.store, services.settings\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('motionlearn.study.protocols', 'tests')))))\n"
    )
    env = {
        "PATH": "/usr/bin:/bin",
        "PYTHONPATH": str(ROOT),
        "HOME": str(Path.home()),
        "MOTIONLEARN_EXTRA_PROTOCOLS": "tests.worker_protocols",
    }
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == []


# ------------------------------------------------------------------ the checker itself


def test_the_cycle_check_finds_a_cycle_and_its_function_level_edges(tmp_path):
    """The walker sees a function-level import and a cycle through it (an independent small graph)."""
    code = "def f():\n    from motionlearn.core.spec import X\n"
    tree = ast.parse(code)
    assert [n.module for n in _imports(tree)] == ["motionlearn.core.spec"]
    typed = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from services.cli.main import app\n"
    assert [n.module for n in _imports(ast.parse(typed))] == ["typing"]
    plain = tmp_path / "lazy.py"
    plain.write_text(
        "def f():\n    import json\n    import numpy\n\n\ndef g():\n    # start-up time\n"
        "    import torch\n    from motionlearn import spec\n\n\ndef h():\n    if 1:\n"
        "        import torch  # a reason\n    import numba\n"
    )
    global ROOT
    saved, ROOT = ROOT, tmp_path
    try:
        assert [hit.split(":")[1] for hit in lazy_imports_without_reason(plain)] == ["2", "15"]
    finally:
        ROOT = saved
    assert layer_violations(
        {
            "motionlearn.arm.sim": {"motionlearn.learning.training": 4},
            "motionlearn.learning.training": {"motionlearn.arm.sim": 7},
        }
    ) == ["motionlearn.arm.sim -> motionlearn.learning.training (line 4): arm is below learning"]
    graph = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 3}, "d": {"a": 1}}
    assert cycles(graph, {}) == [["a", "b", "c"]]
    assert cycles(graph, {("c", "a"): "allowed"}) == []
