"""``nistbench export --to lerobot``: read back as LeRobot's format v3.0 documents it, without the ``lerobot``
package (it does not install beside our torch): every file with pyarrow and ``datasets`` (``Dataset.from_parquet``
with the features of info.json, as LeRobot loads its data files), the videos decoded with OpenCV, and every value,
frame count, timestamp, episode range and statistic checked against the source runs read by nistbench's reader.
Bad input: one line, and nothing written."""

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.dataset import Dataset
from nistbench.export.lerobot import ExportError, export_lerobot
from nistbench.labels import from_truth
from nistbench.recording import read_run

runner = CliRunner()
CAMERA = "observation.images.wrist"
STATE = ("x_m", "y_m", "z_m", "qx", "qy", "qz", "qw", "vx_mps", "vy_mps", "vz_mps", "wx_radps", "wy_radps",
         "wz_radps", "fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")


@pytest.fixture
def dataset(make_run, tmp_path):
    """Three runs of 30 frames at 10 Hz (32x24 px): turning poses, one run whose wrench starts after frame 2, one
    without primitives."""
    runs = tmp_path / "ds" / "runs"
    runs.mkdir(parents=True)
    make_run("run-0000", seed=0, folder=runs, spin=True)
    make_run("run-0001", seed=1, folder=runs, spin=True, wrench_from=25)  # frames 0..2 have no wrench yet
    make_run("run-0002", seed=2, folder=runs, skip=("primitive",))
    return Dataset.open(tmp_path / "ds")


def _latest(t: np.ndarray, at: np.ndarray) -> np.ndarray:
    return np.searchsorted(t, at, side="right") - 1


def _source(path: Path):
    """What an episode must hold, from the run's raw streams: frame times, state rows, action and truth names."""
    run = read_run(path)
    frame_t = run.images["t_ns"].to_numpy(np.int64)
    cols = []
    for stream, names in (("pose", STATE[:7]), ("twist", STATE[7:13]), ("wrench", STATE[13:])):
        df = run.streams[stream]
        k = _latest(df["t_ns"].to_numpy(), frame_t)
        values = df[list(names)].to_numpy(float)[np.maximum(k, 0)]
        values[k < 0] = np.nan
        cols.append(values)
    state = np.hstack(cols)
    first = int(np.flatnonzero(np.isfinite(state).all(axis=1))[0])
    prim = run.primitive
    k = _latest(prim["t_ns"].to_numpy(), frame_t) if len(prim) else np.full(len(frame_t), -1)
    actions = [prim["name"].iloc[i] if i >= 0 else None for i in k]
    k = _latest(run.truth["t_ns"].to_numpy(), frame_t)
    truth = run.truth["state"].to_numpy()[k]
    images = [run.image(i) for i in range(len(frame_t))]
    return {"first": first, "t_ns": frame_t[first:], "state": state[first:], "actions": actions[first:],
            "truth": truth[first:], "images": images[first:], "task": run.info.task}


def _hf_features(info: dict):
    """The ``datasets`` features of the data files, from info.json as the v3.0 format defines them."""
    import datasets

    out = {}
    for key, ft in info["features"].items():
        if ft["dtype"] == "video":
            continue
        value = datasets.Value(ft["dtype"])
        out[key] = value if ft["shape"] == [1] else datasets.List(value, length=ft["shape"][0])
    return datasets.Features(out)


def _numeric_stats(values: np.ndarray) -> dict:
    v = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    return {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0), "count": [len(v)]}


def _close(got: dict, want: dict, what: str) -> None:
    for name in ("min", "max", "mean", "std"):
        np.testing.assert_allclose(np.ravel(got[name]), np.ravel(want[name]), rtol=1e-6, atol=1e-7,
                                   err_msg=f"{what} {name}")
    assert list(got["count"]) == list(want["count"]), what


@pytest.mark.parametrize("split", [False, True], ids=["one-file", "a-file-an-episode"])
def test_export_reads_back_as_lerobot_v3(dataset, tmp_path, monkeypatch, domain, split):
    """``split``: file size limits of 0 MB and 2 files a chunk, so each episode opens a new data and video file
    and the third a new chunk (what 100 MB data files and 200 MB videos do to a large dataset)."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    if split:
        import nistbench.export.lerobot as module

        for name, value in (("DATA_FILES_SIZE_IN_MB", 0), ("VIDEO_FILES_SIZE_IN_MB", 0), ("CHUNKS_SIZE", 2)):
            monkeypatch.setattr(module, name, value)
    out = tmp_path / "lerobot"
    r = export_lerobot(dataset, out, labels="truth", labels_root=tmp_path / "no-labels")
    sources = {run_id: _source(dataset.path(run_id)) for run_id in dataset.run_ids}
    assert r.skipped_frames == 3 and r.frames == 87 and r.episodes == 3 and r.fps == 10

    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10
    assert info["total_episodes"] == 3 and info["total_frames"] == 87 and info["total_tasks"] == 1
    assert info["splits"] == {"train": "0:3"} and info["chunks_size"] == (2 if split else 1000)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    features = info["features"]
    assert features["observation.state"] == {"dtype": "float32", "shape": [19], "names": list(STATE)}
    assert features["action"]["names"] == list(domain.actions)
    assert features["annotation.state"]["names"] == list(domain.state_names)
    assert features[CAMERA]["dtype"] == "video" and features[CAMERA]["shape"] == [24, 32, 3]
    assert features[CAMERA]["info"]["video.codec"] == "h264" and features[CAMERA]["info"]["video.fps"] == 10
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert features[key]["shape"] == [1] and features[key]["names"] is None

    tasks = pd.read_parquet(out / "meta/tasks.parquet")  # the task text is the index, as LeRobot reads it
    assert tasks.index.tolist() == ["round-12mm"] and tasks["task_index"].tolist() == [0]

    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pandas()
    assert episodes["episode_index"].tolist() == [0, 1, 2]
    assert episodes["run_id"].tolist() == dataset.run_ids
    lengths = [len(sources[r]["t_ns"]) for r in dataset.run_ids]
    assert episodes["length"].tolist() == lengths == [30, 27, 30]
    assert episodes["dataset_from_index"].tolist() == [0, 30, 57]
    assert episodes["dataset_to_index"].tolist() == [30, 57, 87]
    assert [list(t) for t in episodes["tasks"]] == [["round-12mm"]] * 3
    files = [(0, 0), (0, 1), (1, 0)] if split else [(0, 0)] * 3
    for kind in ("data", f"videos/{CAMERA}"):
        assert list(zip(episodes[f"{kind}/chunk_index"], episodes[f"{kind}/file_index"])) == files

    import datasets

    data_files = sorted(str(p) for p in (out / "data").glob("*/*.parquet"))
    hf = datasets.Dataset.from_parquet(data_files, features=_hf_features(info), cache_dir=str(tmp_path / "hf"))
    data = hf.with_format("numpy")[:]
    assert len(hf) == 87 and (data["index"] == np.arange(87)).all()
    for _, ep in episodes.iterrows():
        path = out / info["data_path"].format(chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"])
        assert str(path) in data_files
        rows = slice(ep["dataset_from_index"], ep["dataset_to_index"])
        src = sources[ep["run_id"]]
        n = ep["length"]
        assert (data["episode_index"][rows] == ep["episode_index"]).all()
        assert (data["frame_index"][rows] == np.arange(n)).all()
        np.testing.assert_array_equal(data["timestamp"][rows], (np.arange(n) / 10).astype(np.float32))
        assert (data["task_index"][rows] == tasks.loc[src["task"], "task_index"]).all()
        np.testing.assert_array_equal(data["t_ns"][rows], src["t_ns"])
        np.testing.assert_array_equal(data["observation.state"][rows], src["state"].astype(np.float32))
        names = features["action"]["names"]
        assert data["action"][rows].tolist() == [names.index(a) if a else -1 for a in src["actions"]]
        names = features["annotation.state"]["names"]
        assert data["annotation.state"][rows].tolist() == [names.index(s) for s in src["truth"]]
        for key in ("observation.state", "action", "annotation.state", "t_ns", "timestamp", "frame_index"):
            got = {s: ep[f"stats/{key}/{s}"] for s in ("min", "max", "mean", "std", "count")}
            _close(got, _numeric_stats(data[key][rows]), f"episode {ep['episode_index']} {key}")
    assert (episodes["run_id"] == "run-0002").any() and (data["action"][57:] == -1).all()  # no primitive: -1

    stats = json.loads((out / "meta/stats.json").read_text())
    assert set(stats) == set(features)
    for key, ft in features.items():
        if ft["dtype"] != "video":
            _close(stats[key], _numeric_stats(data[key]), key)
    pixels = np.concatenate([np.stack(s["images"]).reshape(-1, 3) for s in sources.values()]) / 255.0
    image = {"min": pixels.min(0), "max": pixels.max(0), "mean": pixels.mean(0), "std": pixels.std(0),
             "count": [87]}  # every frame of an episode under 100 frames, per channel, in [0, 1]
    assert np.shape(stats[CAMERA]["mean"]) == (3, 1, 1)
    _close(stats[CAMERA], image, CAMERA)

    by_file: dict[Path, list] = {}
    for _, ep in episodes.iterrows():
        path = out / info["video_path"].format(video_key=CAMERA, chunk_index=ep[f"videos/{CAMERA}/chunk_index"],
                                               file_index=ep[f"videos/{CAMERA}/file_index"])
        by_file.setdefault(path, []).append(ep)
    for path, eps in by_file.items():
        cap = cv2.VideoCapture(str(path))
        frames, times = [], []
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            times.append(cap.get(cv2.CAP_PROP_POS_MSEC) / 1e3)
            frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        assert len(frames) == sum(ep["length"] for ep in eps)
        start = 0
        for ep in eps:
            n, t0 = ep["length"], ep[f"videos/{CAMERA}/from_timestamp"]
            assert t0 == pytest.approx(start / 10) and ep[f"videos/{CAMERA}/to_timestamp"] == pytest.approx(
                (start + n) / 10)
            np.testing.assert_allclose(times[start:start + n], t0 + np.arange(n) / 10, atol=1e-4)  # LeRobot's tolerance
            for got, want in zip(frames[start:start + n], sources[ep["run_id"]]["images"], strict=True):
                assert np.abs(got.astype(int) - want).mean() < 6  # H.264 at crf 23 of the decoded JPEG
            start += n

    record = json.loads((out / "meta/nistbench.json").read_text())
    assert [e["run_id"] for e in record["episodes"]] == dataset.run_ids
    assert [e["first_frame"] for e in record["episodes"]] == [0, 3, 0]


def test_annotator_labels_and_no_labels(dataset, tmp_path, domain):
    root = tmp_path / "labels"
    from_truth(dataset, root / dataset.name / "alice")
    r = export_lerobot(dataset, tmp_path / "a", labels="alice", labels_root=root)
    assert r.labels == "alice"
    data = pq.read_table(tmp_path / "a/data/chunk-000/file-000.parquet").to_pandas()
    names = json.loads((tmp_path / "a/meta/info.json").read_text())["features"]["annotation.state"]["names"]
    truth = np.concatenate([_source(dataset.path(r))["truth"] for r in dataset.run_ids])
    assert data["annotation.state"].tolist() == [names.index(s) for s in truth]

    export_lerobot(dataset, tmp_path / "n", labels="none")
    info = json.loads((tmp_path / "n/meta/info.json").read_text())
    assert "annotation.state" not in info["features"]
    assert "annotation.state" not in pq.read_schema(tmp_path / "n/data/chunk-000/file-000.parquet").names


def test_an_export_is_replaced_and_nothing_is_half_written(dataset, tmp_path, monkeypatch):
    out = tmp_path / "lerobot"
    export_lerobot(dataset, out)
    (out / "meta/stale.txt").write_text("from the first export")
    export_lerobot(dataset, out)  # an export: replaced whole
    assert not (out / "meta/stale.txt").exists()

    from nistbench.recording.reader import Run

    calls = {"n": 0}
    original = Run.image

    def failing(self, index):
        calls["n"] += 1
        if calls["n"] > 40:  # in the second run
            raise KeyboardInterrupt
        return original(self, index)

    monkeypatch.setattr(Run, "image", failing)
    with pytest.raises(KeyboardInterrupt):
        export_lerobot(dataset, tmp_path / "fresh")
    with pytest.raises(KeyboardInterrupt):
        calls["n"] = 0
        export_lerobot(dataset, out)
    assert not (tmp_path / "fresh").exists()
    assert (out / "meta/info.json").exists()  # the earlier export is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "lerobot"]  # no temporary folder left


def _one_line(result) -> str:
    assert result.exit_code == 2, result.output
    lines = [x for x in result.stderr.strip().splitlines() if not x.startswith("indexing runs")]  # progress
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in result.output, lines
    return lines[0]


def test_bad_input_is_one_line_and_writes_nothing(dataset, tmp_path):
    ds = str(dataset.root)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    line = _one_line(runner.invoke(app, ["export", ds, "--to", "lerobot", "--out", str(mine)]))
    assert "is not a nistbench LeRobot export" in line and (mine / "notes.txt").read_text() == "keep me"

    root = tmp_path / "labels"
    from_truth(dataset, root / dataset.name / "bob")
    (root / dataset.name / "bob" / "run-0001.yaml").unlink()
    line = _one_line(runner.invoke(app, ["export", ds, "--to", "lerobot", "--out", str(tmp_path / "o"),
                                         "--labels", "bob", "--root", str(root)]))
    assert "1 run(s) of ds have no labels" in line and "run-0001" in line

    line = _one_line(runner.invoke(app, ["export", ds, "--to", "lerobot", "--out", str(tmp_path / "o"),
                                         "--labels", "carol", "--root", str(root)]))
    assert "no label set 'carol'" in line and "bob" in line

    line = _one_line(runner.invoke(app, ["export", ds, "--to", "lerobot", "--no-images"]))
    assert "--no-images applies to --to parquet only" in line
    assert not (tmp_path / "o").exists() and not (dataset.root / "export").exists()


def test_runs_that_make_no_episode_are_refused(make_run, tmp_path):
    for name, kwargs in (("no-wrench", {"skip": ("wrench",)}), ("no-truth", {"truth": False})):
        (tmp_path / name / "runs").mkdir(parents=True)
        make_run("run-0000", folder=tmp_path / name / "runs", **kwargs)
    with pytest.raises(ExportError, match="no camera frame with a pose, twist and wrench sample"):
        export_lerobot(Dataset.open(tmp_path / "no-wrench"), tmp_path / "o")
    with pytest.raises(ExportError, match="no ground truth"):
        export_lerobot(Dataset.open(tmp_path / "no-truth"), tmp_path / "o", labels_root=tmp_path / "labels")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["no-truth", "no-wrench"]


def test_cli_exports_with_a_summary_line(dataset, tmp_path):
    result = runner.invoke(app, ["export", str(dataset.root), "--to", "lerobot", "--labels", "none"])
    assert result.exit_code == 0, result.output
    assert "3 episodes, 87 frames at 10 fps, labels none" in result.stdout
    assert "left out 3 leading frame(s)" in result.stdout
    assert (dataset.root / "export" / "lerobot" / "meta" / "info.json").exists()


def test_image_statistics_follow_lerobots_sampling():
    from nistbench.export.lerobot import image_sample, image_stats

    assert image_sample(30).tolist() == list(range(30))  # under 100 frames: every frame
    picked = image_sample(1000)  # 1000 ** 0.75 = 177 frames, evenly spaced, first and last included
    assert len(picked) == 177 and picked[0] == 0 and picked[-1] == 999 and (np.diff(picked) > 0).all()
    rng = np.random.default_rng(7)
    images = [rng.integers(0, 256, (240, 320, 3), dtype=np.uint8) for _ in range(3)]
    s = image_stats(images)  # 320 px wide: every 320 // 150 = 2nd pixel
    pixels = np.stack([im[::2, ::2] for im in images]).reshape(-1, 3) / 255.0
    for name, want in (("min", pixels.min(0)), ("max", pixels.max(0)), ("mean", pixels.mean(0)),
                       ("std", pixels.std(0))):
        assert s[name].shape == (3, 1, 1)
        np.testing.assert_allclose(s[name].ravel(), want, rtol=1e-12, err_msg=name)
    assert s["count"].tolist() == [3]


def test_info_json_has_a_typed_twin(dataset, tmp_path):
    from nistbench.export.lerobot import LeRobotInfo

    export_lerobot(dataset, tmp_path / "o", labels="none")
    raw = json.loads((tmp_path / "o/meta/info.json").read_text())
    assert LeRobotInfo.from_dict(raw).to_dict() == raw
    with pytest.raises(ExportError, match="codebase_version 'v2.1'"):
        LeRobotInfo.from_dict({**raw, "codebase_version": "v2.1"})
    with pytest.raises(ExportError, match="unknown keys: total_chunks"):
        LeRobotInfo.from_dict({**raw, "total_chunks": 1})


def test_parquet_frames_carry_the_latest_pose_orientation(dataset, tmp_path):
    """``--to parquet``'s frames table has the orientation of the latest pose sample at each frame (the
    quaternion itself: no mean or min of rotations), for every run, in the frames table's order."""
    from nistbench.export.parquet import export_parquet

    export_parquet(dataset, tmp_path / "pq", images=False)
    frames = pd.read_parquet(tmp_path / "pq" / "frames.parquet")
    assert not any(c.startswith(("qx_", "qw_")) for c in frames.columns)
    for run_id in dataset.run_ids:
        run = dataset.read(run_id)
        rows = frames[frames["run_id"].astype(str) == run_id]
        pose = run.streams["pose"]
        k = _latest(pose["t_ns"].to_numpy(), rows["t_ns"].to_numpy())
        want = pose[["qx", "qy", "qz", "qw"]].to_numpy()[np.maximum(k, 0)]
        want[k < 0] = np.nan
        np.testing.assert_array_equal(rows[["qx", "qy", "qz", "qw"]].to_numpy(), want)
        if run_id != "run-0002":  # the runs whose pose turns: their frames' orientations differ
            assert np.unique(want[k >= 0], axis=0).shape[0] > 1
