"""Saved estimators as data: ``Estimator.save`` writes a fitted estimator as one JSON document and numpy arrays,
``Estimator.load`` rebuilds it from them with this package's code. Nothing a file holds is ever run.

The file (``MODEL_SUFFIX``, ``.nbm``) is a zip archive of

* ``estimator.json``: ``{"magic": "nistbench-estimator", "format": 2, "nistbench": "<version>", "method": "Pred",
  "params": {...}, "fitted": {...}}``: the method's registered name, its constructor parameters
  (``get_params()``) and every fitted attribute (the attributes ending in ``_``), as the values below;
* ``arrays/<n>.npy``: the numpy arrays the document refers to by number (a torch tensor, e.g. of the learned
  baselines' ``model_state_``, is stored as the numpy array of its values), read with ``allow_pickle=False``.

A value is JSON as it is (a string, an integer, a boolean, null, a finite float, a list, an object whose keys are
strings not starting with ``__``), or a tagged object for what JSON has no word for:

    {"__float__": "inf" | "-inf" | "nan"}      {"__tuple__": [v, ...]}      {"__dict__": [[key, v], ...]}
    {"__array__": n}      {"__scalar__": n} (a numpy scalar: a 0-d array)      {"__tensor__": n}
    {"__object__": "<type>", "id": k, "params": {...}, "fitted": {...}}   or   {..., "fields": {...}}
    {"__ref__": k} (object k again: what the estimator shared, the loaded one shares)

``<type>`` is one of ``types()``: an explicit allow-list of the nistbench and scikit-learn classes the code knows how
to rebuild. A class with parameters is rebuilt by calling it with the file's parameters, then given its fitted
attributes; a plain holder (``fields``) is a bare instance given exactly its fields.

Contracts:

* ``load`` of what ``dumps(est)`` wrote is an estimator of the same class with the same parameters and fitted
  attributes: arrays and tensors with the same dtype, shape and bits, floats exact (JSON holds their shortest
  repr), tuples still tuples, shared objects still shared. So it predicts, tracks online and fine-tunes as ``est`` does.
* Loading runs no code the file names: it reads JSON and ``.npy`` arrays (never a pickle: an object array is
  refused), builds only the registered estimator classes and ``types()``, each through its own constructor, and
  sets fitted attributes only under names ending in ``_`` that are not the class's own (no property, no method).
  The estimator's parameters are checked as ``fit`` checks them.
* Every file ``load`` refuses is one ``EstimatorError`` line naming it: missing, not a saved estimator, truncated or
  damaged, a pickle of an older nistbench (no longer read: they can run code; the line says how to refit), a newer
  format, an unknown method, type or parameter, a malformed value. A file from another nistbench version loads
  with a ``logging`` warning.
* ``dumps`` refuses, with the attribute's name, what it cannot write as data (a method keeping something else in a
  fitted attribute is a bug to fix there), and writes the same bytes for the same estimator.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import json
import logging
import math
import pickletools
import sys
import zipfile
import zlib
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator

from nistbench import __version__
from nistbench.estimation.errors import EstimatorError
from nistbench.estimation.registry import REGISTRY, methods

SAVE_FORMAT = 2  # the layout of a saved estimator's file (1: a pickle, no longer read; 2: this module's)
MODEL_SUFFIX = ".nbm"  # the file name ending of a saved estimator

MAGIC = "nistbench-estimator"
DOCUMENT = "estimator.json"
PICKLE_MAGIC = "nistbench-estimator/1"  # format 1: a pickle of the estimator, no longer read
ARRAY_KINDS = "biufcU"  # numpy dtype kinds an array may have: bool, integers, floats, complex, text
MAX_MEMBER_BYTES = 1 << 30  # a member (the document, one array) holds at most 1 GiB once decompressed
_DATE = (1980, 1, 1, 0, 0, 0)  # every member's zip timestamp: the same estimator gives the same bytes
log = logging.getLogger(__name__)


class Refused(Exception):
    """A file that does not load, with the one line saying why."""


@dataclass(frozen=True)
class Kind:
    """How a class in ``types()`` is written and rebuilt: ``fields`` None: its constructor parameters (scikit-learn's
    ``get_params``, or the ``__init__`` arguments it stores under their names) and fitted attributes (ending in
    ``_``); otherwise a plain holder of exactly these attributes."""

    cls: type
    fields: tuple[str, ...] | None = None


@cache
def types() -> dict[str, Kind]:
    """The allow-list: every class but the registered estimators that a saved estimator may hold, by its name in
    the file."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    from nistbench.estimation.encoders import NumpyMLP, Standardizer
    from nistbench.estimation.observation import Gaussian1D, GMMObservationModel
    from nistbench.estimation.predicates import PredicateClassifiers

    return {"nistbench.PredicateClassifiers": Kind(PredicateClassifiers),
            "nistbench.GMMObservationModel": Kind(GMMObservationModel),
            "nistbench.Gaussian1D": Kind(Gaussian1D, ("log_w", "mu", "var")),
            "nistbench.NumpyMLP": Kind(NumpyMLP, ("layers", "relu")),
            "nistbench.Standardizer": Kind(Standardizer, ("mean", "scale")),
            "sklearn.Pipeline": Kind(Pipeline),
            "sklearn.StandardScaler": Kind(StandardScaler),
            "sklearn.LogisticRegression": Kind(LogisticRegression)}


def _parameter_names(cls: type) -> list[str]:
    if issubclass(cls, BaseEstimator):
        return cls._get_param_names()
    return [p.name for p in inspect.signature(cls).parameters.values()
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


def _is_fitted_name(cls: type, name: Any) -> bool:
    """A name a fitted attribute may have: an identifier ending in ``_``, not private, not the class's own."""
    return isinstance(name, str) and name.isidentifier() and name.endswith("_") and not name.startswith("_") \
        and not hasattr(cls, name)


# --- writing ----------------------------------------------------------------------------------------------------

class _Writer:
    def __init__(self) -> None:
        self.arrays: list[np.ndarray] = []
        self.ids: dict[int, int] = {}
        self.kept: list = []  # the objects given an id stay alive, so their ids are not reused while writing
        self.names = {kind.cls: name for name, kind in types().items()}

    def document(self, est: BaseEstimator) -> dict:
        if REGISTRY.get(est.name) is not type(est):
            raise EstimatorError(f"cannot save a {type(est).__name__}: it is not a registered method "
                                 f"(nistbench.estimation.registry.register)")
        params, fitted = self._state(est, est.name)
        return {"magic": MAGIC, "format": SAVE_FORMAT, "nistbench": __version__, "method": est.name,
                "params": params, "fitted": fitted}

    def _state(self, obj, where: str) -> tuple[dict, dict]:
        names = _parameter_names(type(obj))
        other = [k for k in vars(obj) if k not in names and not _is_fitted_name(type(obj), k)]
        if other:
            raise EstimatorError(f"cannot save {where}: attribute {other[0]!r} is neither a parameter nor fitted "
                                 f"(a name ending in '_')")
        params = {n: self.value(getattr(obj, n), f"{where}.{n}") for n in names}
        fitted = {k: self.value(v, f"{where}.{k}") for k, v in vars(obj).items() if k not in names}
        return params, fitted

    def _array(self, a: np.ndarray, where: str) -> int:
        if a.dtype.kind not in ARRAY_KINDS or a.dtype.fields is not None:
            raise EstimatorError(f"cannot save {where}: an array of dtype {a.dtype} is not data this format holds")
        self.arrays.append(a)
        return len(self.arrays) - 1

    def value(self, v, where: str):
        if v is None or type(v) in (bool, str):  # not their subclasses (np.str_ is one: a scalar below)
            return v
        if isinstance(v, np.ndarray):
            return {"__array__": self._array(v, where)}
        if isinstance(v, np.generic):  # before float: np.float64 is one
            return {"__scalar__": self._array(np.asarray(v), where)}
        if type(v) is int:
            return v
        if type(v) is float:
            return v if math.isfinite(v) else {"__float__": repr(v)}
        if type(v) is tuple:
            return {"__tuple__": [self.value(x, f"{where}[{i}]") for i, x in enumerate(v)]}
        if type(v) is list:
            return [self.value(x, f"{where}[{i}]") for i, x in enumerate(v)]
        if type(v) is dict:
            if all(isinstance(k, str) and not k.startswith("__") for k in v):
                return {k: self.value(x, f"{where}[{k!r}]") for k, x in v.items()}
            return {"__dict__": [[self.value(k, f"{where} key {k!r}"), self.value(x, f"{where}[{k!r}]")]
                                 for k, x in v.items()]}
        torch = sys.modules.get("torch")
        if torch is not None and type(v) is torch.Tensor:
            return {"__tensor__": self._array(v.detach().cpu().numpy(), where)}
        name = self.names.get(type(v))
        if name is None:
            raise EstimatorError(f"cannot save {where}: a {type(v).__module__}.{type(v).__qualname__} is not data "
                                 f"this format holds (nistbench.estimation.persist.types)")
        if id(v) in self.ids:
            return {"__ref__": self.ids[id(v)]}
        self.ids[id(v)] = k = len(self.ids)
        self.kept.append(v)
        fields = types()[name].fields
        if fields is not None:
            extra = sorted(set(vars(v)) - set(fields))
            if extra:
                raise EstimatorError(f"cannot save {where}: a {name} has attribute {extra[0]!r} besides its fields")
            return {"__object__": name, "id": k, "fields": {f: self.value(getattr(v, f), f"{where}.{f}")
                                                            for f in fields}}
        params, fitted = self._state(v, where)
        return {"__object__": name, "id": k, "params": params, "fitted": fitted}


def _member(path: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(path, date_time=_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    return info


def dumps(est: BaseEstimator) -> bytes:
    """The bytes of the saved ``est``."""
    writer = _Writer()
    doc = writer.document(est)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr(_member(DOCUMENT), json.dumps(doc, indent=1, allow_nan=False))
        for n, a in enumerate(writer.arrays):
            with zf.open(_member(f"arrays/{n}.npy"), "w") as f:
                np.lib.format.write_array(f, a, allow_pickle=False)
    return buf.getvalue()


# --- reading ----------------------------------------------------------------------------------------------------

_TAGS = {"__float__", "__tuple__", "__dict__", "__array__", "__scalar__", "__tensor__", "__ref__"}


class _Reader:
    def __init__(self, zf: zipfile.ZipFile) -> None:
        self.zf = zf
        self.members = set(zf.namelist())
        self.objects: dict[int, Any] = {}

    def _array(self, n, where: str) -> np.ndarray:
        """Array ``n``: its header is read first and must declare exactly the bytes the member holds (so a
        crafted header cannot make the reader allocate more than the file has), then its data."""
        name = f"arrays/{n}.npy"
        if type(n) is not int or name not in self.members:
            raise Refused(f"{where} refers to array {n!r}, which the file does not hold")
        size = member_size(self.zf, name)
        with self.zf.open(name) as f:
            version = np.lib.format.read_magic(f)
            read_header = {(1, 0): np.lib.format.read_array_header_1_0,
                           (2, 0): np.lib.format.read_array_header_2_0}.get(version)
            if read_header is None:
                raise Refused(f"{where}: array {n} is in .npy version {version}, which this format does not use")
            shape, fortran, dtype = read_header(f)
            if dtype.kind not in ARRAY_KINDS or dtype.fields is not None or dtype.hasobject:
                raise Refused(f"{where}: an array of dtype {dtype} is not data this format holds")
            nbytes = math.prod(shape) * dtype.itemsize
            if nbytes != size - f.tell():
                raise Refused(f"{where}: array {n} declares shape {shape} of {dtype} ({nbytes} bytes) but holds "
                              f"{size - f.tell()} bytes")
            data = f.read(nbytes)
        if len(data) != nbytes:
            raise Refused(f"{where}: array {n} ends after {len(data)} of its {nbytes} bytes")
        flat = np.frombuffer(data, dtype=dtype, count=math.prod(shape))
        a = flat.reshape(shape[::-1]).T if fortran else flat.reshape(shape)
        return a.copy(order="K")  # writeable, in the layout it was saved in

    def value(self, v, where: str):
        if v is None or isinstance(v, (bool, int, float, str)):
            return v
        if isinstance(v, list):
            return [self.value(x, f"{where}[{i}]") for i, x in enumerate(v)]
        if not isinstance(v, dict):  # pragma: no cover - JSON has nothing else
            raise Refused(f"{where}: unexpected {type(v).__name__}")
        tags = [k for k in v if k.startswith("__")]
        if not tags:
            return {k: self.value(x, f"{where}[{k!r}]") for k, x in v.items()}
        tag = tags[0]
        if tag == "__object__":
            return self._object(v, where)
        if tag not in _TAGS or len(v) != 1:
            raise Refused(f"{where}: unknown tagged value {sorted(v)}")
        x = v[tag]
        if tag == "__float__":
            if x not in ("inf", "-inf", "nan"):
                raise Refused(f"{where}: {x!r} is not a float")
            return float(x)
        if tag == "__tuple__":
            if not isinstance(x, list):
                raise Refused(f"{where}: a tuple that is not a list")
            return tuple(self.value(e, f"{where}[{i}]") for i, e in enumerate(x))
        if tag == "__dict__":
            if not isinstance(x, list) or not all(isinstance(p, list) and len(p) == 2 for p in x):
                raise Refused(f"{where}: a dict that is not a list of [key, value] pairs")
            out = {}
            for key, value in x:
                k = self.value(key, f"{where} key")
                try:
                    hash(k)
                except TypeError:
                    raise Refused(f"{where}: a key {k!r} that cannot be a dict's") from None
                out[k] = self.value(value, f"{where}[{k!r}]")
            return out
        if tag == "__array__":
            return self._array(x, where)
        if tag == "__scalar__":
            a = self._array(x, where)
            if a.ndim:
                raise Refused(f"{where}: a scalar of shape {a.shape}")
            return a[()]
        if tag == "__tensor__":
            from nistbench.estimation.encoders import torch_module

            return torch_module().from_numpy(self._array(x, where))
        if type(x) is not int or x not in self.objects:  # __ref__
            raise Refused(f"{where} refers to object {x!r}, which is not defined before it")
        return self.objects[x]

    def _object(self, v: dict, where: str):
        name, k = v.get("__object__"), v.get("id")
        kind = types().get(name) if isinstance(name, str) else None
        if kind is None:
            raise Refused(f"{where} names type {name!r}, which this nistbench does not rebuild (it rebuilds "
                          f"{', '.join(types())})")
        if type(k) is not int or k in self.objects:
            raise Refused(f"{where}: a {name} with a missing or repeated id {k!r}")
        if kind.fields is not None:
            fields = v.get("fields")
            if set(v) != {"__object__", "id", "fields"} or not isinstance(fields, dict) or \
                    set(fields) != set(kind.fields):
                raise Refused(f"{where}: a {name} must have exactly the fields {', '.join(kind.fields)}")
            obj = kind.cls.__new__(kind.cls)
            for f in kind.fields:
                vars(obj)[f] = self.value(fields[f], f"{where}.{f}")
        else:
            if set(v) != {"__object__", "id", "params", "fitted"}:
                raise Refused(f"{where}: a {name} must have params and fitted")
            obj = self.build(kind.cls, v["params"], v["fitted"], where)
        self.objects[k] = obj
        return obj

    def build(self, cls: type, params, fitted, where: str):
        """An instance of ``cls`` from its constructor parameters and fitted attributes."""
        if not isinstance(params, dict) or not isinstance(fitted, dict):
            raise Refused(f"{where}: params and fitted must be JSON objects")
        allowed = _parameter_names(cls)
        unknown = [p for p in params if p not in allowed]
        if unknown:
            raise Refused(f"{where}: {cls.__name__} has no parameter {unknown[0]!r}")
        values = {p: self.value(x, f"{where}.{p}") for p, x in params.items()}
        try:
            obj = cls(**values)
        except (TypeError, ValueError) as exc:
            raise Refused(f"{where}: {cls.__name__}({', '.join(values)}) refused its parameters: "
                          f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        for name, x in fitted.items():
            if not _is_fitted_name(cls, name):
                raise Refused(f"{where}: {name!r} cannot be a fitted attribute of {cls.__name__}")
            vars(obj)[name] = self.value(x, f"{where}.{name}")
        return obj


def _old_pickle_method(head: bytes) -> str | None:
    """The method a format-1 file (a pickle of {"magic", "format", "version", "method", "estimator"}) names, read
    from its first opcodes by ``pickletools`` (which parses, never runs): None where it does not say."""
    strings: list[str] = []
    with contextlib.suppress(ValueError):  # a truncated head or junk: whatever was read before it
        for op, arg, _ in pickletools.genops(io.BytesIO(head)):
            if isinstance(arg, str):
                strings.append(arg)
            if len(strings) > 16 or op.name in ("GLOBAL", "STACK_GLOBAL", "REDUCE", "BUILD"):
                break
    if "method" in strings[:-1]:
        method = strings[strings.index("method") + 1]
        return method if method in REGISTRY else None
    return None


def _refit_hint(method: str | None) -> str:
    return f"`nistbench fit DATASET --method {method or 'METHOD'}`"


def load(path: Path) -> BaseEstimator:
    """The estimator saved at ``path`` (``Estimator.load``)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except FileNotFoundError:
        raise EstimatorError("saved estimator not found", path=path) from None
    except OSError as exc:
        raise EstimatorError(f"cannot read the saved estimator ({exc.strerror or type(exc).__name__})",
                             path=path) from None
    if head[:1] == b"\x80":  # pickle protocol 2 or later
        methods()
        if PICKLE_MAGIC.encode() in head:
            raise EstimatorError(f"a pickled estimator from an older nistbench; pickles are not loaded (they can "
                                 f"run code): refit it with {_refit_hint(_old_pickle_method(head))}", path=path)
        raise EstimatorError("a pickle, not a saved nistbench estimator; pickles are not loaded (they can run code)",
                             path=path)
    if not head.startswith(b"PK\x03\x04"):
        raise EstimatorError("not a saved nistbench estimator", path=path)
    try:
        with zipfile.ZipFile(path) as zf:
            return _read(zf, path)
    except Refused as exc:
        raise EstimatorError(str(exc), path=path) from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError, RecursionError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise EstimatorError(f"a truncated or damaged saved estimator ({reason}): save or fit it again",
                             path=path) from None


def member_size(zf: zipfile.ZipFile, name: str) -> int:
    """The decompressed size a member declares (zipfile reads no more than that), at most
    ``MAX_MEMBER_BYTES``."""
    size = zf.getinfo(name).file_size
    if size > MAX_MEMBER_BYTES:
        raise Refused(f"{name} declares {size} bytes decompressed, more than a saved estimator holds "
                      f"({MAX_MEMBER_BYTES >> 20} MiB)")
    return size


def _read(zf: zipfile.ZipFile, path: Path) -> BaseEstimator:
    if DOCUMENT not in zf.namelist():
        raise Refused(f"not a saved nistbench estimator (no {DOCUMENT})")
    member_size(zf, DOCUMENT)

    def constant(name: str):
        raise Refused(f"{DOCUMENT} holds {name}, which is not JSON")

    try:
        doc = json.loads(zf.read(DOCUMENT).decode(), parse_constant=constant)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise Refused(f"{DOCUMENT} is not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("magic") != MAGIC:
        raise Refused(f"not a saved nistbench estimator ({DOCUMENT} has no {MAGIC!r} magic)")
    fmt, version = doc.get("format"), doc.get("nistbench")
    if type(fmt) is not int or fmt > SAVE_FORMAT or fmt < 2:
        raise Refused(f"saved in format {fmt!r} by nistbench {version}; this nistbench ({__version__}) reads "
                      f"format {SAVE_FORMAT} at most: upgrade it")
    known = methods()
    method = doc.get("method")
    if not isinstance(method, str) or method not in REGISTRY:
        raise Refused(f"names method {method!r}, which this nistbench does not have; methods are "
                      f"{', '.join(known)}")
    if set(doc) != {"magic", "format", "nistbench", "method", "params", "fitted"}:
        raise Refused(f"{DOCUMENT} has fields {', '.join(sorted(doc))}; a saved estimator has magic, format, "
                      f"nistbench, method, params and fitted")
    if version != __version__:
        log.warning("%s: saved by nistbench %s, loaded by %s: refit it if its estimates look wrong", path, version,
                    __version__)
    est = _Reader(zf).build(REGISTRY[method], doc["params"], doc["fitted"], method)
    try:
        est._validate_params()
    except EstimatorError as exc:
        raise Refused(exc.message) from None
    return est
