"""Format v1 files (written before v1.1: no TF tree, no type hashes, no ``rosbag2`` record, closed-loop channels
at ids 8 and 9) read as they did, and recover with their own channel ids."""

from __future__ import annotations

import numpy as np
import pandas as pd
from mcap.reader import make_reader

from nistbench.recording import Recorder, RunInfo, Transform, read_run
from nistbench.recording.doctor import recover
from nistbench.recording.writer import start_writer

T0 = 1_767_225_600_000_000_000
V11_ONLY = {"/tf", "/tf_static"}


def as_v1(src, dst, *, chunk_size: int = 1 << 20):
    """``src`` (v1.1) as format v1 wrote it: every v1 channel registered first, in id order, without its
    ``topic_type_hash``; no TF channels, no ``rosbag2`` record; the run's format_version 1 (JSON)."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = start_writer(g, chunk_size=chunk_size)
        ids = {}
        for cid, c in sorted(summary.channels.items()):
            if c.topic in V11_ONLY:
                continue
            s = summary.schemas[c.schema_id]
            meta = {k: v for k, v in c.metadata.items() if k != "topic_type_hash"}
            ids[cid] = w.register_channel(c.topic, c.message_encoding,
                                          w.register_schema(s.name, s.encoding, s.data), meta)
        for m in reader.iter_metadata():
            if m.name == "rosbag2":
                continue
            w.add_metadata(m.name, {**m.metadata, "format_version": "1"} if m.name == "run" else m.metadata)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            if channel.id in ids:
                w.add_message(ids[channel.id], message.log_time, message.data, message.publish_time,
                              message.sequence)
        w.finish()
    return dst


def _closed_loop_run(path, domain, n: int = 400):
    rec = Recorder(path, run=RunInfo(run_id=path.stem, task="usb", source="sim", start_time_ns=T0), domain=domain,
                   clock="stamp", closed_loop=True,
                   static_transforms=[Transform("end_effector", "ft_sensor", (0, 0, 0.05), (0, 0, 0, 1))])
    p = np.full(len(domain.states), 1.0 / len(domain.states))
    for k in range(n):
        t = T0 + k * 10_000_000
        rec.pose(t, (0.001 * k, 0, 0.02), (0, 0, 0, 1))
        rec.wrench(t, (0, 0, 0.01 * k), (0, 0, 0))
        rec.belief(t, p, estimator="Pred")
        if k % 50 == 0:
            rec.decision(t, "Search", "Insert", f"step {k}")
    rec.close("success")
    return path


def test_a_v1_file_reads_as_it_did(tmp_path, domain):
    new = _closed_loop_run(tmp_path / "new.mcap", domain)
    old = as_v1(new, tmp_path / "old.mcap")
    a, b = read_run(new), read_run(old)
    assert (a.info.format_version, b.info.format_version) == ("1.1", "1")
    assert set(a.streams) - set(b.streams) == {"tf", "tf_static"}
    for stream in b.streams:
        pd.testing.assert_frame_equal(a.streams[stream], b.streams[stream])
    assert b.transforms().empty and b.transforms("tf_static").empty and b.extra_topics == {}
    with open(old, "rb") as f:
        topics = {c.id: c.topic for c in make_reader(f).get_summary().channels.values()}
    assert (topics[8], topics[9]) == ("/estimator/belief", "/controller/decision")


def test_a_v1_closed_loop_file_whose_channel_records_are_lost_recovers_its_ids_8_and_9(tmp_path, domain):
    """v1 put the closed-loop channels at ids 8 and 9 (v1.1's TF tree): recovery restores the channels of the
    file's own format, from its ``run`` record."""
    old = as_v1(_closed_loop_run(tmp_path / "new.mcap", domain), tmp_path / "old.mcap", chunk_size=4096)
    with open(old, "rb") as f:
        first = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(old.read_bytes())
    data[first.chunk_start_offset + first.chunk_length - 20] ^= 0x04  # the chunk with the channel records
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data[: len(data) * 3 // 4]))  # no summary either
    run = read_run(recover(damaged).target)
    assert run.info.format_version == "1"
    assert 0 < len(run.belief) < 400 and set(run.belief["estimator"]) == {"Pred"}
    assert set(run.decisions["target"]) == {"Insert"} and "tf" not in run.streams
    original = read_run(old).belief.set_index("t_ns")
    pd.testing.assert_frame_equal(run.belief.set_index("t_ns"), original.loc[run.belief["t_ns"]])
