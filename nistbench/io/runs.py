"""The runs cut from a bag by the map's ``runs``: their spans (:func:`run_spans`), each run's samples inside its
span (:func:`cut_run`), and both after the first pass (:func:`read_runs`).

By default the whole bag is one run, its id the bag's name. Cut by time or by a marker topic, the k-th run is
``<bag name>-<kkk>`` (``-000``, ``-001``, ...) and spans start <= t < end; every stream is read and derived (the TF
lookup, the derived twist) over the whole bag, and each run gets the samples inside its span. A run starts at its
first sample.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from nistbench.io.bagdata import BagData, BagRun, Extra, Span
from nistbench.io.bagfile import run_id_of
from nistbench.io.bagmap import BagError, BagMap, RunsByTime
from nistbench.io.reading import read_bag


def run_spans(data: BagData, bag_map: BagMap, name: str) -> list[Span]:
    """The spans of the runs the bag ``data`` (named ``name``: :func:`run_id_of`) gives under the map's ``runs``:

    * none: the whole bag, one run with the bag's name as its id;
    * ``by: time``: each range [start_s, end_s) in seconds from the bag's start (its first message's log time,
      where ``ros2 bag info``, ``rosbag info`` and Foxglove's timeline start), on the map's ``time`` clock; run ids
      ``<name>-000``, ``<name>-001``, ... in the ranges' order; a range that starts after the bag's last sample is
      refused (one that ends after it ends with the bag);
    * ``by: topic``: the marker topic read as a level: a run starts at a ``start`` (String) / ``true`` (Bool)
      message while none is open and ends, exclusive, at the next ``stop`` / ``false``; a run still open at the
      end ends after the bag's last sample; a value that is neither is refused.
    """
    origin, last = data.origin_ns, data.end_ns
    runs = bag_map.runs
    if runs is None:
        return [Span(name, data.start_ns, last + 1, origin)]
    if isinstance(runs, RunsByTime):
        spans = []
        for i, (start_s, end_s) in enumerate(runs.ranges):
            start, end = origin + round(start_s * 1e9), origin + round(end_s * 1e9)
            if start > last:
                lost = f", up to where it can be read ({data.damage.line()})" if data.damage else ""
                raise BagError(f"runs.ranges[{i}]: [{start_s:g}, {end_s:g}] s is outside the bag, whose samples "
                               f"end at {(last - origin) / 1e9:.3f} s{lost}", path=data.bag)
            spans.append(Span(f"{name}-{i:03d}", start, end, origin, i, len(runs.ranges)))
        return spans
    bounds: list[tuple[int, int]] = []
    opened = None
    for k, (t, value) in enumerate(data.markers):
        if value in ("start", True):
            opened = t if opened is None else opened
        elif value in ("stop", False):
            if opened is not None:
                bounds.append((opened, t))
            opened = None
        else:
            raise BagError(f"runs: topic {runs.topic} message {k} (t {t} ns) is {value!r}; a run marker is 'start' "
                           "or 'stop' (String), true or false (Bool)", path=data.bag)
    if opened is not None:
        bounds.append((opened, last + 1))
    if not bounds:
        raise BagError(f"runs: topic {runs.topic} starts no run ({len(data.markers)} messages; a run starts at "
                       "'start' (String) or true (Bool))", path=data.bag)
    return [Span(f"{name}-{i:03d}", a, b, origin, i, len(bounds)) for i, (a, b) in enumerate(bounds)]


def cut_run(data: BagData, span: Span) -> BagRun:
    """The samples of ``data`` inside ``span`` (each stream read and derived over the whole bag, then cut); a
    span without a sample of wrench, pose, twist or image is refused."""
    a, b = span.start_ns, span.end_ns
    inside = {"wrench": data.wrench.inside(a, b), "pose": data.pose.inside(a, b), "twist": data.twist.inside(a, b),
              "images": data.images.inside(a, b),
              "extras": {topic: Extra(e.msgtype, e.definition, e.times.inside(a, b))
                         for topic, e in data.extras.items()},
              "primitives": [(t, p) for t, p in data.primitives if a <= t < b],
              "markers": [(t, v) for t, v in data.markers if a <= t < b]}
    run = BagRun(**{f.name: inside.get(f.name, getattr(data, f.name)) for f in fields(BagData)}, span=span)
    for name, count in (("wrench", len(run.wrench.t_ns)), ("pose", len(run.pose.t_ns)),
                        ("twist", len(run.twist.t_ns)), ("image", len(run.images.t_ns))):
        if count == 0:
            start_s, end_s = span.seconds()
            raise BagError(f"run {span.run_id} ({start_s:.3f} to {end_s:.3f} s of the bag): {name}: no samples in "
                           "its span (a run needs every one of wrench, pose, twist, image)", path=data.bag)
    return run


def read_runs(reader, bag: Path, bag_map: BagMap, *, domain) -> tuple[BagData, list[BagRun]]:
    """The first pass over the opened bag (:func:`read_bag`) and the runs cut from it, every one checked."""
    data = read_bag(reader, bag, bag_map, domain=domain)
    return data, [cut_run(data, span) for span in run_spans(data, bag_map, run_id_of(bag))]


__all__ = [
    "cut_run",
    "read_runs",
    "run_spans",
]
