"""Project-wide rules checked on the source: no pickle/eval of anything, and only `services/`
talks transport (zenoh, msgpack); the layers (services/ at the bottom, each app package a pure
core inside its shells), no import cycles, and the coupling contract stated once."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("services", "workers", "surrogate", "coordinator")
UNSAFE_MODULES = {"pickle", "cPickle", "dill", "marshal", "shelve", "cloudpickle", "jsonpickle"}
UNSAFE_CALLS = {"eval", "exec", "literal_eval", "__import__"}
TRANSPORT = {"zenoh", "msgpack"}


def modules(package):
    return sorted((ROOT / package).rglob("*.py"))


def imported(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_pickle_no_eval(package):
    for path in modules(package):
        tree = ast.parse(path.read_text(), filename=str(path))
        bad = UNSAFE_MODULES & set(imported(tree))
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                name = getattr(node.func, "id", None) or getattr(node.func, "attr", None)
                assert name not in UNSAFE_CALLS, f"{path.relative_to(ROOT)}:{node.lineno} {name}()"
                if name == "load" and any(
                    k.arg == "allow_pickle" and getattr(k.value, "value", None) is True
                    for k in node.keywords
                ):
                    raise AssertionError(f"{path.relative_to(ROOT)}:{node.lineno} allow_pickle")


@pytest.mark.parametrize("package", [p for p in PACKAGES if p != "services"])
def test_only_services_imports_transport(package):
    assert modules(package), f"{package} has no modules"
    for path in modules(package):
        bad = TRANSPORT & set(imported(ast.parse(path.read_text(), filename=str(path))))
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}: go through services/"


# --- the layers: services/ at the bottom, a pure core in each app package, shells around it ----

APPS = ("workers", "surrogate", "coordinator")
# the transport shells and command lines; every other module of an app package is its pure core
SHELLS = {
    "workers.cli",
    "workers.service",
    "surrogate.cli",
    "surrogate.client",
    "surrogate.dispatch",
    "surrogate.service",
    "coordinator.cli",
    "coordinator.client",
    "coordinator.console",
    "coordinator.embedded",
    "coordinator.farm",
    "coordinator.service",
}
CONTRACT = "services.contract"  # the one module of services/ a core may import
MODULE_PATH = re.compile(r"^(workers|surrogate|coordinator)(\.\w+)+(:\w+)?$")


def module_name(path):
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


ALL_MODULES = {module_name(p): p for package in PACKAGES for p in modules(package)}


def imported_modules(name, tree):
    """Every fefarm module `name` imports anywhere in its file (also inside functions):
    `from a.b import c` counts as a.b.c when that is a module, else as a.b."""
    package = name if ALL_MODULES[name].name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in ALL_MODULES else base
                       for a in node.names]  # fmt: skip
        else:
            continue
        yield from (t for t in targets if t in ALL_MODULES and t != name)


GRAPH = {
    name: set(imported_modules(name, ast.parse(path.read_text(), filename=str(path))))
    for name, path in ALL_MODULES.items()
}


def test_the_shell_list_names_modules():
    assert SHELLS <= set(ALL_MODULES), SHELLS - set(ALL_MODULES)


@pytest.mark.parametrize("name", sorted(n for n in ALL_MODULES if n.startswith("services")))
def test_services_import_no_app_package(name):
    path = ALL_MODULES[name]
    tree = ast.parse(path.read_text(), filename=str(path))
    bad = {m for m in GRAPH[name] if m.split(".")[0] in APPS}
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}: services/ is the bottom layer"
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            assert not MODULE_PATH.match(node.value), (
                f"{path.relative_to(ROOT)}:{node.lineno} names {node.value!r}: app commands "
                "come from the `fefarm.commands` entry points"
            )


@pytest.mark.parametrize(
    "name", sorted(n for n in ALL_MODULES if n.split(".")[0] in APPS and n not in SHELLS)
)
def test_a_core_imports_no_shell_and_no_transport(name):
    bad = {m for m in GRAPH[name] if m in SHELLS or (m.startswith("services") and m != CONTRACT)}
    assert not bad, f"core module {name} imports {bad}"


def test_no_import_cycles():
    """Tarjan's strongly connected components of the import graph: each one a single module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(GRAPH[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert not cycles, f"modules that import each other: {cycles}"


def contract_definitions():
    """(file:line, what) of every assignment of OUTPUTS or MESH_LEVELS at module level, and of
    every literal with their names in their order anywhere (tests and benchmarks included)."""
    from services import contract

    literals = {contract.OUTPUTS: "OUTPUTS", contract.MESH_LEVELS: "MESH_LEVELS"}
    files = [p for d in (*PACKAGES, "tests", "benchmarks", "scripts") for p in modules(d)]
    for path in files:
        tree = ast.parse(path.read_text(), filename=str(path))
        where = f"{path.relative_to(ROOT)}"
        for node in tree.body:
            if isinstance(node, ast.Assign | ast.AnnAssign):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for t in targets:
                    if getattr(t, "id", None) in literals.values():
                        yield f"{where}:{node.lineno}", t.id
        for node in ast.walk(tree):
            if isinstance(node, ast.Tuple | ast.List) and all(
                isinstance(e, ast.Constant) for e in node.elts
            ):
                value = tuple(e.value for e in node.elts)
                if value in literals:
                    yield f"{where}:{node.lineno}", literals[value]


@pytest.mark.parametrize("fact", ["OUTPUTS", "MESH_LEVELS"])
def test_the_contract_is_stated_once(fact):
    places = sorted({w for w, what in contract_definitions() if what == fact})
    assert places == [f"services/contract.py:{line}" for line in _contract_lines(fact)], places


def _contract_lines(fact):
    tree = ast.parse((ROOT / "services" / "contract.py").read_text())
    return [n.lineno for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == fact]
