"""`nistbench info` refuses what read_run and doctor refuse in a run's shape (required channels, their schemas,
the format version), after printing what it can; content checks stay the doctor's."""

import json

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from nistbench.cli import app
from nistbench.errors import FormatError
from nistbench.recording import read_run
from nistbench.recording.writer import start_writer

runner = CliRunner()


def rewrite(src, dst, *, drop_topic=None, schema_names=None, run_metadata=None):
    """A copy of a recording through the mcap library: without a topic, with renamed schemas, or other metadata."""
    schema_names = schema_names or {}
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        metadata = [(m.name, m.metadata) for m in reader.iter_metadata()]
        w = start_writer(g)
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic == drop_topic:
                continue
            if channel.id not in channels:
                if schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema_names.get(schema.name, schema.name), schema.encoding,
                                                           schema.data)
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id],
                                                          channel.metadata)
            w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                          message.sequence)
        for name, data in metadata:
            w.add_metadata(name, {**data, **(run_metadata or {})} if name == "run" else data)
        w.finish()
    return dst


def one_error_line(result):
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in result.output, result.output
    return lines[0]


def test_info_of_a_good_run_exits_0(make_run):
    path, _ = make_run("run-0000")
    result = runner.invoke(app, ["info", str(path)])
    assert result.exit_code == 0, result.output
    assert "/robot/wrench" in result.stdout and result.stderr == ""


def test_info_refuses_a_run_without_wrench_after_its_summary(make_run, tmp_path):
    path, _ = make_run("run-0000")
    bad = rewrite(path, tmp_path / "nowrench.mcap", drop_topic="/robot/wrench")
    with pytest.raises(FormatError, match="required channel missing: /robot/wrench"):
        read_run(bad)  # what the reader refuses ...
    result = runner.invoke(app, ["info", str(bad)])
    assert result.exit_code == 2, result.output  # ... info refuses too
    assert "/robot/ee_pose" in result.stdout and "run-0000" in result.stdout  # the summary it could print
    assert one_error_line(result) == (f"error: {bad}: required channel missing: /robot/wrench; run `nistbench "
                                      f"doctor {bad}` for the content checks")
    assert runner.invoke(app, ["doctor", str(bad)]).exit_code == 2


def test_info_refuses_a_wrong_schema_and_another_format_version(make_run, tmp_path):
    path, _ = make_run("run-0000")
    bad = rewrite(path, tmp_path / "schema.mcap", schema_names={"geometry_msgs/msg/WrenchStamped": "foo_msgs/msg/Bar"})
    result = runner.invoke(app, ["info", str(bad)])
    assert result.exit_code == 2 and "foo_msgs/msg/Bar" in result.stdout
    line = one_error_line(result)
    assert "/robot/wrench has schema 'foo_msgs/msg/Bar'" in line and line.endswith("for the content checks")

    v2 = rewrite(path, tmp_path / "v2.mcap", run_metadata={"format_version": json.dumps(2)})
    result = runner.invoke(app, ["info", str(v2)])
    assert result.exit_code == 2
    line = one_error_line(result)
    assert "recording format v2 is not supported" in line and line.endswith(f"`nistbench doctor {v2}` for the "
                                                                          f"content checks")
