# A lost heartbeat during tightening: the base F/T sensor goes silent.
name: fault_heartbeat
description: >
  Fig. 8 run, paper law; 20 s into the tightening: ft_base stops its heartbeat (100 ms producer). The controller's consumer time is
  0.3 s of SYNC time; the last beat came up to 0.1 s before the silence, and the trip's
  quick stop is applied one SYNC later: bound 0.3 + 0.05 + 0.05 = 0.4 s.
bench:
  plant: fig8_bench
  duration: 60.0
controller:
  overrides: {control: {law: paper}}
stop: {on: controller_exit}
expect: {exit: 4, trip: [heartbeat_lost]}
timeline:
  - at: {event: capture, offset: 20.0}
    action: fault
    fault: lost_heartbeat
    args: {node: ft_base}
measurements:
  - name: fault_to_safe_stop
    kind: time_between
    from_event: fault
    to_event: safe_stop
    unit: s
    limits: {high: 0.4}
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
