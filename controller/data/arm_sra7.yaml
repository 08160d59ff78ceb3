# The 7-DOF symmetric redundant space arm of Dong et al. 2014 (SSRMS layout).
# Format: docs/arm-model.md. Angles in degrees, lengths in metres, rates in degrees per second.
name: sra7
source: >
  DH table: SPEC.md section 2 (the paper's printed matrices T_21..T_76 and the tool matrix
  T_T7 = Rz(theta7)*Tz(dT)). Lengths are placeholders: no public CAD data exist; SSRMS link
  data of Nguyen & Hughes 1994 scaled so that d1 + L1 + L2 + dT = 7.914 m (the paper's
  stretched length without end effectors).
lengths:
  d1: 0.635
  d2: 0.328
  d3: 0.266
  d4: 0.222
  d5: 0.266
  d6: 0.328
  dT: 0.635
  L1: 3.322
  L2: 3.322
# Base translation Delta-P of T_10 (paper section 2.1), metres.
base_offset: [0.0, 0.0, 0.0]
# Standard DH per joint: A_i = Rz(theta_i + offset) * Tz(d) * Tx(a) * Rx(alpha).
# d and a name a key of `lengths` or give a number (0 for none).
# Joint 7 follows the printed matrix T_T7 (alpha 0, tool z = roll axis), not the table row.
joints:
  - {name: shoulder_roll,  offset: 0,   d: d1, a: 0,  alpha: -90, limit: [-270, 270], max_rate: 4.0}
  - {name: shoulder_yaw,   offset: -90, d: d2, a: 0,  alpha: 90,  limit: [-270, 270], max_rate: 4.0}
  - {name: shoulder_pitch, offset: 90,  d: d3, a: L1, alpha: 0,   limit: [-270, 270], max_rate: 4.0}
  - {name: elbow_pitch,    offset: 0,   d: d4, a: L2, alpha: 0,   limit: [-270, 270], max_rate: 4.0}
  - {name: wrist_pitch,    offset: -90, d: d5, a: 0,  alpha: -90, limit: [-270, 270], max_rate: 4.0}
  - {name: wrist_yaw,      offset: -90, d: d6, a: 0,  alpha: 90,  limit: [-270, 270], max_rate: 4.0}
  - {name: wrist_roll,     offset: 0,   d: dT, a: 0,  alpha: 0,   limit: [-270, 270], max_rate: 4.0}
notes:
  limits: "Joint range +-270 deg and rate 4 deg/s are the SSRMS figures (SPEC section 2)."
