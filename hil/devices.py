"""The device kinds a bench (or ``hil device KIND``) can start: one line per kind.

Each kind names its class as a ``"module:Class"`` string and its default EDS as a
``"package:path"`` resource, both resolved only when the kind is used. Why strings: this
registry sits in ``hil`` while the device classes live in ``drives`` and ``sensor``, which
import ``hil.canopen``; importing them here eagerly would load every device (numpy
models included) for a command that starts one, and would tie the import order of the
packages together. A new kind is one more entry in ``DEVICE_KINDS``.

A kind that is more than one node (the Maestro brings its drives and their bus) names a
``build`` function, ``"module:function"`` as well, and may declare extra command-line
``options`` (plain data, so the CLI lists them without importing the device).
``build(args, od, node_id, hub, loop, name)`` returns ``(node, companions)``: the node
itself and the nodes ``hil device`` powers on before it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hil.canopen.node import EmulatedNode

__all__ = ["DEVICE_KINDS", "DeviceKind", "KindOption", "UnknownDeviceKindError", "device_kind"]


class UnknownDeviceKindError(KeyError):
    """A kind name that is not in ``DEVICE_KINDS``; the message lists the known ones."""

    def __str__(self) -> str:  # KeyError would print the repr of its argument
        return str(self.args[0]) if self.args else "unknown device kind"


@dataclass(frozen=True)
class KindOption:
    """One extra ``hil device`` option of a kind: ``add_argument(*flags, **kwargs)``."""

    flags: tuple[str, ...]
    kwargs: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class DeviceKind:
    """Where a kind's class and default EDS are: ``"module:Class"``, ``"package:path"``;
    optionally its ``"module:function"`` builder and extra options (module docstring)."""

    target: str
    eds: str
    summary: str
    build: str | None = None
    options: tuple[KindOption, ...] = ()

    def load_class(self) -> type[EmulatedNode]:
        """Import the class (an ``EmulatedNode`` subclass) named by ``target``."""
        module_name, _, class_name = self.target.partition(":")
        cls = getattr(importlib.import_module(module_name), class_name)
        if not isinstance(cls, type):
            raise TypeError(f"{self.target} is not a class")
        return cls

    def load_builder(self) -> Callable[..., Any] | None:
        """Import the function named by ``build`` (None when the kind is one plain node)."""
        if self.build is None:
            return None
        module_name, _, function_name = self.build.partition(":")
        fn = getattr(importlib.import_module(module_name), function_name)
        if not callable(fn):
            raise TypeError(f"{self.build} is not callable")
        return fn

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
    "elmo": DeviceKind("drives.elmo:ElmoDrive", "drives:data/elmo_gold.eds",
                       "Elmo Gold servo drive (CiA 402)"),
    "ft-sensor": DeviceKind("sensor.ft_sensor:FtSensorNode", "sensor:data/ft_sensor.eds",
                            "six-axis force/torque sensor (ATI-style objects)"),
    "maestro": DeviceKind(
        "drives.maestro:Maestro", "drives:data/maestro.eds",
        "Elmo Maestro multi-axis controller with its drives on a private drive bus",
        build="drives.maestro:build_standalone",
        options=(
            KindOption(("--axes",), {"type": int, "metavar": "N", "help": "maestro: "
                       "number of axes/drives, 1..4 (default 4; 3 for node id 2)"}),
            KindOption(("--drive-ids",), {"metavar": "IDS", "help": "maestro: drive node "
                       "ids, e.g. 11,12,13,14 (default: 11+4*(node id-1) upward)"}),
            KindOption(("--queue-depth",), {"type": int, "metavar": "N", "help": "maestro: "
                       "set-point queue depth 0x2000 in SYNC periods (default: EDS, 40)"}),
            KindOption(("--sync-period-us",), {"type": int, "metavar": "US", "help":
                       "maestro: produce the host SYNC with this period (0x1005/0x1006)"}),
        ),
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
