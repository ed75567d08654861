"""Seeded mutants of a real recording: reading, checking and recovering each one gives exact data or one
NistbenchError, in bounded time, and never changes the file.

Mutants: bit flips (anywhere, and in the last kilobyte: summary and footer), truncations, zeroed ranges,
duplicated ranges and edited length fields of records. For each, ``read_run`` returns the original data or raises
a NistbenchError; ``doctor``'s check returns a report (the original data when it says ok) or raises one;
``recover`` writes only messages the original holds, every message of the chunks the mutation left untouched, in a
file ``read_run`` reads (or raises one); no call takes more than ``CALL_LIMIT_S``.
``NISTBENCH_FUZZ_SEED`` and ``NISTBENCH_FUZZ_MUTANTS`` run other or more mutants.
"""

from __future__ import annotations

import collections
import os
import signal
import struct
import time
from contextlib import contextmanager

import numpy as np
import pandas as pd
import pytest

from nistbench.errors import NistbenchError
from nistbench.recording import read_run
from nistbench.recording.doctor import check, recover
from nistbench.recording.scan import scan_file

SEED = int(os.environ.get("NISTBENCH_FUZZ_SEED", "0"))
MUTANTS = int(os.environ.get("NISTBENCH_FUZZ_MUTANTS", "600"))
CALL_LIMIT_S = 5.0
KINDS = ("flip", "flip-tail", "truncate", "zero", "duplicate", "length")


class Hang(Exception):
    pass


@contextmanager
def time_limit(seconds: float, what: str):
    """Raise Hang in the block after ``seconds``; pytest-timeout's own alarm (if set) is put back after it."""
    def alarm(signum, frame):
        raise Hang(f"{what} took more than {seconds} s")

    outer = signal.getitimer(signal.ITIMER_REAL)[0]
    start = time.monotonic()
    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if outer:
            signal.setitimer(signal.ITIMER_REAL, max(0.001, outer - (time.monotonic() - start)))


def record_offsets(data: bytes) -> list[int]:
    """Where each top-level record of an intact file starts."""
    offsets, pos = [], 8
    while pos + 9 <= len(data) - 8:
        offsets.append(pos)
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    return offsets


def mutate(data: bytes, kind: str, rng: np.random.Generator, offsets: list[int]) -> tuple[bytes, str, list]:
    """One mutant of ``data``, what was done to it, and the byte ranges of ``data`` it damaged."""
    out = bytearray(data)
    n = len(data)
    if kind in ("flip", "flip-tail"):
        low = 0 if kind == "flip" else n - 1024
        bits = rng.integers(low * 8, n * 8, int(rng.integers(1, 4)))
        for bit in bits:
            out[bit // 8] ^= 1 << (bit % 8)
        return bytes(out), f"{kind} bits {sorted(int(b) for b in bits)}", [(b // 8, b // 8 + 1) for b in bits]
    if kind == "truncate":
        at = int(rng.integers(0, n))
        return data[:at], f"truncate at {at}", [(at, n)]
    if kind == "zero":
        at, size = int(rng.integers(0, n)), int(rng.integers(1, 4097))
        out[at : at + size] = bytes(len(out[at : at + size]))
        return bytes(out), f"zero {at}..{at + size}", [(at, at + size)]
    if kind == "duplicate":
        at, size = int(rng.integers(0, n)), int(rng.integers(1, 8193))
        where = int(rng.integers(0, n))
        piece = data[at : at + size]
        return (data[:where] + piece + data[where:], f"duplicate {at}..{at + len(piece)} at {where}",
                [(where - 1, where + 1)])  # the record it lands in
    record = offsets[int(rng.integers(0, len(offsets)))]
    (length,) = struct.unpack_from("<Q", data, record + 1)
    choice = int(rng.integers(0, 3))
    new = [length ^ (1 << int(rng.integers(0, 64))), max(0, length + int(rng.integers(-64, 65))),
           int(rng.integers(0, 2**63))][choice]
    out[record + 1 : record + 9] = struct.pack("<Q", new)
    return bytes(out), f"length of record at {record}: {length} -> {new}", [(record, record + 9)]


def same_run(a, b) -> bool:
    if (a.info, a.task, a.attachments, a.extra_topics) != (b.info, b.task, b.attachments, b.extra_topics):
        return False
    if set(a.streams) != set(b.streams):
        return False
    try:
        for stream in a.streams:
            pd.testing.assert_frame_equal(a.streams[stream], b.streams[stream])
    except AssertionError:
        return False
    return True


def message_set(path) -> set:
    scan = scan_file(path, tolerant=True)
    return {(scan.channels[cid].topic, m.log_time, m.sequence, m.data)
            for cid, ms in scan.messages.items() if cid in scan.channels for m in ms}


def chunk_messages(path) -> list[tuple[int, int, set]]:
    """(start, end, messages) of each chunk of an intact file."""
    from mcap.reader import make_reader

    from nistbench.recording.scan import chunk_records, decompress

    data = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {cid: c.topic for cid, c in summary.channels.items()}
    out = []
    for c in summary.chunk_indexes:
        body = data[c.chunk_start_offset + 9 : c.chunk_start_offset + c.chunk_length]
        (clen,) = struct.unpack_from("<I", body, 28)
        raw = decompress(c.compression, body[32 + clen + 8 :], c.uncompressed_size)
        messages = {(topics[r.channel_id], r.log_time, r.sequence, r.data)
                    for r in chunk_records(raw, len(raw)) if hasattr(r, "sequence")}
        out.append((c.chunk_start_offset, c.chunk_start_offset + c.chunk_length, messages))
    return out


def one_mutant(mutant, where, original, originals, target, intact: set, header_hit: bool) -> list[str]:
    """The outcomes of reading, checking and recovering one mutant; raises on a broken promise. ``intact``: the
    messages of the chunks the mutation left alone, which recovery must keep."""
    outcomes = []
    try:
        with time_limit(CALL_LIMIT_S, "read_run"):
            run = read_run(mutant)
            run.image(0) if len(run.images) else None
        assert same_run(run, original), "read_run gave other data without an error"
        outcomes.append("read: exact")
    except NistbenchError as exc:
        assert "\n" not in str(exc), f"a multi-line error: {exc}"
        outcomes.append("read: refused")
    try:
        with time_limit(CALL_LIMIT_S, "doctor check"):
            report = check(mutant)
        assert all("\n" not in p.message for p in report.problems), "a multi-line problem"
        if report.ok:
            assert same_run(report.run, original), "doctor said ok, but the data differ"
        outcomes.append("doctor: ok" if report.ok else "doctor: problems")
    except NistbenchError:
        outcomes.append("doctor: refused")
    try:
        with time_limit(CALL_LIMIT_S, "recover"):
            recover(mutant, target, overwrite=True)
        kept = message_set(target)
        assert kept <= originals, "recovery wrote messages the original lacks"
        assert intact <= kept, f"recovery lost {len(intact - kept)} messages of intact chunks"
        outcomes.append("recover: all" if kept == originals else "recover: partial")
        try:
            with time_limit(CALL_LIMIT_S, "read_run of the recovered file"):
                read_run(target)
            outcomes.append("recovered file: read")
        except NistbenchError as exc:  # a stream the damage emptied, a lost 'run' record: one line too
            assert "\n" not in str(exc), f"a multi-line error: {exc}"
            outcomes.append("recovered file: refused")
    except NistbenchError:
        assert header_hit or not intact, "recovery refused a file whose header is intact"
        outcomes.append("recover: refused")
    return outcomes


def test_seeded_mutants(make_run, tmp_path):
    path, _ = make_run(n=300)
    data = path.read_bytes()
    original = read_run(path)
    assert check(path).ok
    originals = message_set(path)
    offsets = record_offsets(data)
    chunks = chunk_messages(path)
    rng = np.random.default_rng(SEED)
    outcomes: collections.Counter = collections.Counter()
    mutant = tmp_path / "mutant.mcap"
    target = tmp_path / "recovered.mcap"
    failures = []
    for k in range(MUTANTS):
        kind = KINDS[k % len(KINDS)]
        blob, what, hit = mutate(data, kind, rng, offsets)
        where = f"mutant {k} (seed {SEED}: {what})"
        mutant.write_bytes(blob)
        intact = set().union(*(ms for start, end, ms in chunks if not any(a < end and b > start for a, b in hit)))
        header_hit = any(a < offsets[1] for a, _ in hit)
        try:
            outcomes.update(one_mutant(mutant, where, original, originals, target, intact, header_hit))
        except Exception as exc:  # every other exception is a bug: collect them all, then fail
            failures.append(f"{where}: {type(exc).__name__}: {exc}"[:400])
        assert mutant.read_bytes() == blob, f"{where} changed the file"
    assert not failures, f"{len(failures)} of {MUTANTS} mutants failed:\n" + "\n".join(failures[:10])
    print(f"\n{MUTANTS} mutants (seed {SEED}): " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))
    assert outcomes["read: refused"] > MUTANTS // 2  # most mutants are damage the reader must see


@pytest.mark.parametrize("kind", KINDS)
def test_mutants_are_damage(make_run, kind):
    """The mutator changes the file (a mutant equal to the original would test nothing)."""
    path, _ = make_run(n=100)
    data = path.read_bytes()
    rng = np.random.default_rng(1)
    changed = [mutate(data, kind, rng, record_offsets(data))[0] != data for _ in range(20)]
    assert sum(changed) >= 18


def test_time_limit_catches_a_hang():
    with pytest.raises(Hang, match="took more than 0.1 s"), time_limit(0.1, "a sleep"):
        time.sleep(2)
