# The improved law off-nominal (issue 13): the cable 10 or 30 N/mm, nominal 20 N/mm.
name: improved_cable
description: >
  fig8_improved with a 10 or 30 N/mm cable. The arm leads the reel, so the cable is slack
  from the first second of the approach and its stiffness only sets the capture's
  pre-tension k_cable*2.5 mm. Expected: peak 25 N and 75 N (the pre-tension); after
  seating as nominal, k_seat*v_c*(tau + 3T) + 2 N = 10 N/mm * 0.548 mm/s * 2.15 s + 2 N
  = 13.8 N (docs/control.md "The improved law off-nominal").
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
  key: bench.plant_overrides.cable_stiffness
  values: [10000.0, 30000.0]
