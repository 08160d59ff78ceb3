# 5 % frame loss on the host bus during tightening.
name: fault_frame_loss
description: >
  Fig. 8 run, paper law; 20 s into the tightening: Every device frame on the host bus is dropped with probability 0.05 (seeded). Lost
  F/T frames make stale samples; three in a row trip the supervisor, and the quick stop
  (RPDOs from the controller are not dropped) is applied at the next SYNC. The run is
  seeded, so when that happens is fixed; the bound is the stale-sample rule's 0.2 s
  after the third unusable sample, measured here from the start of the loss with a
  generous 20 s.
bench:
  plant: fig8_bench
  duration: 60.0
controller:
  overrides: {control: {law: paper}}
stop: {on: controller_exit}
# a lost SYNC leaves the drives' IP buffers empty (EMCY 0xFF02: this seeded run), lost
# F/T frames make stale samples: either is the right trip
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
    limits: {high: 800.0}
    description: under the controller's contact-force limit once stopped (the reel stops too)
  - name: no_lift_off
    kind: count
    signal: lift_off
    limits: {high: 0}
