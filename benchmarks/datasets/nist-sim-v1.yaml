# nist-sim-v1: the published simulated dataset. Regenerate it with
#   nistbench record --definition benchmarks/datasets/nist-sim-v1.yaml --out data/nist-sim-v1 --jobs 2
# (the same as: nistbench record --source sim --tasks all --runs-per-task 15 --out data/nist-sim-v1).
# Every setting is spelled out; nistbench/sim/config.py, policy.py and truth.py document each one. Run k of
# task t has seed `seed + 1000 * index(t) + k`, index in the order of TASKS in nistbench/tasks.py.
name: nist-sim-v1
description: NIST ATB1 insertions by the open-loop policy, simulated with the nist-sim-v1
  settings.
tasks:
- round-12mm
- round-16mm
- rect-8x7mm
- rect-12x8mm
- dsub
- rj45
- usb
- waterproof
runs_per_task: 15
seed: 0
sim:
  control_rate_hz: 500
  signal_rate_hz: 100
  image_rate_hz: 10
  image_px: 128
  jpeg_quality: 90
  max_duration_s: 45.0
  policy:
    approach_height_m: 0.012
    prepare_speed_mps: 0.01
    prepare_tolerance_m: 0.0005
    prepare_limit_s: 6.0
    contact_speed_mps: 0.004
    contact_force_n: 1.5
    settle_s: 1.5
    contact_limit_s: 6.0
    press_force_n: 4.0
    search_amplitude_m: 0.002
    search_growth_mps: 0.0003
    search_freq_hz: 0.3
    search_ratio: 1.2
    search_phase_rad: 0.0
    drop_threshold_m: 0.0005
    search_limit_s: 25.0
    insert_speed_mps: 0.0025
    insert_extra_m: 0.002
    stall_speed_mps: 0.0005
    stall_s: 0.5
    insert_limit_s: 8.0
    hold_s: 3.0
    free_gains:
      k_xy: 1500.0
      k_z: 1500.0
      k_rot: 30.0
      zeta: 1.0
    search_gains:
      k_xy: 3000.0
      k_z: 2500.0
      k_rot: 30.0
      zeta: 1.0
    insert_gains:
      k_xy: 600.0
      k_z: 1000.0
      k_rot: 30.0
      zeta: 1.0
  randomization:
    hole_offset_m: 0.002
    friction:
    - 0.3
    - 0.6
    start_offset_m: 0.005
    start_height_m:
    - 0.025
    - 0.045
    press_force_n:
    - 3.0
    - 5.0
    search_ratio:
    - 1.1
    - 1.3
    search_growth_mps:
    - 0.0002
    - 0.0008
    force_noise_n:
    - 0.05
    - 0.2
    torque_noise_nm:
    - 0.002
    - 0.008
    force_bias_n: 0.3
    torque_bias_nm: 0.01
    position_noise_m: 2.0e-05
    velocity_noise_mps: 0.0005
    angular_velocity_noise_radps: 0.005
    exposure:
    - 0.7
    - 1.3
    image_noise:
    - 2.0
    - 6.0
    grip_force_n:
    - 10.0
    - 30.0
  truth:
    fall_depth_m: 0.0005
    aligned_depth_m: 0.0003
    inserted_extra_m: 0.001
    full_margin_m: 0.0005
    contact_force_n: 0.2
    surface_gap_m: 0.0002
    dropping_speed_mps: 0.002
