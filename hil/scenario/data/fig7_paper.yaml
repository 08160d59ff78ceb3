# The paper's Simulink docking run (Dong et al. 2014, Fig. 7; SPEC section 4), paper law.
name: fig7_paper
description: >
  Fig. 7 set-up: start 250 mm above, tightening at 5 mm/s, 4 s pure delay (the Maestro
  queue: 80 cycles of 50 ms), environment 10 N/mm; Z admittance M 0.5 N*s^2/mm,
  B 55 N*s/mm, K 0. Limits: peak, plateau and post-seat swing within 15 % of the SPEC
  section 4 linear-model figures (339 N, 275 N, ~200 N).
bench:
  plant: fig7_simulink
  duration: 130.0
controller:
  overrides:
    control:
      law: paper
      impedance:
        mass: [100.0, 100.0, 500.0, 25.0, 25.0, 25.0]
        damping: [8.0e+4, 8.0e+4, 5.5e+4, 2.0e+4, 2.0e+4, 2.0e+4]   # Z: 55 N*s/mm
        stiffness: [1.0e+6, 1.0e+6, 0.0, 2.5e+5, 2.5e+5, 2.5e+5]
    docking: {settle_time: 40.0}
stop: {on: controller_exit}
measurements:
  - name: peak_force
    kind: max
    signal: contact_fz
    window: {from: {event: capture}, to: {event: seated}}
    unit: N
    limits: {low: 288.15, high: 389.85}
    reference: 339.0
    description: SPEC 339 N +- 15 %
  - name: plateau_force
    kind: mean
    signal: contact_fz
    window: {from: {event: capture, offset: 25.0}, to: {event: seated, offset: -2.0}}
    unit: N
    limits: {low: 233.75, high: 316.25}
    reference: 275.0
    description: SPEC 275 N (= B*v) +- 15 %
  - name: post_seat_swing
    kind: max_abs
    signal: contact_fz
    window: {from: {event: seated, offset: 1.0}, to: end}
    unit: N
    limits: {low: 170.0, high: 230.0}
    reference: 200.0
    description: SPEC ~200 N (k_seat*v*delay) +- 15 %
