"""The round trip of a user with a robot, end to end through the commands: five bags written by rosbags' own
writers (rosbag2 MCAP, rosbag2 SQLite3 and ROS 1; wrench, TF, compressed or raw images, camera_info, joint states, a
String primitive) imported with one map; every run labelled in the labeler (keys into a headless Rerun viewer);
`labels check`; splits; `eval --protocol kfold` of a rule-based and a learned method on those labels; the LeRobot
v3 export; and the export's numbers read back with pyarrow and OpenCV, compared with what rosbags decodes from the
source bags: wrench and joint-free state values to float32, the pose against the independent TF computation of
bagfactory, the images against the source's pixels, the annotation against the keys typed."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.dataset import Dataset
from nistbench.labeler.app import label
from nistbench.labeler.bindings import state_keys
from nistbench.labels.labelset import frame_times, read
from tests.io.bagfactory import BagSpec, rosbags_messages, stamp_ns, tool_in_world, write_bag

runner = CliRunner()
SPEC = dict(duration_s=8.0, image_topic="/camera/image")
BAGS = (("r-0", "mcap", None), ("r-1", "sqlite3", None), ("r-2", "ros1", "rgb8"), ("r-3", "mcap", "bgr8"),
        ("r-4", "sqlite3", None))  # (name, kind, raw image encoding or None: JPEG)
MAP = {"task": "round-12mm", "outcome": "success", "wrench": "/ft_sensor/wrench",
       "pose": {"tf": {"parent": "world", "child": "tool0"}}, "twist": "derive", "image": "/camera/image",
       "camera_info": "/camera/camera_info", "joint_states": "/joint_states", "primitive": "/controller/phase"}
# The states typed in each run, from a frame on: the primitives change every 20 frames (Prepare, MakeContact,
# Search, Insert over 8 s at 10 Hz); contact, alignment and insertion come a few frames later in each run.
PLAN = ((0, "FREE"), (24, "ONSURFACE"), (40, "SEARCHING"), (52, "ALIGNED"), (61, "INSERTED"), (70, "FULLYINSERTED"))


def _keys_for(plan, keys_of: dict[str, str]) -> list[str]:
    """Keys that type ``plan`` from the first frame: Home, then Shift+→ (10 frames) and → to each start."""
    out, at = ["home"], 0
    for start, state in plan:
        tens, ones = divmod(start - at, 10)
        out += ["shift-right"] * tens + ["right"] * ones + [keys_of[state]]
        at = start
    return out


def _plan(i: int):
    return tuple((start + (i if start else 0), state) for start, state in PLAN)


def _expected_states(plan, n: int) -> list[str]:
    states = []
    for k in range(n):
        states.append([s for start, s in plan if start <= k][-1])
    return states


@pytest.fixture(scope="module")
def trip(tmp_path_factory):
    root = tmp_path_factory.mktemp("trip")
    bags = [write_bag(root / (name + (".bag" if kind == "ros1" else "")), kind,
                      BagSpec(**SPEC, raw_images=raw), seed=i) for i, (name, kind, raw) in enumerate(BAGS)]
    (root / "map.yaml").write_text(yaml.safe_dump(MAP, sort_keys=False))
    ds_path, labels = root / "imported", root / "labels"
    result = runner.invoke(app, ["import", *map(str, bags), "--map", str(root / "map.yaml"), "--out", str(ds_path)])
    assert result.exit_code == 0, result.output
    return root, bags, ds_path, labels


def test_import_label_eval_export_and_back(trip, domain):
    root, bags, ds_path, labels = trip
    ds = Dataset.open(ds_path)
    assert ds.run_ids == [name for name, _, _ in BAGS]

    # label every run in the labeler: one session, the viewer headless, `]` to the next run
    keys_of = {state: key for key, state in state_keys(domain).items()}
    keys = []
    for i in range(len(BAGS)):
        keys += _keys_for(_plan(i), keys_of) + (["]"] if i < len(BAGS) - 1 else ["q"])
    said = []
    label(ds_path, annotator="ida", root=labels, headless=True, keys=keys, say=said.append)
    for i, (name, _, _) in enumerate(BAGS):
        saved = read(labels / ds.name / "ida" / f"{name}.yaml")
        t = frame_times(ds, name)
        assert list(saved.states_at(t)) == _expected_states(_plan(i), len(t)), name
    assert not [line for line in said if line.startswith("not allowed by the domain")], said

    result = runner.invoke(app, ["labels", "check", str(ds_path), "--annotator", "ida", "--root", str(labels)])
    assert result.exit_code == 0, result.output

    # evaluate on them: kfold over the five runs, a rule-based and a learned method
    result = runner.invoke(app, ["splits", str(ds_path), "--out", str(root / "splits")])
    assert result.exit_code == 0, result.output
    assert "no loto split: loto needs runs of at least 2 tasks" in result.output  # one task: kfold only
    assert sorted(p.name for p in (root / "splits").iterdir()) == ["kfold.json"]
    (root / "splits" / "loto.json").write_text((root / "splits" / "kfold.json").read_text())  # an earlier one's
    result = runner.invoke(app, ["splits", str(ds_path), "--out", str(root / "splits"), "--overwrite"])
    assert result.exit_code == 0 and "removed" in result.output, result.output
    assert sorted(p.name for p in (root / "splits").iterdir()) == ["kfold.json"]
    results = root / "results"
    result = runner.invoke(app, ["eval", "--dataset", str(ds_path), "--protocol", "kfold", "--labels", "ida",
                                 "--root", str(labels), "--splits", str(root / "splits" / "kfold.json"),
                                 "--methods", "Manual,State-MF", "--seeds", "1", "--out", str(results)])
    assert result.exit_code == 0, result.output
    assert json.loads((results / "config.json").read_text())["labels"] == "ida"  # scored on the typed labels
    summary = pd.read_csv(results / "summary.csv")
    assert set(summary["method"]) == {"Manual", "State-MF"}
    assert summary["accuracy_mean"].between(0, 1).all() and summary["accuracy_mean"].notna().all()

    # export to LeRobot v3 with the labels, and read its numbers back
    out = root / "lerobot"
    result = runner.invoke(app, ["export", str(ds_path), "--to", "lerobot", "--labels", "ida", "--root",
                                 str(labels), "--out", str(out)])
    assert result.exit_code == 0, result.output
    info = json.loads((out / "meta" / "info.json").read_text())
    names = info["features"]["observation.state"]["names"]
    states = info["features"]["annotation.state"]["names"]
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pandas()
    data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pandas()
    video = cv2.VideoCapture(str(out / "videos/observation.images.wrist/chunk-000/file-000.mp4"))
    decoded = []
    while True:
        ok, bgr = video.read()
        if not ok:
            break
        decoded.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    assert len(decoded) == len(data) == int(episodes["length"].sum())
    assert episodes["run_id"].tolist() == ds.run_ids

    deviations = {"wrench": 0.0, "position": 0.0, "orientation": 0.0, "psnr": []}
    for i, ((name, _, raw), bag) in enumerate(zip(BAGS, bags)):
        src = rosbags_messages(bag)
        ep = episodes[episodes["run_id"] == name].iloc[0]
        rows = data.iloc[ep["dataset_from_index"]:ep["dataset_to_index"]]
        frame_t = rows["t_ns"].to_numpy(np.int64)
        image_msgs = src["/camera/image"]
        image_t = np.array([stamp_ns(m) for _, m in image_msgs])
        first = int(np.searchsorted(image_t, frame_t[0]))  # the export starts at the first frame with a full state
        assert first <= 1 and (image_t[first:] == frame_t).all(), name
        state = np.stack(rows["observation.state"].to_numpy()).astype(np.float64)
        col = {n: state[:, k] for k, n in enumerate(names)}

        wrench = src["/ft_sensor/wrench"]
        w_t = np.array([stamp_ns(m) for _, m in wrench])
        k = np.searchsorted(w_t, frame_t, side="right") - 1
        want = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x,
                          m.wrench.torque.y, m.wrench.torque.z] for _, m in wrench])[k]
        got = np.column_stack([col[n] for n in ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")])
        np.testing.assert_array_equal(got, want.astype(np.float32).astype(np.float64), err_msg=name)
        deviations["wrench"] = max(deviations["wrench"], float(np.abs(got - want).max()))

        # the pose: world -> tool0 through TF at the latest wrench time (the pose's sample times), by hand
        for row, t in enumerate(w_t[k]):
            p, q = tool_in_world(src["/tf"], int(t), src["/tf_static"])
            got_p = np.array([col[n][row] for n in ("x_m", "y_m", "z_m")])
            got_q = np.array([col[n][row] for n in ("qx", "qy", "qz", "qw")])
            np.testing.assert_allclose(got_p, p, atol=1e-7, err_msg=name)  # float32 of ~0.5 m
            q_err = min(np.abs(got_q - q).max(), np.abs(got_q + q).max())
            assert q_err < 1e-7, name
            deviations["position"] = max(deviations["position"], float(np.abs(got_p - p).max()))
            deviations["orientation"] = max(deviations["orientation"], float(q_err))

        start = int(ep["dataset_from_index"])
        sources = []
        for _, msg in image_msgs[first:]:
            if raw:
                pixels = np.asarray(msg.data, np.uint8).reshape(msg.height, msg.width, 3)
                sources.append(pixels[:, :, ::-1] if raw == "bgr8" else pixels)
            else:
                sources.append(cv2.cvtColor(cv2.imdecode(np.asarray(msg.data, np.uint8), cv2.IMREAD_COLOR),
                                            cv2.COLOR_BGR2RGB))
        got = np.stack(decoded[start:start + len(sources)]).astype(float)
        want = np.stack(sources).astype(float)
        # every frame is nearest its own source frame (none shifted, dropped or reordered) ...
        mse = ((got[:, None] - want[None]) ** 2).mean(axis=(2, 3, 4))
        assert (mse.argmin(axis=1) == np.arange(len(want))).all(), name
        # ... and as close as two lossy codecs allow on these noisy images (JPEG: on import for raw images, in
        # the bag for the others; then H.264 at crf 23)
        psnr = 10 * np.log10(255 ** 2 / np.diag(mse))
        assert psnr.min() > (20 if raw else 25), (name, psnr.min())
        deviations["psnr"] += psnr.tolist()

        typed = _expected_states(_plan(i), len(image_t))[first:]  # labelled over every image
        assert [states[s] for s in rows["annotation.state"]] == typed, name
        assert (rows["task_index"] == 0).all()
    print(f"\nround trip, largest deviations from the source: wrench {deviations['wrench']:.1e} N, "
          f"position {deviations['position']:.1e} m, quaternion {deviations['orientation']:.1e}, "
          f"images {np.mean(deviations['psnr']):.1f} dB PSNR (lowest {np.min(deviations['psnr']):.1f} dB)")
