# The paper's Simulink docking run (Dong et al. 2014, Fig. 7; SPEC section 4), paper law.
name: fig7_paper
description: >
  Fig. 7 set-up: start 250 mm above, tightening at 5 mm/s, 4 s pure delay (the whole loop:
  79 cycles of Maestro queue + 1 from the RPDO to the next SYNC), environment 10 N/mm; Z
  admittance M 0.5 N*s^2/mm, B 55 N*s/mm, K 0. Expected (SPEC section 4 linear model):
  peak 339 N, plateau B*v = 275 N, post-seat swing k*v*tau = 200 N, settled in about 22 s.
  The settling figure is taken with a 20 N band (10 % of the swing): the model's third
  swing peaks at 9.6 N, so a 10 N band would flip the figure between 21.6 s and ~30 s on
  a tenth of a newton; with 20 N the model (an independent discrete-time run of the same
  loop) settles in 20.25 s. The harness gives 343 N, 274.8 N, 202 N and 20.45 s. Limits:
  each within 15 % of its model figure.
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
  - name: post_seat_settling
    kind: settling_time
    signal: contact_fz
    window: {from: {event: seated}, to: end}
    target: 0.0
    tolerance: 20.0
    unit: s
    limits: {low: 17.2, high: 23.3}
    reference: 20.25
    description: back within 20 N of zero; the linear model's 20.25 s +- 15 % (SPEC ~22 s)
