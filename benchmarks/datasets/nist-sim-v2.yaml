# nist-sim-v2: nist-sim-v1's tasks with what a real NIST board and the paper's hardware add: the sensor models
# (the F/T sensor, the arm's pose, the camera: nistbench/sim/sensors.py), the board's tilt, the hole's yaw and
# the part's pose in the gripper, unknown to the policy (SceneConfig in nistbench/sim/config.py), the compliant
# grasp that slips (GraspConfig), the appearance (materials, lighting, camera error:
# nistbench/sim/appearance.py), the arm's dynamics and impedance (ArmConfig), the RJ45's latch (LatchConfig)
# and the truth's rules at the mount's edge (TruthConfig, nistbench/sim/truth.py), each parameter from the
# real-world references in docs/simulator-v2-references.md, and seeds of its own.
#   nistbench record --definition benchmarks/datasets/nist-sim-v2.yaml --out data/nist-sim-v2 --jobs 2
name: nist-sim-v2
description: nist-sim-v1's tasks with sensor models (F/T, arm pose, camera), scene
  and grasp poses unknown to the policy, a compliant grasp that slips, per-task materials
  and per-run lighting, the arm's dynamics and impedance, the RJ45's latch, and truth
  rules a person would draw at the mount's edge.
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
seed: 300000
sim:
  control_rate_hz: 500
  signal_rate_hz: 100
  image_rate_hz: 10
  image_px: 128
  jpeg_quality: 80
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
    search_yaw_amplitude_rad: 0.06981317007977318
    search_yaw_freq_hz: 2.0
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
    edge: true
    lift_gap_m: 0.001
  sensors:
    force_torque:
      range_n:
      - 145.0
      - 145.0
      - 290.0
      range_nm:
      - 5.0
      - 5.0
      - 5.0
      resolution_n:
      - 0.0625
      - 0.0625
      - 0.0625
      resolution_nm:
      - 0.0013297872340425532
      - 0.0013297872340425532
      - 0.0006648936170212766
      white_noise_n:
      - 0.0077
      - 0.0077
      - 0.012
      white_noise_nm:
      - 0.0002
      - 0.0002
      - 0.0002
      coloured_noise_n:
      - 0.002
      - 0.002
      - 0.015
      coloured_noise_nm:
      - 0.00015
      - 0.00015
      - 0.00015
      coloured_tau_s: 0.5
      noise_scale:
      - 0.8
      - 1.25
      drift_n_per_sqrt_s:
      - 0.0032
      - 0.0032
      - 0.0065
      drift_nm_per_sqrt_s:
      - 0.0001
      - 0.0001
      - 0.0001
      offset_n: 0.3
      offset_nm: 0.01
      cutoff_hz: 35.0
      latency_s: 0.0013
    pose:
      accuracy_m: 0.0001
      error_gradient: 0.001
      orientation_error_rad: 0.001
      noise_m: 1.0e-05
      resolution_m: 5.0e-06
      velocity_cutoff_hz: 20.0
      angular_velocity_noise_radps: 0.005
    camera:
      exposure_gain:
      - 0.7
      - 1.3
      white_balance:
      - 0.92
      - 1.08
      exposure_time_s:
      - 0.002
      - 0.015
      read_noise:
      - 0.03
      - 0.06
      shot_noise: 0.008
      sensor_px: 1200
      viewing_distance_m: 0.1
  scene:
    board_tilt_rad: 0.005235987755982988
    hole_yaw_rad: 0.05235987755982989
    grasp_offset_m: 0.001
    grasp_tilt_rad: 0.017453292519943295
  grasp:
    grip_force_n:
    - 20.0
    - 130.0
    pad_friction:
    - 0.3
    - 0.6
    pad_radius_m: 0.005
    pad_depth_m: 0.01
    k_rot_nm_per_rad:
    - 2.0
    - 20.0
    zeta: 0.5
  appearance:
    light_elevation_deg:
    - 45.0
    - 90.0
    light_intensity:
    - 0.5
    - 1.0
    colour_temperature_k:
    - 3000.0
    - 6500.0
    white_balance_k: 4750.0
    camera_offset_m: 0.001
    camera_tilt_rad: 0.017453292519943295
  arm:
    gripper_mass_kg: 1.0
    gripper_com_m: 0.04
    load_mass_error: 0.05
    control_latency_s:
    - 0.003
    - 0.007
    stiffness_scale:
    - 0.5
    - 2.0
    stiffness_limits_n_per_m:
    - 300.0
    - 5000.0
    rotational_stiffness_nm_per_rad:
    - 50.0
    - 300.0
    damping_ratio:
    - 0.5
    - 1.0
  latch:
    tasks:
    - rj45
    force_n:
    - 2.0
    - 5.0
    length_m:
    - 0.001
    - 0.002
