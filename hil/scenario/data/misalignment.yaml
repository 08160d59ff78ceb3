# Lateral and angular misalignment inside the capture envelope (paper law, Fig. 8 run).
name: misalignment
description: >
  The adapter sits 8 mm off the effector axis and tilted 1.5 degrees about its x axis
  (envelope: 50 mm, 5 degrees; the latch needs 10 mm and 2 degrees). The capture
  mechanism's lateral and tilt springs push back; the arm's admittance (K 1000 N/mm
  laterally) yields a little and the docking must still latch. Expected: the lateral
  spring takes 8 mm x 10 N/mm = 80 N (the admittance yields 0.08 mm of it); the axial
  loop is fig8_paper's (peak ~336 N, plateau B*v = 320 N); the 200 mm pull-in at 4 mm/s
  latches about 50 s after the capture (limit 70 s); the stiff lateral admittance keeps
  the tip near its 8 mm offset (measured: 7.9 mm at the end), inside the 10 mm latch
  tolerance.
bench:
  plant: fig8_bench
  duration: 120.0
  plant_overrides:
    adapter_position: [-0.746, 6.409872782744, -0.7]
    adapter_rpy_deg: [1.5, 0.0, 180.0]
controller:
  overrides:
    control: {law: paper}
    docking: {settle_time: 20.0}
stop: {on: controller_exit}
measurements:
  - name: capture_to_latch
    kind: time_between
    from_event: capture
    to_event: latch
    unit: s
    limits: {high: 70.0}
    description: the pull-in takes 50 s at 4 mm/s; the latch must follow
  - name: peak_force
    kind: max
    signal: contact_fz
    window: {from: {event: capture}, to: end}
    unit: N
    limits: {high: 391.0}
    reference: 340.0
    description: as fig8_paper (the paper's 340 N + 15 %); the offset acts laterally
  - name: peak_lateral_force
    kind: max_abs
    signal: contact_fx
    window: {from: {event: capture}, to: end}
    unit: N
    limits: {high: 200.0}
    description: 8 mm on the 10 N/mm lateral spring is 80 N; well under 200 N
  - name: final_lateral_offset
    kind: final
    signal: lateral_offset
    unit: m
    limits: {high: 0.01}
    description: inside the latch tolerance
