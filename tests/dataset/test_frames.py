"""The frames table: one row per camera frame, no look-ahead, exact interval statistics, content-keyed cache."""

import importlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nistbench.dataset import Dataset, frames, run_frames
from nistbench.dataset.frames import expand_segments
from nistbench.recording import read_run

frames_module = importlib.import_module("nistbench.dataset.frames")


def test_one_row_per_frame_with_truth_and_action(make_run, domain):
    path, s = make_run(n=300, every=10)
    table = run_frames(read_run(path))
    assert len(table) == 30
    assert table["frame"].tolist() == list(range(30))
    np.testing.assert_array_equal(table["t_ns"], s["t"][::10])
    assert table["action"].iloc[0] == "Prepare" and table["action"].iloc[10] == "MakeContact"
    assert table["truth_state"].iloc[:7].tolist() == list(domain.state_names)
    assert table["truth:visual-fallen"].iloc[6]  # FALLEN
    assert table["t_s"].iloc[1] == pytest.approx(0.1)


def test_interval_statistics_match_brute_force(make_run):
    path, s = make_run(n=300, every=10)
    table = run_frames(read_run(path))
    force = np.linalg.norm(s["force"], axis=1)
    for k in (0, 1, 7, 29):
        lo = 0 if k == 0 else 10 * (k - 1) + 1
        hi = 10 * k + 1  # samples at or before frame k
        assert table["fz_n"].iloc[k] == s["force"][hi - 1, 2]
        assert table["fz_n_mean"].iloc[k] == pytest.approx(s["force"][lo:hi, 2].mean())
        assert table["force_norm_n_max"].iloc[k] == pytest.approx(force[lo:hi].max())
        assert table["vx_mps_min"].iloc[k] == pytest.approx(s["lin"][lo:hi, 0].min())
        assert table["n_samples"].iloc[k] == hi - lo


def test_no_look_ahead(make_run, tmp_path):
    """Changing every sample after frame k's time leaves rows 0..k unchanged."""
    path, s = make_run(n=300, every=10)
    run = read_run(path)
    before = run_frames(run)
    k = 12
    t_k = before["t_ns"].iloc[k]
    for stream in ("pose", "twist", "wrench"):
        df = run.streams[stream]
        numeric = [c for c in df.columns if c.endswith(("_m", "_mps", "_radps", "_n", "_nm"))]
        df.loc[df["t_ns"] > t_k, numeric] = 1e6
    run.streams["primitive"].loc[run.streams["primitive"]["t_ns"] > t_k, "name"] = "Insert"
    after = run_frames(run)
    pd.testing.assert_frame_equal(before.iloc[: k + 1], after.iloc[: k + 1])
    assert not before.iloc[k + 1 :].equals(after.iloc[k + 1 :])


def _dataset(make_run, tmp_path, n_runs=3):
    runs = tmp_path / "ds" / "runs"
    runs.mkdir(parents=True)
    for i in range(n_runs):
        make_run(f"run-{i:04d}", seed=i, folder=runs)
    return tmp_path / "ds"


def test_dataset_frames_are_cached_and_rebuilt_on_change(make_run, tmp_path, monkeypatch):
    root = _dataset(make_run, tmp_path)
    first = frames(root)
    assert len(first) == 90 and set(first["run_id"]) == {"run-0000", "run-0001", "run-0002"}
    assert list((root / ".cache").glob("frames-*.parquet"))

    def no_reading(path, cache_path=None):
        raise AssertionError("the cache was not used")

    monkeypatch.setattr(frames_module, "_one", no_reading)
    pd.testing.assert_frame_equal(frames(root), first)
    monkeypatch.undo()

    (root / "runs" / "run-0001.mcap").unlink()
    make_run("run-0001", seed=99, folder=root / "runs", n=200)
    read = []
    real_read = frames_module.read_run
    monkeypatch.setattr(frames_module, "read_run", lambda path, **kw: read.append(path) or real_read(path, **kw))
    changed = frames(root)
    assert len(changed) == 80  # the changed run (20 frames now) was rebuilt ...
    assert [Path(p).stem for p in read] == ["run-0001"]  # ... and only that run was read again
    assert len(list((root / ".cache").glob("frames-*.parquet"))) == 2


def test_parallel_build_equals_serial(make_run, tmp_path):
    root = _dataset(make_run, tmp_path)
    pd.testing.assert_frame_equal(frames(root, cache=False, jobs=2), frames(root, cache=False))


def test_labels_join(make_run, tmp_path):
    root = _dataset(make_run, tmp_path, n_runs=1)
    ds = Dataset.open(root)
    t = read_run(ds.path("run-0000")).images["t_ns"].to_numpy()
    segments = pd.DataFrame({"start_ns": [t[0], t[10]], "end_ns": [t[10], t[-1]], "state": ["FREE", "ONSURFACE"]})
    table = frames(ds, labels={"run-0000": segments})
    assert table["label"].iloc[:10].eq("FREE").all() and table["label"].iloc[10:].eq("ONSURFACE").all()


def test_expand_segments_leaves_uncovered_times_empty():
    seg = pd.DataFrame({"start_ns": [10, 20], "end_ns": [20, 30], "state": ["A", "B"]})
    out = expand_segments(seg, np.array([5, 10, 19, 20, 30, 31]))
    assert out.tolist() == [None, "A", "A", "B", "B", None]


def test_expand_empty_segments():
    empty = pd.DataFrame({"start_ns": [], "end_ns": [], "state": []})
    assert expand_segments(empty, np.array([1, 2])).tolist() == [None, None]


def test_frame_builder_online_gives_the_recorded_runs_frames_table(tmp_path):
    """A closed loop builds its estimator's rows online; they must be the rows the frames table gives later."""
    import numpy as np

    from nistbench.dataset.frames import SIGNALS, FrameBuilder, run_frames
    from nistbench.recording import read_run
    from nistbench.sim.dataset import DatasetDefinition, quick
    from nistbench.sim.run import simulate_run

    d = quick(DatasetDefinition())
    path = tmp_path / "usb-000.mcap"
    simulate_run(path, run_id="usb-000", task="usb", seed=3, config=d.sim)
    run = read_run(path)
    expected = run_frames(run)
    events = []  # (t_ns, order, kind, payload): samples and primitives before the frame at the same time
    for stream, cols in SIGNALS.items():
        df = run.streams[stream]
        for row in df[["t_ns", *cols]].itertuples(index=False):
            events.append((row[0], 0, stream, dict(zip(cols, row[1:]))))
    for row in run.primitive.itertuples(index=False):
        events.append((row.t_ns, 0, "primitive", (row.name, row.index)))
    for t, stamp in zip(run.images["t_ns"], run.images["stamp_ns"]):
        events.append((t, 1, "frame", stamp))
    builder = FrameBuilder(run_id="usb-000", task=run.info.task, start_ns=run.start_ns)
    rows = []
    for t, _, kind, payload in sorted(events, key=lambda e: (e[0], e[1])):
        if kind == "frame":
            rows.append(builder.frame(t, payload))
        elif kind == "primitive":
            builder.primitive(*payload)
        else:
            builder.sample(kind, payload)
    assert len(rows) == len(expected)
    for col in expected.columns:
        if col.startswith("truth"):
            continue
        got = [r[col] for r in rows]
        want = expected[col].tolist()
        if expected[col].dtype.kind == "f":
            np.testing.assert_allclose(np.array(got, float), np.array(want, float), rtol=1e-12, atol=1e-15,
                                       err_msg=col)
        else:
            assert got == want, col
