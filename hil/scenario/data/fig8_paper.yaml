# The paper's bench docking run (Dong et al. 2014, Fig. 8; SPEC section 4) with the paper's
# control law and parameters: the reference every other scenario is compared with.
name: fig8_paper
description: >
  Fig. 8 set-up (start 200 mm above the adapter, cable pull-in at 4 mm/s, 1200 N adapter,
  2 s loop delay tau, 50 ms SYNC; Z admittance M 0.5 N*s^2/mm, B 80 N*s/mm, K 0). Expected
  (SPEC section 4 linear model: tension-only 20 N/mm cable reeled at v, seat 10 N/mm after
  the latch, pure delay tau, eq. 23 at 50 ms): plateau = B*v = 320 N (a pure damper under a
  target moving at v, whatever the delay); peak 333 N, the overshoot while the delayed arm
  catches up (k_cable*tau/B = 0.5; the paper's bench reported 340 N); post-seat swing
  k_seat*v*tau = 80 N (the arm keeps moving at v for one delay after the seat stops it;
  model 79.3 N); back within 10 N of zero 15.1 s after seating. The harness gives 336.5 N,
  319.6 N, 81.5 N and 15.5 s. Limits: peak within the paper's 340 N + 15 %, plateau B*v
  +-10 %, swing at most 100 N, settling within 25 s, no lift-off; each is shown to fail on a
  physical variant in tests/scenarios/test_limits_can_fail.py.
bench:
  plant: fig8_bench
  duration: 120.0
controller:
  overrides:
    control: {law: paper}
    docking: {settle_time: 40.0}   # hold 40 s after the latch so the settling is seen
stop: {on: controller_exit}
measurements:
  - name: peak_force
    kind: max
    signal: contact_fz
    window: {from: {event: capture}, to: end}
    unit: N
    limits: {high: 391.0}
    reference: 340.0
    description: the paper's 340 N + 15 % (linear model 333 N)
  - name: plateau_force
    kind: mean
    signal: contact_fz
    window: {from: {event: capture, offset: 20.0}, to: {event: seated, offset: -2.0}}
    unit: N
    limits: {low: 288.0, high: 352.0}
    reference: 320.0
    description: the pure damper's steady force B*v = 80 N*s/mm * 4 mm/s, within 10 %
  - name: post_seat_swing
    kind: max_abs
    signal: contact_fz
    window: {from: {event: seated, offset: 1.0}, to: end}
    unit: N
    limits: {high: 100.0}
    reference: 80.0
    description: the swing after seating (SPEC linear model k_seat*v*delay = 80 N)
  - name: post_seat_settling
    kind: settling_time
    signal: contact_fz
    window: {from: {event: seated}, to: end}
    target: 0.0
    tolerance: 10.0
    unit: s
    limits: {high: 25.0}
    reference: 15.0
    description: back within 10 N of zero within 25 s of seating
  - name: no_lift_off
    kind: count
    signal: lift_off
    unit: ""
    limits: {high: 0}
