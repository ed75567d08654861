"""A scripted (kinematic, not physical) insertion run: a light stand-in source beside the MuJoCo simulator
(``nistbench.sim``, the default).

It follows the paper's open-loop policy — Prepare, MakeContact, Search (Lissajous), Insert — with noisy
motion/force signals, synthetic wrist-camera images and ground truth derived from the geometry, so every part of
the toolkit (Recorder, reader, frames table, CLI) runs end to end on data of the right shape. The numbers are
plausible, not physical; do not benchmark estimators on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nistbench.domain import Domain, load_domain
from nistbench.recording import Recorder, RunInfo, TaskInfo

T0_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z: scripted runs start here, so files are reproducible

TASKS = {
    "round-12mm": TaskInfo(name="round-12mm", family="round-peg", part_dims_m=(0.012,), hole_dims_m=(0.012199,),
                           clearance_m=0.000199, part_length_m=0.05, insertion_depth_m=0.025),
    "rect-8x7mm": TaskInfo(name="rect-8x7mm", family="rect-peg", part_dims_m=(0.008, 0.007),
                           hole_dims_m=(0.00814, 0.00713), clearance_m=0.00014, part_length_m=0.05,
                           insertion_depth_m=0.025),
}


@dataclass(frozen=True)
class ScriptedConfig:
    rate_hz: float = 100.0  # motion/force streams
    fps: float = 10.0  # camera
    image_px: int = 128
    search_radius_m: float = 0.002
    press_force_n: float = 5.0
    fall_probability: float = 0.25


def record_scripted_run(path: str | Path, *, run_id: str, task: str = "round-12mm", seed: int = 0,
                        config: ScriptedConfig = ScriptedConfig(), domain: Domain | None = None,
                        overwrite: bool = False) -> Path:
    """Write one scripted run to ``path`` and return it."""
    domain = domain or load_domain()
    info = TASKS[task]
    rng = np.random.default_rng(seed)
    dt = 1.0 / config.rate_hz
    hole_error = rng.uniform(-config.search_radius_m, config.search_radius_m, 2)  # where the hole really is
    falls = rng.random() < config.fall_probability
    surface_z, depth_total = 0.0, info.insertion_depth_m
    mount_half = 0.0125

    # Piecewise trajectory of the tip (board frame, m); state per sample.
    t_prepare, t_contact = 2.0, 1.5
    t_search = rng.uniform(4.0, 8.0)
    t_insert = 3.0
    n = int((t_prepare + t_contact + t_search + t_insert + 1.0) / dt)
    t = np.arange(n) * dt
    pos = np.zeros((n, 3))
    state = np.empty(n, dtype=object)
    action = np.empty(n, dtype=object)
    freq, ratio, phase = 0.3, rng.uniform(1.1, 1.3), rng.uniform(0, 2 * np.pi)
    z_drop, aligned = 0.0, False
    for i, ti in enumerate(t):
        if ti < t_prepare:
            a = ti / t_prepare
            pos[i] = (0.02 * (1 - a), 0.01 * (1 - a), 0.03)
            action[i], state[i] = "Prepare", "FREE"
        elif ti < t_prepare + t_contact:
            a = (ti - t_prepare) / t_contact
            pos[i] = (0.0, 0.0, max(surface_z, 0.03 * (1 - 1.2 * a)))
            action[i] = "MakeContact"
            state[i] = "ONSURFACE" if pos[i, 2] <= surface_z else "FREE"
        elif ti < t_prepare + t_contact + t_search:
            s = ti - t_prepare - t_contact
            r = config.search_radius_m * min(1.0, s / 2.0)
            xy = r * np.array([np.sin(2 * np.pi * freq * s + phase), np.sin(2 * np.pi * freq * ratio * s)])
            if falls and s > t_search / 2:
                xy = xy + np.array([(s - t_search / 2) * 0.01, 0.0])  # drifts off the mount's edge
            pos[i, :2] = xy
            off_mount = abs(xy[0]) > mount_half
            aligned = aligned or (np.linalg.norm(xy - hole_error) < 0.0008 and not falls)
            action[i] = "Search"
            if off_mount:
                pos[i, 2] = -0.01
                state[i] = "FALLEN"
            elif aligned:
                z_drop = min(0.001, z_drop + 0.004 * dt)
                pos[i, :2] = hole_error
                pos[i, 2] = -z_drop
                state[i] = "ALIGNED"
            else:
                pos[i, 2] = surface_z
                state[i] = "SEARCHING"
        else:
            action[i] = "Insert"
            prev = state[i - 1]
            if prev == "FALLEN":
                pos[i], state[i] = pos[i - 1], "FALLEN"
            elif prev in ("ALIGNED", "INSERTED", "FULLYINSERTED"):
                s = ti - t_prepare - t_contact - t_search
                depth = min(depth_total, 0.001 + s * 0.012)
                pos[i, :2], pos[i, 2] = hole_error, -depth
                state[i] = "FULLYINSERTED" if depth >= depth_total else "INSERTED"
            else:
                pos[i], state[i] = pos[i - 1], "SEARCHING"
    vel = np.gradient(pos, dt, axis=0)
    contact = np.isin(state, ["ONSURFACE", "SEARCHING", "ALIGNED", "INSERTED", "FULLYINSERTED"])
    force = rng.normal(0, 0.15, (n, 3)) + np.array([0.1, -0.05, 0.2]) * rng.normal(1, 0.3)  # noise and bias
    force[contact, 2] += config.press_force_n
    force[contact, :2] += -vel[contact, :2] * 400.0  # friction while sliding
    force[state == "FULLYINSERTED", 2] += 10.0
    torque = rng.normal(0, 0.01, (n, 3)) + np.cross(np.array([0, 0, 0.05]), force) * 0.2
    outcome = "success" if state[-1] == "FULLYINSERTED" else "failure"

    run = RunInfo(run_id=run_id, task=task, source="scripted", seed=seed, start_time_ns=T0_NS)
    px = config.image_px
    k = [px * 0.9, 0.0, px / 2, 0.0, px * 0.9, px / 2, 0.0, 0.0, 1.0]
    frame_every = int(round(config.rate_hz / config.fps))
    with Recorder(path, run=run, task=info, domain=domain, clock="stamp", overwrite=overwrite,
                  source_config={"source": "scripted", "seed": seed, **config.__dict__}) as rec:
        rec.camera_info(T0_NS, width=px, height=px, k=k)
        for i in range(n):
            t_ns = T0_NS + int(round(t[i] * 1e9))
            if i == 0 or action[i] != action[i - 1]:
                rec.primitive(t_ns, action[i], {"duration_limit_s": 10.0, "force_threshold_n": 2.0})
            rec.pose(t_ns, pos[i] + rng.normal(0, 2e-5, 3), (0.0, 0.0, 0.0, 1.0))
            rec.twist(t_ns, vel[i] + rng.normal(0, 5e-4, 3), rng.normal(0, 1e-3, 3))
            rec.wrench(t_ns, force[i], torque[i])
            if i % frame_every == 0:
                rec.image(t_ns, _render(px, pos[i], hole_error, state[i], rng))
                rec.truth(t_ns, state[i], _predicates(domain, pos[i], state[i], depth_total),
                          {"tip_z_m": pos[i, 2], "lateral_error_m": float(np.linalg.norm(pos[i, :2] - hole_error))})
        rec.set_outcome(outcome)
    return Path(path)


def _predicates(domain: Domain, p: np.ndarray, state: str, depth_total: float) -> dict[str, bool]:
    """Geometric truth: the domain row where it is specified, the geometry where it is not."""
    depth = -p[2]
    geometric = {
        "motion-force-in-contact": state != "FREE" and state != "FALLEN",
        "motion-force-axis-aligned": state in ("ALIGNED", "INSERTED", "FULLYINSERTED"),
        "motion-force-dropping": state in ("ALIGNED", "INSERTED"),
        "motion-force-fully-inserted": depth >= depth_total,
        "visual-above": depth <= 0.0005,
        "visual-below": depth > 0.0005,
        "visual-inserted": state in ("INSERTED", "FULLYINSERTED"),
        "visual-fully-inserted": state == "FULLYINSERTED",
        "visual-fallen": state == "FALLEN",
    }
    row = domain.state(state).values
    return {name: (geometric.get(name, False) if v is None else v) for name, v in zip(domain.predicate_names, row)}


def _render(px: int, p: np.ndarray, hole: np.ndarray, state: str, rng) -> np.ndarray:
    """A wrist-camera-like view: board, hole, and the peg's tip growing as it approaches."""
    import cv2

    image = np.full((px, px, 3), (118, 112, 104), np.uint8)
    scale = px / 0.03  # 30 mm across the view, centred on the nominal hole
    centre = np.array([px / 2, px / 2])
    hole_px = centre + (hole - p[:2]) * scale
    cv2.circle(image, tuple(int(v) for v in hole_px), int(0.006 * scale), (25, 25, 30), -1)
    cv2.rectangle(image, tuple(int(v) for v in centre - 0.0125 * scale - p[:2] * scale),
                  tuple(int(v) for v in centre + 0.0125 * scale - p[:2] * scale), (170, 160, 150), 1)
    radius = int(max(2, 0.006 * scale * (1 + 5 * max(p[2], 0.0) / 0.03)))
    colour = (200, 60, 50) if state == "FALLEN" else (215, 205, 190)
    cv2.circle(image, (px // 2, px // 2 + int(p[2] * scale * 0.5)), radius, colour, -1)
    noise = rng.normal(0, 4, image.shape)
    return np.clip(image + noise, 0, 255).astype(np.uint8)


def record_dataset(out_dir: str | Path, *, runs: int, seed: int = 0, overwrite: bool = False,
                   progress: bool = False) -> tuple[int, int]:
    """Record ``runs`` scripted runs into the dataset folder ``out_dir``, tasks in turn, run k with seed + k.

    Resumable: a finished run (``RUN.mcap``) is kept unless ``overwrite``; an interrupted one
    (``RUN.mcap.partial``) is recorded again from its seed. Returns (written, kept).
    """
    from nistbench.dataset.manifest import run_path
    from nistbench.progress import track
    from nistbench.recording import partial_path

    tasks = list(TASKS)
    written = kept = 0
    for k in track(range(runs), "recording scripted runs", total=runs, enabled=progress):
        task = tasks[k % len(tasks)]
        run_id = f"{task}-{seed + k:04d}"
        path = run_path(out_dir, run_id)
        if path.exists() and not overwrite:
            kept += 1
            continue
        stale = partial_path(path).exists()
        record_scripted_run(path, run_id=run_id, task=task, seed=seed + k, overwrite=overwrite or stale)
        written += 1
    return written, kept
