# sra7: the default bench topology of the 7-DOF space arm (DESIGN "Default topology").
#
# Loaded and validated by hil/topology.py (`load_topology()` with no path loads this
# file); built into running buses and nodes by hil/assembly.py. One file per bench: copy
# it, change what your bench differs in, pass its path.
#
# Buses are python-can configurations in python-can's own words (interface, channel,
# bitrate, any other keyword of can.Bus). `bitrate` is also the nominal bitrate the bus
# load is computed at (SPEC §6: vcan and the virtual bus model no timing).
# `interface: virtual` without a channel gets a fresh channel per bench, so two benches
# (two tests, two pytest-xdist workers) never hear each other. A bench host with vcan maps
# the drive buses to kernel buses with, e.g.:
#
#   drive_a: {interface: socketcan, channel: vcan1, bitrate: 1000000}
#   drive_b: {interface: socketcan, channel: vcan2, bitrate: 1000000}
#
# Folding the buses onto one channel is refused: each Maestro is the NMT master and SYNC
# producer of its drive bus, and two SYNC producers on one bus would double the cycle.
#
# The host bus is the controller's: it is its NMT master; Maestro A is its SYNC producer.
# A bench that runs the controller in another process serves the host bus through a
# LoopbackBridge (build_emulated_arm(..., bridge=True)) or maps it to a vcan channel.

name: sra7
time_mode: lockstep        # lockstep | realtime
sync_period_us: 50000      # the paper's sample period, 50 ms
queue_depth: 39            # Maestro set-point queue, SYNC periods: 39 x 50 ms + the cycle from
                           # the RPDO to the next SYNC = the paper's 2 s loop (docs/harness.md)
seed: 0                    # the bench seed: each node with a seed option derives its own
host_bus: host

buses:
  host:    {interface: virtual, bitrate: 1000000}
  drive_a: {interface: virtual, bitrate: 1000000}
  drive_b: {interface: virtual, bitrate: 1000000}

nodes:
  # Host bus: the two Maestros (joints 1-4, 5-7) and the two F/T sensors.
  - name: maestro_a
    kind: maestro
    node_id: 1
    bus: host
    heartbeat_ms: 100
    options:
      drive_bus: drive_a
      drive_ids: [11, 12, 13, 14]
      sync_producer: true        # the host SYNC, every sync_period_us
  - name: maestro_b
    kind: maestro
    node_id: 2
    bus: host
    heartbeat_ms: 100
    options:
      drive_bus: drive_b
      drive_ids: [15, 16, 17]
      sync_producer: false       # follows the host SYNC of Maestro A
  - name: ft_tool
    kind: ft-sensor
    node_id: 20
    bus: host
    mount: tool
    heartbeat_ms: 100
  - name: ft_base
    kind: ft-sensor
    node_id: 21
    bus: host
    mount: base
    heartbeat_ms: 100

  # Drive bus A (Maestro A): joints 1-4.
  - {name: joint1, kind: elmo, node_id: 11, bus: drive_a, joint: 1}
  - {name: joint2, kind: elmo, node_id: 12, bus: drive_a, joint: 2}
  - {name: joint3, kind: elmo, node_id: 13, bus: drive_a, joint: 3}
  - {name: joint4, kind: elmo, node_id: 14, bus: drive_a, joint: 4}
  # Drive bus B (Maestro B): joints 5-7.
  - {name: joint5, kind: elmo, node_id: 15, bus: drive_b, joint: 5}
  - {name: joint6, kind: elmo, node_id: 16, bus: drive_b, joint: 6}
  - {name: joint7, kind: elmo, node_id: 17, bus: drive_b, joint: 7}
