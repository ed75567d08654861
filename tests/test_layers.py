"""The house rules of ``nistbench/``, read from its source: imports run down the layers of ``docs/design.md`` and
never close a circle; only the method resolver imports a nistbench module by name; no module is over 700 lines.

The import graph is parsed here with ``ast`` (independently of ``nistbench.cache``'s own reader): every ``import``
and ``from ... import`` anywhere in a file counts, at the top, inside a function, under ``if TYPE_CHECKING:`` or in
a ``try``; ``from pkg import name`` counts as an import of ``pkg.name`` when that is a module. The layers are
written once, in ``LAYERS``, lowest first.
"""

from __future__ import annotations

import ast
import sys
from functools import cache
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "nistbench"
MAX_LINES = 700
# Lowest first. A module may import modules of a lower layer and of its own unit (a package of nistbench, or a
# top-level module); a unit never imports another unit of its own layer.
LAYERS = (
    ("nistbench",),  # the package's face: its version
    ("nistbench.errors",),  # the one base exception and its kinds
    ("nistbench.atomic", "nistbench.progress", "nistbench.kinematics", "nistbench.cache", "nistbench.metrics",
     "nistbench.workers", "nistbench.lock"),  # files, progress, keys, statistics, processes: no domain knowledge
    ("nistbench.executors",),  # units of work on the worker pools
    ("nistbench.domain", "nistbench.thresholds"),  # data the estimators are given: states, the policy's thresholds
    ("nistbench.recording",),  # the MCAP format
    ("nistbench.tasks",),  # the task catalogue (its runs' `task` records)
    ("nistbench.dataset",),  # a dataset folder: manifest, frames table
    ("nistbench.labels",),  # label data: sets, edit logs, agreement
    ("nistbench.estimation",),  # the methods, their contract, registry and inputs
    ("nistbench.io", "nistbench.sim"),  # sources that write datasets: bags in, the simulator
    ("nistbench.bench", "nistbench.export"),  # the benchmark; Parquet and LeRobot out
    ("nistbench.online",),  # the closed loop (it reuses the benchmark's statistics and plots)
    ("nistbench.labeler",),  # the labeling app (it runs models for pre-labels)
    ("nistbench.cli",),  # presents the library
)
RESOLVER = "nistbench.estimation.registry"  # the one module that imports a nistbench module by name


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _owner(name: str) -> str | None:
    """The module a dotted name is (or is inside): ``nistbench.a.b.X`` -> ``nistbench.a.b``."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


@cache
def imports(module: str) -> frozenset[str]:
    """The nistbench modules ``module`` imports, anywhere in its file."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found |= {o for a in node.names if (o := _owner(a.name)) and a.name.startswith("nistbench")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if source == "nistbench" or source.startswith("nistbench."):
                for a in node.names:
                    target = f"{source}.{a.name}"
                    found.add(target if target in MODULES else _owner(source))
    found.discard(module)
    found.discard(None)
    return frozenset(found)


def unit(module: str) -> str:
    """The unit a module belongs to: its top-level package (``nistbench.bench``) or itself (``nistbench.cache``)."""
    parts = module.split(".")
    return ".".join(parts[:2])


def layer(module: str) -> int:
    for i, units in enumerate(LAYERS):
        if unit(module) in units:
            return i
    raise AssertionError(f"{module} is in no layer: add its unit to LAYERS (tests/test_layers.py) and to the "
                         f"layers of docs/design.md")


def test_every_module_has_a_layer():
    for module in MODULES:
        layer(module)
    listed = [u for units in LAYERS for u in units]
    assert len(listed) == len(set(listed)), "a unit listed twice"
    assert not {u for u in listed} - {unit(m) for m in MODULES}, "LAYERS names a unit that does not exist"


def test_imports_run_down_the_layers():
    wrong = []
    for module in MODULES:
        for target in imports(module):
            same_unit = unit(target) == unit(module)
            if not same_unit and layer(target) >= layer(module):
                wrong.append(f"{module} (layer {layer(module)}) imports {target} (layer {layer(target)})")
    assert not wrong, "imports that run up or across a layer:\n" + "\n".join(sorted(wrong))


def cycles(graph: dict[str, frozenset[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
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


def test_cycles_finds_a_circle_and_only_circles():
    assert cycles({"a": frozenset({"b"}), "b": frozenset({"c"}), "c": frozenset({"a"}), "d": frozenset({"a"})}) \
        == [["a", "b", "c"]]
    assert cycles({"a": frozenset({"b"}), "b": frozenset(), "c": frozenset({"b"})}) == []


def test_no_import_circle():
    circles = cycles({m: imports(m) for m in MODULES})
    assert not circles, "import circles:\n" + "\n".join(" <-> ".join(c) for c in circles)


def test_the_type_checking_and_function_imports_count(tmp_path, monkeypatch):
    """An import under ``TYPE_CHECKING`` or inside a function is an arrow like any other."""
    pkg = tmp_path / "nistbench"
    (pkg / "a").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "__init__.py").write_text("")
    (pkg / "a" / "x.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                    "    from nistbench.a.y import Y\n")
    (pkg / "a" / "y.py").write_text("def f():\n    from nistbench.a import x\n    return x\n")
    here = sys.modules[__name__]
    monkeypatch.setattr(here, "PACKAGE", pkg)
    monkeypatch.setattr(here, "MODULES", {module_name(p): p for p in pkg.rglob("*.py")})
    imports.cache_clear()
    try:
        assert imports("nistbench.a.x") == {"nistbench.a.y"}
        assert imports("nistbench.a.y") == {"nistbench.a.x"}
        assert cycles({m: imports(m) for m in MODULES}) == [["nistbench.a.x", "nistbench.a.y"]]
    finally:
        imports.cache_clear()


def _dynamic_imports(path: Path) -> list[str]:
    """``importlib.import_module(...)`` and ``__import__(...)`` calls whose argument is not a literal outside
    nistbench."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
        if name not in ("import_module", "__import__"):
            continue
        arg = node.args[0] if node.args else None
        if isinstance(arg, ast.Constant) and isinstance(arg.value, str) and not arg.value.startswith("nistbench"):
            continue
        found.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}")
    return found


def test_only_the_resolver_imports_a_nistbench_module_by_name():
    found = [hit for module, path in MODULES.items() if module != RESOLVER for hit in _dynamic_imports(path)]
    assert not found, "a nistbench module imported by name outside the resolver:\n" + "\n".join(found)
    assert _dynamic_imports(MODULES[RESOLVER]), "the resolver imports the method modules by name"


def test_no_module_is_over_700_lines():
    long = {m: n for m, p in MODULES.items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines (split them by concern): " + \
        ", ".join(f"{m} ({n})" for m, n in sorted(long.items()))
