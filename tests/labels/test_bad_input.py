"""Each kind of bad label file is refused by `labels check` and `labels agree`: exit 2, one `error:` line per
problem naming the file, no traceback, and no file under the labels root changed."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.dataset import Dataset
from nistbench.labels import LabelError, LabelSet, RunLabels, segments_from_frames
from nistbench.labels.agreement import agreement
from nistbench.labels.labelset import LabelProblems, frame_times, read, to_text

runner = CliRunner()


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A dataset of two scripted runs and the valid text of each run's labels (FREE, then ONSURFACE)."""
    out = tmp_path_factory.mktemp("badlabels") / "ds"
    result = runner.invoke(app, ["record", "--source", "scripted", "--runs", "2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    ds = Dataset.open(out)
    good = {}
    for run_id in ds.run_ids:
        t = frame_times(ds, run_id)
        states = np.array(["FREE"] * (len(t) // 2) + ["ONSURFACE"] * (len(t) - len(t) // 2), object)
        good[run_id] = to_text(RunLabels(run_id, "b", ("insertion", 1), segments_from_frames(t, states)))
    run, other = ds.run_ids
    t = frame_times(ds, run)
    f = SimpleNamespace(run=run, other=other, t0=int(t[0]), mid=int(t[len(t) // 2]), end=int(t[-1]),
                        good=good[run])
    f.head = (f"format: nistbench-labels/1\nrun_id: {run}\nannotator: b\ndomain: {{name: insertion, version: 1}}\n"
              f"segments:\n")
    return ds, good, f


def label_root(tmp_path, good) -> Path:
    """labels/ds/{a,b}/ holding the valid files of both runs, each with an edit log of one person's change
    (a person's set: `labels check` wants one)."""
    from nistbench.labels import editlog
    from nistbench.labels.labelset import log_path

    root = tmp_path / "labels"
    for annotator in ("a", "b"):
        (root / "ds" / annotator).mkdir(parents=True)
        for run_id, text in good.items():
            (root / "ds" / annotator / f"{run_id}.yaml").write_text(text)
            editlog.append(log_path(root / "ds" / annotator / f"{run_id}.yaml"), annotator=annotator,
                           run_id=run_id, change={"op": "set", "from_frame": 1, "to_frame": 2, "state": "FREE",
                                                  "was": "FREE"})
    return root


def snapshot(root: Path) -> dict[str, str]:
    """Every entry under root: a file's SHA-256, or the kind of anything else (folder, FIFO, link)."""
    found = {}
    for p in sorted(root.rglob("*")):
        if p.is_symlink():
            found[str(p)] = f"link to {os.readlink(p)}"
        elif p.is_file():
            found[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            found[str(p)] = "folder" if p.is_dir() else "other"
    return found


def refused(args, expected: list[str], files: list[Path], root: Path) -> None:
    """The command exits 2 with exactly one `error:` line per expected text, in order, each naming its file (the
    one of ``files`` at the same place, or the only one); nothing under ``root`` changes."""
    before = snapshot(root)
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output and result.stdout == "", result.output
    lines = result.stderr.splitlines()
    assert len(lines) == len(expected), result.stderr
    for i, (line, text) in enumerate(zip(lines, expected)):
        path = files[i] if len(files) > 1 else files[0]
        assert line.startswith(f"error: {path}: "), line
        assert text in line, (text, line)
        assert len(line) < 400, line  # what the file holds is quoted short
    assert snapshot(root) == before


def both_commands(ds, root, expected, bad: Path) -> None:
    refused(["labels", "check", str(ds.root), "--annotator", "b", "--root", str(root)], expected, [bad], root)
    refused(["labels", "agree", "a", "b", "--dataset", str(ds.root), "--root", str(root)], expected, [bad], root)


# A list whose text is 1 kB and whose value nests 9^9 numbers: quoted whole, an error line would never end
BOMB = "[&a0 [1, 1, 1, 1, 1, 1, 1, 1, 1], " + ", ".join(
    f"&a{k} [" + ", ".join([f"*a{k - 1}"] * 9) + "]" for k in range(1, 9)) + "]"

MUST = "segment 0 must be [start_ns, end_ns, state], got "

# name -> (what replaces b's label file of the first run: text, bytes, or a function of the path; the texts of
# its error lines, one per problem)
CASES = {
    "non-utf8 byte": (lambda f: f.good.encode().replace(b"FREE", b"FR\xffEE"),
                      ["not UTF-8 text (byte 0xff at line 8)"]),
    "latin-1 text": (lambda f: f.good.replace("annotator: b", "annotator: bé").encode("latin-1"),
                     ["not UTF-8 text (byte 0xe9 at line 3)"]),
    "utf-16": (lambda f: f.good.encode("utf-16"), ["not UTF-8 text (byte 0xff at line 1)"]),
    "start 2^70": (lambda f: f.head + f"- [{2**70}, {f.end}, FREE]\n",
                   [f"segment 0: start_ns {2**70} is not a log time (0 to 2^63-1 ns)"]),
    "end 2^63": (lambda f: f.head + f"- [{f.t0}, {2**63}, FREE]\n", [f"segment 0: end_ns {2**63} is not a log time"]),
    "negative start": (lambda f: f.head + f"- [-5, {f.end}, FREE]\n", ["segment 0: start_ns -5 is not a log time"]),
    "5000 digits": (lambda f: f.head + f"- [{'9' * 5000}, {f.end}, FREE]\n",
                    ["not valid YAML (a value cannot be read"]),
    "folder of the file's name": ("folder", ["is a folder, not a label file"]),
    "fifo": ("fifo", ["is not a regular file"]),
    "dangling link": ("dangling", ["label file not found"]),
    "empty file": ("", ["not a label file (format must be 'nistbench-labels/1')"]),
    "yaml list": ("- 1\n- 2\n", ["not a label file"]),
    "yaml scalar": ("FREE\n", ["not a label file"]),
    "not yaml": (lambda f: f.good.replace("segments:", "segments: [[", 1), ["not valid YAML at line"]),
    "unknown state": (lambda f: f.good.replace("ONSURFACE", "ONSURFAC"), ["unknown state 'ONSURFAC' at"]),
    "overlap": (lambda f: f.head + f"- [{f.t0}, {f.mid}, FREE]\n- [{f.mid - 10**9}, {f.end}, ONSURFACE]\n",
                ["overlap from"]),
    "gap": (lambda f: f.head + f"- [{f.t0}, {f.mid}, FREE]\n- [{f.mid + 10**9}, {f.end}, ONSURFACE]\n", ["gap from"]),
    "end before start": (lambda f: f.head + f"- [{f.t0}, {f.mid}, FREE]\n- [{f.mid}, {f.mid - 5}, ONSURFACE]\n",
                         ["segment 1 ends before it starts", "not every frame"]),
    "short of the last frame": (lambda f: f.head + f"- [{f.t0}, {f.mid}, FREE]\n", ["not every frame"]),
    "forbidden transition": (lambda f: f.good.replace("ONSURFACE", "SEARCHING"),
                             ["transition FREE -> SEARCHING at"]),
    "another domain": (lambda f: f.good.replace("name: insertion", "name: cable-routing"),
                       ["labelled for domain 'cable-routing' v1, not 'insertion' v1"]),
    "several problems": (lambda f: f.head + f"- [{f.t0}, {f.mid}, FLYING]\n- [{f.mid + 1}, {f.end}, HOVERING]\n",
                         ["gap from", "unknown state 'FLYING'", "unknown state 'HOVERING'"]),
    "nan start": (lambda f: f.head + f"- [.nan, {f.end}, FREE]\n", [f"{MUST}[nan, "]),
    "inf end": (lambda f: f.head + f"- [{f.t0}, .inf, FREE]\n", [", inf, 'FREE']"]),
    "string start": (lambda f: f.head + f"- ['{f.t0}', {f.end}, FREE]\n", [f"{MUST}['17"]),
    "float start": (lambda f: f.head + f"- [1.7e+18, {f.end}, FREE]\n", [f"{MUST}[1.7e+18, "]),
    "10 kB state": (lambda f: f.good.replace("ONSURFACE", "X" * 10_000), ["unknown state 'XXXXXXXXX"]),
    "10 kB domain name": (lambda f: f.good.replace("name: insertion", "name: " + "y" * 10_000),
                          ["labelled for domain 'yyyyyyy"]),
    "bool end": (lambda f: f.head + f"- [{f.t0}, true, FREE]\n", ["segment 0 must be"]),
    "number state": (lambda f: f.head + f"- [{f.t0}, {f.end}, 3]\n", ["segment 0 must be"]),
    "two values": (lambda f: f.head + f"- [{f.t0}, FREE]\n", ["segment 0 must be"]),
    "no segments": (lambda f: f.head[:-1] + " []\n", ["segments must be a non-empty list"]),
    "run_id twice": (lambda f: f.good.replace("annotator:", f"run_id: {f.other}\nannotator:"),
                     ["not valid YAML at line 3 (key 'run_id' is given twice)"]),
    "segments twice": (lambda f: f.good + "segments:\n- [1, 2, FREE]\n", ["key 'segments' is given twice"]),
    "another run's id": (lambda f: f.good.replace(f"run_id: {f.run}", f"run_id: {f.other}"),
                         ["does not match the file name"]),
    "run_id a number": (lambda f: f.good.replace(f"run_id: {f.run}", "run_id: 12"), ["run_id must be text"]),
    "run_id a date of month 13": (lambda f: f.good.replace(f"run_id: {f.run}", "run_id: 2026-13-45"),
                                  ["a value cannot be read: month must be in 1..12"]),
    "bad tagged value": (lambda f: f.good.replace("annotator: b", "annotator: !!int b"),
                         ["not valid YAML (a value cannot be read"]),
    "python tag": (lambda f: f.good.replace("annotator: b", "annotator: !!python/object/apply:os.getpid []"),
                   ["not valid YAML at line 3"]),
    "unhashable key": (lambda f: f.good + "? [a, b]\n: 1\n", ["not valid YAML"]),
    "integer key": (lambda f: f.good + "1: x\n", ["unknown key(s) 1"]),
    "version true": (lambda f: f.good.replace("version: 1", "version: true"),
                     ["domain must be {name: ..., version: N}"]),
    "nested 2000 deep": (lambda f: f.head + "- " + "[" * 2000 + "]" * 2000 + "\n", ["nested too deeply"]),
    "alias bomb run_id": (lambda f: f.good.replace(f"run_id: {f.run}", f"run_id: {BOMB}"),
                          ["run_id must be text (quoted if it looks like a number), got [[1, 1, 1, 1, ...], "]),
    "alias bomb segment": (lambda f: f.head + f"- {BOMB}\n",
                           [f"{MUST}[[1, 1, 1, 1, ...], "]),
}


def _replace(path: Path, content, f) -> None:
    path.unlink()
    if content == "folder":
        path.mkdir()
    elif content == "fifo":
        os.mkfifo(path)
    elif content == "dangling":
        path.symlink_to(path.with_name("nowhere.yaml"))
    else:
        content = content(f) if callable(content) else content
        path.write_bytes(content if isinstance(content, bytes) else content.encode())


@pytest.mark.parametrize("name", list(CASES))
def test_a_bad_label_file_is_one_line_per_problem(world, tmp_path, name):
    ds, good, f = world
    content, expected = CASES[name]
    if content == "fifo" and not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this system")
    root = label_root(tmp_path, good)
    bad = root / "ds" / "b" / f"{f.run}.yaml"
    _replace(bad, content, f)
    both_commands(ds, root, expected, bad)


@pytest.mark.parametrize("change", ["bom", "crlf", "bom and crlf"])
def test_a_byte_order_mark_and_crlf_line_ends_are_accepted(world, tmp_path, change):
    ds, good, f = world
    root = label_root(tmp_path, good)
    path = root / "ds" / "b" / f"{f.run}.yaml"
    text = f.good.replace("\n", "\r\n") if "crlf" in change else f.good
    path.write_bytes(("\ufeff" if "bom" in change else "").encode() + text.encode())
    before = snapshot(root)
    result = runner.invoke(app, ["labels", "check", str(ds.root), "--annotator", "b", "--root", str(root)])
    assert result.exit_code == 0 and "no problems" in result.output, result.output
    result = runner.invoke(app, ["labels", "agree", "a", "b", "--dataset", str(ds.root), "--root", str(root)])
    assert result.exit_code == 0 and "agreement 1.000" in result.output, result.output
    assert snapshot(root) == before
    assert read(path).segments.equals(read(root / "ds" / "a" / f"{f.run}.yaml").segments)


def test_agree_lists_the_problems_of_both_sets(world, tmp_path):
    ds, good, f = world
    root = label_root(tmp_path, good)
    bad_a = root / "ds" / "a" / f"{f.other}.yaml"
    bad_a.write_text(good[f.other].replace("name: insertion", "name: cable-routing"))
    bad_b = root / "ds" / "b" / f"{f.run}.yaml"
    bad_b.write_text(f.good.replace("ONSURFACE", "ONSURFAC"))
    # runs in order, each run's set a before set b
    refused(["labels", "agree", "a", "b", "--dataset", str(ds.root), "--root", str(root)],
            ["unknown state 'ONSURFAC'", "labelled for domain 'cable-routing'"], [bad_b, bad_a], root)
    with pytest.raises(LabelProblems, match=r"unknown state 'ONSURFAC' .*\(and 1 more problem\(s\)\)") as info:
        from nistbench.domain import load_domain

        agreement(ds, LabelSet(root / "ds" / "a"), LabelSet(root / "ds" / "b"), load_domain())
    assert [line.split(": ")[0] for line in info.value.lines] == [str(bad_b), str(bad_a)]


def test_check_names_the_file_of_a_missing_run_and_of_a_run_the_dataset_lacks(world, tmp_path):
    ds, good, f = world
    root = label_root(tmp_path, good)
    missing = root / "ds" / "b" / f"{f.run}.yaml"
    missing.unlink()
    extra = root / "ds" / "b" / "not-a-run.yaml"
    extra.write_text(f.good.replace(f"run_id: {f.run}", "run_id: not-a-run"))
    refused(["labels", "check", str(ds.root), "--annotator", "b", "--root", str(root)],
            ["not labelled (no such file)", "labels a run the dataset does not have"], [missing, extra], root)


def test_a_label_set_that_is_not_there_is_one_line(world, tmp_path):
    ds, good, _ = world
    root = label_root(tmp_path, good)
    absent = root / "ds" / "nobody"
    refused(["labels", "check", str(ds.root), "--annotator", "nobody", "--root", str(root)],
            ["no label set here (not a folder)"], [absent], root)
    refused(["labels", "agree", "a", "nobody", "--dataset", str(ds.root), "--root", str(root)],
            ["no label set here (not a folder)"], [absent], root)


def test_read_names_the_file(tmp_path):
    path = tmp_path / "r.yaml"
    path.mkdir()
    with pytest.raises(LabelError) as info:
        read(path)
    assert str(info.value) == f"{path}: is a folder, not a label file"
