"""Recording format v1.1: one MCAP file per run (ROS 2 profile, CDR messages). See recordings_schema/README.md."""

from nistbench.recording.metadata import RunInfo, TaskInfo
from nistbench.recording.reader import Run, read_run
from nistbench.recording.schema import CHANNELS, FORMAT_VERSION, ChannelSpec
from nistbench.recording.writer import Recorder, Transform, partial_path

__all__ = ["CHANNELS", "FORMAT_VERSION", "ChannelSpec", "Recorder", "Run", "RunInfo", "TaskInfo", "Transform",
           "partial_path", "read_run"]
