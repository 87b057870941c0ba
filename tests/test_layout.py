"""The package layout as a specification: the import graph is acyclic (function-local imports
included) and each layer imports only the layers below it (docs/architecture.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Where each installed package's source lives (pyproject's package-dir).
SOURCES = {"memarena": ROOT / "memarena", "memarena.adapters": ROOT / "adapters", "memarena.policies": ROOT / "policies"}

# Layers, bottom first: a module may import its own layer and the layers below it.
CONTRACTS = ("memarena", "memarena.episode", "memarena.memory", "memarena.actor", "memarena.suites", "memarena.registry",
             "memarena.errors", "memarena.window", "memarena.prompt", "memarena.provenance", "memarena.doctor",
             "memarena.cards", "memarena.checkpoints")
LAYERS = [
    ("contracts", CONTRACTS),
    ("adapters", ("memarena.adapters",)),
    ("memories", ("memarena.policies",)),
    ("run", ("memarena.run",)),
    ("report", ("memarena.report",)),
    ("remote", ("memarena.remote",)),
    ("reference", ("memarena.reference",)),
    ("actors", ("memarena.policies.actors",)),
    ("cli", ("memarena.cli", "memarena.__main__")),
]


def modules() -> dict[str, Path]:
    out = {}
    for package, folder in SOURCES.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("").parts
            name = ".".join((package, *rel))
            name = name.removesuffix(".__init__")
            if name.startswith("memarena.") and name.split(".")[1] in ("adapters", "policies") and package == "memarena":
                continue  # a link to adapters/ or policies/ in a checkout
            out[name] = path
    return out


def imports(path: Path, name: str, known: set[str]) -> set[str]:
    """Every memarena module ``name`` imports, at any depth of the file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in known else base)
    return {m for m in found if m in known and m != name}


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    mods = modules()
    return {name: imports(path, name, set(mods)) for name, path in mods.items()}


def test_the_import_graph_has_no_cycle(graph):
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def layer_of(module: str) -> int:
    best, depth = -1, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > depth:
                best, depth = i, len(p)
    return best


def test_every_module_belongs_to_a_layer(graph):
    assert [m for m in graph if layer_of(m) < 0] == []


def test_each_layer_imports_only_itself_and_the_layers_below(graph):
    upward = [f"{m} ({LAYERS[layer_of(m)][0]}) imports {d} ({LAYERS[layer_of(d)][0]})"
              for m, deps in sorted(graph.items()) for d in sorted(deps) if layer_of(d) > layer_of(m)]
    assert upward == []


def test_memories_import_no_actor(graph):
    memories = [m for m in graph if m.startswith("memarena.policies.") and not m.startswith("memarena.policies.actors")]
    assert memories and [(m, d) for m in memories for d in graph[m] if d.startswith("memarena.policies.actors")] == []
