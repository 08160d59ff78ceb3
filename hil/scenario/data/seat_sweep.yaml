# Seat stiffness sweep (paper law, Fig. 8 run): the post-seat transient against k_seat.
name: seat_sweep
description: >
  SPEC section 4: the post-seat swing is about k_seat*v*tau (4 mm/s, tau = 2 s: 40, 160 and
  320 N at 5, 20 and 40 N/mm) and the loop stays stable for a seat below ~63 N/mm
  (stability_paper measures where). Each run must seat with a swing of at most 400 N
  (k*v*tau at 40 N/mm + 25 %: the delay's extra lag adds ~5 %, the rest is margin) and
  settle within 10 N of zero within 40 s of seating. A seat of 60 N/mm, near the limit,
  fails both (tests/scenarios/test_limits_can_fail.py).
bench:
  plant: fig8_bench
  duration: 120.0
controller:
  overrides:
    control: {law: paper}
    docking: {settle_time: 45.0}
stop: {on: controller_exit}
measurements:
  - name: post_seat_swing
    kind: max_abs
    signal: contact_fz
    window: {from: {event: seated, offset: 1.0}, to: end}
    unit: N
    limits: {high: 400.0}
  - name: post_seat_settling
    kind: settling_time
    signal: contact_fz
    window: {from: {event: seated}, to: end}
    target: 0.0
    tolerance: 10.0
    unit: s
    limits: {high: 40.0}
sweep:
  key: bench.plant_overrides.seat_stiffness
  values: [5000.0, 20000.0, 40000.0]
