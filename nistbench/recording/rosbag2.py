"""The ``rosbag2`` metadata record of a format-v1.1 file: the bag's description as rosbag2's MCAP storage keeps it.

rosbag2 (Iron and later) writes, beside ``metadata.yaml``, one MCAP metadata record named ``rosbag2`` whose key
``serialized_metadata`` holds the YAML of ``rosbag2_bagfile_information`` (version 9: format version, storage,
the file, start time and duration, message counts per topic with each topic's type, serialization format,
offered QoS profiles and type description hash). A ``.mcap`` file with it describes itself to ROS 2 tooling
without a ``metadata.yaml``; ``tests/recording/test_rosbag2.py`` writes the record out as one and opens the file with
rosbags' rosbag2 reader. The QoS profiles are read and written with rosbags (``parse_qos``, ``dump_qos_v9``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import lru_cache

import yaml

METADATA_NAME = "rosbag2"
METADATA_KEY = "serialized_metadata"
BAG_VERSION = 9
ROS_DISTRO = "nistbench"  # rosbag2 writes the ROS distribution it ran under; no ROS runs here


@dataclass(frozen=True)
class Topic:
    """One channel as rosbag2 describes it: ``qos`` is the channel's ``offered_qos_profiles`` text (rosbag2's
    v8 YAML, as format v1 writes it), ``type_hash`` its ``RIHS01_...`` hash or ``""`` where unknown."""

    name: str
    type: str
    qos: str
    type_hash: str
    message_count: int


@lru_cache(maxsize=16)
def _qos_v9(text: str) -> list:
    """A channel's v8 QoS text in the metadata's v9 form (rosbags parses it with a YAML library that takes ms)."""
    from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

    return dump_qos_v9(parse_qos(text))


def bagfile_information(file_name: str, topics: list[Topic], start_ns: int, end_ns: int) -> dict:
    """``rosbag2_bagfile_information`` of one file whose messages' log times run from ``start_ns`` to ``end_ns``
    (both 0 without messages)."""
    duration = max(0, end_ns - start_ns)
    count = sum(t.message_count for t in topics)
    return {
        "version": BAG_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [file_name],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                "offered_qos_profiles": copy.deepcopy(_qos_v9(t.qos)),  # no YAML aliases
                                "type_description_hash": t.type_hash},
             "message_count": t.message_count}
            for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start_ns},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": None,
        "ros_distro": ROS_DISTRO,
    }


def metadata_record(file_name: str, topics: list[Topic], start_ns: int, end_ns: int) -> dict[str, str]:
    """The ``rosbag2`` record's key-value map."""
    text = yaml.dump(bagfile_information(file_name, topics, start_ns, end_ns), sort_keys=False,
                     Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper))
    return {METADATA_KEY: text.strip()}
