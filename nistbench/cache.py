"""Content-keyed artifacts: one key recipe, the digest of the code that makes an artifact, and the in-process memo
of pure computations.

Every cached artifact (a run's frames, a run's embeddings, an eval cell, an online model or trial) is named by

    key = H(kind, inputs' content keys, parameters, code_digest(producer))

where ``H`` is :func:`key` and ``code_digest(producer)`` hashes the source of the module that makes the artifact
and of every ``nistbench`` module it imports, directly or inside a function, plus the package's data files
(domains, bundled weights). A change to any code an artifact depends on therefore renames it: there is no
version constant to bump by hand. Files are written through :mod:`nistbench.atomic`.

:func:`key` hashes its parts by type, so equal keys mean equal content *and* structure: an array's dtype and
shape are part of its key (the same bytes as (2, 3) float64 and as (3, 2) float64 differ), a mapping's items are
sorted, a float is its exact ``repr``.

:class:`Memo` keeps results of pure functions (fits that depend only on their parameters and data) for reuse in
one process, e.g. Pred and its ablations fit the same predicate classifiers in a benchmark fold. It hands out a
deep copy on every call, so no two callers ever share a mutable object and mutating one result cannot change
another or a later one.
"""

from __future__ import annotations

import ast
import copy
import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Mapping
from functools import cache
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

PACKAGE = Path(__file__).resolve().parent
DATA_SUFFIXES = (".yaml", ".yml", ".json", ".pt")
T = TypeVar("T")


# --- the key recipe ----------------------------------------------------------------------------------------------

def _feed(h, obj: Any) -> None:
    """Hash ``obj`` into ``h`` with a type tag, so values of different types or shapes never collide."""
    import pandas as pd

    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            h.update(b"O" + repr(obj.shape).encode())
            for item in obj.reshape(-1):
                _feed(h, item)
        else:
            a = np.ascontiguousarray(obj)
            h.update(b"A" + a.dtype.str.encode() + repr(a.shape).encode() + b":")
            h.update(a.tobytes())
    elif isinstance(obj, (pd.DataFrame, pd.Series)):
        frame = obj.to_frame() if isinstance(obj, pd.Series) else obj
        h.update(b"D" + repr([(str(c), str(t)) for c, t in frame.dtypes.items()]).encode())
        h.update(pd.util.hash_pandas_object(frame, index=False).to_numpy().tobytes())
    elif isinstance(obj, (bytes, bytearray, memoryview)):
        b = bytes(obj)
        h.update(b"B" + str(len(b)).encode() + b":" + b)
    elif isinstance(obj, str):
        b = obj.encode()
        h.update(b"S" + str(len(b)).encode() + b":" + b)
    elif isinstance(obj, Mapping):
        items = sorted(((str(k), v) for k, v in obj.items()), key=lambda kv: kv[0])
        h.update(b"M" + str(len(items)).encode() + b":")
        for k, v in items:
            _feed(h, k)
            _feed(h, v)
    elif isinstance(obj, (list, tuple)):
        h.update(b"L" + str(len(obj)).encode() + b":")
        for item in obj:
            _feed(h, item)
    elif obj is None or isinstance(obj, (bool, int, float, np.generic)):
        value = obj.item() if isinstance(obj, np.generic) else obj
        h.update(b"V" + type(value).__name__.encode() + b":" + repr(value).encode() + b";")
    elif isinstance(obj, Path):
        _feed(h, ("path", str(obj)))
    else:
        raise TypeError(f"cannot key a {type(obj).__name__}: pass its content (arrays, tables, plain values)")


def key(*parts: Any, length: int = 16) -> str:
    """The content key of ``parts`` (arrays, tables, bytes, strings, numbers, and mappings/sequences of them):
    ``length`` hex digits of a BLAKE2b hash."""
    h = hashlib.blake2b(digest_size=32)
    _feed(h, list(parts))
    return h.hexdigest()[:length]


# --- the code an artifact depends on -----------------------------------------------------------------------------

def _module_path(name: str) -> Path | None:
    parts = name.split(".")[1:]
    if not parts:
        return PACKAGE / "__init__.py"
    rel = Path(*parts)
    for candidate in (PACKAGE / rel.with_suffix(".py"), PACKAGE / rel / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


@cache
def _imports(path: Path) -> tuple[str, ...]:
    """The ``nistbench`` modules a source file imports anywhere in it (top level or inside functions; not under
    ``if TYPE_CHECKING:``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = ".".join(("nistbench",) + path.relative_to(PACKAGE).parent.parts)
    names: list[str] = []
    typing_only = {id(n) for block in ast.walk(tree) if isinstance(block, ast.If) and _is_type_checking(block.test)
                   for stmt in block.body for n in ast.walk(stmt)}  # annotations only: never run
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            names.append(module)
            names += [f"{module}.{a.name}" for a in node.names]  # `from pkg import module`
    return tuple(n for n in names if n == "nistbench" or n.startswith("nistbench."))


def module_closure(*modules: str) -> list[Path]:
    """The source files of ``modules`` and of every ``nistbench`` module they import, transitively, with the
    ``__init__.py`` of each package on the way."""
    seen: set[Path] = set()
    todo = list(modules)
    while todo:
        name = todo.pop()
        parts = name.split(".")
        for i in range(1, len(parts) + 1):  # importing a.b.c runs a/__init__ and a/b/__init__
            path = _module_path(".".join(parts[:i]))
            if path is not None and path not in seen:
                seen.add(path)
                todo += _imports(path)
        if _module_path(name) is None and name in modules:
            raise ValueError(f"no module {name!r} in the nistbench package")
    return sorted(seen)


def data_files() -> list[Path]:
    """The package's data files (domains, bundled weights): every artifact depends on them."""
    return sorted(p for p in PACKAGE.rglob("*") if p.suffix in DATA_SUFFIXES and "__pycache__" not in p.parts)


def code_digest(*modules: str) -> str:
    """The digest of the code that makes an artifact: the sources of ``modules`` (e.g.
    ``"nistbench.dataset.frames"``) and of everything they import from ``nistbench``, and the package data."""
    h = hashlib.blake2b(digest_size=32)
    for path in module_closure(*modules) + data_files():
        _feed(h, (str(path.relative_to(PACKAGE)), path.read_bytes()))
    return h.hexdigest()[:16]


# --- the in-process memo -----------------------------------------------------------------------------------------

class Memo:
    """A bounded, least-recently-used memo of a pure computation's results, handing out deep copies.

    ``memo(key, compute)`` returns a deep copy of ``compute()``'s result, computing it once per key (until it is
    evicted). The key must hold everything the result depends on (see :func:`key`)."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"a memo holds at least 1 entry, not {size}")
        self.size = size
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def __call__(self, key: Hashable, compute: Callable[[], T]) -> T:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                self.hits += 1
                return copy.deepcopy(self._items[key])
        value = compute()
        with self._lock:
            self.misses += 1
            self._items[key] = copy.deepcopy(value)
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self.hits = self.misses = 0
