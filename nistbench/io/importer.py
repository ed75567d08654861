"""``nistbench import``: ROS bags (rosbag2 MCAP, rosbag2 SQLite3, ROS 1) to runs of a dataset folder, one run per
bag or several cut from one bag (:func:`import_bags`), and the folder's import record (``import.json``: each run's
bag, map and span).

The ``rosbags`` library reads and decodes the bag (no ROS install); a topic map (:mod:`nistbench.io.bagmap`)
says which topic feeds which stream. Two passes over the bag: the first reads and checks every stream of the whole
bag, of the images and the copied topics only their times (topics and types, time order, NaN, the TF path,
primitive names, :func:`~nistbench.io.reading.read_bag`), and cuts the runs (:mod:`nistbench.io.runs`); the
second, once per run, writes it through the :class:`~nistbench.recording.Recorder`
(:func:`~nistbench.io.writing.write_run`). A bag whose reader fails part-way is imported up to the last message
read intact, and the import says in one line what was lost.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from nistbench.io.bagfile import open_bag, run_id_of
from nistbench.io.bagmap import BagError, BagMap
from nistbench.io.runs import read_runs
from nistbench.io.writing import write_run

IMPORT_FILE = "import.json"  # DATASET/import.json: the bag, map and span of every imported run


@dataclass(frozen=True)
class ImportResult:
    written: list[str]
    kept: list[str]


def _bag_fingerprint(bag: Path) -> dict:
    files = [bag] if bag.is_file() else sorted(p for p in bag.iterdir() if p.is_file())
    return {"name": bag.name, "files": [[p.name, p.stat().st_size, p.stat().st_mtime_ns] for p in files]}


def _load_import_file(out_dir: Path) -> dict:
    path = out_dir / IMPORT_FILE
    if not path.exists():
        return {"format": 1, "runs": {}}
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, dict) or not isinstance(data.get("runs"), dict):
            raise ValueError("no runs")
    except (ValueError, OSError) as exc:
        raise BagError(f"{IMPORT_FILE} is not the import record nistbench writes ({exc}); move it away or use "
                       "another --out", path=out_dir) from None
    return data


def check_output_folder(out_dir: Path) -> dict:
    """The import record of ``out_dir``; :class:`BagError` if the folder holds another dataset (simulated or
    recorded runs, or runs without an import record)."""
    from nistbench.dataset.manifest import RUNS_DIR, check_manifest_owner

    if out_dir.exists() and not out_dir.is_dir():
        raise BagError("--out is a file, not a dataset folder", path=out_dir)
    check_manifest_owner(out_dir)
    if (out_dir / "definition.yaml").exists():
        raise BagError("holds a simulated dataset (definition.yaml); import into another folder", path=out_dir)
    record = _load_import_file(out_dir)
    present = sorted(p.name.split(".mcap")[0] for p in (out_dir / RUNS_DIR).glob("*.mcap*"))
    foreign = [r for r in present if r not in record["runs"]]
    if foreign:
        raise BagError(f"holds runs that nistbench import did not write ({', '.join(foreign[:4])}"
                       f"{', ...' if len(foreign) > 4 else ''}): another dataset; import into another folder",
                       path=out_dir)
    return record


def import_bags(bags: Sequence[str | Path], bag_map: BagMap, out_dir: str | Path, *, overwrite: bool = False,
                say: Callable[[str], None] | None = None) -> ImportResult:
    """Import each bag as the runs the map cuts from it (one by default) into the dataset ``out_dir``
    (``runs/<run_id>.mcap``, the manifest, and ``import.json`` recording each run's bag, map and span). The
    folder is locked throughout. A run already imported from the same bag files with the same map is kept (a bag
    all of whose runs are is not read again); one of another bag or map is refused unless ``overwrite``. Every
    bag is read and all its runs checked before the first is written, so a refused bag writes nothing. A bag
    whose reader fails part-way is imported up to there, and ``say`` tells what was lost."""
    from nistbench.atomic import write_atomic
    from nistbench.dataset import Dataset
    from nistbench.dataset.manifest import run_path
    from nistbench.domain import load_domain
    from nistbench.lock import folder_lock
    from nistbench.recording import partial_path

    out_dir = Path(out_dir)
    bags = [Path(b) for b in bags]
    names = [run_id_of(b) for b in bags]
    seen: dict[str, Path] = {}
    for bag, name in zip(bags, names):
        if name in seen:
            raise BagError(f"bags {seen[name]} and {bag} give the same run id {name!r}; rename one")
        seen[name] = bag
    say = say or (lambda message: None)
    check_output_folder(out_dir)  # before the lock creates the folder
    domain = load_domain()
    written, kept = [], []
    owner: dict[str, Path] = {}  # run id -> its bag: runs cut from two bags must not share an id either
    with folder_lock(out_dir):
        record = check_output_folder(out_dir)
        for bag in bags:
            source = {"bag": str(bag.resolve()), "fingerprint": _bag_fingerprint(bag), "map": bag_map.to_dict()}

            def same(entry: dict | None, source: dict = source) -> bool:
                """Whether a run's import record is of this bag's files and this map."""
                return entry is not None and all(entry.get(k) == v for k, v in source.items())

            before = [r for r, entry in record["runs"].items() if same(entry)]
            if before and not overwrite and all(run_path(out_dir, r).exists() for r in before):
                for run_id in sorted(before):
                    kept.append(run_id)
                    say(f"kept {run_id} (imported before from the same bag and map)")
                continue
            with open_bag(bag) as reader:
                data, runs = read_runs(reader, bag, bag_map, domain=domain)
                todo = []
                for run in runs:
                    run_id, path = run.span.run_id, run_path(out_dir, run.span.run_id)
                    if run_id in owner and owner[run_id] != bag:
                        raise BagError(f"bags {owner[run_id]} and {bag} give the same run id {run_id!r}; rename one")
                    owner[run_id] = bag
                    if path.exists() and not overwrite:
                        if same(record["runs"].get(run_id)):
                            kept.append(run_id)
                            say(f"kept {run_id} (imported before from the same bag and map)")
                            continue
                        raise BagError(f"run {run_id} exists, imported from another bag or map; --overwrite imports "
                                       "it again", path=path)
                    todo.append(run)
                if data.damage and todo:
                    say(f"warning: {bag}: {data.damage.line()}")
                for run in todo:
                    run_id, path = run.span.run_id, run_path(out_dir, run.span.run_id)
                    partial_path(path).unlink(missing_ok=True)  # a dead import's leftover: the folder is locked
                    write_run(reader, run, path, bag_map=bag_map, domain=domain, overwrite=True)
                    record["runs"][run_id] = {**source, "span": run.span.to_dict(),
                                              **({"damage": run.damage.line()} if run.damage else {})}
                    write_atomic(out_dir / IMPORT_FILE, json.dumps(record, indent=2, sort_keys=True) + "\n")
                    written.append(run_id)
                    cut = ""
                    if run.span.index is not None:
                        start_s, end_s = run.span.seconds()
                        cut = f" [{start_s:.3f}, {end_s:.3f}) s"
                    say(f"imported {bag}{cut} -> {path} ({run.frames} frames, "
                        f"{(run.wrench.t_ns[-1] - run.wrench.t_ns[0]) / 1e9:.1f} s"
                        f"{', twist derived' if run.twist_derived else ''}"
                        f"{', no primitive' if bag_map.primitive is None else ''}"
                        f"{f', {len(run.extras)} extra topic(s)' if run.extras else ''})")
        Dataset.open(out_dir)  # the manifest
    return ImportResult(written, kept)


__all__ = [
    "IMPORT_FILE",
    "ImportResult",
    "check_output_folder",
    "import_bags",
]
