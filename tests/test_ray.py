"""``--executor ray`` on real Ray: the same results as the local pool for record, eval and online, a two-node
cluster on this machine (``ray start`` head + worker, 127.0.0.1, no dashboard) that loses a node mid-run and
still finishes with the same results, and one line for an address where no cluster answers."""

from __future__ import annotations

import gzip
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
import ray

from nistbench.bench import splits as sp
from nistbench.bench.config import EvalConfig
from nistbench.bench.evaluate import evaluate
from nistbench.executors import Engine, ExecutorError, Task, run_tasks
from nistbench.labels import from_truth

pytestmark = pytest.mark.slow
RAY = str(Path(sys.executable).with_name("ray"))
METHODS = ("Manual", "Pred-MF")
TIMING = {"fit_s", "predict_s"}  # wall-clock seconds in a cell: the only values that may differ


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def bench(estimation_split, tmp_path_factory):
    ds = estimation_split[0]
    root = tmp_path_factory.mktemp("raybench")
    from_truth(ds, root / "labels" / ds.name / "truth")
    runs = dict(zip(ds.manifest.run_id, ds.manifest.task))
    sp.write(root / "labels" / "splits" / ds.name / "loto.json", ds.name, "loto",
             sp.make("loto", list(runs), list(runs.values())), seed=0)
    return ds, root


def _config(bench, protocol="loto") -> EvalConfig:
    ds, root = bench
    return EvalConfig(dataset=str(ds.root), protocol=protocol, methods=METHODS, labels_root=str(root / "labels"),
                      seeds=1)


def _cells(folder: Path) -> dict[str, dict]:
    out = {}
    for p in sorted((folder / "cells").glob("*.json.gz")):
        with gzip.open(p, "rt") as f:
            out[p.name] = {k: v for k, v in json.load(f).items() if k not in TIMING}
    return out


@pytest.fixture(scope="module")
def local_loto(bench, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "loto"
    evaluate(_config(bench), out=out, jobs=2)
    return out


def _same_tables(a: Path, b: Path) -> None:
    for name in ("results.csv", "summary.csv"):
        x, y = pd.read_csv(a / name), pd.read_csv(b / name)
        keep = [c for c in x.columns if not c.startswith("fit_s")]
        if "metric" in x:
            x, y = x[x.metric != "fit_s"], y[y.metric != "fit_s"]
        pd.testing.assert_frame_equal(x[keep].reset_index(drop=True), y[keep].reset_index(drop=True))


def test_eval_on_a_local_ray_gives_the_local_pools_cells_and_tables(bench, local_loto, tmp_path):
    engine = Engine("ray")
    out = evaluate(_config(bench), out=tmp_path / "loto", jobs=2, engine=engine)
    assert _cells(out) == _cells(local_loto) and len(_cells(out)) == 24
    _same_tables(out, local_loto)
    assert len(engine.nodes) == 12  # one task per (fold, held-out task)
    assert not ray.is_initialized()  # the Ray it started is shut down


def test_record_on_ray_writes_the_same_bytes(tmp_path):
    from nistbench.sim.dataset import DatasetDefinition, quick, record_dataset

    d = quick(DatasetDefinition()).replace(tasks=("usb", "rj45"), runs_per_task=1)
    record_dataset(tmp_path / "local", d, jobs=2)
    summary = record_dataset(tmp_path / "ray", d, jobs=2, engine=Engine("ray"))
    assert len(summary.written) == 2
    for p in sorted((tmp_path / "local" / "runs").glob("*.mcap")):
        assert (tmp_path / "ray" / "runs" / p.name).read_bytes() == p.read_bytes()


def test_online_on_ray_gives_the_same_trials(bench, tmp_path):
    from nistbench.online.config import OnlineConfig
    from nistbench.online.experiment import run_online

    ds, root = bench
    config = OnlineConfig(dataset=str(ds.root), tasks=("usb",), trials=2, methods=("Manual", "Pred-MF"),
                          labels_root=str(root / "labels"), quick=True, time_limit_s=20.0)
    local = run_online(config, tmp_path / "local", jobs=2)
    on_ray = run_online(config, tmp_path / "ray", jobs=2, engine=Engine("ray"))
    columns = [c for c in local.trials.columns if c != "wall_s"]
    pd.testing.assert_frame_equal(on_ray.trials[columns], local.trials[columns])
    for p in sorted((tmp_path / "local" / "runs").glob("*.mcap")):
        assert (tmp_path / "ray" / "runs" / p.name).read_bytes() == p.read_bytes()


def test_an_address_where_no_cluster_answers_is_one_line():
    port = _free_port()
    with pytest.raises(ExecutorError, match=f"no Ray cluster answers at 127.0.0.1:{port}"):
        list(run_tasks([Task("a", max, (1,))], engine=Engine("ray", f"127.0.0.1:{port}")))
    with pytest.raises(ExecutorError, match="unknown executor 'dask'"):
        Engine("dask")


def test_a_task_error_is_its_own_line_and_a_module_workers_lack_is_named(tmp_path, monkeypatch):
    from nistbench.bench.cells import fold_frames
    from nistbench.errors import EvalError
    from nistbench.executors import Shared

    ray.init(num_cpus=1, include_dashboard=False, _node_ip_address="127.0.0.1")  # one Ray for both cases
    try:
        overlap = {"fold": 0, "train": ["a"], "val": [], "test": ["a"]}
        with pytest.raises(EvalError, match="fold 0: test run\\(s\\) a are also training or validation runs"):
            list(run_tasks([Task("f", fold_frames, (overlap,))], engine=Engine("ray"),
                           shared=Shared(pd.DataFrame({"run_id": ["a"]}))))
        (tmp_path / "only_on_the_driver.py").write_text("def task(shared):\n    return 1\n")
        monkeypatch.syspath_prepend(str(tmp_path))  # importable here, not in Ray's workers
        import only_on_the_driver

        with pytest.raises(ExecutorError, match="a Ray worker cannot import only_on_the_driver \\(task t\\): "
                                                "install nistbench and its pins on every node"):
            list(run_tasks([Task("t", only_on_the_driver.task)], engine=Engine("ray")))
        assert ray.is_initialized()  # a Ray it did not start is left running
    finally:
        ray.shutdown()


def _ray_start(*args: str, env: dict) -> None:
    subprocess.run([RAY, "start", "--num-cpus", "1", "--node-ip-address", "127.0.0.1", "--disable-usage-stats",
                    *args], check=True, env=env, capture_output=True, timeout=120)


def _raylet_pid(node_manager_port: int) -> int:
    import psutil

    for p in psutil.process_iter(["pid", "cmdline"]):
        cmd = " ".join(p.info["cmdline"] or [])
        if "raylet/raylet" in cmd and f"--node_manager_port={node_manager_port}" in cmd:
            return p.info["pid"]
    raise AssertionError(f"no raylet with node manager port {node_manager_port}")


@pytest.fixture
def two_nodes(tmp_path):
    """A head node and a second node, each 1 CPU, as separate `ray start` processes on 127.0.0.1; a lost node
    is noticed within a few seconds."""
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_health_check_period_ms": "500",
           "RAY_health_check_failure_threshold": "4", "RAY_health_check_initial_delay_ms": "0"}
    port, worker_port = _free_port(), _free_port()
    try:
        _ray_start("--head", "--port", str(port), "--include-dashboard", "false", env=env)
        _ray_start("--address", f"127.0.0.1:{port}", "--node-manager-port", str(worker_port), env=env)
        yield f"127.0.0.1:{port}", worker_port
    finally:
        subprocess.run([RAY, "stop", "--force"], env=env, capture_output=True, timeout=120)


def test_a_two_node_cluster_that_loses_a_node_mid_run_gives_the_same_results(bench, local_loto, tmp_path,
                                                                              two_nodes):
    address, worker_port = two_nodes
    engine = Engine("ray", address)
    result: dict = {}

    def run() -> None:
        try:
            result["out"] = evaluate(_config(bench), out=tmp_path / "loto", jobs=2, engine=engine)
        except BaseException as exc:  # noqa: BLE001 - reported in the main thread
            result["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    deadline = time.monotonic() + 300
    while len(set(engine.nodes.values())) < 2 and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.05)  # polling the run's own record of where tasks finished
    on_both = len(set(engine.nodes.values())) == 2
    finished_before = len(engine.nodes)
    os.kill(_raylet_pid(worker_port), signal.SIGKILL)  # the second node's raylet: its workers go with it
    thread.join(600)
    assert not thread.is_alive(), "the run did not finish after losing a node"
    assert "error" not in result, result.get("error")
    assert on_both, "no task finished on the second node"
    assert finished_before < 12  # the node was lost mid-run
    assert _cells(result["out"]) == _cells(local_loto)
    _same_tables(result["out"], local_loto)
    shutil.rmtree(tmp_path / "loto")
