"""The keyed-artifact store: the key recipe, the code digests, the memo's isolation, the atomic writer, and that
fitted estimators share no mutable state."""

from __future__ import annotations

import hashlib
import os
import stat

import numpy as np
import pandas as pd
import pytest

from nistbench import cache
from nistbench.atomic import atomic_file, write_atomic, write_parquet_atomic


def test_keys_see_dtype_shape_type_and_order_of_sequences_but_not_of_mappings():
    a = np.arange(6, dtype=np.float64)
    assert cache.key(a) == cache.key(a.copy())
    assert cache.key(a.reshape(2, 3)) != cache.key(a.reshape(3, 2))  # same bytes, another shape
    assert cache.key(a) != cache.key(a.view(np.int64))  # same bytes, another dtype
    assert cache.key(a.reshape(2, 3).T) == cache.key(np.ascontiguousarray(a.reshape(2, 3).T))
    assert cache.key(1) != cache.key(1.0) != cache.key("1") != cache.key(True)
    assert cache.key("ab", "c") != cache.key("a", "bc")  # parts are length-prefixed
    assert cache.key([1, 2]) != cache.key([2, 1])
    assert cache.key({"x": 1, "y": 2}) == cache.key({"y": 2, "x": 1})
    assert cache.key(0.1 + 0.2) != cache.key(0.3)  # floats by their exact value
    df = pd.DataFrame({"a": [1, 2], "b": ["x", "y"]})
    assert cache.key(df) == cache.key(df.copy()) != cache.key(df.astype({"a": float}))
    assert len(cache.key(a)) == 16 and len(cache.key(a, length=24)) == 24
    with pytest.raises(TypeError, match="cannot key a object"):
        cache.key(object())


def test_a_key_is_a_hash_of_the_documented_encoding():
    """An independent encoding of one simple case: the key is BLAKE2b-256 of the tagged parts."""
    x = np.array([1.5, -2.0])
    h = hashlib.blake2b(digest_size=32)
    h.update(b"L2:")  # the parts, as a list of two
    h.update(b"A" + x.dtype.str.encode() + b"(2,):" + x.tobytes())
    h.update(b"S3:abc")
    assert cache.key(x, "abc") == h.hexdigest()[:16]


def test_the_code_digest_follows_imports_into_functions(tmp_path, monkeypatch):
    pkg = tmp_path / "nistbench"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "a.py").write_text("def f():\n    from nistbench.sub import b\n    return b\n")
    (pkg / "sub" / "b.py").write_text("from . import c\n")
    (pkg / "sub" / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from nistbench import other\nX = 1\n")
    (pkg / "other.py").write_text("Y = 1\n")
    (pkg / "weights.pt").write_bytes(b"w")
    monkeypatch.setattr(cache, "PACKAGE", pkg)
    cache._imports.cache_clear()
    try:
        closure = {str(p.relative_to(pkg)) for p in cache.module_closure("nistbench.sub.a")}
        assert closure == {"__init__.py", "sub/__init__.py", "sub/a.py", "sub/b.py", "sub/c.py"}
        before = cache.code_digest("nistbench.sub.a")
        (pkg / "other.py").write_text("Y = 2\n")  # not imported: the digest stays
        assert cache.code_digest("nistbench.sub.a") == before
        (pkg / "sub" / "c.py").write_text("X = 2\n")  # imported two levels down (its typing-only import is not)
        assert cache.code_digest("nistbench.sub.a") != before
        changed = cache.code_digest("nistbench.sub.a")
        (pkg / "weights.pt").write_bytes(b"v")  # package data: every artifact depends on it
        assert cache.code_digest("nistbench.sub.a") != changed
        with pytest.raises(ValueError, match="no module 'nistbench.nothing'"):
            cache.code_digest("nistbench.nothing")
    finally:
        cache._imports.cache_clear()


def test_the_frames_and_cell_digests_cover_their_producers():
    frames = {str(p.relative_to(cache.PACKAGE)) for p in cache.module_closure("nistbench.dataset.frames")}
    assert {"dataset/frames.py", "recording/reader.py", "domain.py"} <= frames
    from nistbench.bench.evaluate import _code_digest

    assert _code_digest(["Pred"]) != _code_digest(["State"])  # each method's own estimator module


def test_the_memo_hands_out_private_copies_and_evicts_the_least_recently_used():
    memo = cache.Memo(2)
    calls = []

    def compute(v):
        calls.append(v)
        return {"w": np.full(3, float(v))}

    a = memo("a", lambda: compute(1))
    b = memo("a", lambda: compute(1))
    assert calls == [1] and a["w"] is not b["w"]
    a["w"][:] = 0
    b["w"][:] = -1
    assert np.array_equal(memo("a", lambda: compute(1))["w"], np.ones(3))  # neither mutation reached it
    memo("b", lambda: compute(2))
    memo("a", lambda: compute(1))  # a is now the most recent
    memo("c", lambda: compute(3))  # evicts b
    memo("b", lambda: compute(2))
    assert calls == [1, 2, 3, 2] and len(memo) == 2
    with pytest.raises(ValueError, match="at least 1"):
        cache.Memo(0)


def _fit_data(seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(300, 4))
    states = rng.integers(0, 3, 300)
    x[:, 0] += states  # learnable
    table = np.array([[1, 0], [0, 1], [1, np.nan]], float)
    return x, states, table


def test_fitted_predicate_classifiers_share_no_state():
    from nistbench.estimation.predicates import FITS, PredicateClassifiers

    x, states, table = _fit_data()
    a = PredicateClassifiers().fit(x, states, table, ["p", "q"])
    b = PredicateClassifiers().fit(x, states, table, ["p", "q"])
    assert a.w_ is not b.w_ and np.array_equal(a.w_, b.w_)
    assert a.pipelines_[0] is not b.pipelines_[0]
    expected = a.w_.copy()
    a.w_[:] = 0
    a.b_[:] = 0
    c = PredicateClassifiers().fit(x, states, table, ["p", "q"])
    assert np.array_equal(c.w_, expected) and np.array_equal(b.w_, expected)
    FITS.clear()
    fresh = PredicateClassifiers().fit(x, states, table, ["p", "q"])  # no memo: the same fit from scratch
    assert np.array_equal(fresh.w_, expected) and np.array_equal(fresh.b_, c.b_)
    other = PredicateClassifiers(C=0.01).fit(x, states, table, ["p", "q"])  # another setting, another fit
    assert not np.allclose(other.w_, expected)


def test_observation_mixtures_and_features_share_no_state():
    from nistbench.estimation.features import run_features
    from nistbench.estimation.observation import GMMObservationModel

    rng = np.random.default_rng(1)
    h = rng.normal(size=500)
    model = GMMObservationModel()
    g1, g2 = model._gmm(h), model._gmm(h)
    assert g1 is not g2 and g1.mu is not g2.mu and np.array_equal(g1.mu, g2.mu)
    mu = g1.mu.copy()
    g1.mu[:] = 99.0
    assert np.array_equal(model._gmm(h).mu, mu)

    from nistbench.estimation.features import _INPUTS

    run = pd.DataFrame(rng.normal(size=(20, len(_INPUTS))), columns=list(_INPUTS)).assign(frame=np.arange(20))
    f1 = run_features(run)
    f2 = run_features(run)
    assert f1 is not f2 and np.array_equal(f1, f2)
    f1[:] = 0
    assert np.array_equal(run_features(run), f2)


def test_the_atomic_writer_keeps_the_old_file_on_failure_and_gives_plain_permissions(tmp_path):
    path = tmp_path / "sub" / "a.bin"
    write_atomic(path, b"old")
    with pytest.raises(RuntimeError):
        with atomic_file(path) as f:
            f.write(b"half")
            raise RuntimeError("disk full")
    assert path.read_bytes() == b"old"
    assert [p.name for p in path.parent.iterdir()] == ["a.bin"]  # no temp file left
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    df = pd.DataFrame({"a": [1, 2]})
    out = write_parquet_atomic(df, tmp_path / "t.parquet")
    assert pd.read_parquet(out).equals(df)
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~mask
