"""The two control laws behind one interface: `paper` (SPEC §3) and `improved` (SPEC §4, end).

Both turn the corrected contact wrench F_c (tool frame, at the contact point, the force the
environment applies to the end effector) and the reference pose X_r (4×4, base frame) into
the commanded pose X_d, once per cycle:

    law.step(t, contact_wrench, reference_pose, events) -> LawOutput(pose, offset, diagnostics)

`paper`: exactly the paper's method. ΔF = F_ref − F_c, ΔX = H(z)·ΔF (the Tustin admittance
of `controller.control.admittance`), X_d = X_r − ΔX, i.e. X_d = X_r · offset(−ΔX) in the
tool frame of X_r (`controller.control.frames`). Events are ignored.

`improved`: the same admittance plus what a controller that knows its set-up can add
(what SPEC §4 says reaches ~50 N instead of ~320 N on the same 2 s delay):

* feed-forward: from t_start − τ̂ on (t_start the known start of the pull-in, τ̂ the
  configured delay estimate) the command moves along the docking axis +z at the known
  tightening speed v, so the arm's motion arrives with the pull-in instead of τ̂ late;
  it stops at the seat travel S;
* seat limit: the commanded pull-in travel (feed-forward plus admittance) never exceeds S;
  when clipped, the admittance's z output is held at the clipped value (anti-windup);
* latch switch: at the latch event the set-point becomes the pose commanded at that
  moment (bumpless: the offset restarts at zero from there), the feed-forward ends and
  the gains switch to `latched_impedance` (a spring on every axis: docs/control.md);
* optional Smith predictor: the admittance sees F_c − k̂ ⊙ (a(n−1) − a(n−D)), with a the
  admittance's own offset (−ΔX), D = round(τ̂/T) and k̂ the environment stiffness estimate:
  the force the arm would feel if the admittance's commands took effect at once. Only
  the admittance part is predicted; the feed-forward is already timed for the delay.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from controller.config import ControllerConfig, ImpedanceParameters
from controller.control.admittance import AXIS_COUNT, AdmittanceFilter
from controller.control.frames import offset_pose

DOCKING_AXIS = 2  # tool-frame z: the roll axis, toward the adapter
FEED_FORWARD_CATCH_UP = 2.0  # × v: the feed-forward's top speed when it starts late


@dataclass(frozen=True)
class ControlEvents:
    """What the sequence knows this cycle that a law may use (the paper law uses none)."""

    tighten_start: float | None = None  # s (SYNC time) the pull-in starts; may lie ahead
    latched: bool = False  # the latch event has happened (stays True from then on)


@dataclass(frozen=True)
class LawOutput:
    pose: np.ndarray  # X_d (4×4, base frame)
    offset: np.ndarray  # (6,) X_d relative to the set-point, in its tool frame (m, rad)
    diagnostics: dict[str, Any]  # plain floats, lists and bools, for the JSON-lines log


class ControlLaw(Protocol):
    """What the run loop calls; `reset` when the impedance becomes active."""

    name: str

    def reset(self) -> None: ...

    def step(
        self,
        t: float,
        contact_wrench: np.ndarray,
        reference_pose: np.ndarray,
        events: ControlEvents,
    ) -> LawOutput: ...


def _wrench(value: np.ndarray) -> np.ndarray:
    w = np.asarray(value, dtype=np.float64)
    if w.shape != (AXIS_COUNT,):
        raise ValueError(f"contact_wrench: expected shape ({AXIS_COUNT},), got {w.shape}")
    return w


def _floats(values: np.ndarray) -> list[float]:
    """A float64 vector as plain floats (the JSON log's form)."""
    return np.asarray(values, dtype=np.float64).tolist()


class PaperLaw:
    """X_d = X_r − H(z)·(F_ref − F_c): the paper's Cartesian impedance control."""

    name = "paper"

    def __init__(
        self,
        impedance: ImpedanceParameters,
        period: float,
        force_reference: np.ndarray | tuple[float, ...] = (0.0,) * AXIS_COUNT,
    ) -> None:
        self.period = float(period)
        self.force_reference = np.asarray(force_reference, dtype=np.float64)
        self.filter = AdmittanceFilter(*impedance.arrays(), period)

    def reset(self) -> None:
        self.filter.reset()

    def step(
        self,
        t: float,
        contact_wrench: np.ndarray,
        reference_pose: np.ndarray,
        events: ControlEvents = ControlEvents(),
    ) -> LawOutput:
        delta_f = self.force_reference - _wrench(contact_wrench)
        delta_x = self.filter.step(delta_f)
        offset = -delta_x
        return LawOutput(
            pose=offset_pose(reference_pose, offset),
            offset=offset,
            diagnostics={
                "law": self.name,
                "t": float(t),
                "delta_f": _floats(delta_f),
                "delta_x": _floats(delta_x),
                "offset": _floats(offset),
            },
        )


@dataclass(frozen=True)
class ImprovedSettings:
    """Everything the improved law needs, in SI (built from the config by `make_law`)."""

    impedance: ImpedanceParameters
    latched_impedance: ImpedanceParameters
    period: float
    delay: float  # τ̂, s
    tighten_speed: float  # v, m/s
    seat_travel: float  # S, m
    force_reference: tuple[float, ...] = (0.0,) * AXIS_COUNT
    feed_forward: bool = True
    seat_limit: bool = True
    latch_switch: bool = True
    smith_predictor: bool = False
    environment_stiffness: tuple[float, ...] = (0.0,) * AXIS_COUNT


class ImprovedLaw:
    """The paper's admittance with feed-forward, seat limit, latch switch and Smith predictor."""

    name = "improved"

    def __init__(self, settings: ImprovedSettings) -> None:
        self.settings = settings
        self.filter = AdmittanceFilter(*settings.impedance.arrays(), settings.period)
        self.delay_cycles = max(0, round(settings.delay / settings.period))
        self._stiffness = np.asarray(settings.environment_stiffness, dtype=np.float64)
        self._reference = np.asarray(settings.force_reference, dtype=np.float64)
        self._z = np.zeros(AXIS_COUNT, dtype=bool)
        self._z[DOCKING_AXIS] = True
        self.reset()

    def reset(self) -> None:
        """Back to the start of a docking: paper gains, no latch, empty predictor history."""
        self.filter.set_impedance(*self.settings.impedance.arrays())
        self.filter.reset()
        self.latched = False
        self._hold_pose: np.ndarray | None = None
        self._travel_at_latch = 0.0
        self._last_pose: np.ndarray | None = None
        self._last_offset = np.zeros(AXIS_COUNT)
        self._feed = 0.0
        # a(n−1) … a(n−D): the admittance's own offsets, newest last.
        self._history: deque[np.ndarray] = deque(
            [np.zeros(AXIS_COUNT)] * max(self.delay_cycles, 1),
            maxlen=max(self.delay_cycles, 1),
        )

    def feed_forward(self, t: float, tighten_start: float | None) -> float:
        """Pull-in travel (m) the feed-forward commands at t (and advances its state).

        The profile is v·(t − t_start + τ̂) in [0, S]. When t_start becomes known too late
        for that (the profile already above zero), the command does not jump to it: it
        catches up at FEED_FORWARD_CATCH_UP·v, so every cycle's step stays a ramp.
        """
        s = self.settings
        if not s.feed_forward or tighten_start is None:
            return self._feed
        profile = s.tighten_speed * (t - (tighten_start - s.delay))
        profile = min(max(profile, 0.0), s.seat_travel)
        step = FEED_FORWARD_CATCH_UP * s.tighten_speed * s.period
        self._feed = min(profile, self._feed + step)
        return self._feed

    def _smith_correction(self) -> np.ndarray:
        if not self.settings.smith_predictor or self.delay_cycles < 2:
            return np.zeros(AXIS_COUNT)
        newest, oldest = self._history[-1], self._history[0]
        return self._stiffness * (newest - oldest)

    def _switch_on_latch(self, delta_f: np.ndarray) -> None:
        self.latched = True
        self._hold_pose = self._last_pose
        self._travel_at_latch = float(self._last_offset[DOCKING_AXIS])
        self.filter.set_impedance(*self.settings.latched_impedance.arrays())
        self.filter.reset(0.0, delta_f)
        self._history = deque(
            [np.zeros(AXIS_COUNT)] * self._history.maxlen, maxlen=self._history.maxlen
        )

    def step(
        self,
        t: float,
        contact_wrench: np.ndarray,
        reference_pose: np.ndarray,
        events: ControlEvents = ControlEvents(),
    ) -> LawOutput:
        s = self.settings
        wrench = _wrench(contact_wrench)
        switched = (
            events.latched and s.latch_switch and not self.latched and self._last_pose is not None
        )
        if switched:
            # The switch empties the predictor's history: no correction on this cycle.
            self._switch_on_latch(self._reference - wrench)
        correction = self._smith_correction()
        delta_f = self._reference - (wrench - correction)
        delta_x = self.filter.step(delta_f)
        admittance = -delta_x

        if self.latched:
            base = self._hold_pose if self._hold_pose is not None else reference_pose
            feed = 0.0
            seat_room = s.seat_travel - self._travel_at_latch
        else:
            base = reference_pose
            feed = self.feed_forward(t, events.tighten_start)
            seat_room = s.seat_travel
        offset = admittance.copy()
        offset[DOCKING_AXIS] += feed
        clipped = False
        if s.seat_limit and offset[DOCKING_AXIS] > seat_room:
            offset[DOCKING_AXIS] = seat_room
            admittance[DOCKING_AXIS] = seat_room - feed
            self.filter.hold_output(self._z, -admittance)
            clipped = True
        self._history.append(admittance.copy())
        pose = offset_pose(base, offset)
        self._last_pose = pose
        if not self.latched:
            self._last_offset = offset
        return LawOutput(
            pose=pose,
            offset=offset,
            diagnostics={
                "law": self.name,
                "t": float(t),
                "delta_f": _floats(delta_f),
                "delta_x": _floats(delta_x),
                "offset": _floats(offset),
                "feed_forward": float(feed),
                "seat_clipped": clipped,
                "latched": self.latched,
                "latch_switched": switched,
                "smith_correction": _floats(correction),
            },
        )


def improved_settings(config: ControllerConfig) -> ImprovedSettings:
    """The improved law's settings from a loaded configuration."""
    control, improved = config.control, config.control.improved
    return ImprovedSettings(
        impedance=control.impedance,
        latched_impedance=improved.latched_impedance,
        period=config.period,
        delay=config.delays.communication,
        tighten_speed=config.docking.tighten_speed,
        seat_travel=config.docking.seat_travel,
        force_reference=control.force_reference,
        feed_forward=improved.feed_forward,
        seat_limit=improved.seat_limit,
        latch_switch=improved.latch_switch,
        smith_predictor=improved.smith_predictor,
        environment_stiffness=improved.environment_stiffness,
    )


def make_law(config: ControllerConfig, law: str | None = None) -> PaperLaw | ImprovedLaw:
    """The law named by the configuration (or by `law`, e.g. a command-line override)."""
    name = config.control.law if law is None else law
    if name == "paper":
        return PaperLaw(config.control.impedance, config.period, config.control.force_reference)
    if name == "improved":
        return ImprovedLaw(improved_settings(config))
    raise ValueError(f"law: expected 'paper' or 'improved', got {name!r}")
