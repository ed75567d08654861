"""A bag's topics kept unchanged as extra channels of an imported run, and reading them back.

An extra channel (``Run.extra_topics``: topic -> type) holds its topic's messages as ROS 2 CDR under the type's
``ros2msg`` definition with every type it uses (rosbag2's text: the type's fields, then each dependency after a
line of 80 ``=`` and ``MSG: pkg/Name``), so Foxglove, rerun and any MCAP reader decode it:

* a rosbag2 message: its bytes as they are, under the definition of the bag's own types;
* a ROS 1 message: migrated to the ROS 2 (Humble) type of its name (fields matched by name: the header's ``seq``
  dropped, ``K`` to ``k`` and so on) and serialized; a type Humble lacks (a package of your own) gets its fields
  from the bag's definition, with ROS 2's ``std_msgs/Header``.

:func:`read_extra` reads an extra channel of a run back, each message decoded by rosbags.
"""

from __future__ import annotations

from pathlib import Path

_HEADER = "std_msgs/msg/Header"


class Ros2Copy:
    """ROS 2 definitions and CDR of one opened bag's messages (``reader``: a ``rosbags.highlevel.AnyReader``);
    for a ROS 1 bag, a ROS 2 (Humble) type store of its own, to which the bag's other types are added."""

    def __init__(self, reader) -> None:
        self.reader = reader
        self._store = None  # ROS 1 only: Humble's types and the bag's types Humble lacks
        self._migrated: dict = {}  # rosbags' cache of migration plans and default messages

    def has_type(self, msgtype: str) -> bool:
        """Whether the bag defines ``msgtype`` (a connection without a definition leaves it unknown)."""
        return msgtype in self.reader.typestore.fielddefs

    def has_header(self, msgtype: str) -> bool:
        """Whether ``msgtype`` has a ``std_msgs/Header`` field named ``header`` (a stamped type)."""
        fields = self.reader.typestore.fielddefs[msgtype][1]
        return any(name == "header" and kind[1] == _HEADER for name, kind in fields)

    def definition(self, msgtype: str) -> str:
        """The ``ros2msg`` text of ``msgtype``, as rosbag2 writes it."""
        if self.reader.is2:
            return self.reader.typestore.generate_msgdef(msgtype, ros_version=2)[0]
        return self._ros2_store(msgtype).generate_msgdef(msgtype, ros_version=2)[0]

    def cdr(self, msgtype: str, raw, msg) -> bytes:
        """The message as ROS 2 CDR: a rosbag2 message's bytes (``raw``) as they are; a ROS 1 message (``msg``,
        decoded) migrated to its ROS 2 type and serialized."""
        if self.reader.is2:
            return bytes(raw)
        from rosbags.convert.converter import migrate_message

        store = self._ros2_store(msgtype)
        migrated = migrate_message(self.reader.typestore, store, msgtype, msgtype, self._migrated, msg)
        return bytes(store.serialize_cdr(migrated, msgtype))

    def _ros2_store(self, msgtype: str):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        if self._store is None:
            self._store = get_typestore(Stores.ROS2_HUMBLE)
        if msgtype not in self._store.fielddefs:  # the bag's ROS 1 definition, in ROS 2 names; Humble's types kept
            text = self.reader.typestore.generate_msgdef(msgtype, ros_version=2)[0]
            types = get_types_from_msg(text, msgtype)
            self._store.register({k: v for k, v in types.items() if k not in self._store.fielddefs})
        return self._store


def read_extra(run, topic: str) -> list[tuple[int, object]]:
    """The messages of the extra channel ``topic`` of a run (a :class:`~nistbench.recording.Run` or the path of
    its file): ``(t_ns, message)`` in file order, ``t_ns`` the message's sample time (its log time in the run),
    each message decoded by rosbags from the channel's definition. :class:`~nistbench.errors.StreamError` when
    the run has no such channel."""
    from rosbags.highlevel import AnyReader

    from nistbench.errors import StreamError

    path = Path(getattr(run, "path", run))
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            from nistbench.recording.schema import CHANNEL_BY_TOPIC

            extra = sorted({c.topic for c in reader.connections} - set(CHANNEL_BY_TOPIC))
            raise StreamError(f"no extra channel {topic} (its extra channels: {', '.join(extra) or 'none'})",
                              path=path)
        return [(int(t), reader.deserialize(raw, conn.msgtype)) for conn, t, raw in reader.messages(conns)]


__all__ = ["Ros2Copy", "read_extra"]
