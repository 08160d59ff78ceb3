# An F/T dropout during tightening: the tool sensor stops publishing new samples.
name: fault_ft_dropout
description: >
  Fig. 8 run, paper law; 20 s into the tightening: The sample counter stops: the controller's gate marks each cycle stale and trips after
  ft.stale_cycles = 3 in a row, quick stop in that cycle's RPDOs, applied at the next SYNC:
  bound (3 + 1) x 50 ms = 0.2 s.
bench:
  plant: fig8_bench
  duration: 60.0
controller:
  overrides: {control: {law: paper}}
stop: {on: controller_exit}
expect: {exit: 4, trip: [ft_stale]}
timeline:
  - at: {event: capture, offset: 20.0}
    action: fault
    fault: ft_dropout
    args: {cycles: 100}
measurements:
  - name: fault_to_safe_stop
    kind: time_between
    from_event: fault
    to_event: safe_stop
    unit: s
    limits: {high: 0.2}
  - name: force_after_stop
    kind: max
    signal: contact_fz
    window: {from: {event: safe_stop}, to: end}
    unit: N
    limits: {high: 800.0}
    description: under the controller's contact-force limit once stopped (the reel stops too)
  - name: no_lift_off
    kind: count
    signal: lift_off
    limits: {high: 0}
