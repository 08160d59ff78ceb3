# A node reboot during tightening: Maestro B power-cycles.
name: fault_reboot
description: >
  Fig. 8 run, paper law; 20 s into the tightening: maestro_b resets (boot-up frame, defaults back, its axes faulted). watch.on_reboot is
  abort: the controller stops in the cycle that sees the boot-up, quick stop to every axis
  (maestro_b's axes are already down), applied at the next SYNC: bound 0.1 s.
bench:
  plant: fig8_bench
  duration: 60.0
controller:
  overrides: {control: {law: paper}}
stop: {on: controller_exit}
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
    limits: {high: 800.0}
    description: under the controller's contact-force limit once stopped (the reel stops too)
  - name: no_lift_off
    kind: count
    signal: lift_off
    limits: {high: 0}
