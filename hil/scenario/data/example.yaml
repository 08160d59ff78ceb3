# An example scenario exercising every section of the format (hil/scenario/spec.py).
# Not a reference run: the built-in acceptance scenarios live next to it.
name: example
description: >
  Fig. 8 bench set-up with a stiffer seat, a drive fault after latching and the docking
  figures measured against the paper's numbers (SPEC section 4).

bench:
  topology: sra7                  # hil/data/sra7.yaml
  mode: lockstep
  plant: fig8_bench               # hil/plant/data/fig8_bench.yaml
  plant_overrides:
    seat_stiffness: 20000.0       # N/m (20 N/mm), below the ~63 N/mm stability limit
  seed: 0
  duration: 130.0                 # s of bench time at most
  queue_depth: null               # the topology's (2 s at 50 ms)

controller:
  config: default
  overrides:
    control: {law: paper}
  argv: null                      # the default sra-controller command

stop: {on: event, event: safe_stop, after: 2.0}

# The controller's outcome (hil/scenario/controller_outcome.py); without this section:
# {exit: running} for a run that stops on an event (the bench ends it), {exit: 0,
# docking: done} for one that stops on the controller's exit. The drive fault after the latch should trip the
# following-error check (exit 4, the supervisor's reason as its cycle log names it).
expect: {exit: 4, trip: [following_error]}

timeline:
  - at: {event: latch, offset: 10.0}
    action: fault
    fault: drive_fault
    args: {joint: 3}              # code defaults to 0x8611 (following error)
  - at: {time: 5.0}
    action: fault
    fault: frame_loss
    args: {probability: 0.01, duration: 2.0}
  - at: {cycle: 2000}
    action: release

measurements:
  - name: peak_force
    kind: max
    signal: contact_fz
    window: {from: {event: capture}, to: {event: seated}}
    unit: N
    limits: {high: 400.0}
    reference: 340.0
    description: the force overshoot while the arm starts to follow (paper 340 N)
  - name: plateau_force
    kind: mean
    signal: contact_fz
    window: {from: {event: capture, offset: 10.0}, to: {event: seated, offset: -1.0}}
    unit: N
    limits: {low: 200.0, high: 360.0}
    reference: 250.0
  - name: plateau_band
    kind: band
    signal: contact_fz
    window: {from: {event: capture, offset: 10.0}, to: {event: seated, offset: -1.0}}
    unit: N
    limits: {high: 50.0}
  - name: post_seat_swing
    kind: peak_to_peak
    signal: contact_fz
    window: {from: {event: seated}, to: {event: seated, offset: 20.0}}
    unit: N
    limits: {high: 200.0}
    reference: 80.0
  - name: post_seat_settling
    kind: settling_time
    signal: contact_fz
    window: {from: {event: seated}, to: end}
    unit: s
    target: 0.0
    tolerance: 10.0
    limits: {high: 30.0}
    reference: 15.0
  - name: ringing
    kind: oscillations
    signal: contact_fz
    window: {from: {event: seated, offset: 20.0}, to: end}
    threshold: 20.0
    limits: {high: 0}
  - name: final_gap
    kind: final
    signal: gap
    unit: m
    limits: {low: -0.01, high: 0.01}
  - name: max_lateral
    kind: max_abs
    signal: contact_fx
    unit: N
    limits: {high: 100.0}
  - name: min_gap
    kind: min
    signal: gap
    unit: m
  - name: capture_to_latch
    kind: time_between
    from_event: capture
    to_event: latch
    unit: s
    limits: {low: 0.0, high: 120.0}
  - name: faults
    kind: count
    signal: fault
    unit: ""
    limits: {high: 2}
  - name: fault_to_safe_stop
    kind: time_between
    from_event: fault
    to_event: safe_stop
    unit: s
    limits: {high: 0.5}

sweep:
  key: bench.plant_overrides.seat_stiffness
  values: [10000.0, 20000.0, 40000.0]
