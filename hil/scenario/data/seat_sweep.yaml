# Seat stiffness sweep (paper law, Fig. 8 run): the post-seat transient against k_seat.
name: seat_sweep
description: >
  SPEC section 4: the post-seat swing is about k_seat*v*delay and the loop stays stable
  for a seat below ~63 N/mm (B_crit = 0.64*k*delay). Each run must seat, stay under the
  1200 N lift-off and settle within 10 N of zero within 40 s of seating.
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
    limits: {high: 1200.0}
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
