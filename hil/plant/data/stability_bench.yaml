# The Fig. 8 bench set-up, shortened and slowed for the paper law's stability limit (the
# stability_paper scenario): 30 mm above the seat instead of 200, pulled in at 1 mm/s instead
# of 4. Neither changes the post-seat loop (a seat spring k behind the 2 s loop and the pure
# damper B: linear, stable for k < B·π/(2τ), SPEC §4); the slower speed makes the first
# post-seat swing (k·v·τ) four times smaller, so a growing swing can be watched for several
# periods before the controller's 800 N force limit stops it. Format: docs/plant.md. Units: SI (m, N, N/m, N·s/m, kg via weight/g),
# angles in degrees where the key ends in _deg, times in integer µs where it ends in _us.
name: stability_bench
source: >
  The Fig. 8 bench set-up of SPEC §4 (1200 N adapter, 2 s loop delay, 50 ms SYNC, Z
  admittance M 0.5 N·s²/mm, B 80 N·s/mm, K 0; cable 20 N/mm, seat 10 N/mm unless a scenario
  sweeps it), started 30 mm above the seat and pulled in at 1 mm/s (comment at the top).
docking:
  # Seat-face centre 30 mm below the effector tip of the start pose below (tip = tool
  # origin + 0.5 m along tool z); adapter axis n = base +z (upright), x = tool x.
  adapter_position: [-0.754, 6.409872782744, -0.53]
  adapter_rpy_deg: [0.0, 0.0, 180.0]
  adapter_weight: 1200.0
  gravity: 9.81
  adapter_damping: 0.0
  effector_length: 0.5
  sensor_axes: flipped   # what controller_sra7.yaml ft expects (docs/plant.md)
  sensor_roll_deg: 0.0
  capture_radius: 0.05
  capture_axial: 0.3
  capture_angle_deg: 5.0
  cable_stiffness: 20000.0         # 20 N/mm: the bench's fast rise and ~340 N peak
  cable_damping: 0.0
  cable_initial_length: null      # taut at capture: the force starts at 0 and rises k·v·t
  tighten_speed: 0.001             # 1 mm/s (module comment)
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
  substep_us: 0                   # automatic: 5000 µs here (docs/plant.md)
run:
  # The arm's start pose (rad = deg·π/180), elbow bent 60° in the vertical boom plane,
  # tool z pointing down; with the default sra7 arm the tool origin is at
  # (-0.754, 6.409872782744, 0.0) m.
  start_joint_angles_deg: [0.0, 0.0, 30.0, -60.0, 30.0, 0.0, 0.0]
  start_height: 0.03              # m, effector tip above the seat face
  sync_period_us: 50000
  comm_delay_s: 2.0               # the whole loop, sample to motion: 39 cycles of Maestro queue
                                  # + 1 from the RPDO to the next SYNC (docs/harness.md)
  admittance:                     # paper units N, mm, s (SPEC §3)
    z: {mass: 0.5, damping: 80.0, stiffness: 0.0}
    other: {mass: 0.1, damping: 80.0, stiffness: 1000.0}
  expected:                       # SPEC §4 linear model at this set-up
    plateau_N: 80.0               # B·v = 80 N·s/mm · 1 mm/s
    stable_seat_stiffness_below_N_per_mm: 63.0   # B·π/(2τ) with τ = 2 s
