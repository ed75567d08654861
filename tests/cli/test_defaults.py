"""The command line names no policy of its own: the defaults it shows and passes are the library's, read when
needed (``nistbench.cli.common.Default``), so its start-up imports neither numpy nor the library."""

from __future__ import annotations

import subprocess
import sys

from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.cli.common import Default

runner = CliRunner()


def test_a_default_is_read_when_needed():
    reads = []
    d = Default(lambda: reads.append(1) or "x")
    assert not reads
    assert (d(), str(d), f"[default: {d}]") == ("x", "x", "[default: x]") and len(reads) == 3


def test_the_help_shows_the_librarys_defaults():
    from nistbench.estimation.defaults import BENCHMARK_BACKBONE, DEFAULT_BACKBONE
    from nistbench.estimation.registry import DEFAULT_METHOD
    from nistbench.online.config import PAPER_METHODS, PAPER_TASKS

    def shown(*args):
        return " ".join(runner.invoke(app, [*args, "--help"], terminal_width=200).output.split())

    assert f"[default: {DEFAULT_BACKBONE}]" in shown("fit") and f"[default: {DEFAULT_METHOD}]" in shown("fit")
    assert f"[default: {BENCHMARK_BACKBONE}]" in shown("eval") and f"[default: {BENCHMARK_BACKBONE}]" in \
        shown("efficiency")
    online = shown("online")
    assert f"[default: {','.join(PAPER_TASKS)}]" in online and f"[default: {DEFAULT_BACKBONE}]" in online
    assert f"[default: {','.join(m.lower() for m in PAPER_METHODS)}]" in online
    assert f"[default: {DEFAULT_BACKBONE}]" in shown("backbone", "info")


def test_a_run_without_the_option_gets_the_librarys_default(tmp_path, monkeypatch):
    """``nistbench fit`` with neither --method nor --backbone fits the library's default method on its default
    backbone (a real fit of a scripted dataset, read back from the file it saved)."""
    from nistbench.dataset import Dataset
    from nistbench.estimation.base import Estimator
    from nistbench.estimation.defaults import DEFAULT_BACKBONE
    from nistbench.estimation.registry import DEFAULT_METHOD
    from nistbench.labels import from_truth
    from nistbench.sim.scripted import record_dataset

    monkeypatch.chdir(tmp_path)
    record_dataset(tmp_path / "d", runs=4)
    from_truth(Dataset.open(tmp_path / "d"), tmp_path / "labels" / "d" / "truth")
    result = runner.invoke(app, ["fit", "d", "--val-fraction", "0.5"])
    assert result.exit_code == 0, result.output
    est = Estimator.load(tmp_path / "models" / "d" / f"{DEFAULT_METHOD}.nbm")
    assert (est.name, est.backbone) == (DEFAULT_METHOD, DEFAULT_BACKBONE)


def test_start_up_imports_no_library_module_and_no_numpy():
    """Only the light names of the choices (sources, export formats) come with the command line; rich's logging
    and tables come with a command that runs."""
    code = "import sys, nistbench.cli; print(' '.join(sorted(m for m in sys.modules if m.startswith(('nistbench', " \
           "'numpy', 'rich.logging', 'rich.table')))))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(r.stdout.split())
    assert not {m for m in loaded if m.startswith(("numpy", "rich"))}, loaded
    cli = {m for m in loaded if m.startswith("nistbench.cli")}
    assert "nistbench.cli.logs" not in cli
    assert loaded - cli == {"nistbench", "nistbench.errors", "nistbench.export", "nistbench.export.formats",
                            "nistbench.sim", "nistbench.sim.record"}


def test_python_dash_m_runs_the_command_line():
    r = subprocess.run([sys.executable, "-m", "nistbench.cli", "--version"], capture_output=True, text=True,
                       check=False)
    assert r.returncode == 0 and r.stdout.startswith("nistbench ")
