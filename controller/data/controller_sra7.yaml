# sra-controller run: the configuration of the central computer for the sra7 bench.
# Format and rationale: docs/control.md. Units are SI throughout (m, rad, s, kg, N, N*m);
# where the paper gives N-mm-s numbers the conversion is in the comment (SPEC section 3).
# Relative paths are resolved against the folder of this file.
name: sra7
source: >
  Dong, Li, Liu, Zhao 2014 (SPEC.md sections 3-4) for the control law and the docking run
  of Fig. 8; SPEC.md section 5 and the EDS files for the node identities.

# python-can's own settings; -i/-c/-b and CAN_INTERFACE/CAN_CHANNEL/CAN_BITRATE override
# them, null leaves a setting to python-can (can.conf).
bus:
  interface: socketcan
  channel: vcan0
  bitrate: 1000000

# The host SYNC period is the control period T of the admittance filter (paper: 50 ms).
sync:
  period: 0.05
  producer: maestro_a

# The EDS files ship with the emulated devices in the same distribution; the controller
# reads them (it never imports drives/ or sensor/), so no copy is kept here.
eds:
  maestro: ../../drives/data/maestro.eds
  ft_sensor: ../../sensor/data/ft_sensor.eds

# Expected identity 0x1018:1 vendor / :2 product code, checked at boot.
nodes:
  maestro_a: {node_id: 1, kind: maestro, eds: maestro, vendor_id: 0x0000009A, product_code: 0x00040001}
  maestro_b: {node_id: 2, kind: maestro, eds: maestro, vendor_id: 0x0000009A, product_code: 0x00040001}
  ft_tool: {node_id: 20, kind: ft_sensor, eds: ft_sensor, vendor_id: 0x53524148, product_code: 0x46540006}
  ft_base: {node_id: 21, kind: ft_sensor, eds: ft_sensor, vendor_id: 0x53524148, product_code: 0x46540006}

# Joint i is axis k of a Maestro (objects at 0x6000 + (k-1)*0x800 of that node).
# counts_per_rev (optional, per axis): position counts per joint revolution, default
# 65536000 = a 4096-count motor encoder behind a 16000:1 reduction (the emulated Elmo axes).
axes:
  - {joint: 1, node: maestro_a, axis: 1}
  - {joint: 2, node: maestro_a, axis: 2}
  - {joint: 3, node: maestro_a, axis: 3}
  - {joint: 4, node: maestro_a, axis: 4}
  - {joint: 5, node: maestro_b, axis: 1}
  - {joint: 6, node: maestro_b, axis: 2}
  - {joint: 7, node: maestro_b, axis: 3}

arm: arm_sra7.yaml

control:
  law: paper                 # paper | improved
  # F_ref per tool-frame axis x y z rx ry rz (N, N*m); the paper's runs use 0.
  force_reference: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  # Target impedance per tool-frame axis x, y, z, rx, ry, rz.
  # Translations (paper, N-mm-s -> SI): Z  M 0.5 N*s^2/mm = 500 kg, B 80 N*s/mm = 8.0e+4 N*s/m,
  # K 0; X, Y  M 0.1 N*s^2/mm = 100 kg, B 8.0e+4 N*s/m, K 1000 N/mm = 1.0e+6 N/m.
  # Rotations (the paper gives none): the X/Y values scaled by l^2 with l = 0.5 m, the lever
  # of the end effector: I = 25 kg*m^2, B = 2.0e+4 N*m*s/rad, K = 2.5e+5 N*m/rad. A force F at
  # l then turns the tool by the angle whose arc l*angle equals the X/Y displacement, with
  # the same time constants and the same stability margin as the lateral axes.
  impedance:
    mass: [100.0, 100.0, 500.0, 25.0, 25.0, 25.0]
    damping: [8.0e+4, 8.0e+4, 8.0e+4, 2.0e+4, 2.0e+4, 2.0e+4]
    stiffness: [1.0e+6, 1.0e+6, 0.0, 2.5e+5, 2.5e+5, 2.5e+5]
  improved:
    # What the law knows is nominal (docs/control.md "The improved law off-nominal"): the
    # seat within docking.seat_tolerance, the speed within tighten_speed_tolerance, the delay
    # within delays.communication_tolerance.
    feed_forward: true       # lead the reel: approach_speed to the seat band, then crawl
    seat_limit: true         # never command pull-in travel past the seat band's far end
    latch_switch: true       # on latch: hold the travel measured there, latched_impedance
    approach_speed: 0.10     # m/s up to the seat band (0.88 mrad per cycle on joint 5)
    crawl_speed: null        # m/s in the band; null: the slowest that stays ahead of the
                             # fastest reel with the longest delay (docs/control.md)
    # After latch the arm and adapter are one body: a spring K on every axis with
    # B^2 >= 2*K*M keeps |k_env / (M s^2 + B s + K)| < 1 for any k_env < K, so the loop
    # is stable whatever the delay (small-gain argument, docs/control.md).
    latched_impedance:
      mass: [100.0, 100.0, 500.0, 25.0, 25.0, 25.0]
      damping: [8.0e+4, 8.0e+4, 8.0e+4, 2.0e+4, 2.0e+4, 2.0e+4]
      stiffness: [1.0e+6, 1.0e+6, 1.0e+6, 2.5e+5, 2.5e+5, 2.5e+5]
    smith_predictor: false
    # k-hat per axis (N/m, N*m/rad) for the Smith predictor: 10 N/mm along the docking axis.
    environment_stiffness: [0.0, 0.0, 1.0e+4, 0.0, 0.0, 0.0]

ft:
  sensor: ft_tool            # the working-end sensor, between joint 7 and the end effector
  bias_samples: 20           # F_b = mean of 20 unloaded samples (1 s at 50 ms)
  stale_cycles: 3            # consecutive stale or flagged samples before a safety trip
  contact_side: -1           # -1 = SPEC's T(L) exactly: the contact lies on the sensor's -z
  # Sensor mounting (docs/plant.md, docs/control.md): the sensor's axes are the tool axes
  # turned by Rx(180 deg), so z_S points from the end effector into the arm; rows of
  # R_TS, v_tool = R_TS * v_sensor.
  sensor_axes: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
  # The sensor reports the wrench the arm applies to the effector (a cable pull reads
  # Fz > 0, as in the paper's Fig. 8); the controller negates and rotates it.
  reading: arm_on_effector

limits:
  contact_force: 800.0       # N: the paper's runs peak at 340 N; the adapter weighs 1200 N
  contact_torque: 300.0      # N*m at the contact point
  joint_rate: null           # rad/s; null = the arm model's max_rate (4 deg/s)
  joint_step: null           # rad per cycle; null = joint_rate * sync.period
  following_error: 0.0175    # rad (1 deg)

docking:
  # The approach goal (rad): (0, 20, 30, -60, 30, 20, 0) deg, clear of the locked-theta2
  # singularities (|cos t2|, |cos t6|, |sin t4| >= 0.87).
  pre_dock_joints: [0.0, 0.349066, 0.523599, -1.047198, 0.523599, 0.349066, 0.0]
  approach_rate_scale: 0.5   # the approach uses half the joint rate limit
  approach_tolerance: 0.001  # rad
  lever_arm_initial: 0.70    # L0 (m): end effector 0.5 m + 200 mm above the adapter (Fig. 8)
  tighten_speed: 0.004       # v: 4 mm/s
  seat_travel: 0.20          # m: NOMINAL pull-in from capture to latched (Fig. 8: 200 mm;
                             # include any depth the latch needs past the seat face) ...
  seat_tolerance: 0.010      # m: ... the true seat lies within +-10 mm of it
  tighten_speed_tolerance: 0.25  # the true pull-in speed lies within v*(1 +- 0.25)
  tighten_delay: 0.0         # s from the capture event to the start of the pull-in
  capture:
    force: 30.0              # N of |F_z| ...
    cycles: 3                # ... for 3 consecutive cycles
    timeout: 120.0           # s
  latch:
    travel_tolerance: 0.0005 # m: measured pull-in inside seat_travel +- (seat_tolerance + 0.5 mm)
    push_force: 2.0          # N: ... and the seat pushing back, F_z <= -2 N (3.3 sigma of the
                             # sensor's 0.6 N noise; a cable only pulls) ...
    cycles: 3                # ... for 3 consecutive cycles
    timeout: 120.0           # s in tighten (the pull-in itself takes 50 s)
  settle_time: 5.0           # s from latch to done

delays:
  communication: 2.0         # s: the Maestro queue (0x2000 = 40 cycles of 50 ms), nominal
  communication_tolerance: 1.0  # s: the true delay lies within 1-3 s

timeouts:
  boot: 5.0                  # s per node from reset to configured
  sync_loss: 1.0             # s without a SYNC (wall clock)
  heartbeat: 0.3             # s without a node's heartbeat
  heartbeat_period: 0.1      # s: the master's heartbeat and the nodes' producer time
  pdo: 0.02                  # s (wall clock) after a SYNC to wait for that cycle's TPDOs;
                             # a PDO later than that counts as missing (stale) this cycle

# What to do when a node sends a boot-up mid-run (it lost its configuration):
# abort (quick stop, then exit 1) or reconfigure (boot that node again, then go on).
watch:
  on_reboot: abort
