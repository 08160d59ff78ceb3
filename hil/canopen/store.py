"""Saved parameter sets (0x1010 / 0x1011) that outlive a node's resets and power cycles.

A real device writes its parameters to non-volatile memory; here the bench owns one
``ParameterStore`` for its whole life and hands it to every node it builds, so that
"save, reset node, read back" and "save, power cycle" behave as on hardware. Sets are keyed
by node id and by area (communication or application), the two halves CiA 301 lets a
master save and restore separately.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from enum import Enum

__all__ = ["ParamArea", "ParameterStore", "RawValues", "area_of"]

#: Raw little-endian object values keyed by (index, sub-index).
RawValues = dict[tuple[int, int], bytes]


class ParamArea(Enum):
    """The two parameter areas of 0x1010/0x1011 (sub 2 and sub 3; sub 1 is both)."""

    #: Communication profile area, 0x1000–0x1FFF.
    COMMUNICATION = "communication"
    #: Manufacturer (0x2000–0x5FFF) and device profile (0x6000–0x9FFF) areas.
    APPLICATION = "application"

    @classmethod
    def for_subindex(cls, sub: int) -> tuple[ParamArea, ...]:
        """Areas addressed by sub-index ``sub`` of 0x1010/0x1011 (empty if not 1–3)."""
        if sub == 1:
            return (cls.COMMUNICATION, cls.APPLICATION)
        if sub == 2:
            return (cls.COMMUNICATION,)
        if sub == 3:
            return (cls.APPLICATION,)
        return ()


def area_of(index: int) -> ParamArea | None:
    """The parameter area an object index belongs to, or None (e.g. data types, 0xA000+)."""
    if 0x1000 <= index <= 0x1FFF:
        return ParamArea.COMMUNICATION
    if 0x2000 <= index <= 0x9FFF:
        return ParamArea.APPLICATION
    return None


class ParameterStore:
    """Non-volatile parameter memory of every node of one bench.

    Values are copied in and out, so nothing a node does later changes a saved set.
    """

    def __init__(self) -> None:
        self._sets: dict[tuple[int, ParamArea], RawValues] = {}

    def save(self, node_id: int, area: ParamArea, values: Mapping[tuple[int, int], bytes]) -> None:
        """Replace the saved set of ``area`` for ``node_id`` by ``values``."""
        self._sets[(node_id, area)] = {key: bytes(raw) for key, raw in values.items()}

    def load(self, node_id: int, area: ParamArea) -> RawValues:
        """A copy of the saved set (empty when nothing was saved or it was restored)."""
        return dict(self._sets.get((node_id, area), {}))

    def has(self, node_id: int, area: ParamArea) -> bool:
        """True when a set is saved for this node and area."""
        return (node_id, area) in self._sets

    def clear(self, node_id: int, areas: Iterable[ParamArea] | None = None) -> None:
        """Forget saved sets (all areas by default): the next reset loads the EDS defaults."""
        for area in ParamArea if areas is None else areas:
            self._sets.pop((node_id, area), None)

    def __repr__(self) -> str:
        keys = ", ".join(f"{nid}/{area.value}" for nid, area in sorted(
            self._sets, key=lambda k: (k[0], k[1].value)))
        return f"<ParameterStore [{keys}]>"
