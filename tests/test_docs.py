"""The docs site (``mkdocs.yml``, ``docs/``): it builds with ``mkdocs build --strict``, and the code blocks its
pages mark to run do run as written, so the pages cannot drift from the CLI and the API.

A fenced block right after a ``<!-- run -->`` line is part of its page's executed path. A page's marked blocks
run in order, in one fresh temporary folder as the working directory (the repository's labels, splits and
results are never touched), with this interpreter's ``bin`` folder (the venv's) first on ``PATH``:

* a ```` ```bash ```` block runs with ``bash -euo pipefail``;
* a ```` ```python ```` block runs with this interpreter (``python -c``, so it imports what earlier blocks wrote
  into the folder);
* a block with a ``title="NAME"`` attribute (any language) is written to the file ``NAME`` instead of run.

Each must exit 0 within what is left of its page's time budget.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
MARK = "<!-- run -->"
FENCE = re.compile(r"^<!-- run -->\n```(?P<lang>[\w-]+)(?P<attrs>[^\n]*)\n(?P<body>.*?)\n```$", re.M | re.S)
TITLE = re.compile(r'title="(?P<name>[^"]+)"')

# page -> (time budget in s, files its blocks must have made, relative to the folder they ran in)
PAGES = {
    "getting-started.md": (480, ["data/demo/manifest.parquet", "data/quick/manifest.parquet",
                                 "labels/quick/truth/usb-000.yaml", "labels/splits/quick/kfold.json",
                                 "results/quick/kfold/summary.md", "results/quick/kfold/scores.png",
                                 "results/quick/online/summary.md", "results/quick/online/runs/usb-pred-mf-00.mcap"]),
    "bring-your-own-bag.md": (240, ["bags/usb-000/metadata.yaml", "data/imported/runs/usb-000.mcap",
                                    "data/imported/import.json", "data/live/runs/live-000.mcap",
                                    "data/mine/runs/usb-000.mcap", "export/imported-lerobot/meta/info.json"]),
    "add-an-estimator.md": (240, ["force_hmm.py", "models/Force-HMM.nbm"]),
    "add-a-domain.md": (240, ["insertion-coarse.yaml", "coarse/quick/truth/usb-000.yaml"]),
}


@dataclass(frozen=True)
class Block:
    """A code block of a page marked to run: its language, the file it is written to (None: run it), its text."""

    lang: str
    file: str | None
    body: str
    line: int  # the line of the page where its fence opens


def marked_blocks(text: str) -> list[Block]:
    """The blocks of a page's Markdown marked to run, in order. A marker not followed by a fence is refused."""
    blocks = []
    for m in FENCE.finditer(text):
        title = TITLE.search(m["attrs"])
        blocks.append(Block(m["lang"], title["name"] if title else None, m["body"],
                            text.count("\n", 0, m.start()) + 2))
    markers = text.count(MARK + "\n```")
    if markers != len(blocks) or text.count(MARK) != markers:
        raise ValueError(f"{text.count(MARK)} {MARK} markers but {len(blocks)} marked blocks: a marker must be "
                         f"followed at once by a fenced block that closes")
    return blocks


def run_page(page: str, cwd: Path, budget_s: float) -> list[tuple[Block, float]]:
    """Run a page's marked blocks in ``cwd``; each block's wall time."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
           "MPLBACKEND": "Agg"}
    deadline = time.monotonic() + budget_s
    timings = []
    for block in marked_blocks((DOCS / page).read_text()):
        if block.file is not None:
            (cwd / block.file).write_text(block.body + "\n")
            timings.append((block, 0.0))
            continue
        if block.lang == "bash":
            command = ["bash", "-euo", "pipefail", "-c", block.body]
        elif block.lang == "python":
            command = [sys.executable, "-c", block.body]
        else:
            raise AssertionError(f"{page}:{block.line}: a marked {block.lang} block has no title=\"FILE\" and "
                                 f"cannot be run")
        left = deadline - time.monotonic()
        assert left > 0, f"{page}: out of its {budget_s:.0f} s before the block at line {block.line}"
        t0 = time.monotonic()
        try:
            done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=left)
        except subprocess.TimeoutExpired as exc:
            raise AssertionError(f"{page}:{block.line}: still running at the page's {budget_s:.0f} s budget:\n"
                                 f"{block.body}\n--- output ---\n{_tail(exc.stdout)}{_tail(exc.stderr)}") from None
        timings.append((block, time.monotonic() - t0))
        assert done.returncode == 0, (f"{page}:{block.line}: exit status {done.returncode}:\n{block.body}\n"
                                      f"--- stdout ---\n{_tail(done.stdout)}\n--- stderr ---\n{_tail(done.stderr)}")
    return timings


def _tail(text: str | bytes | None, n: int = 4000) -> str:
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    return (text or "")[-n:]


def _tree(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")} if folder.exists() else set()


# --- the site --------------------------------------------------------------------------------------------------

def test_site_builds_strictly(tmp_path):
    site = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
                           str(ROOT / "mkdocs.yml"), "--site-dir", str(site)], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, f"mkdocs build --strict failed:\n{done.stdout[-3000:]}\n{done.stderr[-6000:]}"
    for page in ("index.html", "getting-started/index.html", "bring-your-own-bag/index.html",
                 "add-an-estimator/index.html", "add-a-domain/index.html", "methods/index.html"):
        assert (site / page).is_file(), f"{page} is not in the built site"
    # the recording format is the repository's recordings_schema/README.md, with the .msg definitions
    schema = (site / "recording-format" / "index.html").read_text()
    assert "Crash safety" in schema and "nistbench_msgs/msg/Belief" in schema and 'href="#message-definitions"' in schema
    # the API pages are generated from the docstrings
    api = {name: (site / "api" / name / "index.html").read_text()
           for name in ("recording", "dataset", "estimation-base", "estimation-bayes-filter", "bench-evaluate",
                        "online-experiment", "cache", "executors")}
    assert "Writes a run to" in api["recording"] and "read_run" in api["recording"] and "RunInfo" in api["recording"]
    assert "The frames table of every run" in api["dataset"] and "Dataset" in api["dataset"]
    assert "predict_proba" in api["estimation-base"] and "register" in api["estimation-base"]
    assert "forward_filter" in api["estimation-bayes-filter"] and "OnlineFilter" in api["estimation-bayes-filter"]
    assert "EvalConfig" in api["bench-evaluate"] and "OnlineConfig" in api["online-experiment"]
    assert "code_digest" in api["cache"] and "run_tasks" in api["executors"]
    assert "training_frames" in api["estimation-base"] and "resolve_method" in api["estimation-base"]


def test_marked_blocks_are_read_in_order():
    text = ("# A page\n\n<!-- run -->\n```python title=\"mod.py\"\nX = 1\n```\n\n```bash\nnot marked\n```\n\n"
            "<!-- run -->\n```bash\necho one\necho two\n```\n")
    blocks = marked_blocks(text)
    assert [(b.lang, b.file, b.body, b.line) for b in blocks] == [("python", "mod.py", "X = 1", 4),
                                                                   ("bash", None, "echo one\necho two", 13)]
    with pytest.raises(ValueError, match="followed at once by a fenced block"):
        marked_blocks("<!-- run -->\n\n```bash\necho apart\n```\n")


def test_every_page_with_marked_blocks_is_run():
    marked = sorted(p.name for p in DOCS.glob("*.md") if MARK in p.read_text())
    assert marked == sorted(PAGES), "a page with <!-- run --> blocks must be listed in PAGES to be run"
    for page in PAGES:
        assert marked_blocks((DOCS / page).read_text()), f"{page} has no block marked to run"


# --- the executed pages ----------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("page", list(PAGES))
def test_page_runs_as_written(page, tmp_path):
    budget_s, expected = PAGES[page]
    before = {name: _tree(ROOT / name) for name in ("labels", "results", "models")}
    timings = run_page(page, tmp_path, budget_s)
    missing = [f for f in expected if not (tmp_path / f).is_file()]
    assert not missing, f"{page}: its blocks ran but did not make {', '.join(missing)}"
    assert {name: _tree(ROOT / name) for name in before} == before, f"{page} wrote into the repository"
    print(f"{page}: " + ", ".join(f"line {b.line} {s:.1f} s" for b, s in timings if b.file is None))
