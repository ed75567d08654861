"""One simulated run: the open-loop policy on a randomized task, recorded through the Recorder.

The run's seed fixes everything: the randomization, the sensor noise and the camera noise come from three
independent streams spawned from it, so rendering on or off never changes the physics, and the same seed gives
the same file byte for byte (the Recorder's stamp clock).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nistbench import __version__
from nistbench.domain import Domain, load_domain
from nistbench.recording import Recorder, RunInfo, Transform
from nistbench.recording.schema import EE_FRAME
from nistbench.sim.config import PHYSICS_RATE_HZ, RunSetup, SimConfig, draw_setup
from nistbench.sim.plant import Plant
from nistbench.sim.policy import Observation, OpenLoopPolicy
from nistbench.sim.scene import mounted_frames
from nistbench.sim.sensors import Camera, ForceTorqueSensor, PoseSensor
from nistbench.sim.truth import TruthTracker
from nistbench.tasks import TaskSpec
from nistbench.tasks import task as get_task

T0_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z: simulated time starts here, so files are reproducible
GRIP_SLIP_S = 0.05
TARE_S = 0.1

_PLANTS: dict[tuple[str, int], Plant] = {}


def plant_for(spec: TaskSpec, image_px: int, pad_depth_m: float | None = None) -> Plant:
    """This process's plant: one model, data and renderer, reused across the runs of a task. A dataset's runs
    come task by task, so one plant (and one GL context) per process is kept; another task replaces it."""
    key = (spec.name, image_px, pad_depth_m)
    if key not in _PLANTS:
        for old in _PLANTS.values():
            old.close()
        _PLANTS.clear()
        _PLANTS[key] = Plant(spec, image_px=image_px, pad_depth_m=pad_depth_m)
    return _PLANTS[key]


@dataclass
class RunResult:
    run_id: str
    task: str
    seed: int
    outcome: str
    reason: str
    duration_s: float
    frames: int
    states: list[str] = field(repr=False)
    endings: list[tuple[str, str]]
    setup: RunSetup = field(repr=False)
    wall_s: float = 0.0
    path: Path | None = None
    truth_jumps: int = 0  # transitions the domain does not allow (see TruthTracker)
    max_slip_rad: float = 0.0  # nist-sim-v2: the largest tilt the part slipped in the grasp, at the frames


def failure_reason(states: list[str], endings: list[tuple[str, str]], gripped: bool) -> tuple[str, str]:
    """(outcome, reason) of a finished run from its truth sequence and how its primitives ended."""
    final = states[-1] if states else "FREE"
    if final == "FULLYINSERTED":
        return "success", "fully inserted"
    if not gripped:
        return "failure", "dropped from the gripper"
    if "FALLEN" in states:
        return "failure", "fell off the mount"
    ended = dict(endings)
    if ended.get("Search") == "timeout":
        return "failure", "search time-out"
    if final in ("INSERTED", "ALIGNED"):
        return "failure", "stuck in the hole"
    if ended.get("Search") == "dropped":
        return "failure", "false alignment"
    return "failure", "not inserted"


def seed_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """The run's three independent random streams: setup (randomization), sensor noise, image noise."""
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))


def sensor_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """The three further streams of nist-sim-v2's sensor models (F/T, pose, camera), independent of
    :func:`seed_streams`' (the same seed sequence's next children)."""
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(6)[3:])


def scene_stream(seed: int) -> np.random.Generator:
    """The stream of nist-sim-v2's scene pose (the seed sequence's seventh child)."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(7)[6])


def grasp_stream(seed: int) -> np.random.Generator:
    """The stream of nist-sim-v2's grasp (the seed sequence's eighth child)."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(8)[7])


def appearance_stream(seed: int) -> np.random.Generator:
    """The stream of nist-sim-v2's lighting and camera error (the seed sequence's ninth child)."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(9)[8])


def arm_stream(seed: int) -> np.random.Generator:
    """The stream of nist-sim-v2's arm dynamics (the seed sequence's tenth child)."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(10)[9])


def latch_stream(seed: int) -> np.random.Generator:
    """The stream of nist-sim-v2's connector latch (the seed sequence's eleventh child)."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(11)[10])


def setup_for(seed: int, config: SimConfig, task: str | None = None) -> RunSetup:
    """The randomization a run with this seed gets (the same hole, friction, ... whatever drives it); ``task``
    for the draws only some tasks have (nist-sim-v2's latch)."""
    return draw_setup(config, seed_streams(seed)[0], scene_stream(seed), grasp_stream(seed), appearance_stream(seed),
                      arm_stream(seed), latch_stream(seed), task)


def simulate_run(path: str | Path | None, *, run_id: str, task: str, seed: int,
                 config: SimConfig = SimConfig(), domain: Domain | None = None, render: bool = True,
                 overwrite: bool = False, setup: RunSetup | None = None, controller=None,
                 on_frame=None, on_sample=None, closed_loop: dict | None = None, on_recorder=None) -> RunResult:
    """Simulate one run; write it to ``path`` (``.mcap``) unless ``path`` is None (physics and truth only).
    ``render=False`` leaves out the camera stream (benchmarks). ``setup`` replaces the randomization drawn from
    the seed (the noise streams still come from the seed).

    The closed loop (``nistbench.online``) passes a ``controller`` in place of the open-loop policy (the same
    ``step(obs)`` and ``done``), ``on_sample(stream, t_ns, values)`` for each recorded pose/twist/wrench sample
    and primitive start, and ``on_frame(t_ns, image, truth_state)`` at each camera frame, after that frame's
    samples: what a robot's estimator would see, in the order it would see it. With ``closed_loop`` (a
    description of the estimator and state machine, kept in the source config) the recording also has the
    belief and decision channels, and ``on_recorder(recorder)`` receives the recorder to write them. A
    controller with ``run_outcome(states, gripped)`` decides the run's outcome and reason."""
    wall0 = time.perf_counter()
    domain = domain or load_domain()
    spec = get_task(task)
    setup_rng, noise_rng, image_rng = seed_streams(seed)
    setup = setup or draw_setup(config, setup_rng, scene_stream(seed), grasp_stream(seed), appearance_stream(seed),
                                arm_stream(seed), latch_stream(seed), task)
    plant = plant_for(spec, config.image_px, None if config.grasp is None else config.grasp.pad_depth_m)
    plant.reset(hole=setup.hole, friction=setup.friction, start=setup.start, scene=setup.scene,
                grasp=setup.grasp, appearance=setup.appearance, arm=setup.arm, latch=setup.latch)
    policy = controller if controller is not None else OpenLoopPolicy(setup.policy, depth_m=spec.depth)
    tracker = TruthTracker(spec, domain, config.truth)
    r = config.randomization

    physics_per_ctrl = PHYSICS_RATE_HZ // config.control_rate_hz
    ctrl_per_signal = config.control_rate_hz // config.signal_rate_hz
    signal_per_image = config.signal_rate_hz // config.image_rate_hz
    n_ctrl = int(round(config.max_duration_s * config.control_rate_hz))
    models = None
    if config.sensors is None:  # nist-sim-v1: white noise and a constant bias on the true signals
        noise = noise_rng.standard_normal((n_ctrl + 1, 15))
        noise[:, 0:3] *= r.position_noise_m
        noise[:, 3:6] *= r.velocity_noise_mps
        noise[:, 6:9] *= r.angular_velocity_noise_radps
        noise[:, 9:12] = noise[:, 9:12] * setup.force_noise_n + setup.force_bias_n
        noise[:, 12:15] = noise[:, 12:15] * setup.torque_noise_nm + setup.torque_bias_nm
    else:  # nist-sim-v2: the sensor models of nistbench.sim.sensors
        ft_rng, pose_rng, camera_rng = sensor_streams(seed)
        dt = 1.0 / config.control_rate_hz
        models = (ForceTorqueSensor(config.sensors.force_torque, dt, n_ctrl + 1, ft_rng),
                  PoseSensor(config.sensors.pose, dt, n_ctrl + 1, pose_rng),
                  Camera(config.sensors.camera, plant.camera_matrix()[0], camera_rng))
    tare_ticks = max(1, int(TARE_S * config.control_rate_hz))

    recorder = None
    if path is not None:
        run_info = RunInfo(run_id=run_id, task=spec.name, source="sim", seed=seed, start_time_ns=T0_NS)
        source_config = {"source": "sim", "seed": seed, "task": spec.name, "toolkit_version": __version__,
                         "mujoco_version": plant.mujoco.__version__, "config": config.to_dict(),
                         "setup": setup.describe(), **({"closed_loop": closed_loop} if closed_loop else {})}
        mounted = [Transform(EE_FRAME, child, *pose) for child, pose in mounted_frames(spec).items()]
        recorder = Recorder(path, run=run_info, task=spec.info, domain=domain, source_config=source_config,
                            clock="stamp", overwrite=overwrite, jpeg_quality=config.jpeg_quality,
                            closed_loop=closed_loop is not None, static_transforms=mounted)
        if on_recorder is not None:
            on_recorder(recorder)
        recorder.camera_info(T0_NS, width=config.image_px, height=config.image_px, k=plant.camera_matrix())

    states: list[str] = []
    primitive_name: str | None = None
    tare = np.zeros(6)
    over_grip_s, done_at, k, primitive_count, max_slip = 0.0, None, 0, 0, 0.0
    try:
        for k in range(n_ctrl + 1):
            t = k / config.control_rate_hz
            t_ns = T0_NS + k * (1_000_000_000 // config.control_rate_hz)
            s = plant.sense()
            if models is None:
                nz = noise[k]
                pos, vel, ang = s.position + nz[0:3], s.velocity + nz[3:6], s.angular_velocity + nz[6:9]
                force, torque = s.force + nz[9:12], s.torque + nz[12:15]
                orientation = s.orientation
            else:
                force, torque = models[0].measure(s.force, s.torque)
                pos, orientation, vel, ang = models[1].measure(s.position, s.orientation, s.angular_velocity)
            if k < tare_ticks:  # the robot zeroes its force/torque sensor in free space at the start
                tare += (np.concatenate([force, torque]) - tare) / (k + 1)
            obs = Observation(t, pos, vel, force - tare[:3], torque - tare[3:])
            cmd, started = policy.step(obs)
            if started is not None:
                primitive_name = started.name
                primitive_count += 1
                if recorder is not None:
                    recorder.primitive(t_ns, started.name, started.params())
                if on_sample is not None:
                    on_sample("primitive", t_ns, {"name": started.name, "index": primitive_count - 1})
            if k % ctrl_per_signal == 0:
                if recorder is not None:
                    recorder.pose(t_ns, pos, orientation)
                    recorder.twist(t_ns, vel, ang)
                    recorder.wrench(t_ns, force, torque)
                if on_sample is not None:
                    on_sample("pose", t_ns, dict(zip(("x_m", "y_m", "z_m"), pos)))
                    on_sample("twist", t_ns, dict(zip(("vx_mps", "vy_mps", "vz_mps", "wx_radps", "wy_radps",
                                                       "wz_radps"), (*vel, *ang))))
                    on_sample("wrench", t_ns, dict(zip(("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm"),
                                                       (*force, *torque))))
                if (k // ctrl_per_signal) % signal_per_image == 0:
                    geometry = plant.geometry()
                    measures = geometry.measures()
                    if plant.grasp_joint is not None:  # v2: what the part slipped in the grasp, in the truth
                        measures["grasp_slip_rad"] = plant.grasp_state()["slip_rad"]
                        max_slip = max(max_slip, abs(measures["grasp_slip_rad"]))
                    state, predicates = tracker.update(geometry, primitive_name)
                    states.append(state)
                    wanted = render and (recorder is not None or on_frame is not None)
                    image = None
                    if wanted:
                        image = _expose(plant.render(), setup, image_rng) if models is None else \
                            models[2].expose(plant.render(), s.velocity[:2])
                    if recorder is not None:
                        if image is not None:
                            recorder.image(t_ns, image)
                        recorder.truth(t_ns, state, predicates, measures)
                    if on_frame is not None:
                        on_frame(t_ns, image, state)
            if policy.done:
                done_at = t if done_at is None else done_at
                if t - done_at >= setup.policy.hold_s:
                    break
            if plant.gripped:  # v1: any force above the grip force; v2: the load in the pads' plane (y, z)
                load, limit = (np.linalg.norm(s.force), setup.grip_force_n) if setup.grasp is None else \
                    (math.hypot(s.force[1], s.force[2]), setup.grasp.drop_force_n)
                over_grip_s = over_grip_s + 1 / config.control_rate_hz if load > limit else 0.0
                if over_grip_s >= GRIP_SLIP_S:
                    plant.release()
            plant.advance(cmd, physics_per_ctrl)
            plant.slip()
            plant.latch_force()
        if hasattr(policy, "run_outcome"):
            outcome, reason = policy.run_outcome(states, plant.gripped)
        else:
            outcome, reason = failure_reason(states, policy.endings, plant.gripped)
        if recorder is not None:
            recorder.set_outcome(outcome, notes=reason)
            recorder.close()
    except BaseException:
        if recorder is not None:
            recorder.close(keep_partial=True)  # a finished, readable file, still named .partial
        raise
    return RunResult(run_id=run_id, task=spec.name, seed=seed, outcome=outcome, reason=reason,
                     duration_s=k / config.control_rate_hz, frames=len(states), states=states,
                     endings=list(getattr(policy, "endings", [])), setup=setup, wall_s=time.perf_counter() - wall0,
                     path=None if recorder is None else Path(path), truth_jumps=tracker.jumps,
                     max_slip_rad=max_slip)


def _expose(image: np.ndarray, setup: RunSetup, rng: np.random.Generator) -> np.ndarray:
    """Camera exposure gain and sensor noise of this run."""
    noisy = image.astype(np.float32) * setup.exposure
    noisy += rng.standard_normal(image.shape, dtype=np.float32) * setup.image_noise
    return np.clip(noisy, 0, 255).astype(np.uint8)
