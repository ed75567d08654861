"""A topic map suggested for a bag (``nistbench import BAG --suggest-map``), from its topics, their types and its
TF tree: YAML with a comment on every choice, saying what the bag settles and what is guessed."""

from __future__ import annotations

from pathlib import Path

from nistbench.io.bagfile import bag_topics, open_bag, run_id_of
from nistbench.io.bagmap import TF_TOPICS, TF_TYPE, TYPES, BagError
from nistbench.io.messages import stamp_ns, vec
from nistbench.io.tf import TfTree


def _one(topics: dict[str, str], stream: str) -> tuple[str | None, list[str]]:
    """(the topic when exactly one has a type of ``stream``, every candidate)."""
    found = sorted(t for t, ty in topics.items() if ty in TYPES[stream])
    return (found[0] if len(found) == 1 else None), found


def _tool_frame(tree: TfTree, sensor_frames: set[str]) -> tuple[str | None, str, list[str]]:
    """(the tool frame, why, the candidates): the one moving frame with no moving frame below it, followed down
    through its only static child that is not a sensor's frame."""
    moving = {c for c, e in tree.edges.items() if e.moving}
    below = {c: {d for d in tree.edges if c in [e.parent for e in tree.chain(d)]} for c in moving}
    leaves = sorted(c for c in moving if not below[c] & moving)
    if len(leaves) != 1:
        return None, "", leaves or sorted(tree.edges)
    frame = leaves[0]
    while True:
        children = [c for c, e in tree.edges.items() if e.parent == frame and not e.moving and c not in sensor_frames]
        if len(children) != 1:
            break
        frame = children[0]
    return frame, ("its moving leaf frame" if frame == leaves[0] else
                   f"the static child of its moving leaf frame {leaves[0]}"), leaves


def suggest_map(path: str | Path) -> str:
    """A map for the bag at ``path`` as YAML text, with a comment on every choice: what the bag settles
    (one topic of a stream's types) and what is guessed. Where every choice is unambiguous it imports as is;
    an ambiguous stream is ``TODO`` with its candidates, which the map refuses until one is chosen."""
    from nistbench.recording.schema import CAMERA_FRAME, SENSOR_FRAME

    path = Path(path)
    with open_bag(path) as reader:
        topics = bag_topics(reader)
        tree = TfTree()
        frames: dict[str, str] = {}
        wanted = {t for t in TF_TOPICS if topics.get(t) == TF_TYPE}
        picks = {s: _one(topics, s) for s in ("wrench", "pose", "twist", "image", "camera_info", "joint_states",
                                              "primitive")}
        firsts = {picks[s][0] for s in ("wrench", "image", "camera_info") if picks[s][0]}
        conns = [c for c in reader.connections if c.topic in wanted | firsts]
        try:
            for conn, log_ns, raw in reader.messages(connections=conns):
                if conn.topic in wanted:
                    msg = reader.deserialize(raw, conn.msgtype)
                    for tr in msg.transforms:
                        r = tr.transform.rotation
                        tree.add(tr.header.frame_id, tr.child_frame_id, stamp_ns(tr),
                                 vec(tr.transform.translation), (r.x, r.y, r.z, r.w),
                                 static=conn.topic == "/tf_static")
                elif conn.topic not in frames:
                    msg = reader.deserialize(raw, conn.msgtype)
                    frames[conn.topic] = msg.header.frame_id if hasattr(msg, "header") else ""
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - a damaged bag
            raise BagError(f"rosbags cannot read the bag's messages: {exc}", path=path) from None
    name = run_id_of(path)
    lines = [f"# nistbench import map, suggested from {path.name} by `nistbench import BAG --suggest-map`",
             "# (docs/bring-your-own-bag.md). 'guessed' marks what the bag did not settle: check it.",
             "version: 1",
             f"# task: NAME                               # default: the bag's name ({name})",
             "outcome:      unknown                     # guessed: a bag does not say; success or failure if you know it",
             "time:         header                      # the messages' header stamps (log: the bag's receive times)"]

    def stream(key: str, value: str, note: str) -> None:
        lines.append(f"{key + ':':<14}{value:<27} # {note}")  # YAML: a comment needs a space before its #

    def todo(key: str, candidates: list[str], what: str) -> None:
        listing = ", ".join(candidates) if candidates else "none in this bag"
        stream(key, "TODO", f"choose {what}: {listing}")

    topic, found = picks["wrench"]
    if topic:
        frame = frames.get(topic) or SENSOR_FRAME
        stream("wrench", topic, f"the bag's one {topics[topic].rsplit('/', 1)[-1]} topic (frame {frame})")
    else:
        todo("wrench", found, "one WrenchStamped/Wrench topic")
    topic, found = picks["pose"]
    if topic:
        stream("pose", topic, "the bag's one PoseStamped topic")
    elif tree.edges and len(tree.roots) == 1:
        sensors = {frames.get(t, "") for t in firsts} - {""}
        child, why, candidates = _tool_frame(tree, sensors)
        root = tree.roots[0]
        if child:
            lines.append(f"pose:         {{tf: {{parent: {root}, child: {child}}}, at: wrench}}")
            lines.append(f"              # guessed: the TF tree's root ({root}) and {why} ({child}), at the "
                         "wrench's times")
        else:
            lines.append(f"pose:         {{tf: {{parent: {root}, child: TODO}}, at: wrench}}")
            lines.append(f"              # choose the tool frame: {', '.join(candidates)}")
    else:
        what = (f"a PoseStamped topic ({', '.join(found)}) or a TF lookup" if found else
                f"a TF lookup; the TF trees' roots: {', '.join(tree.roots)}" if tree.edges else
                "a PoseStamped topic or a TF lookup (the bag has neither)")
        stream("pose", "TODO", f"choose {what}")
    topic, found = picks["twist"]
    if topic:
        stream("twist", topic, f"the bag's one {topics[topic].rsplit('/', 1)[-1]} topic")
    elif found:
        todo("twist", found, "one TwistStamped/Twist topic, or derive")
    else:
        stream("twist", "derive", "guessed: no twist topic; finite differences of the pose")
    topic, found = picks["image"]
    if topic:
        stream("image", topic, f"the bag's one camera topic ({topics[topic].rsplit('/', 1)[-1]}, frame "
                               f"{frames.get(topic) or CAMERA_FRAME})")
    else:
        todo("image", found, "one CompressedImage/Image topic")
    for key, what in (("camera_info", "CameraInfo"), ("joint_states", "JointState")):
        topic, found = picks[key]
        if topic:
            stream(key, topic, f"the bag's one {what} topic")
        elif found:
            lines.append(f"# {key}: one of {', '.join(found)}   # optional")
    topic, found = picks["primitive"]
    if topic:
        stream("primitive", topic, "guessed: the bag's one String topic, read as primitive names")
    elif found:
        lines.append(f"primitive:    none                        # guessed: or one of the String topics "
                     f"{', '.join(found)}")
    else:
        stream("primitive", "none", "no String topic: the run has no primitive")
    used = {topic for topic, _ in picks.values() if topic}
    if not picks["pose"][0] and tree.edges and len(tree.roots) == 1:
        used |= wanted  # the TF lookup reads /tf and /tf_static
    copied = sorted(set(topics) - used)
    stream("extras", "all", "the topics the map does not read, copied unchanged as extra channels: "
           + (", ".join(copied) if copied else "none in this bag"))
    return "\n".join(lines) + "\n"


__all__ = [
    "suggest_map",
]
