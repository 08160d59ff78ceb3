# The improved law off-nominal (issue 13): the pull-in 25 % slower or faster than assumed.
name: improved_speed
description: >
  fig8_improved with the reel at 3 or 5 mm/s while the controller assumes 4 mm/s +- 25 %.
  The crawl is planned against the fastest reel (5 mm/s), so the arm stays ahead of
  either and meets the seat at v_c = 0.548 mm/s. Expected: peak = the 50 N pre-tension;
  after seating k_seat*v_c*(tau + 3T) + 2 N = 13.8 N for both (docs/control.md).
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
  key: bench.plant_overrides.tighten_speed
  values: [0.003, 0.005]
