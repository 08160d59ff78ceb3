# The paper's Simulink docking run (Dong et al. 2014, Fig. 7; SPEC §4), as plant parameters.
# Format and derivations: docs/plant.md. Units as in fig8_bench.yaml.
name: fig7_simulink
source: >
  SPEC §4 Fig. 7 set-up: start 250 mm above, tighten at 5 mm/s, arm dynamics = 4 s pure
  delay, environment 10 N/mm, Z admittance M 0.5 N·s²/mm, B 55 N·s/mm, K 0, F_ref 0.
  Cable and seat both 10 N/mm (the stated environment stiffness); sample period 50 ms.
docking:
  adapter_position: [-0.754, 6.409872782744, -0.75]
  adapter_rpy_deg: [0.0, 0.0, 180.0]
  adapter_weight: 1200.0
  gravity: 9.81
  adapter_damping: 0.0
  effector_length: 0.5
  sensor_axes: flipped            # as controller_sra7.yaml's ft section expects
  sensor_roll_deg: 0.0
  capture_radius: 0.05
  capture_axial: 0.3
  capture_angle_deg: 5.0
  cable_stiffness: 10000.0
  cable_damping: 0.0
  cable_initial_length: null
  tighten_speed: 0.005
  reel_delay_us: 0
  reel_depth: 0.1
  reel_min_length: 0.0
  seat_stiffness: 10000.0
  seat_damping: 0.0
  latch_depth: 0.0
  latch_lateral_tolerance: 0.01
  latch_angle_tolerance_deg: 2.0
  release_cable_on_latch: true
  lateral_stiffness: 10000.0
  lateral_damping: 500.0
  tilt_stiffness: 5000.0
  tilt_damping: 200.0
  roll_stiffness: 2000.0
  roll_damping: 100.0
  substep_us: 0
run:
  start_joint_angles_deg: [0.0, 0.0, 30.0, -60.0, 30.0, 0.0, 0.0]
  start_height: 0.25
  sync_period_us: 50000
  comm_delay_s: 4.0               # the Simulink model's pure delay of the arm dynamics: the
                                  # whole loop (79 cycles of queue + 1, docs/harness.md)
  admittance:
    z: {mass: 0.5, damping: 55.0, stiffness: 0.0}
    other: {mass: 0.1, damping: 80.0, stiffness: 1000.0}
  expected:
    peak_N: 339.0
    plateau_N: 275.0
    post_seat_swing_N: 200.0
    settle_s: 22.0
