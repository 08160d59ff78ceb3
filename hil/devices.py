"""The device kinds a bench (or ``hil device KIND``) can start: one line per kind.

Each kind names its class as a ``"module:Class"`` string and its default EDS as a
``"package:path"`` resource, both resolved only when the kind is used. Why strings: this
registry sits in ``hil`` while the device classes live in ``drives`` and ``sensor``, which
import ``hil.canopen``; importing them here eagerly would load every device (numpy
models included) for a command that starts one, and would tie the import order of the
packages together. A new kind is one more entry in ``DEVICE_KINDS``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hil.canopen.node import EmulatedNode

__all__ = ["DEVICE_KINDS", "DeviceKind", "UnknownDeviceKindError", "device_kind"]


class UnknownDeviceKindError(KeyError):
    """A kind name that is not in ``DEVICE_KINDS``; the message lists the known ones."""

    def __str__(self) -> str:  # KeyError would print the repr of its argument
        return str(self.args[0]) if self.args else "unknown device kind"


@dataclass(frozen=True)
class DeviceKind:
    """Where a kind's class and default EDS are: ``"module:Class"``, ``"package:path"``."""

    target: str
    eds: str
    summary: str

    def load_class(self) -> type[EmulatedNode]:
        """Import the class (an ``EmulatedNode`` subclass) named by ``target``."""
        module_name, _, class_name = self.target.partition(":")
        cls = getattr(importlib.import_module(module_name), class_name)
        if not isinstance(cls, type):
            raise TypeError(f"{self.target} is not a class")
        return cls

    def default_eds(self) -> Path:
        """The packaged default EDS file (it may be absent in a broken install)."""
        package, _, relative = self.eds.partition(":")
        return Path(str(files(package).joinpath(relative)))


DEVICE_KINDS: dict[str, DeviceKind] = {
    "generic": DeviceKind(
        "hil.canopen.node:EmulatedNode",
        "hil.canopen:data/generic_301.eds",
        "CiA 301 slave with the test objects 0x2000-0x2015",
    ),
}


def device_kind(name: str) -> DeviceKind:
    """The registered kind ``name``, or :class:`UnknownDeviceKindError` naming the known ones."""
    try:
        return DEVICE_KINDS[name]
    except KeyError:
        known = ", ".join(sorted(DEVICE_KINDS))
        message = f"unknown device kind {name!r}; known kinds: {known}"
        raise UnknownDeviceKindError(message) from None
