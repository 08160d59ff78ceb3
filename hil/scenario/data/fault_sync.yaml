# A lost SYNC during tightening: the SYNC producer stops for 1.5 s.
name: fault_sync
description: >
  Fig. 8 run, paper law; 20 s into the tightening: Bench time holds for 1.5 s of wall clock. The controller sees no SYNC for
  timeouts.sync_loss = 1 s, trips, queues quick stop in its RPDOs and exits; the Maestros
  apply it at the first SYNC after the gap: bound one period of SYNC time (0.05 s), the
  wall-clock part (1 s) being the controller's stated SYNC-loss time-out. The limit is
  1.5 periods so that float rounding of event times cannot fail an exact 0.05 s.
bench:
  plant: fig8_bench
  duration: 60.0
controller:
  overrides: {control: {law: paper}}
stop: {on: controller_exit}
expect: {exit: 4, trip: [sync_lost]}
timeline:
  - at: {event: capture, offset: 20.0}
    action: fault
    fault: lost_sync
    args: {duration: 1.5}
measurements:
  - name: fault_to_safe_stop
    kind: time_between
    from_event: fault
    to_event: safe_stop
    unit: s
    limits: {high: 0.075}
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
