# The improved law (SPEC section 4, end; docs/control.md) on the paper's Fig. 8 bench run.
name: fig8_improved
description: >
  Fig. 8 set-up, control.law improved, told only the nominal set-up with its tolerances
  (seat +-10 mm, delay 2 +- 1 s, speed 4 mm/s +- 25 %): a feed-forward that leads the
  reel to the seat band and crawls through it at 0.524 mm/s, a command limit at the band's
  far end, the latch heard from the seat's push, a set-point and gain switch there
  (docs/control.md "The improved law off-nominal"). Expected: peak = the 50 N capture
  pre-tension; after seating k_seat*v_c*(tau + 0.68 s) = 14 N. Limits from issue 6: peak
  at most 100 N, |F| at most 20 N after seating, no ringing.
bench:
  plant: fig8_bench
  duration: 120.0
  # The improved law needs to know when the pull-in starts, one delay ahead (SPEC: "issued
  # one delay early"). Here the capture mechanism closes with a 50 N pre-tension (cable
  # 2.5 mm shorter than its path at 20 N/mm), which the controller sees as the capture
  # event, and the reel starts a known 3 s later (docs/harness.md "The improved run").
  plant_overrides:
    cable_initial_length: 0.2975
    reel_delay_us: 3000000
controller:
  overrides:
    control: {law: improved}
    docking: {settle_time: 40.0, tighten_delay: 3.0}
stop: {on: controller_exit}
measurements:
  - name: peak_force
    kind: max_abs
    signal: contact_fz
    window: {from: {event: capture}, to: end}
    unit: N
    limits: {high: 100.0}
    reference: 50.0
    description: SPEC's simulation of these three measures reaches ~50 N
  - name: post_seat_force
    kind: max_abs
    signal: contact_fz
    window: {from: {event: seated, offset: 1.0}, to: end}
    unit: N
    limits: {high: 20.0}
    reference: 10.0
  - name: ringing
    kind: oscillations
    signal: contact_fz
    window: {from: {event: seated, offset: 1.0}, to: end}
    threshold: 5.0
    limits: {high: 2}
    description: swings of more than 5 N about the mean after seating (a decay is one)
