"""An end-to-end labeling session in a headless Rerun viewer: the cursor moved through the control client, keys
fed to the labeler, the saved file checked, a screenshot that is not blank."""

from __future__ import annotations

import time

import numpy as np
import pytest

from nistbench.labels.labeler import Labeler, label
from nistbench.labels.labelset import LabelError, LabelSet, read, validate
from nistbench.labels.viewer import Viewer, ViewerUnavailable

pytestmark = pytest.mark.viewer


@pytest.fixture(scope="module")
def viewer():
    try:
        v = Viewer.spawn(headless=True)
    except ViewerUnavailable as exc:  # pragma: no cover - scripts/install-system-packages.sh installs lavapipe
        pytest.skip(f"no headless Rerun viewer on this machine: {exc}")
    yield v
    v.close()


def _move(viewer, labeler, frame: int) -> None:
    viewer.set_frame(frame, labeler.recording_id)
    deadline = time.monotonic() + 5
    while labeler.cursor() != frame and time.monotonic() < deadline:
        time.sleep(0.02)
    assert labeler.cursor() == frame


def test_a_scripted_labeling_session(estimation_split, viewer, tmp_path, domain):
    ds = estimation_split[0]
    run_id = ds.run_ids[0]
    said = []
    labeler = Labeler(ds, LabelSet(tmp_path / ds.name / "alice"), domain, viewer, run_ids=ds.run_ids,
                      say=said.append)
    labeler.open_run(0)
    n = labeler.session.n_frames

    def keys():
        for frame, key in ((10, "2"), (20, "3"), (30, "4"), (27, "x"), (0, "u"), (0, "r"), (5, "n")):
            _move(viewer, labeler, frame)
            yield key
        yield "9"  # not a state key here: a message, nothing changes
        yield "q"
        yield "1"  # after quit: never read

    labeler.run(keys())
    saved = read(tmp_path / ds.name / "alice" / f"{run_id}.yaml")
    states = saved.states_at(labeler.session.frame_t)
    assert validate(saved, domain, frame_t=labeler.session.frame_t) == []
    expected = np.array(["FREE"] * 10 + ["ONSURFACE"] * 10 + ["SEARCHING"] * (n - 20), dtype=object)
    assert list(states) == list(expected)  # ALIGNED from 30 went with the boundary nearest 27
    assert labeler.cursor() == 10  # 'n' from frame 5 jumped to the boundary at 10
    assert any("unknown key '9'" in s for s in said)
    assert (tmp_path / ds.name / "alice" / f"{run_id}.yaml.bak").exists()

    shot = viewer.screenshot(tmp_path / "shot.png")
    import cv2

    image = cv2.imread(str(shot))
    assert image is not None and image.shape[0] > 200 and image.std() > 10  # not blank


def test_prelabels_from_truth_and_a_model_and_the_uncertainty_jump(estimation_split, viewer, tmp_path, domain):
    from nistbench.estimation.base import create

    ds, train, val, _ = estimation_split
    model = create("Pred-MF", target="truth_state").fit(train, val).save(tmp_path / "pred.nbm")
    said = []
    labeler = Labeler(ds, LabelSet(tmp_path / "bob"), domain, viewer, run_ids=ds.run_ids, prelabel=str(model),
                      say=said.append)
    labeler.open_run(1)
    labeler.open_run(1)  # a second visit: a fresh recording, the cursor read from it
    assert labeler.recording_id.endswith(".2")
    assert labeler.pre.beliefs is not None and labeler.session.boundaries().size > 0  # starts from the model's
    low = np.flatnonzero(labeler.pre.beliefs.max(axis=1) < 0.6)
    start = int(low[0]) - 1 if len(low) and low[0] > 0 else 0
    _move(viewer, labeler, start)
    labeler.handle("c")
    after = low[low > start]
    if len(after):
        _move(viewer, labeler, int(after[0]))  # already there: the jump moved the cursor
        assert f"frame {after[0]}: pre-label" in said[-1]
    else:
        assert said[-1] == f"no uncertain frame after {start}"
    truth = Labeler(ds, LabelSet(tmp_path / "carol"), domain, viewer, run_ids=ds.run_ids, prelabel="truth",
                    say=said.append)
    truth.open_run(2)
    run_t = truth.session.frame_t
    from nistbench.dataset.frames import run_frames

    assert list(truth.session.states) == list(run_frames(ds.read(ds.run_ids[2]))["truth_state"])
    assert run_t.size == truth.session.n_frames


def test_bad_input(estimation_split, tmp_path):
    ds = estimation_split[0]
    with pytest.raises(LabelError, match="run 'usb-099' is not in"):
        label(ds.root, annotator="a", root=tmp_path, run="usb-099", headless=True, keys=[])
    with pytest.raises(ViewerUnavailable, match="no Rerun viewer answers at rerun\\+http://127.0.0.1:1/proxy"):
        label(ds.root, annotator="a", root=tmp_path, connect="rerun+http://127.0.0.1:1/proxy", keys=[])
