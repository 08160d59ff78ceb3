# The paper's bench docking run (Dong et al. 2014, Fig. 8; SPEC section 4) with the paper's
# control law and parameters: the reference every other scenario is compared with.
name: fig8_paper
description: >
  Fig. 8 set-up (start 200 mm above the adapter, cable pull-in at 4 mm/s, 1200 N adapter,
  2 s Maestro queue delay, 50 ms SYNC; Z admittance M 0.5 N*s^2/mm, B 80 N*s/mm, K 0).
  Limits from issue 6: plateau = B*v = 320 N within 10 %, post-seat swing at most 100 N,
  force back within 10 N of zero within 25 s of seating, peak under the 1200 N lift-off.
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
    limits: {high: 1200.0}
    reference: 340.0
    description: below the adapter's 1200 N weight (no lift-off); the paper reports 340 N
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
