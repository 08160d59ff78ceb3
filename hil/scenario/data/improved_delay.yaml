# The improved law off-nominal (issue 13): the loop delay 1 s or 3 s, assumed 2 s.
name: improved_delay
description: >
  fig8_improved with a loop delay of 1 s or 3 s (Maestro queue 19 or 59 cycles + the cycle
  from the RPDO to the next SYNC, docs/harness.md "The loop delay") while the controller
  assumes 2 s +- 1 s. The feed-forward starts the longest delay (3 s) before the reel,
  leads it at 0.1 m/s to the seat band and crawls through it at 0.524 mm/s (the slowest
  that stays ahead of a 5 mm/s reel). The seat is pressed v_c*(tau + delta) deep before
  the push is heard (tau the queue's 0.95 / 2.95 s, delta = 0.68 s: docs/control.md).
  Expected: after seating k_seat*v_c*(tau + delta) = 8.5 N (1 s) and 19.0 N (3 s), under
  the 20 N target (the bound for a 3 s loop with an instant approach is 15 N); peak the
  50 N pre-tension, plus the reel's pull over the capture's latency at 3 s (58-66 N).
  Measured: 8.5 / 19.1 N, peaks 50.0 / 61.7 N.
bench:
  plant: fig8_bench
  duration: 150.0
  # As fig8_improved: the capture mechanism closes with the cable 2.5 mm short of its path
  # (a pre-tension of k_cable x 2.5 mm, the controller's capture event) and the reel
  # starts a known 3 s later.
  plant_overrides:
    cable_initial_length: 0.2975
    reel_delay_us: 3000000
controller:
  overrides:
    control: {law: improved}
    # capture at 20 N: the softest cable's pre-tension is 10 N/mm x 2.5 mm = 25 N
    docking: {settle_time: 40.0, tighten_delay: 3.0, capture: {force: 20.0}}
stop: {on: controller_exit}
measurements:
  - name: peak_force
    kind: max_abs
    signal: contact_fz
    window: {from: {event: capture}, to: end}
    unit: N
    limits: {high: 100.0}
  - name: post_seat_force
    kind: max_abs
    signal: contact_fz
    window: {from: {event: seated, offset: 1.0}, to: end}
    unit: N
    limits: {high: 20.0}
  - name: ringing
    kind: oscillations
    signal: contact_fz
    window: {from: {event: seated, offset: 1.0}, to: end}
    threshold: 5.0
    limits: {high: 2}
    description: swings of more than 5 N about the mean after seating (a decay is one)
sweep:
  key: bench.queue_depth
  values: [19, 59]
