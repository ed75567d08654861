"""Saved estimators as data (``nistbench.estimation.persist``): every registered method round-trips (the same
parameters and fitted attributes, checked by an independent deep comparison; the same beliefs offline and online;
fine-tuning from the loaded model gives what fine-tuning the original gives), awkward values keep their types,
and no file runs code: a crafted pickle (through ``load``, ``nistbench label --prelabel`` and ``nistbench
online``'s model loading), a file naming an unknown type, method, parameter or attribute, and a truncated file are
each refused with one line."""

from __future__ import annotations

import io
import json
import logging
import math
import os
import pickle
import zipfile

import numpy as np
import pytest
import torch

from nistbench import __version__
from nistbench.estimation.base import Estimator, EstimatorError
from nistbench.estimation.persist import DOCUMENT, MODEL_SUFFIX, SAVE_FORMAT
from nistbench.estimation.registry import REGISTRY, create, methods

METHODS = methods()
QUICK = {m: {"epochs": 1} for m in METHODS if "epochs" in REGISTRY[m]._get_param_names()}  # the learned baselines


@pytest.fixture(scope="module")
def fitted(estimation_split):
    _, train, val, _ = estimation_split
    return {m: create(m, target="truth_state", **QUICK.get(m, {})).fit(train, val) for m in METHODS}


def assert_same(a, b, where: str = "", pairs: dict | None = None) -> None:
    """``b`` is ``a`` rebuilt: the same types all the way down, arrays and tensors of the same dtype, shape and bits,
    floats equal to the bit (NaN too), dicts with the same keys in the same order, objects with the same
    attributes, and objects shared in ``a`` shared the same way in ``b`` (and only those)."""
    pairs = {} if pairs is None else pairs
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and not b.requires_grad, where
        assert a.numpy().tobytes() == b.numpy().tobytes(), where
    elif isinstance(a, (np.ndarray, np.generic)):
        assert a.dtype == b.dtype and np.shape(a) == np.shape(b), where
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), where
    elif isinstance(a, float):
        assert np.float64(a).tobytes() == np.float64(b).tobytes(), f"{where}: {a!r} != {b!r}"
    elif a is None or isinstance(a, (bool, int, str)):
        assert a == b, f"{where}: {a!r} != {b!r}"
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]", pairs)
    elif isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]", pairs)
    else:  # an object: the same one wherever a had the same one
        assert pairs.setdefault(("a", id(a)), id(b)) == id(b), f"{where}: sharing differs"
        assert pairs.setdefault(("b", id(b)), id(a)) == id(a), f"{where}: sharing differs"
        assert list(vars(a)) == list(vars(b)), where
        for k in vars(a):
            assert_same(vars(a)[k], vars(b)[k], f"{where}.{k}", pairs)


def rewrite(path, edit=None, *, drop=()):
    """The saved file at ``path`` with its document changed by ``edit(doc)`` and the members ``drop`` left out."""
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist() if n not in drop}
    doc = json.loads(members[DOCUMENT])
    if edit is not None:
        edit(doc)
    members[DOCUMENT] = json.dumps(doc).encode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)
    path.write_bytes(buf.getvalue())
    return path


def refused(path, match: str) -> str:
    with pytest.raises(EstimatorError, match=match) as info:
        Estimator.load(path)
    line = str(info.value)
    assert "\n" not in line and line.startswith(f"{path}: "), line
    return line


def trackers(est, run) -> np.ndarray:
    tracker = est.online()
    return np.array([tracker.step(r) for r in run.sort_values("frame").to_dict("records")])


# --- round trips ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", METHODS)
def test_every_method_round_trips_as_data(estimation_split, fitted, method, tmp_path):
    _, _, _, test = estimation_split
    est = fitted[method]
    path = est.save(tmp_path / f"{method}{MODEL_SUFFIX}")
    with zipfile.ZipFile(path) as zf:  # the format, read without nistbench: JSON and .npy arrays only
        doc = json.loads(zf.read(DOCUMENT))
        assert set(zf.namelist()) == {DOCUMENT} | {n for n in zf.namelist() if n.startswith("arrays/")}
    assert (doc["magic"], doc["format"], doc["nistbench"], doc["method"]) == \
        ("nistbench-estimator", SAVE_FORMAT, __version__, method)
    assert doc["params"]["target"] == "truth_state" and "states_" in doc["fitted"]
    with np.load(path, allow_pickle=False) as npz:  # numpy alone reads every array
        assert all(npz[n].dtype.kind in "biufcU" for n in npz.files if n != DOCUMENT)
    loaded = Estimator.load(path)
    assert type(loaded) is type(est) and loaded.get_params() == est.get_params()
    assert_same(vars(est), vars(loaded), method)
    assert loaded.save(tmp_path / "again.nbm").read_bytes() == path.read_bytes()  # the same bytes: deterministic
    for run_id in test.run_id.unique()[:2]:
        run = test[test.run_id == run_id]
        np.testing.assert_array_equal(loaded.predict_proba(run), est.predict_proba(run))
        np.testing.assert_array_equal(trackers(loaded, run), trackers(est, run))


@pytest.mark.parametrize("method", ["Pred", "State", "Filter"])
def test_a_loaded_model_fine_tunes_as_the_original_does(estimation_split, fitted, method, tmp_path):
    _, train, val, test = estimation_split
    est = fitted[method]
    loaded = Estimator.load(est.save(tmp_path / "m.nbm"))
    own = train[train.task == train.task.iloc[0]], val[val.task == val.task.iloc[0]]
    tuned, tuned_loaded = est.fine_tune(*own), loaded.fine_tune(*own)
    run = test[test.run_id == test.run_id.iloc[0]]
    np.testing.assert_array_equal(tuned_loaded.predict_proba(run), tuned.predict_proba(run))
    assert_same(vars(tuned), vars(Estimator.load(tuned_loaded.save(tmp_path / "t.nbm"))), method)


def test_awkward_values_keep_their_types_and_sharing(tmp_path):
    m = create("Manual").fit()
    shared = create("Manual")._domain().state_names
    m.odd_ = {  # what JSON has no word for, and what looks like the format's tags
        "floats": [math.inf, -math.inf, math.nan, -0.0, 0.1, 1e-310, 5e300],
        "ints": [0, -1, 2**70, True, False, None],
        "__tuple__": (1, (2, "x"), []), (3, 4): {"__ref__": 0}, 5: "int key", None: (),
        ("a",): {"__dict__": "a plain dict"},
        "numpy": [np.float32(0.1), np.int16(-3), np.bool_(True), np.str_("s"), np.float64("nan")],
        "arrays": [np.zeros((0, 3)), np.arange(6, dtype=np.uint8).reshape(2, 3).T, np.array(2.5),
                   np.array([True, False]), np.array(["ab", "c"]), np.array([1 + 2j]), np.full(3, -np.inf)],
        "tensors": [torch.arange(4, dtype=torch.float32).reshape(2, 2), torch.tensor([True]),
                    torch.zeros(0, dtype=torch.int64)],
        "shared": [shared, shared],
    }
    loaded = Estimator.load(m.save(tmp_path / "odd.nbm"))
    assert_same(vars(m), vars(loaded))
    assert loaded.odd_["arrays"][1].flags.writeable and not loaded.odd_["arrays"][1].flags.c_contiguous


def test_save_refuses_what_it_cannot_write_as_data(tmp_path):
    m = create("Manual").fit()
    m.odd_ = {"f": lambda x: x}
    with pytest.raises(EstimatorError, match=r"cannot save Manual.odd_\['f'\]: a .*function is not data"):
        m.save(tmp_path / "m.nbm")
    m.odd_ = np.array([object()])
    with pytest.raises(EstimatorError, match="an array of dtype object is not data"):
        m.save(tmp_path / "m.nbm")
    del m.odd_
    m.cache = 1  # neither a parameter nor fitted
    with pytest.raises(EstimatorError, match="attribute 'cache' is neither a parameter nor fitted"):
        m.save(tmp_path / "m.nbm")
    assert not (tmp_path / "m.nbm").exists()


# --- no code from a file ------------------------------------------------------------------------------------------

class RunsCode:
    """Unpickling this runs a shell command (what a crafted model file could do)."""

    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def crafted_pickle(tmp_path, name: str = "Pred.pkl"):
    marker = tmp_path / "ran"
    path = tmp_path / name
    path.write_bytes(pickle.dumps({"magic": "nistbench-estimator/1", "format": 1, "version": __version__,
                                   "method": "Pred", "estimator": RunsCode(marker)}))
    return path, marker


def test_a_crafted_pickle_is_refused_without_running_it(tmp_path):
    path, marker = crafted_pickle(tmp_path)
    line = refused(path, "a pickled estimator from an older nistbench; pickles are not loaded")
    assert line == (f"{path}: a pickled estimator from an older nistbench; pickles are not loaded (they can run "
                    f"code): refit it with `nistbench fit DATASET --method Pred`")
    assert not marker.exists()
    old = tmp_path / "manual.pkl"  # a genuine format-1 file
    old.write_bytes(pickle.dumps({"magic": "nistbench-estimator/1", "format": 1, "version": "0.0.1",
                                  "method": "Manual", "estimator": create("Manual").fit()}))
    refused(old, r"refit it with `nistbench fit DATASET --method Manual`")
    other = tmp_path / "other.pkl"
    other.write_bytes(pickle.dumps(RunsCode(marker)))
    refused(other, r"a pickle, not a saved nistbench estimator; pickles are not loaded \(they can run code\)$")
    assert not marker.exists()
    pickle.loads(path.read_bytes())  # the file is live: unpickled, it does run its command
    assert marker.exists()


def test_the_labeler_and_the_online_trials_refuse_a_crafted_pickle(tmp_path, domain):
    from nistbench.labeler.app import Labeler
    from nistbench.labels.labelset import LabelSet
    from nistbench.online.experiment import run_one

    path, marker = crafted_pickle(tmp_path)
    with pytest.raises(EstimatorError, match="pickles are not loaded"):
        Labeler(None, LabelSet(tmp_path / "bob"), domain, None, run_ids=["r"], prelabel=str(path))
    trial = {"model": str(path), "model_key": "crafted", "task": "usb", "seed": 0, "method": "Pred",
             "run_id": "usb-pred-00", "k": 0, "key": "k"}
    with pytest.raises(EstimatorError, match="pickles are not loaded"):
        run_one(None, str(tmp_path / "out"), trial, {}, 1.0, 2)
    assert not marker.exists()


def test_a_file_naming_an_unknown_type_method_parameter_or_attribute_is_refused(fitted, tmp_path):
    path = fitted["Pred"].save(tmp_path / "pred.nbm")
    text = path.read_bytes()

    def edit(name, change):
        p = tmp_path / name
        p.write_bytes(text)
        return rewrite(p, change)

    def retype(doc):
        doc["fitted"]["observation_"]["__object__"] = "subprocess.Popen"

    refused(edit("type.nbm", retype), r"Pred.observation_ names type 'subprocess.Popen', which this nistbench "
                                      r"does not rebuild \(it rebuilds nistbench.PredicateClassifiers")
    refused(edit("method.nbm", lambda d: d.update(method="Kalman")),
            "names method 'Kalman', which this nistbench does not have; methods are Pred, State")
    refused(edit("param.nbm", lambda d: d["params"].update(command="echo")), "Pred has no parameter 'command'")
    refused(edit("value.nbm", lambda d: d["params"].update(C=-1.0)), r"Pred: C=-1.0 is not allowed")
    refused(edit("attr.nbm", lambda d: d["fitted"].update(predict_proba=1)),
            "'predict_proba' cannot be a fitted attribute of Pred")
    refused(edit("prop.nbm", lambda d: d["fitted"].update(predicate_names_=[])),
            "'predicate_names_' cannot be a fitted attribute of Pred")
    refused(edit("dunder.nbm", lambda d: d["fitted"].update(__class__={"__tuple__": []})),
            "'__class__' cannot be a fitted attribute")
    refused(edit("tag.nbm", lambda d: d["fitted"].update(x_={"__eval__": "1"})), r"unknown tagged value")
    refused(edit("ref.nbm", lambda d: d["fitted"].update(x_={"__ref__": 10**6})),
            "refers to object 1000000, which is not defined before it")
    refused(edit("magic.nbm", lambda d: d.update(magic="other")), "not a saved nistbench estimator")
    (tmp_path / "nan.nbm").write_bytes(text)
    refused(with_bare_nan(tmp_path / "nan.nbm"), "estimator.json holds NaN, which is not JSON")


def with_bare_nan(path):
    """The saved file with a bare NaN token (not JSON) in its document."""
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    members[DOCUMENT] = members[DOCUMENT].replace(b'"magic"', b'"x": NaN, "magic"', 1)
    with zipfile.ZipFile(path, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)
    return path


def test_a_truncated_or_damaged_file_is_one_line(fitted, tmp_path):
    path = fitted["State"].save(tmp_path / "state.nbm")
    data = path.read_bytes()
    for n in (len(data) // 2, len(data) - 10, 30, 4, 2):
        cut = tmp_path / f"cut{n}.nbm"
        cut.write_bytes(data[:n])
        refused(cut, "a truncated or damaged saved estimator .*: save or fit it again$" if n > 2
                else "not a saved nistbench estimator$")
    with zipfile.ZipFile(path) as zf:
        first = next(n for n in zf.namelist() if n.startswith("arrays/"))
    refused(rewrite(tmp_path / "state.nbm", drop=(first,)), r"refers to array \d+, which the file does not hold")
    (tmp_path / "empty.nbm").write_bytes(b"")
    refused(tmp_path / "empty.nbm", "not a saved nistbench estimator$")
    refused(tmp_path / "missing.nbm", "saved estimator not found")


def test_load_refuses_a_newer_format_and_warns_on_another_version(tmp_path, caplog):
    path = create("Manual").fit().save(tmp_path / "m.nbm")
    with caplog.at_level(logging.WARNING, logger="nistbench"):
        assert isinstance(Estimator.load(path), REGISTRY["Manual"])
    assert not caplog.records
    new = rewrite(tmp_path / "m.nbm", lambda d: d.update(format=SAVE_FORMAT + 1, nistbench="99.0"))
    refused(new, rf"saved in format {SAVE_FORMAT + 1} by nistbench 99.0; this nistbench \({__version__}\) reads "
                 rf"format {SAVE_FORMAT} at most: upgrade it")
    old = rewrite(create("Manual").fit().save(tmp_path / "o.nbm"), lambda d: d.update(nistbench="0.0.1"))
    with caplog.at_level(logging.WARNING, logger="nistbench"):
        assert isinstance(Estimator.load(old), REGISTRY["Manual"])
    assert "saved by nistbench 0.0.1, loaded by" in caplog.text


def test_a_crafted_array_header_or_member_size_cannot_exhaust_memory(fitted, tmp_path):
    """An array whose header declares 80 TB over a few bytes of data, and a document declaring 2 GiB once
    decompressed, are refused before anything that large is allocated."""
    import struct
    import time

    path = fitted["State"].save(tmp_path / "state.nbm")
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    first = next(n for n in members if n.startswith("arrays/"))
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False,
                                                 "shape": (10 ** 9, 10 ** 4)})
    members[first] = header.getvalue() + b"\0" * 64  # the header writer writes the magic too
    crafted = tmp_path / "huge-array.nbm"
    with zipfile.ZipFile(crafted, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)
    t0 = time.perf_counter()
    refused(crafted, r"declares shape \(1000000000, 10000\) of float64 \(80000000000000 bytes\) but holds 64 bytes")
    assert time.perf_counter() - t0 < 30

    data = bytearray(path.read_bytes())
    at = data.find(b"PK\x01\x02")  # the central directory: find the document's entry
    while at >= 0:
        name_len = struct.unpack_from("<H", data, at + 28)[0]
        if data[at + 46:at + 46 + name_len] == DOCUMENT.encode():
            struct.pack_into("<I", data, at + 24, 2 ** 31)  # its uncompressed size
            break
        at = data.find(b"PK\x01\x02", at + 4)
    assert at >= 0
    big = tmp_path / "big-document.nbm"
    big.write_bytes(bytes(data))
    refused(big, "estimator.json declares 2147483648 bytes decompressed, more than a saved estimator holds")
