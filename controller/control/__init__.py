"""The control side of the central computer, as plain deterministic logic (docs/control.md).

No bus, no clock: the run loop feeds each cycle's facts in and sends what comes out.

* `admittance`: the Tustin target impedance (SPEC §3), six axes.
* `ft_processing`: sample gate, counts → N, bias, lever-arm correction.
* `laws`: the `paper` and `improved` laws behind one `step` interface.
* `frames`: the tool-frame offset (position + rotation vector) every module uses.
* `sequence`: the docking state machine.
* `safety`: the supervisor and its trip reasons.
* `trajectory`: Cartesian → joint set-points under the step limit, approach trajectories.

Submodules are imported on demand: `trajectory` pulls in the numba IK kernel.
"""
