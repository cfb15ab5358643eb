"""The house has three installed floors, tirl_envs <- tirl_irl <- tirl_bench, and benchmarks/ above them,
not installed: no import runs up, no installed module imports benchmarks, and no two modules import each
other (directly or around a circle), lazy imports included."""

import ast
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
FLOORS = {"tirl_envs": 0, "tirl_irl": 1, "tirl_bench": 2, "benchmarks": 3}
INSTALLED = ("tirl_envs", "tirl_irl", "tirl_bench")


def _modules() -> dict[str, set[str]]:
    graph = {}
    for pkg in FLOORS:
        for path in (ROOT / pkg).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            deps = set()
            for node in ast.walk(ast.parse(path.read_text())):  # every import, also inside functions
                if isinstance(node, ast.Import):
                    deps |= {a.name for a in node.names}
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    deps.add(node.module)
                    deps |= {f"{node.module}.{a.name}" for a in node.names}
            graph[name] = deps
    return graph


def _internal() -> dict[str, set[str]]:
    graph = _modules()
    return {m: {d for d in deps if d in graph and d != m} for m, deps in graph.items()}


def test_no_import_runs_up_a_floor():
    up = [(m, d) for m, deps in _internal().items() for d in deps if FLOORS[d.split(".")[0]] > FLOORS[m.split(".")[0]]]
    assert not up, up


def test_no_installed_module_imports_benchmarks():
    bad = [
        (m, d)
        for m, deps in _modules().items()
        if m.split(".")[0] in INSTALLED
        for d in deps
        if d.split(".")[0] == "benchmarks"
    ]
    assert not bad, bad


def test_the_installed_packages_are_the_three_floors_and_none_is_named_benchmarks():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    include = config["tool"]["setuptools"]["packages"]["find"]["include"]
    assert sorted(p.rstrip("*") for p in include) == sorted(INSTALLED)
    assert config["project"]["scripts"]["tirl"] == "tirl_bench.cli:main"


def test_no_import_cycles():
    graph = _internal()
    # a package's __init__ that re-exports its submodules is not a cycle of the submodules themselves
    graph = {m: {d for d in deps if not m.startswith(d + ".")} for m, deps in graph.items()}
    state, cycles = {}, []

    def visit(m, stack):
        state[m] = "open"
        for d in graph[m]:
            if state.get(d) == "open":
                cycles.append(stack[stack.index(d) :] + [d])
            elif d not in state:
                visit(d, stack + [d])
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles
