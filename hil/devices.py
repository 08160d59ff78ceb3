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

A bench builds its nodes from a topology file (hil/topology.py) with
:meth:`DeviceKind.build_node`, the one general hook: the kind's class is called with the
CiA 301 arguments and the node's topology ``options`` as keyword arguments, as the kind's
``node_options`` (plain data, so the topology is validated without importing a device)
describe them: a ``bus`` option names a bus of the topology and passes that bus's hub
(and, with ``config_keyword``, its BusConfig), ``node_ids`` names other nodes of the
topology, ``into`` collects options into a parameter object (the sensor's seed into its
``FtSensorParameters``). ``ready`` names a node attribute that turns true when the node's
own start-up work is done (the Maestro's drive-bus boot), ``join_threads`` a method the
bench calls at shutdown to wait for the node's own threads (its boot worker).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    from canopen.objectdictionary import ObjectDictionary

    from hil.canopen.busconfig import BusConfig
    from hil.canopen.clock import BenchClock
    from hil.canopen.hub import FrameHub
    from hil.canopen.node import EmulatedNode
    from hil.canopen.store import ParameterStore

__all__ = [
    "DEVICE_KINDS",
    "DeviceKind",
    "KindOption",
    "NodeOption",
    "UnknownDeviceKindError",
    "device_kind",
]

OptionType = Literal["int", "float", "bool", "bus", "node_ids"]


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
class NodeOption:
    """One option a bench topology may give a node of a kind (``options:`` in its YAML).

    ``type``: ``int``, ``float``, ``bool``; ``bus``: the name of a bus of the topology, the
    node gets that bus's hub (``owns_bus``: the node is the NMT master and SYNC producer of
    that bus, which must not be its own bus nor owned by another node); ``node_ids``: node
    ids of other nodes of the topology, of ``kinds``, on the bus named by the node's
    ``on_bus`` option, at most ``max_count``. ``minimum``/``maximum`` bound numbers.
    ``default_from`` names the topology setting used when the node does not set the
    option (``sync_period_us``, ``queue_depth``, ``seed``). ``makes_sync_producer``: true
    makes the node the SYNC producer of its own bus (at most one per bus).

    Where the value goes: constructor keyword ``keyword`` (default ``name``); a ``bus``
    option also passes the bus's BusConfig as ``config_keyword``; ``into``
    (``"keyword=module:Callable"``) collects every option with the same ``into`` as
    keyword arguments of ``Callable``, whose result is passed as ``keyword``.
    """

    name: str
    type: OptionType
    help: str
    keyword: str | None = None
    required: bool = False
    minimum: float | None = None
    maximum: float | None = None
    default_from: str | None = None
    config_keyword: str | None = None
    owns_bus: bool = False
    on_bus: str | None = None
    kinds: tuple[str, ...] = ()
    max_count: int | None = None
    into: str | None = None
    makes_sync_producer: bool = False


@dataclass(frozen=True)
class DeviceKind:
    """Where a kind's class and default EDS are: ``"module:Class"``, ``"package:path"``;
    optionally its ``"module:function"`` builder and extra options, its topology options,
    its ready flag and its thread-joining method (module docstring)."""

    target: str
    eds: str
    summary: str
    build: str | None = None
    options: tuple[KindOption, ...] = ()
    node_options: tuple[NodeOption, ...] = ()
    ready: str | None = None
    join_threads: str | None = None

    def node_option(self, name: str) -> NodeOption | None:
        """The topology option ``name`` of this kind, or None."""
        return next((o for o in self.node_options if o.name == name), None)

    def build_node(
        self,
        eds: str | Path | ObjectDictionary,
        node_id: int,
        hub: FrameHub,
        clock: BenchClock,
        *,
        store: ParameterStore | None = None,
        name: str | None = None,
        options: Mapping[str, Any] | None = None,
        hubs: Mapping[str, FrameHub] | None = None,
        bus_configs: Mapping[str, BusConfig] | None = None,
    ) -> EmulatedNode:
        """A node of this kind for a bench: ``Class(eds, node_id, hub, clock, store, name,
        **keywords)`` with the keywords made from ``options`` as ``node_options`` say.

        ``options`` are the node's (validated) topology options; ``hubs`` and
        ``bus_configs`` are the bench's, by bus name, for ``bus`` options.
        """
        hubs = hubs or {}
        bus_configs = bus_configs or {}
        keywords: dict[str, Any] = {}
        groups: dict[str, dict[str, Any]] = {}
        for key, value in (options or {}).items():
            option = self.node_option(key)
            if option is None:
                known = ", ".join(o.name for o in self.node_options) or "none"
                raise ValueError(f"{self.target}: no option {key!r} (known: {known})")
            if option.into is not None:
                groups.setdefault(option.into, {})[option.keyword or key] = value
                continue
            if option.type == "bus":
                if value not in hubs:
                    raise ValueError(f"option {key!r}: no bus {value!r} in this bench")
                keywords[option.keyword or key] = hubs[value]
                if option.config_keyword is not None and value in bus_configs:
                    keywords[option.config_keyword] = bus_configs[value]
            elif option.type == "node_ids":
                keywords[option.keyword or key] = tuple(int(v) for v in value)
            else:
                keywords[option.keyword or key] = value
        for into, fields in groups.items():
            keyword, _, factory_name = into.partition("=")
            keywords[keyword] = _load(factory_name)(**fields)
        cls = self.load_class()
        return cls(eds, node_id, hub, clock, store, name, **keywords)

    def is_ready(self, node: EmulatedNode) -> bool:
        """True once the node's own start-up work is done (``ready``; no flag: at once)."""
        return self.ready is None or bool(_attribute_path(node, self.ready))

    def join_node_threads(self, node: EmulatedNode, timeout_s: float) -> bool:
        """Wait for the node's own threads (``join_threads``); True if none is left."""
        if self.join_threads is None:
            return True
        join = _attribute_path(node, self.join_threads)
        return True if join is None else bool(join(timeout_s))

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
        path = Path(str(files(package).joinpath(relative)))
        if path.is_file():
            return path
        # A directory named like the package on sys.path (tests/drives under pytest with an
        # editable install) can make ``package`` a namespace package while its modules still
        # load from the real one: look beside the kind's module instead.
        module_name = self.target.partition(":")[0]
        if not module_name.startswith(package + "."):
            return path
        origin = getattr(importlib.import_module(module_name), "__file__", None)
        if origin is None:
            return path
        up = module_name.count(".") - package.count(".") - 1
        beside = Path(origin).resolve().parents[up] / relative
        return beside if beside.is_file() else path


DEVICE_KINDS: dict[str, DeviceKind] = {
    "generic": DeviceKind(
        "hil.canopen.node:EmulatedNode",
        "hil.canopen:data/generic_301.eds",
        "CiA 301 slave with the test objects 0x2000-0x2015",
    ),
    "elmo": DeviceKind(
        "drives.elmo:ElmoDrive", "drives:data/elmo_gold.eds", "Elmo Gold servo drive (CiA 402)",
        node_options=(
            NodeOption("joint_angle", "float", "initial joint angle, rad (default 0)"),
            NodeOption("tick_us", "int", "servo tick between SYNCs, µs (0: none; default "
                       "10000)", minimum=0),
            NodeOption("serial_number", "int", "0x1018:4", minimum=0, maximum=0xFFFFFFFF),
        ),
    ),
    "ft-sensor": DeviceKind(
        "sensor.ft_sensor:FtSensorNode", "sensor:data/ft_sensor.eds",
        "six-axis force/torque sensor (ATI-style objects)",
        node_options=(
            NodeOption("seed", "int", "noise and drift seed (default: from the bench seed)",
                       minimum=0, default_from="seed",
                       into="ft_params=sensor.ft_model:FtSensorParameters"),
        ),
    ),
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
        node_options=(
            NodeOption("drive_bus", "bus", "the Maestro's own drive bus (it is its NMT master "
                       "and SYNC producer)", keyword="drive_hub", config_keyword="drive_bus",
                       required=True, owns_bus=True),
            NodeOption("drive_ids", "node_ids", "node ids of axis 1, 2, ... drives (elmo nodes "
                       "on drive_bus)", required=True, on_bus="drive_bus", kinds=("elmo",),
                       max_count=4),
            NodeOption("sync_producer", "bool", "produce the SYNC of its host bus (0x1005 bit "
                       "30; default: the EDS, no)", makes_sync_producer=True),
            NodeOption("sync_period_us", "int", "0x1006, µs (default: the bench's SYNC period)",
                       minimum=1, maximum=0xFFFFFFFF, default_from="sync_period_us"),
            NodeOption("queue_depth", "int", "set-point queue depth 0x2000, SYNC periods "
                       "(default: the bench's queue depth)", minimum=0, maximum=1000,
                       default_from="queue_depth"),
        ),
        ready="boot_complete",
        join_threads="master.join_worker",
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


def _load(spec: str) -> Callable[..., Any]:
    """The callable named ``"module:name"``."""
    module_name, _, attr = spec.partition(":")
    fn = getattr(importlib.import_module(module_name), attr)
    if not callable(fn):
        raise TypeError(f"{spec} is not callable")
    return fn


def _attribute_path(obj: Any, path: str) -> Any:
    """``obj.a.b`` for ``"a.b"``; None as soon as a link is None."""
    for part in path.split("."):
        if obj is None:
            return None
        obj = getattr(obj, part)
    return obj
