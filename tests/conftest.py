"""Factories of tiny real recordings (real MCAP files through the real Recorder)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from nistbench.domain import load_domain
from nistbench.recording import Recorder, RunInfo, TaskInfo

os.environ.setdefault("RERUN_ANALYTICS", "false")

# The test modules CI (NISTBENCH_CI=1, set by .ci/run) lets skip every one of their tests, each with the reason.
# Any other module whose every test skips fails the CI session: CI installs what every test needs.
CI_MAY_SKIP: dict[str, str] = {}  # "tests/test_x.py": "why CI cannot run it"


def ci_guard_active() -> bool:
    return os.environ.get("NISTBENCH_CI", "") not in ("", "0")


class CIGuard:
    """Fails the session when every test of a module was skipped (or the module skipped at collection), unless
    ``allowed`` lists the module (its path relative to the root, as in the test ids) with a reason."""

    def __init__(self, allowed: dict[str, str]) -> None:
        self.allowed = allowed
        self.tests: dict[str, set[str]] = {}  # module -> the ids of its tests that reported
        self.skipped: dict[str, dict[str, str]] = {}  # module -> {test id: the skip reason}
        self.offenders: list[str] = []

    @staticmethod
    def _reason(report) -> str:
        longrepr = report.longrepr
        return str(longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else longrepr)

    def pytest_collectreport(self, report) -> None:
        if report.skipped and report.nodeid.endswith(".py"):  # a module skipped whole at collection
            self.tests.setdefault(report.nodeid, set()).add(report.nodeid)
            self.skipped.setdefault(report.nodeid, {})[report.nodeid] = self._reason(report)

    def pytest_runtest_logreport(self, report) -> None:
        module = report.nodeid.split("::")[0]
        self.tests.setdefault(module, set()).add(report.nodeid)
        if report.skipped and not hasattr(report, "wasxfail"):  # an xfail ran: it is not a skip
            self.skipped.setdefault(module, {})[report.nodeid] = self._reason(report)

    def pytest_sessionfinish(self, session) -> None:
        for module, ids in sorted(self.tests.items()):
            skipped = self.skipped.get(module, {})
            if ids and set(skipped) == ids and module not in self.allowed:
                self.offenders.append(f"CI: every test of {module} was skipped ({next(iter(skipped.values()))}); "
                                      f"CI must run it, or CI_MAY_SKIP in tests/conftest.py must list it with a reason")
        if self.offenders and session.exitstatus == pytest.ExitCode.OK:
            session.exitstatus = pytest.ExitCode.TESTS_FAILED

    def pytest_terminal_summary(self, terminalreporter) -> None:
        for line in self.offenders:
            terminalreporter.write_line(line, red=True, bold=True)


def pytest_configure(config) -> None:
    if ci_guard_active():
        config.pluginmanager.register(CIGuard(CI_MAY_SKIP), "nistbench-ci-guard")

T0 = 1_700_000_000_000_000_000
TASK = TaskInfo(name="round-12mm", family="round-peg", part_dims_m=(0.012,), hole_dims_m=(0.012199,),
                clearance_m=0.000199, part_length_m=0.05, insertion_depth_m=0.025)


@pytest.fixture(scope="session")
def domain():
    return load_domain()


def synthetic_samples(n: int = 300, rate_hz: float = 100.0, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = T0 + (np.arange(n) * (1e9 / rate_hz)).astype(np.int64)
    return {"t": t, "pos": rng.normal(0, 0.01, (n, 3)), "lin": rng.normal(0, 0.01, (n, 3)),
            "ang": rng.normal(0, 0.1, (n, 3)), "force": rng.normal(0, 2, (n, 3)), "torque": rng.normal(0, 0.1, (n, 3))}


@pytest.fixture
def make_run(tmp_path, domain):
    """make_run(name, n=300, fps_every=10, truth=True, skip=()) -> (path, samples) of a real recording.
    ``spin=True``: the pose turns about z by 0.01 rad a sample (``samples["quat"]``), else it stays (0, 0, 0, 1);
    ``wrench_from``: the first sample with a wrench (the sensor starts late)."""

    def make(name: str = "run-0000", *, n: int = 300, every: int = 10, truth: bool = True, skip=(), seed=0,
             folder=None, spin=False, wrench_from=0):
        s = synthetic_samples(n, seed=seed)
        half = 0.005 * np.arange(n) if spin else np.zeros(n)
        s["quat"] = np.column_stack([np.zeros(n), np.zeros(n), np.sin(half), np.cos(half)])
        folder = folder or tmp_path
        path = folder / f"{name}.mcap"
        images = []
        rng = np.random.default_rng(seed + 1)
        with Recorder(path, run=RunInfo(run_id=name, task="round-12mm", source="sim", seed=seed, start_time_ns=T0),
                      task=TASK, domain=domain, clock="stamp", source_config={"seed": seed}) as rec:
            rec.camera_info(T0, width=32, height=24, k=[30, 0, 16, 0, 30, 12, 0, 0, 1])
            for i, t in enumerate(s["t"]):
                if i % 100 == 0 and "primitive" not in skip:
                    rec.primitive(t, domain.actions[(i // 100) % len(domain.actions)], {"speed_mps": 0.01 * i})
                rec.pose(t, s["pos"][i], s["quat"][i])
                rec.twist(t, s["lin"][i], s["ang"][i])
                if "wrench" not in skip and i >= wrench_from:
                    rec.wrench(t, s["force"][i], s["torque"][i])
                if i % every == 0:
                    yy, xx = np.mgrid[0:24, 0:32]  # smooth content: JPEG keeps it within a few grey levels
                    image = np.dstack([xx * 8, yy * 10, np.full_like(xx, rng.integers(0, 255))]).astype(np.uint8)
                    images.append(image)
                    rec.image(t, image)
                    if truth:
                        state = domain.state_names[(i // every) % len(domain.state_names)]
                        row = domain.state(state).values
                        rec.truth(t, state, {p: bool(v) for p, v in zip(domain.predicate_names, row)},
                                  {"depth_m": i * 1e-4})
            rec.set_outcome("success")
        s["images"] = images
        return path, s

    return make


@pytest.fixture(scope="session")
def estimation_split(tmp_path_factory):
    """(dataset, train, val, test) frames of a quick simulated dataset (4 tasks x 3 runs, 64 px), with image
    embeddings of the shipped backbone and one augmented view; run k of each task: 0 train, 1 val, 2 test."""
    from nistbench.dataset import Dataset, frames
    from nistbench.estimation.embeddings import with_embeddings
    from nistbench.sim.dataset import DatasetDefinition, quick, record_dataset

    out = tmp_path_factory.mktemp("estimation") / "d"
    d = quick(DatasetDefinition()).replace(tasks=("usb", "dsub", "rect-8x7mm", "round-16mm"), runs_per_task=3)
    record_dataset(out, d, jobs=2)
    ds = Dataset.open(out)
    t = with_embeddings(frames(ds), ds, views=1)
    k = t.run_id.astype(str).str[-1].astype(int)
    return ds, t[k == 0], t[k == 1], t[k == 2]


@pytest.fixture
def package(tmp_path, monkeypatch):
    """A copy of the nistbench package that the code digests (``nistbench.cache``) read instead of the installed
    one, for tests that edit its sources."""
    import shutil

    from nistbench import cache

    copy = tmp_path / "nistbench"
    shutil.copytree(cache.PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(cache, "PACKAGE", copy)
    cache._imports.cache_clear()
    yield copy
    cache._imports.cache_clear()


@pytest.fixture
def rerendered(tmp_path):
    """``rerender_copy(out)``: ``report.rerender`` on a copy of a finished eval folder's configuration, splits and
    cells; returns its result and the files it wrote and ``out``'s (path -> bytes, the inputs left out)."""
    import shutil

    from nistbench.bench.report import rerender

    inputs = ("cells", "config.json", "splits.json")

    def written(folder):
        return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
                if p.is_file() and p.relative_to(folder).parts[0] not in inputs}

    def rerender_copy(out):
        copy = tmp_path / "rerendered" / out.name  # the same name: a protocol-named folder puts summary.png beside it
        shutil.copytree(out / "cells", copy / "cells")
        for name in inputs[1:]:
            shutil.copy2(out / name, copy / name)
        return rerender(copy), written(copy), written(out)

    return rerender_copy
