"""What happened during a run, and when: the events measurements anchor their windows on.

The bench appends events as it sees them (in time order); a measurement window such as
"from latch + 5 s" looks up the first event of that name. The names the bench emits are
listed in :data:`EVENT_NAMES`; scenario files are checked against it so a typo in an
anchor is a load error, not a run that silently ERRORs.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["EVENT_NAMES", "Event", "EventLog"]

#: Event names the bench emits (details in the comments).
EVENT_NAMES: tuple[str, ...] = (
    "capture",  # the effector tip entered the capture envelope
    "latch",  # the latch closed
    "lift_off",  # the adapter left its seat
    "seated",  # the effector reached the seat (first seat contact, or the latch)
    "control_start",  # t = 0: the SYNC after which the controller's first set-point came
    "capture_enabled",  # the plant's capture mechanism was armed (bench set-up)
    "release",  # the timeline's release: every fault still acting undone
    "fault",  # an injected or observed fault; detail: which
    "safe_stop",  # first quick-stop controlword or quick-stop/fault state seen on every axis
    "controller_exit",  # the controller process ended; detail: exit code
    "controller_state",  # a state change in the controller's log; detail: the state name
    "end",  # the bench stopped
)


@dataclass(frozen=True)
class Event:
    """One event: its name, bench time (s), host SYNC cycle and an optional detail."""

    name: str
    t: float
    cycle: int
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready mapping."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Event:
        """The inverse of :meth:`to_dict`."""
        return cls(str(data["name"]), float(data["t"]), int(data["cycle"]),
                   str(data.get("detail", "")))


class EventLog:
    """The events of one run, in the order they were appended."""

    def __init__(self, events: Iterable[Event] = ()) -> None:
        self._events: list[Event] = list(events)

    def append(self, event: Event) -> None:
        """Add an event."""
        if not isinstance(event, Event):
            raise TypeError(f"EventLog.append: expected an Event, got {type(event).__name__}")
        self._events.append(event)

    def record(self, name: str, t: float, cycle: int, detail: str = "") -> Event:
        """Build, add and return an event (the bench's shorthand)."""
        event = Event(name, float(t), int(cycle), detail)
        self._events.append(event)
        return event

    def first(self, name: str) -> Event | None:
        """The earliest event called ``name`` (by time, then order), or None."""
        found = [e for e in self._events if e.name == name]
        return min(found, key=lambda e: e.t) if found else None

    def all(self, name: str) -> list[Event]:
        """Every event called ``name``, in log order."""
        return [e for e in self._events if e.name == name]

    def between(self, t0: float, t1: float, name: str | None = None) -> list[Event]:
        """Events with ``t0 ≤ t ≤ t1`` (optionally only those called ``name``)."""
        return [e for e in self._events
                if t0 <= e.t <= t1 and (name is None or e.name == name)]

    @property
    def last_time(self) -> float | None:
        """The latest event time, or None for an empty log."""
        return max((e.t for e in self._events), default=None)

    def __iter__(self) -> Iterator[Event]:
        return iter(list(self._events))

    def __len__(self) -> int:
        return len(self._events)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, EventLog) and self._events == other._events

    __hash__ = None  # type: ignore[assignment]

    def to_list(self) -> list[dict[str, Any]]:
        """The events as JSON-ready dicts, in log order."""
        return [e.to_dict() for e in self._events]

    @classmethod
    def from_list(cls, items: Iterable[Mapping[str, Any]]) -> EventLog:
        """The inverse of :meth:`to_list`."""
        return cls(Event.from_dict(item) for item in items)

    def __repr__(self) -> str:
        return f"EventLog({len(self._events)} events)"
