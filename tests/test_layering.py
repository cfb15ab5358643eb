"""The house has three floors, tirl_envs <- tirl_irl <- benchmarks: no import runs up, and no two modules
import each other (directly or around a circle), lazy imports included."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLOORS = {"tirl_envs": 0, "tirl_irl": 1, "benchmarks": 2}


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
    return {m: {d for d in deps if d in graph and d != m} for m, deps in graph.items()}


def test_no_import_runs_up_a_floor():
    up = [(m, d) for m, deps in _modules().items() for d in deps
          if FLOORS[d.split(".")[0]] > FLOORS[m.split(".")[0]]]
    assert not up, up


def test_no_import_cycles():
    graph = _modules()
    # a package's __init__ that re-exports its submodules is not a cycle of the submodules themselves
    graph = {m: {d for d in deps if not m.startswith(d + ".")} for m, deps in graph.items()}
    state, cycles = {}, []

    def visit(m, stack):
        state[m] = "open"
        for d in graph[m]:
            if state.get(d) == "open":
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d, stack + [d])
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles
