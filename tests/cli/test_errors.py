"""Every command goes through the CLI's one handler: known errors are one line and exit 2, Ctrl-C is one line and
exit 130, a bug keeps its traceback; warnings are logging records rendered on stderr."""

import logging

import pytest
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.dataset import Dataset
from nistbench.errors import DatasetError
from nistbench.estimation.base import EstimatorError

runner = CliRunner()


def _raise(exc):
    def raiser(*args, **kwargs):
        raise exc

    return raiser


@pytest.mark.parametrize("args", [["fit", "d"], ["labels", "check", "d"], ["export", "d"]])
def test_known_error_is_one_line_exit_2(monkeypatch, args):
    monkeypatch.setattr(Dataset, "open", _raise(EstimatorError("no label set 'truth' for d")))
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert result.stderr.strip().splitlines() == ["error: no label set 'truth' for d"]
    assert "Traceback" not in result.output and result.stdout == ""


def test_ctrl_c_is_one_line_exit_130(monkeypatch):
    monkeypatch.setattr(Dataset, "open", _raise(KeyboardInterrupt()))
    result = runner.invoke(app, ["fit", "d"])  # a command without a note
    assert result.exit_code == 130, result.output
    assert result.stderr.strip().splitlines() == ["interrupted"]
    result = runner.invoke(app, ["labels", "from-truth", "d"])  # a nested command
    assert result.exit_code == 130 and result.stderr.strip() == "interrupted"
    # a command that says what it keeps
    result = runner.invoke(app, ["record", "--source", "scripted", "--runs", "1", "--out", "d", "--jobs", "2"])
    assert result.exit_code == 2 and "apply to --source sim only" in result.stderr  # known error raised in the CLI
    monkeypatch.setattr("nistbench.sim.scripted.record_dataset", _raise(KeyboardInterrupt()))
    result = runner.invoke(app, ["record", "--source", "scripted", "--runs", "1", "--out", "d"])
    assert result.exit_code == 130
    assert result.stderr.strip().splitlines() == ["interrupted: finished runs in d are kept; the same command resumes"]


def test_unexpected_error_keeps_its_traceback(monkeypatch):
    monkeypatch.setattr(Dataset, "open", _raise(ZeroDivisionError("a bug")))
    result = runner.invoke(app, ["fit", "d"])
    assert isinstance(result.exception, ZeroDivisionError)  # not swallowed: Python prints its traceback
    assert "error:" not in result.stderr


def test_warnings_are_logging_records_on_stderr(monkeypatch):
    def warn_then_fail(*args, **kwargs):
        logging.getLogger("nistbench.dataset.manifest").warning("run r-1 has no frames")
        raise DatasetError("no runs")

    monkeypatch.setattr(Dataset, "open", warn_then_fail)
    for _ in range(2):  # one handler, however many commands run in the process
        result = runner.invoke(app, ["export", "d"])
        assert result.exit_code == 2
        lines = result.stderr.strip().splitlines()
        assert lines[0] == "warning: run r-1 has no frames", lines
        assert lines[1] == "error: no runs"
