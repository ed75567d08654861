"""Throughput of ``nistbench import`` against reading the same bag with rosbags alone.

The bag (written once, before any timing, by rosbags' own writer with ``tests/io/bagfactory.py``): ``--duration``
seconds of a 100 Hz ``WrenchStamped``, /tf at 100 Hz (base_link -> tool0) and /tf_static, 10 Hz 640x480 JPEG
``CompressedImage`` frames (noisy synthetic images, quality 85) and one ``CameraInfo``, as a rosbag2 MCAP bag
(``--kind sqlite3`` or ``ros1`` for the others). Three variants, interleaved in each repeat:

  rosbags read   AnyReader over the bag: every message of every topic read and deserialized.
  import         nistbench.io.importer.import_bags with the map below into a fresh dataset folder: reading,
                 checks, the TF lookup at the wrench's times, the derived twist, the Recorder writing the run,
                 and the manifest.
  zstd floor     informative: zstandard.compress (level 3, what the mcap writer does to every chunk of a format
                 v1 file) of the bag's JPEG bytes in 1 MiB pieces, the part of the import's writing that no
                 importer of this format avoids.

Reported: the best and median wall time of each, the import's ratio to real time (bag duration / import time) and
its ratio to the rosbags read. The goals (issue 17): import >= 5x real time and <= 2x the rosbags read; a miss
prints a WARNING line (timings on a shared machine vary; the exit status does not depend on them). Exit status 1
when the imported run fails its read-back check, 0 otherwise.

    python benchmarks/import_throughput.py [--duration 60] [--repeats 3] [--kind mcap]
"""

from __future__ import annotations

import argparse
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from bagfactory import BagSpec, write_bag

from nistbench.io.importer import import_bags
from nistbench.io.bagmap import BagMap
from nistbench.recording import read_run

MAP = {"wrench": "/ft_sensor/wrench", "pose": {"tf": {"parent": "world", "child": "tool0"}}, "twist": "derive",
       "image": "/camera/image/compressed", "camera_info": "/camera/camera_info", "primitive": "none"}


def read_with_rosbags(bag: Path) -> int:
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([bag]) as reader:
        deserialize = reader.deserialize
        for conn, _, raw in reader.messages():
            deserialize(raw, conn.msgtype)
            n += 1
    return n


def image_bytes(bag: Path) -> bytes:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/CompressedImage"]
        return b"".join(reader.deserialize(raw, c.msgtype).data.tobytes() for c, _, raw in reader.messages(conns))


def zstd_floor(payload: bytes) -> None:
    import zstandard

    for start in range(0, len(payload), 1 << 20):
        zstandard.compress(payload[start:start + (1 << 20)])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of data in the bag")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--kind", choices=("mcap", "sqlite3", "ros1"), default="mcap")
    args = parser.parse_args()
    spec = BagSpec(duration_s=args.duration, wrench_hz=100.0, tf_hz=100.0, image_hz=10.0, width=640, height=480,
                   joint_states=False, primitive=False)
    bag_map = BagMap.from_dict(MAP)
    with tempfile.TemporaryDirectory(prefix="nistbench-import-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        bag = write_bag(tmp / ("bench.bag" if args.kind == "ros1" else "bench"), args.kind, spec)
        size = sum(p.stat().st_size for p in ([bag] if bag.is_file() else bag.iterdir()))
        print(f"bag: {args.kind}, {args.duration:g} s, {size / 1e6:.1f} MB, written in {time.perf_counter() - t0:.1f} s"
              f" ({platform.python_implementation()} {platform.python_version()}, {platform.machine()})")
        messages = read_with_rosbags(bag)  # warm the page cache and the type stores
        payload = image_bytes(bag)
        times: dict[str, list[float]] = {"rosbags read": [], "import": [], "zstd floor": []}
        for k in range(args.repeats):
            order = list(times)[k % 3:] + list(times)[:k % 3]
            for variant in order:
                out = tmp / f"ds-{k}"
                t = time.perf_counter()
                if variant == "import":
                    import_bags([bag], bag_map, out)
                elif variant == "zstd floor":
                    zstd_floor(payload)
                else:
                    read_with_rosbags(bag)
                times[variant].append(time.perf_counter() - t)
                if variant == "import":
                    run = read_run(out / "runs" / f"{bag.stem}.mcap")
                    frames, wrench = len(run.images), len(run.wrench)
                    if frames != int(args.duration * 10) or wrench != int(args.duration * 100):
                        print(f"error: the imported run has {frames} frames and {wrench} wrench samples")
                        return 1
                    shutil.rmtree(out)
    print(f"{messages} messages, {len(payload) / 1e6:.1f} MB of JPEG; {args.repeats} repeats, interleaved")
    print(f"{'variant':<14}{'best (s)':>10}{'median (s)':>12}{'x real time':>13}{'/ rosbags read':>16}")
    read_med = statistics.median(times["rosbags read"])
    for variant, ts in times.items():
        best, med = min(ts), statistics.median(ts)
        print(f"{variant:<14}{best:>10.2f}{med:>12.2f}{args.duration / med:>13.1f}{med / read_med:>16.2f}")
    imp = statistics.median(times["import"])
    if args.duration / imp < 5:
        print(f"WARNING: import at {args.duration / imp:.1f}x real time, under the 5x goal")
    if imp / read_med > 2:
        print(f"WARNING: import costs {imp / read_med:.2f}x the rosbags read, over the 2x goal")
    return 0


if __name__ == "__main__":
    sys.exit(main())
