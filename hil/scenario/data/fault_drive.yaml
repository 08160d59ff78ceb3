# A drive fault during tightening: joint 3's Elmo reports over-current (EMCY 0x8311).
name: fault_drive
description: >
  Fig. 8 run, paper law; 20 s into the tightening joint 3's drive faults. The Maestro
  forwards the EMCY at once, the controller trips in the cycle that sees it and sends quick
  stop to every axis in that cycle's RPDOs, which the Maestros apply at the next SYNC:
  the bound is 2 SYNC periods (0.1 s) from the fault to every axis stopped.
bench:
  plant: fig8_bench
  duration: 60.0
controller:
  overrides: {control: {law: paper}}
stop: {on: controller_exit}
expect: {exit: 4, trip: [emcy]}  # the drive's EMCY 0x8311, forwarded by its Maestro
timeline:
  - at: {event: capture, offset: 20.0}
    action: fault
    fault: drive_fault
    args: {joint: 3, code: 0x8311}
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
