# 5 % frame loss on the host bus during tightening.
name: fault_frame_loss
description: >
  Fig. 8 run, paper law; 20 s into the tightening every device frame on the host bus is
  dropped with probability p = 0.05 (seeded; the controller's RPDOs are not dropped). Two
  ways to a trip: a lost SYNC is a cycle in which the controller sends no set-points, and
  that gap reaches the drives one loop (39 queue cycles) later as an IP buffer underflow
  (EMCY 0xFF02, forwarded by the Maestro); three stale F/T samples in a row trip the
  supervisor. The first comes 1/p = 20 cycles + the 1.95 s queue = 2.95 s after the loss
  starts on average; the second, with the sample in four TPDOs (unusable at
  1 - 0.95^4 = 0.185 per cycle), at 0.185^3 = 0.0064 per cycle, 7.8 s on average (sooner
  by chance). The draws are per COB-ID (hil/canopen/faults.py), so a seeded run is the
  same on a busy machine. Measured (this seed): ft_stale 1.0 s after the loss starts,
  quick stop at the next SYNC. The limit, 20 s from the start of the loss, is generous:
  at 0.01 % loss no safe stop comes in time and the run fails it.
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
# a lost SYNC leaves the drives' IP buffers empty one loop later (EMCY 0xFF02), lost F/T
# frames make stale samples (this seed): either is the right trip
expect: {exit: 4, trip: [emcy, ft_stale]}
timeline:
  - at: {event: capture, offset: 20.0}
    action: fault
    fault: frame_loss
    args: {probability: 0.05}
measurements:
  - name: fault_to_safe_stop
    kind: time_between
    from_event: fault
    to_event: safe_stop
    unit: s
    limits: {high: 20.0}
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
