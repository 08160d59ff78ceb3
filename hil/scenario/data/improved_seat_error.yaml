# The improved law off-nominal (issue 13): the seat 10 mm off what the controller believes.
name: improved_seat_error
description: >
  fig8_improved with the controller's nominal seat travel 10 mm short of (0.19 m) or
  beyond (0.21 m) the true 0.20 m. The law knows the seat only within +-10 mm
  (docking.seat_tolerance): it leads the reel at 50 mm/s up to the seat band S-10.5 mm
  and crawls through the band at v_c = W/(far/v_max - near/v_a), W = 21 mm, v_max =
  5 mm/s, v_a = 50 mm/s (0.575 mm/s for S = 0.19 m, 0.524 for 0.21 m), so the cable
  stays slack and the seat is met at v_c. Expected: peak = the 50 N pre-tension; after
  seating k_seat*v_c*(tau + 3T) + 2 N = 10 N/mm * v_c * 2.15 s + 2 N = 14.4 N and 13.3 N
  (docs/control.md "The improved law off-nominal"). Limits: the issue's 100 N and 20 N.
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
  key: controller.overrides.docking.seat_travel
  values: [0.19, 0.21]
