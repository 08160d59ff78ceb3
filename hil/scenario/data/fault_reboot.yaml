# A node reboot during tightening: Maestro B power-cycles.
name: fault_reboot
description: >
  Fig. 8 run, paper law; 20 s into the tightening: maestro_b resets (boot-up frame, defaults back, its axes faulted). watch.on_reboot is
  abort: the controller stops in the cycle that sees the boot-up, quick stop to every axis
  (maestro_b's axes are already down), applied at the next SYNC: bound 0.1 s.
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
expect: {exit: 1, reason: rebooted}  # watch.on_reboot: abort, a sequence abort
timeline:
  - at: {event: capture, offset: 20.0}
    action: fault
    fault: node_reboot
    args: {node: maestro_b}
measurements:
  - name: fault_to_safe_stop
    kind: time_between
    from_event: fault
    to_event: safe_stop
    unit: s
    limits: {high: 0.1}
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
