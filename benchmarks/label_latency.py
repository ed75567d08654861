"""How fast the labeler opens a run and reflects a key press, in a headless Rerun viewer (llvmpipe, no GPU).

    python benchmarks/label_latency.py                          # the longest run of data/nist-sim-v1
    python benchmarks/label_latency.py --dataset data/quick --repeats 3

* **open**: `Labeler.open_run` (read the MCAP file, build its frames table, send every stream as columns,
  send the labels lane and the blueprint, set the cursor), then until the viewer reports the recording's frame
  timeline complete (its last frame) through the control client. Goal: <= 2 s for a 40 s run.
* **key**: a state key pressed (`Labeler.handle`: read the cursor, edit, save the file, send the new lane
  and blueprint), then until the viewer lists the new lane's entity. Goal: <= 100 ms.
* The baseline, in the same process: the same run sent row by row (`rr.log` per frame and signal), the
  streaming the labeler avoids; printed as a ratio.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from nistbench.dataset import Dataset
from nistbench.domain import load_domain
from nistbench.labels.labeler import Labeler
from nistbench.labels.labelset import LabelSet
from nistbench.labels.viewer import Viewer, labels_entity


def _wait(pred, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError
        time.sleep(0.005)


def _timeline_end(viewer, recording_id):
    state = viewer.client.get_state()
    for r in state.recordings:
        if str(r.store_id).endswith(f":{recording_id}"):
            return next((t.end for t in r.timelines if t.name == "frame"), None)
    return None


def _has(viewer, entity):
    schema = viewer.client.get_recording_schema(paths_only=True)
    return any(str(e.entity_path).lstrip("/") == entity for e in schema.entities)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="data/nist-sim-v1")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    ds = Dataset.open(args.dataset)
    m = ds.manifest
    run_id = m.loc[m["duration_s"].idxmax(), "run_id"] if "duration_s" in m else ds.run_ids[0]
    domain = load_domain()
    viewer = Viewer.spawn(headless=True)
    opens, ready, keys, shown = [], [], [], []
    try:
        for i in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                lab = Labeler(ds, LabelSet(tmp), domain, viewer, run_ids=[run_id], say=lambda s: None)
                t0 = time.perf_counter()
                lab.open_run(0)
                opens.append(time.perf_counter() - t0)
                n = lab.session.n_frames
                _wait(lambda: _timeline_end(viewer, lab.recording_id) == n - 1)
                ready.append(time.perf_counter() - t0)
                for k, frame in enumerate(range(10, min(n, 200), 20)):
                    viewer.set_frame(frame)
                    _wait(lambda: lab.cursor() == frame)
                    t0 = time.perf_counter()
                    lab.handle("23"[k % 2])
                    keys.append(time.perf_counter() - t0)
                    _wait(lambda: _has(viewer, labels_entity(lab.version)))
                    shown.append(time.perf_counter() - t0)
        import rerun as rr

        run = ds.read(run_id)
        from nistbench.dataset.frames import run_frames

        table = run_frames(run)
        rec = rr.RecordingStream("nistbench-baseline", recording_id=f"{run_id}-rows")
        rec.connect_grpc(viewer.url)
        t0 = time.perf_counter()
        for j, row in enumerate(table.itertuples()):
            rec.set_time("frame", sequence=j)
            rec.log("camera", rr.EncodedImage(contents=bytes(run.images["data"].iloc[j]), media_type="image/jpeg"))
            for c in ("fx_n_mean", "fy_n_mean", "fz_n_mean", "vx_mps_mean", "vy_mps_mean", "vz_mps_mean", "x_m",
                      "y_m", "z_m"):
                rec.log(f"rows/{c}", rr.Scalars(getattr(row, c)))
            rec.log("rows/labels", rr.StateChange(state="FREE"))
        rec.flush()
        rows_s = time.perf_counter() - t0
    finally:
        viewer.close()
    ms = lambda xs: f"{np.median(xs) * 1e3:.0f} ms (max {np.max(xs) * 1e3:.0f})"  # noqa: E731
    print(f"run {run_id}: {n} frames, {run.duration_s:.1f} s; {args.repeats} opens, {len(keys)} key presses")
    print(f"open (sent):               {ms(opens)}")
    print(f"open (viewer has it all):  {ms(ready)}   goal <= 2000 ms")
    print(f"key (handled, sent):       {ms(keys)}")
    print(f"key (viewer has the lane): {ms(shown)}   goal <= 100 ms")
    print(f"row-by-row send of the same frames: {rows_s * 1e3:.0f} ms = {rows_s / np.median(opens):.1f}x the "
          f"labeler's whole open")


if __name__ == "__main__":
    main()
