# The paper law's stability limit: a sweep of the seat stiffness around SPEC §4's B_crit.
name: stability_paper
description: >
  Paper law (Z: pure damper B 80 N*s/mm) behind the 2 s loop, against a latched seat of
  stiffness k (stability_bench: 30 mm start, 1 mm/s pull-in, so the first post-seat swing
  k*v*tau stays near 130 N and 30 s (four periods) of growth stay under the 800 N force
  limit up to 70 N/mm: every run ends with the docking done). After the latch the loop
  is F' = -(k/B)*F(t - tau): stable while k*tau/B < pi/2, i.e. k < k_crit = B*pi/(2*tau) = 62.8 N/mm at tau = 2 s (SPEC's
  B_crit = 0.64*k*tau read for k), ringing at the onset with period 4*tau = 8 s. Each run
  measures the growth rate of the post-seat swing's envelope (< 0 dies out, > 0 grows);
  the sweep's figure ringing_onset is the stiffness at which it crosses 0, interpolated
  between neighbouring runs, judged within 15 % of 62.8 N/mm. The harness's effective
  delay is the 40-cycle transport (39 queue + 1 RPDO-to-SYNC, 2.0 s) plus about one cycle
  of lag (the drive's linear interpolation over the IP period and the bilinear admittance,
  half a cycle each), tau_eff ~ 2.05-2.1 s, which predicts 60-61 N/mm (docs/harness.md
  "The loop delay").
bench:
  plant: stability_bench
  duration: 80.0
controller:
  overrides:
    control: {law: paper}
    docking: {settle_time: 30.0}   # watch the post-seat loop for 30 s (~4 periods)
stop: {on: controller_exit}
measurements:
  - name: swing_growth
    kind: growth_rate
    signal: contact_fz
    window: {from: {event: seated, offset: 1.0}, to: {event: safe_stop}}
    threshold: 5.0
    unit: 1/s
    description: >
      envelope rate of the post-seat swing about 0 N (swings under 5 N ignored), up to the
      stop (a tripped run is judged on the swings before its trip)
sweep:
  key: bench.plant_overrides.seat_stiffness
  values: [50000.0, 55000.0, 60000.0, 65000.0, 70000.0]
  figures:
    - name: ringing_onset
      measurement: swing_growth
      level: 0.0
      unit: N/m
      limits: {low: 53380.0, high: 72220.0}
      reference: 62830.0
      description: SPEC §4 k_crit = B*pi/(2*tau) = 62.8 N/mm at tau = 2 s, within 15 %
