# Bus budget: the load of every bus at its nominal bitrate during a docking (SPEC section 6).
name: bus_budget
description: >
  30 s of the Fig. 8 run, paper law. Each cycle's frames (exact bit counts with stuff bits)
  over the 50 ms period at the topology's nominal bitrate (1 Mbit/s on every bus). Expected:
  SPEC section 6 counts ~3,200 bits per cycle for 7 drives x 3 PDOs, the sensor PDOs and
  SYNC, 6.4 % of 1 Mbit/s; the host bus carries less (the Maestros bundle their axes, the
  base sensor's unused TPDOs are off): the harness gives ~4.4 % mean and peak, the drive
  buses 4.2 and 3.2 %. Limit: the 80 % ceiling; at 500 kbit/s the load doubles, at
  20 kbit/s no cycle fits (the variant in tests/scenarios/test_limits_can_fail.py).
bench:
  plant: fig8_bench
  duration: 30.0
controller:
  overrides: {control: {law: paper}}
stop: {on: duration}
measurements:
  - name: host_bus_peak_load
    kind: max
    signal: load_host
    window: {from: {time: 1.0}, to: end}
    unit: "%"
    limits: {high: 80.0}
  - name: host_bus_mean_load
    kind: mean
    signal: load_host
    window: {from: {time: 1.0}, to: end}
    unit: "%"
    limits: {high: 80.0}
  - name: drive_a_peak_load
    kind: max
    signal: load_drive_a
    window: {from: {time: 1.0}, to: end}
    unit: "%"
    limits: {high: 80.0}
  - name: drive_b_peak_load
    kind: max
    signal: load_drive_b
    window: {from: {time: 1.0}, to: end}
    unit: "%"
    limits: {high: 80.0}
