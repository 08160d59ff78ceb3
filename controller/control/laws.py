"""The two control laws behind one interface: `paper` (SPEC §3) and `improved` (SPEC §4, end).

Both turn the corrected contact wrench F_c (tool frame, at the contact point, the force the
environment applies to the end effector) and the reference pose X_r (4×4, base frame) into
the commanded pose X_d, once per cycle:

    law.step(t, contact_wrench, reference_pose, events) -> LawOutput(pose, offset, diagnostics)

`paper`: exactly the paper's method. ΔF = F_ref − F_c, ΔX = H(z)·ΔF (the Tustin admittance
of `controller.control.admittance`), X_d = X_r − ΔX, i.e. X_d = X_r · offset(−ΔX) in the
tool frame of X_r (`controller.control.frames`). Events are ignored.

`improved`: the same admittance plus what a controller can add from what it really knows,
the nominal set-up with its tolerances, its sensors and the sequence's events (SPEC §4,
end; docs/control.md "The improved law off-nominal"):

* feed-forward that leads the reel: from t_start − τ_max on (t_start the known start of
  the pull-in, τ_max the longest delay) the command moves along the docking axis +z at
  approach_speed to the near end of the band the seat may lie in, then crawls through the
  band at the slowest speed that stays ahead of the fastest reel (`crawl_speed_for`): the
  cable stays slack, and the seat is met slowly whatever the delay;
* command limit: the pull-in command (feed-forward plus admittance) stops at the band's
  near end until the crawl starts from there, then at its far end; when clipped, the
  admittance's z output is held at the clipped value (anti-windup);
* latch switch: at the latch event (heard from the seat's push, `sequence`) the set-point
  becomes the pose commanded then with its pull-in replaced by the measured one (the
  queued commands pressed the seat deeper), the feed-forward ends and the gains switch
  to `latched_impedance` (a spring on every axis: docs/control.md);
* optional Smith predictor: the admittance sees F_c − k̂ ⊙ (a(n−1) − a(n−D)), with a the
  admittance's own offset (−ΔX), D = round(τ̂/T) and k̂ the environment stiffness estimate:
  the force the arm would feel if the admittance's commands took effect at once. Only
  the admittance part is predicted; the feed-forward is already timed for the delay.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from controller.config import ControllerConfig, ImpedanceParameters
from controller.control.admittance import AXIS_COUNT, AdmittanceFilter
from controller.control.frames import offset_pose

DOCKING_AXIS = 2  # tool-frame z: the roll axis, toward the adapter


@dataclass(frozen=True)
class ControlEvents:
    """What the sequence knows this cycle that a law may use (the paper law uses none)."""

    tighten_start: float | None = None  # s (SYNC time) the pull-in starts; may lie ahead
    latched: bool = False  # the latch event has happened (stays True from then on)
    measured_travel: float | None = None  # m: pull-in measured this cycle (joint feedback)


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
    """Everything the improved law needs, in SI (built from the config by `make_law`).

    Only what a real controller knows: the nominal seat travel S with the band the seat may
    lie in, the nominal speed v with its fastest value, the delay estimate τ̂ with its
    longest value (docs/control.md "The improved law off-nominal")."""

    impedance: ImpedanceParameters
    latched_impedance: ImpedanceParameters
    period: float
    delay: float  # τ̂, s
    tighten_speed: float  # v, m/s
    seat_travel: float  # S, m (nominal)
    force_reference: tuple[float, ...] = (0.0,) * AXIS_COUNT
    feed_forward: bool = True
    seat_limit: bool = True
    latch_switch: bool = True
    smith_predictor: bool = False
    environment_stiffness: tuple[float, ...] = (0.0,) * AXIS_COUNT
    seat_band: tuple[float, float] | None = None  # m: where the seat may be; None: (S, S)
    delay_max: float | None = None  # s: the longest true delay; None: τ̂
    speed_max: float | None = None  # m/s: the fastest true pull-in; None: v
    approach_speed: float = 0.1  # m/s up to the seat band
    crawl_speed: float | None = None  # m/s inside the band; None: `crawl_speed_for`

    @property
    def band(self) -> tuple[float, float]:
        near, far = self.seat_band or (self.seat_travel, self.seat_travel)
        return max(near, 0.0), max(far, near, 0.0)

    @property
    def longest_delay(self) -> float:
        return self.delay if self.delay_max is None else max(self.delay_max, self.delay)

    @property
    def fastest_speed(self) -> float:
        return self.tighten_speed if self.speed_max is None else self.speed_max


def crawl_speed_for(
    band: tuple[float, float],
    approach_speed: float,
    lead_time: float,
    speed_max: float,
) -> float:
    """The slowest crawl through the seat band that still stays ahead of the fastest reel.

    The command leaves `lead_time` before the reel starts (at most the longest delay, so the
    arm moves no later than the reel) and reaches the band's near end `near` after
    near/approach_speed; the arm follows at most lead_time later. The fastest reel reaches the
    far end after far/speed_max. Crawling the width far − near in the time between keeps the
    cable slack up to the far end: v_c = (far − near) / (far/v_max − near/v_a), and a seat
    met at v_c is pressed v_c·τ deep before the arm hears of it (docs/control.md). With no
    time left for that the crawl is the fastest reel's speed (the cable drives the arm).
    """
    near, far = band
    width = far - near
    window = far / speed_max - near / approach_speed - max(0.0, -lead_time)
    if width <= 0.0:
        return speed_max
    if window <= width / speed_max:
        return speed_max
    return width / window


class ImprovedLaw:
    """The paper's admittance, a feed-forward that leads the reel and crawls through the seat
    band, a command limit at the band's far end, a latch switch and a Smith predictor."""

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
        self._feed_start: float | None = None  # t the feed-forward command starts to move
        self.crawl_speed: float | None = None  # m/s, fixed when the pull-in start is known
        self.crawling = False  # the command has reached the seat band
        # a(n−1) … a(n−D): the admittance's own offsets, newest last.
        self._history: deque[np.ndarray] = deque(
            [np.zeros(AXIS_COUNT)] * max(self.delay_cycles, 1),
            maxlen=max(self.delay_cycles, 1),
        )

    def _plan(self, t: float, tighten_start: float) -> None:
        """Fix the feed-forward's start and crawl speed the first time t_start is known.

        The command starts the longest delay before the reel (or now, if that has passed),
        so the arm moves no later than the reel whatever the true delay."""
        s = self.settings
        self._feed_start = max(tighten_start - s.longest_delay, t)
        lead = tighten_start - self._feed_start - s.longest_delay  # ≤ 0: late by −lead
        self.crawl_speed = (
            s.crawl_speed
            if s.crawl_speed is not None
            else crawl_speed_for(s.band, s.approach_speed, lead, s.fastest_speed)
        )

    def feed_forward(self, t: float, tighten_start: float | None) -> float:
        """Pull-in travel (m) the feed-forward commands at t (and advances its state).

        From the start fixed by `_plan` it moves at approach_speed until the command reaches
        the seat band's near end, then at the crawl speed, up to the band's far end: every
        cycle's step is at most approach_speed·T, and it never jumps.
        """
        s = self.settings
        if not s.feed_forward or tighten_start is None:
            return self._feed
        if self._feed_start is None:
            self._plan(t, tighten_start)
        assert self._feed_start is not None and self.crawl_speed is not None
        moving = min(s.period, t - self._feed_start)
        if moving > 0.0:
            speed = self.crawl_speed if self.crawling else s.approach_speed
            self._feed = min(self._feed + speed * moving, s.band[1])
        return self._feed

    def _smith_correction(self) -> np.ndarray:
        if not self.settings.smith_predictor or self.delay_cycles < 2:
            return np.zeros(AXIS_COUNT)
        newest, oldest = self._history[-1], self._history[0]
        return self._stiffness * (newest - oldest)

    def _switch_on_latch(
        self, delta_f: np.ndarray, reference_pose: np.ndarray, measured: float | None
    ) -> None:
        """Hold where the arm is: the commanded offset, its pull-in replaced by the measured
        one (the commands still in the queue would press the seat v_c·τ deeper)."""
        self.latched = True
        held = self._last_offset.copy()
        if measured is not None and np.isfinite(measured):
            held[DOCKING_AXIS] = measured
        self._hold_pose = offset_pose(reference_pose, held)
        self._travel_at_latch = float(held[DOCKING_AXIS])
        self.filter.set_impedance(*self.settings.latched_impedance.arrays())
        self.filter.reset(0.0, delta_f)
        self._history = deque(
            [np.zeros(AXIS_COUNT)] * self._history.maxlen, maxlen=self._history.maxlen
        )

    def _limit(self, offset: np.ndarray, admittance: np.ndarray, feed: float) -> bool:
        """Clip the pull-in command (anti-windup: the admittance's z output is held at the
        clipped value). While the feed-forward approaches, at the band's near end: the
        cycle the command reaches it, the crawl begins from there (no jump into the band,
        whatever the admittance had added). Else, with the seat limit, at the far end."""
        s = self.settings
        near, far = s.band
        z = float(offset[DOCKING_AXIS])
        if self.latched:
            room = far - self._travel_at_latch if s.seat_limit else math.inf
        elif s.feed_forward and self._feed_start is not None and not self.crawling:
            self.crawling = z >= near
            room = near
        else:
            room = far if s.seat_limit else math.inf
        if z <= room:
            return False
        offset[DOCKING_AXIS] = room
        admittance[DOCKING_AXIS] = room - feed
        self.filter.hold_output(self._z, -admittance)
        return True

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
            self._switch_on_latch(self._reference - wrench, reference_pose, events.measured_travel)
        correction = self._smith_correction()
        delta_f = self._reference - (wrench - correction)
        delta_x = self.filter.step(delta_f)
        admittance = -delta_x

        if self.latched:
            base = self._hold_pose if self._hold_pose is not None else reference_pose
            feed = 0.0
        else:
            base = reference_pose
            feed = self.feed_forward(t, events.tighten_start)
        offset = admittance.copy()
        offset[DOCKING_AXIS] += feed
        clipped = self._limit(offset, admittance, feed)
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
                "crawling": self.crawling,
                "crawl_speed": self.crawl_speed,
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
        seat_band=config.docking.seat_band,
        delay_max=config.delays.communication_max,
        speed_max=config.docking.tighten_speed * (1.0 + config.docking.tighten_speed_tolerance),
        approach_speed=improved.approach_speed,
        crawl_speed=improved.crawl_speed,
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
