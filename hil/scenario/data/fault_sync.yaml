# A lost SYNC during tightening: the SYNC producer stops for 1.5 s.
name: fault_sync
description: >
  Fig. 8 run, paper law; 20 s into the tightening: Bench time holds for 1.5 s of wall clock. The controller sees no SYNC for
  timeouts.sync_loss = 1 s, trips, queues quick stop in its RPDOs and exits; the Maestros
  apply it at the first SYNC after the gap: bound one period of SYNC time (0.05 s), the
  wall-clock part (1 s) being the controller's stated SYNC-loss time-out. The limit is
  1.5 periods so that float rounding of event times cannot fail an exact 0.05 s.
  After the stop the bench runs 15 s on (stop.after): the arm holds on its brakes and
  the reel's interlock holds the cable, so the force stays at its value at the stop
  (about the 320 N plateau) and the effector does not move. Without the interlock the
  reel pulls the braked arm until the brakes slip (~670 N of cable force): both limits
  fail (tests/scenarios/test_limits_can_fail.py). Lift-off needs 1200 N and is out of reach
  of slipping brakes, so it is no longer a limit here.
bench:
  plant: fig8_bench
  duration: 60.0
controller:
  overrides: {control: {law: paper}}
stop: {on: controller_exit, after: 15.0}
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
    limits: {high: 400.0}
    reference: 320.0
    description: >
      held at its value at the stop (the plateau B*v = 320 N) + 25 %: the arm on its
      brakes, the reel stopped by its interlock
  - name: arm_holds
    kind: peak_to_peak
    signal: gap
    window: {from: {event: safe_stop, offset: 0.1}, to: end}
    unit: m
    limits: {high: 0.001}
    reference: 0.0
    description: >
      no motion once the brakes hold (0x2F10 engage delay 40 ms + a SYNC): under 1 mm, a
      tenth of the latch tolerance (stuck brakes give exactly 0)
