"""The command line as a newcomer reads it: help at 80 columns with every default whole, the README's table of
commands complete, results outside the published folder unless asked, and a demo that does not carry the
published dataset's name."""

import itertools
import re
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from nistbench.cli import app

ROOT = Path(__file__).resolve().parents[2]
runner = CliRunner()


def _commands(group=None, prefix=()):
    group = group or typer.main.get_command(app)
    for name, cmd in group.commands.items():
        if getattr(cmd, "commands", None):
            yield from _commands(cmd, prefix + (name,))
        else:
            yield prefix + (name,), cmd


COMMANDS = list(_commands())


@pytest.mark.parametrize("path", [p for p, _ in COMMANDS] + [()], ids=lambda p: " ".join(p) or "nistbench")
def test_help_at_80_columns(path):
    r = runner.invoke(app, [*path, "--help"], terminal_width=80)
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert all(len(x) <= 80 for x in lines), [x for x in lines if len(x) > 80]
    assert "<bool>" not in r.output
    for line in lines:  # a [default: ...] or [required] note is never split across lines
        assert line.count("[") == line.count("]"), line
    for a, b in itertools.pairwise(lines):  # no word split at a hyphen
        assert not (re.search(r"\w-$", a) and re.match(r"\s*\w", b)), (a, b)
    if path:
        cmd = dict(COMMANDS)[path]
        for p in cmd.params:  # every shown default appears whole, on one line
            if getattr(p, "show_default", True) is False or p.default in (None, False) or p.name == "help":
                continue
            value = p.default.value if hasattr(p.default, "value") else p.default
            assert any(f"[default: {value}" in x for x in lines), (p.name, value, r.output)


def test_root_help_has_a_whole_line_per_command():
    r = runner.invoke(app, ["--help"], terminal_width=100)
    commands = r.output.split("Commands:")[1]
    assert "..." not in commands  # no summary cut short


def test_readme_lists_every_command():
    readme = (ROOT / "README.md").read_text()
    table = {m.group(1) for m in re.finditer(r"^\| `([a-z -]+)` \|", readme, re.MULTILINE)}
    assert table == {" ".join(p) for p, _ in COMMANDS}


def test_out_and_publish_exclude_each_other(tmp_path):
    r = runner.invoke(app, ["eval", "--dataset", str(tmp_path), "--protocol", "kfold", "--out", str(tmp_path / "r"),
                            "--publish"])
    assert r.exit_code == 2
    assert "give --out or --publish, not both" in r.output


def test_results_go_outside_the_published_folder_unless_asked():
    from nistbench.bench.config import EvalConfig
    from nistbench.bench.evaluate import default_out

    config = EvalConfig(dataset="data/nist-sim-v1", protocol="loto")
    assert default_out(config) == Path("results/nist-sim-v1/loto")
    assert default_out(config, publish=True) == Path("benchmarks/results/nist-sim-v1/loto")


def test_a_demo_of_other_settings_has_its_own_name(tmp_path):
    """`record` with settings other than the definition's (here: one task of the quick scale) names the dataset
    `<definition>-custom` and says what differs, in its definition file and its progress."""
    import yaml

    r = runner.invoke(app, ["record", "--quick", "--tasks", "usb", "--out", str(tmp_path / "demo")])
    assert r.exit_code == 0, r.output
    d = yaml.safe_load((tmp_path / "demo" / "definition.yaml").read_text())
    assert d["name"] == "nist-sim-v1-quick-custom"
    assert d["description"] == "The nist-sim-v1-quick settings with tasks usb."


def test_the_published_settings_keep_their_name():
    from nistbench.sim import dataset as simds

    base = simds.DatasetDefinition()
    assert simds.variant(base, base.replace(runs_per_task=15, tasks=base.tasks)) == base
    changed = simds.variant(base, base.replace(runs_per_task=1))
    assert changed.name == "nist-sim-v1-custom"
    assert changed.description == "The nist-sim-v1 settings with runs_per_task 1."
