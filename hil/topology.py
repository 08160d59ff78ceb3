"""A bench's topology as data: one YAML file per bench (DESIGN "Default topology").

``load_topology(path)`` reads and validates a bench file (``None``: the packaged
``hil/data/sra7.yaml``) into frozen dataclasses; hil/assembly.py turns them into running
buses and nodes. Validation names the file, the key and what was expected, e.g.
``sra7.yaml: nodes[1] (maestro_b): options.drive_ids: node 11 is on bus 'drive_a';
expected nodes on bus 'drive_b' (its drive_bus)``, and refuses anything it does not know
(a typo in a key is an error, not a silent default).

The file:

* ``name``, ``time_mode`` (``lockstep`` | ``realtime``), ``sync_period_us`` (the SYNC
  period, µs), ``queue_depth`` (Maestro set-point queue, SYNC periods), ``seed`` (the bench
  seed), ``host_bus`` (the controller's bus: the lockstep SYNC bus), optional
  ``description``.
* ``buses``: name → python-can configuration in python-can's own words: ``interface``,
  ``channel``, ``bitrate`` (required here: the nominal bitrate bus load is computed at) and
  any other ``can.Bus`` keyword. ``interface: virtual`` takes no channel: each bench gets
  fresh ones (``unique_virtual_channel``), so two benches never share a bus. Two buses on
  one channel are refused (a Maestro owns its drive bus; see below).
* ``nodes``: a list; each ``name``, ``kind`` (a kind of hil/devices.py), ``node_id``
  (1..127, unique on its bus), ``bus``, optional ``joint`` (1..N, the arm joint a drive
  moves), ``mount`` (where a sensor sits, e.g. ``tool``), ``heartbeat_ms`` (0x1017 as the
  device's default), ``eds`` (a path, relative to the file) and ``options`` (the kind's
  ``node_options``: types, ranges, bus names, node ids on a bus, all checked here without
  importing a device).

Rules across nodes: a bus option with ``owns_bus`` (the Maestro's ``drive_bus``) may not
be the node's own bus nor the host bus nor owned twice; ``node_ids`` options name nodes of
the topology of the right kind on the right bus; at most one SYNC producer per bus; joints
are 1..N without gaps; mounts are unique.

hil must not import the controller; this module imports only the device registry (plain
data) and python-can's list of interfaces.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import can

from hil.canopen.busconfig import BusConfig
from hil.devices import DEVICE_KINDS, DeviceKind, NodeOption
from hil.yaml_file import read_yaml_file

__all__ = [
    "DEFAULT_TOPOLOGY",
    "TIME_MODES",
    "BusSpec",
    "NodeSpec",
    "Topology",
    "TopologyError",
    "load_topology",
    "parse_topology",
]

#: The packaged default topology (DESIGN "Default topology (sra7)").
DEFAULT_TOPOLOGY = Path(__file__).resolve().parent / "data" / "sra7.yaml"
TIME_MODES = ("lockstep", "realtime")
TimeMode = Literal["lockstep", "realtime"]

_TOP_KEYS = ("name", "description", "time_mode", "sync_period_us", "queue_depth", "seed",
             "host_bus", "buses", "nodes")
_REQUIRED_TOP = ("name", "host_bus", "buses", "nodes")
_NODE_KEYS = ("name", "kind", "node_id", "bus", "joint", "mount", "heartbeat_ms", "eds",
              "options")
_REQUIRED_NODE = ("name", "kind", "node_id", "bus")
#: Defaults of the topology settings a node option may take its default from.
_DEFAULTS: dict[str, Any] = {
    "time_mode": "lockstep",
    "sync_period_us": 50_000,
    "queue_depth": 40,
    "seed": 0,
}


class TopologyError(ValueError):
    """A bench file that cannot be used; the message names file, key and expectation."""


@dataclass(frozen=True)
class BusSpec:
    """One bus: a python-can configuration (``channel`` None: a fresh virtual channel)."""

    name: str
    interface: str
    channel: str | None
    bitrate: int
    kwargs: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kwargs", MappingProxyType(dict(self.kwargs)))

    @property
    def auto_channel(self) -> bool:
        """True for a virtual bus whose channel each bench picks afresh."""
        return self.channel is None

    def config(self, channel: str | None = None) -> BusConfig:
        """The BusConfig; ``channel`` fills in an auto channel (required then)."""
        chosen = self.channel if self.channel is not None else channel
        if chosen is None:
            raise ValueError(f"bus {self.name!r} has no channel: pass the bench's own")
        return BusConfig(self.interface, chosen, self.bitrate, dict(self.kwargs))


@dataclass(frozen=True)
class NodeSpec:
    """One node of the bench (the module docstring lists the fields)."""

    name: str
    kind: str
    node_id: int
    bus: str
    options: Mapping[str, Any] = field(default_factory=dict, hash=False)
    joint: int | None = None
    mount: str | None = None
    heartbeat_ms: int | None = None
    eds: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    @property
    def device_kind(self) -> DeviceKind:
        return DEVICE_KINDS[self.kind]


@dataclass(frozen=True)
class Topology:
    """A validated bench topology (see the module docstring)."""

    name: str
    host_bus: str
    buses: tuple[BusSpec, ...]
    nodes: tuple[NodeSpec, ...]
    time_mode: TimeMode = "lockstep"
    sync_period_us: int = 50_000
    queue_depth: int = 40
    seed: int = 0
    description: str = ""
    source: Path | None = None

    def bus(self, name: str) -> BusSpec:
        """The bus ``name`` (KeyError if there is none)."""
        for bus in self.buses:
            if bus.name == name:
                return bus
        raise KeyError(f"topology {self.name!r} has no bus {name!r}")

    def node(self, name: str) -> NodeSpec:
        """The node ``name`` (KeyError if there is none)."""
        for node in self.nodes:
            if node.name == name:
                return node
        raise KeyError(f"topology {self.name!r} has no node {name!r}")

    def nodes_on(self, bus: str) -> tuple[NodeSpec, ...]:
        """The nodes on bus ``bus``, in file order."""
        return tuple(n for n in self.nodes if n.bus == bus)

    @property
    def joints(self) -> tuple[NodeSpec, ...]:
        """The nodes with a ``joint``, in joint order."""
        return tuple(sorted((n for n in self.nodes if n.joint is not None),
                            key=lambda n: n.joint or 0))

    @property
    def mounts(self) -> dict[str, NodeSpec]:
        """The nodes with a ``mount``, by mount."""
        return {n.mount: n for n in self.nodes if n.mount is not None}

    def sync_producer(self, bus: str) -> NodeSpec | None:
        """The node that produces the SYNC of ``bus``, if the topology names one."""
        for node in self.nodes_on(bus):
            for option in node.device_kind.node_options:
                if option.makes_sync_producer and node.options.get(option.name) is True:
                    return node
        return None

    def owned_buses(self) -> dict[str, NodeSpec]:
        """Bus name → the node that owns it (a Maestro's drive bus)."""
        out: dict[str, NodeSpec] = {}
        for node in self.nodes:
            for option in node.device_kind.node_options:
                if option.owns_bus and option.name in node.options:
                    out[node.options[option.name]] = node
        return out

    def resolved_options(self, node: NodeSpec) -> dict[str, Any]:
        """The node's options with the topology's defaults filled in (``default_from``).

        ``seed`` is derived per node, ``seed × 128 + node_id``: every node gets its own
        stream, the same in every run with the same bench seed.
        """
        out = dict(node.options)
        for option in node.device_kind.node_options:
            if option.name in out or option.default_from is None:
                continue
            value = getattr(self, option.default_from)
            if option.default_from == "seed":
                value = value * 128 + node.node_id
            out[option.name] = value
        return out

    def with_seed(self, seed: int) -> Topology:
        """The same topology with another bench seed."""
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed: expected an integer ≥ 0, got {seed!r}")
        return dataclasses.replace(self, seed=seed)


# ====================================================================== loading


def load_topology(path: str | Path | None = None) -> Topology:
    """Read and validate a bench file (``None``: the packaged sra7.yaml)."""
    file = DEFAULT_TOPOLOGY if path is None else Path(path)
    label = str(path) if path is not None else file.name
    data = read_yaml_file(file, label, TopologyError,
                          missing="expected a bench topology (YAML)",
                          directory="expected a bench topology file")
    return parse_topology(data, source=file, label=label)


def parse_topology(data: Any, *, source: Path | None = None, label: str = "<topology>") -> Topology:
    """Validate already-parsed YAML data (a mapping) into a :class:`Topology`."""
    return _Parser(label, source).topology(data)


class _Parser:
    def __init__(self, label: str, source: Path | None) -> None:
        self.label = label
        self.source = source

    def fail(self, key: str, problem: str) -> TopologyError:
        return TopologyError(f"{self.label}: {key}: {problem}")

    # -- scalars ------------------------------------------------------------------------

    def integer(self, key: str, value: Any, low: float | None = None,
                high: float | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer{_range(low, high)}, got {value!r}")
        self._check_range(key, value, low, high, "an integer")
        return value

    def number(self, key: str, value: Any, low: float | None = None,
               high: float | None = None) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
                value):
            raise self.fail(key, f"expected a number{_range(low, high)}, got {value!r}")
        self._check_range(key, value, low, high, "a number")
        return float(value)

    def _check_range(self, key: str, value: float, low: float | None,
                     high: float | None, what: str) -> None:
        if (low is not None and value < low) or (high is not None and value > high):
            raise self.fail(key, f"expected {what}{_range(low, high)}, got {value!r}")

    def boolean(self, key: str, value: Any) -> bool:
        if not isinstance(value, bool):
            raise self.fail(key, f"expected true or false, got {value!r}")
        return value

    def text(self, key: str, value: Any) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.fail(key, f"expected a non-empty string, got {value!r}")
        return value

    def mapping(self, key: str, value: Any) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(key, f"expected a mapping (key: value), got {_kind(value)}")
        for k in value:
            if not isinstance(k, str):
                raise self.fail(key, f"expected string keys, got {k!r}")
        return value

    def keys(self, key: str, value: Mapping[str, Any], allowed: tuple[str, ...],
             required: tuple[str, ...]) -> None:
        for k in value:
            if k not in allowed:
                raise self.fail(f"{key}.{k}" if key else k,
                                f"unknown key; expected one of {', '.join(allowed)}")
        for k in required:
            if k not in value:
                raise self.fail(f"{key}.{k}" if key else k, "missing (required)")

    # -- the file -------------------------------------------------------------------------

    def topology(self, data: Any) -> Topology:
        if not isinstance(data, Mapping):
            raise TopologyError(f"{self.label}: expected a mapping with {', '.join(_REQUIRED_TOP)}"
                                f" at the top, got {_kind(data)}")
        self.mapping("(top level)", data)
        self.keys("", data, _TOP_KEYS, _REQUIRED_TOP)
        name = self.text("name", data["name"])
        description = data.get("description", "")
        if not isinstance(description, str):
            raise self.fail("description", f"expected a string, got {description!r}")
        time_mode = data.get("time_mode", _DEFAULTS["time_mode"])
        if time_mode not in TIME_MODES:
            raise self.fail("time_mode", f"expected one of {', '.join(TIME_MODES)}, got "
                            f"{time_mode!r}")
        period = self.integer("sync_period_us", data.get("sync_period_us",
                                                         _DEFAULTS["sync_period_us"]),
                              1, 0xFFFFFFFF)
        depth = self.integer("queue_depth", data.get("queue_depth", _DEFAULTS["queue_depth"]),
                             0, 1000)
        seed = self.integer("seed", data.get("seed", _DEFAULTS["seed"]), 0)
        buses = self.buses(data["buses"])
        bus_names = [b.name for b in buses]
        host_bus = self.text("host_bus", data["host_bus"])
        if host_bus not in bus_names:
            raise self.fail("host_bus", f"no bus {host_bus!r}; expected one of "
                            f"{', '.join(bus_names)}")
        nodes = self.nodes(data["nodes"], bus_names)
        topology = Topology(name=name, host_bus=host_bus, buses=buses, nodes=nodes,
                            time_mode=time_mode, sync_period_us=period, queue_depth=depth,
                            seed=seed, description=description, source=self.source)
        self.across_nodes(topology, data["nodes"])
        return topology

    def buses(self, raw: Any) -> tuple[BusSpec, ...]:
        buses = self.mapping("buses", raw)
        if not buses:
            raise self.fail("buses", "empty; expected at least the host bus")
        out: list[BusSpec] = []
        channels: dict[tuple[str, str], str] = {}
        for name, spec in buses.items():
            key = f"buses.{name}"
            spec = self.mapping(key, spec)
            for required in ("interface", "bitrate"):
                if required not in spec:
                    raise self.fail(f"{key}.{required}", "missing (required; bitrate is the "
                                    "nominal bitrate of the bus-load figures)"
                                    if required == "bitrate" else "missing (required)")
            interface = spec["interface"]
            if interface not in can.VALID_INTERFACES:
                raise self.fail(f"{key}.interface", f"unknown python-can interface "
                                f"{interface!r}; expected one of "
                                f"{', '.join(sorted(can.VALID_INTERFACES))}")
            bitrate = self.integer(f"{key}.bitrate", spec["bitrate"], 1)
            channel = spec.get("channel")
            if interface == "virtual":
                if channel is not None:
                    raise self.fail(f"{key}.channel", "a virtual bus gets a fresh channel per "
                                    "bench; expected no channel (two benches naming one "
                                    "virtual channel would hear each other)")
            else:
                if channel is None:
                    raise self.fail(f"{key}.channel", f"missing; expected the {interface} "
                                    "channel (e.g. vcan1, ws://127.0.0.1:PORT/)")
                if not isinstance(channel, str | int) or isinstance(channel, bool):
                    raise self.fail(f"{key}.channel", f"expected a channel name, got "
                                    f"{channel!r}")
                channel = str(channel)
                other = channels.get((interface, channel))
                if other is not None:
                    raise self.fail(f"{key}.channel", f"{interface} channel {channel!r} is "
                                    f"also bus {other!r}; expected a channel of its own (a "
                                    "Maestro is NMT master and SYNC producer of its drive "
                                    "bus: folded buses would carry two SYNCs)")
                channels[(interface, channel)] = name
            kwargs = {k: v for k, v in spec.items()
                      if k not in ("interface", "channel", "bitrate")}
            out.append(BusSpec(name, interface, channel, bitrate, kwargs))
        return tuple(out)

    def nodes(self, raw: Any, bus_names: list[str]) -> tuple[NodeSpec, ...]:
        if not isinstance(raw, list) or not raw:
            raise self.fail("nodes", f"expected a non-empty list of nodes, got {_kind(raw)}")
        out: list[NodeSpec] = []
        names: dict[str, int] = {}
        ids: dict[tuple[str, int], str] = {}
        for i, spec in enumerate(raw):
            key = f"nodes[{i}]"
            spec = self.mapping(key, spec)
            if isinstance(spec.get("name"), str):
                key = f"nodes[{i}] ({spec['name']})"
            self.keys(key, spec, _NODE_KEYS, _REQUIRED_NODE)
            name = self.text(f"{key}.name", spec["name"])
            if name in names:
                raise self.fail(f"{key}.name", f"{name!r} is also nodes[{names[name]}]; "
                                "expected a unique name")
            names[name] = i
            kind_name = spec["kind"]
            if kind_name not in DEVICE_KINDS:
                raise self.fail(f"{key}.kind", f"unknown device kind {kind_name!r}; expected "
                                f"one of {', '.join(sorted(DEVICE_KINDS))} (hil/devices.py)")
            kind = DEVICE_KINDS[kind_name]
            node_id = self.integer(f"{key}.node_id", spec["node_id"], 1, 127)
            bus = spec["bus"]
            if bus not in bus_names:
                raise self.fail(f"{key}.bus", f"unknown bus {bus!r}; expected one of "
                                f"{', '.join(bus_names)}")
            clash = ids.get((bus, node_id))
            if clash is not None:
                raise self.fail(f"{key}.node_id", f"node id {node_id} is also node {clash!r} "
                                f"on bus {bus!r}; expected node ids unique per bus")
            ids[(bus, node_id)] = name
            joint = spec.get("joint")
            if joint is not None:
                joint = self.integer(f"{key}.joint", joint, 1)
            mount = spec.get("mount")
            if mount is not None:
                mount = self.text(f"{key}.mount", mount)
            heartbeat = spec.get("heartbeat_ms")
            if heartbeat is not None:
                heartbeat = self.integer(f"{key}.heartbeat_ms", heartbeat, 0, 0xFFFF)
            eds = spec.get("eds")
            if eds is not None:
                eds = self.eds(f"{key}.eds", eds)
            options = self.options(key, kind_name, kind, spec.get("options", {}))
            out.append(NodeSpec(name, kind_name, node_id, bus, options, joint, mount,
                                heartbeat, eds))
        return tuple(out)

    def eds(self, key: str, value: Any) -> Path:
        text = self.text(key, value)
        path = Path(text)
        if not path.is_absolute() and self.source is not None:
            path = self.source.parent / path
        if not path.is_file():
            raise self.fail(key, f"{text}: no such file; expected a CiA 306 EDS file")
        return path

    def options(self, key: str, kind_name: str, kind: DeviceKind, raw: Any) -> dict[str, Any]:
        raw = self.mapping(f"{key}.options", raw if raw is not None else {})
        out: dict[str, Any] = {}
        known = ", ".join(o.name for o in kind.node_options) or "none"
        for name, value in raw.items():
            option = kind.node_option(name)
            if option is None:
                raise self.fail(f"{key}.options.{name}", f"kind {kind_name!r} has no such "
                                f"option; expected one of: {known}")
            out[name] = self.option_value(f"{key}.options.{name}", option, value)
        for option in kind.node_options:
            if option.required and option.name not in out:
                raise self.fail(f"{key}.options.{option.name}",
                                f"missing (required for kind {kind_name!r}: {option.help})")
        return out

    def option_value(self, key: str, option: NodeOption, value: Any) -> Any:
        if option.type == "int":
            return self.integer(key, value, option.minimum, option.maximum)
        if option.type == "float":
            return self.number(key, value, option.minimum, option.maximum)
        if option.type == "bool":
            return self.boolean(key, value)
        if option.type == "bus":
            return self.text(key, value)  # the bus itself is checked across nodes
        if option.type == "node_ids":
            if not isinstance(value, list) or not value:
                raise self.fail(key, f"expected a non-empty list of node ids, got {value!r}")
            ids = [self.integer(f"{key}[{j}]", v, 1, 127) for j, v in enumerate(value)]
            if len(set(ids)) != len(ids):
                raise self.fail(key, f"expected distinct node ids, got {ids}")
            if option.max_count is not None and len(ids) > option.max_count:
                raise self.fail(key, f"expected at most {option.max_count} node ids, got "
                                f"{len(ids)}")
            return tuple(ids)
        raise self.fail(key, f"option type {option.type!r} is not supported")  # registry bug

    # -- rules across nodes --------------------------------------------------------------

    def across_nodes(self, topology: Topology, raw_nodes: list[Any]) -> None:
        index = {n.name: i for i, n in enumerate(topology.nodes)}
        bus_names = [b.name for b in topology.buses]

        def key(node: NodeSpec) -> str:
            return f"nodes[{index[node.name]}] ({node.name})"

        owners: dict[str, NodeSpec] = {}
        producers: dict[str, NodeSpec] = {}
        for node in topology.nodes:
            kind = node.device_kind
            for option in kind.node_options:
                if option.name not in node.options:
                    continue
                value = node.options[option.name]
                where = f"{key(node)}.options.{option.name}"
                if option.type == "bus":
                    if value not in bus_names:
                        raise self.fail(where, f"unknown bus {value!r}; expected one of "
                                        f"{', '.join(bus_names)}")
                    if option.owns_bus:
                        if value == node.bus:
                            raise self.fail(where, f"bus {value!r} is the node's own bus; "
                                            "expected a bus of its own (it is that bus's "
                                            "NMT master and SYNC producer)")
                        if value == topology.host_bus:
                            raise self.fail(where, f"bus {value!r} is the host bus; expected "
                                            "a bus of its own")
                        if value in owners:
                            raise self.fail(where, f"bus {value!r} is already the "
                                            f"{option.name} of node {owners[value].name!r}; "
                                            "expected a bus of its own")
                        owners[value] = node
                elif option.type == "node_ids":
                    self.check_node_ids(topology, node, option, where)
                elif option.makes_sync_producer and value is True:
                    other = producers.get(node.bus)
                    if other is not None:
                        raise self.fail(where, f"node {other.name!r} already produces the "
                                        f"SYNC of bus {node.bus!r}; expected one SYNC "
                                        "producer per bus")
                    producers[node.bus] = node
        joints = [n for n in topology.nodes if n.joint is not None]
        seen: dict[int, NodeSpec] = {}
        for node in joints:
            assert node.joint is not None
            if node.joint in seen:
                raise self.fail(f"{key(node)}.joint", f"joint {node.joint} is also node "
                                f"{seen[node.joint].name!r}; expected each joint once")
            seen[node.joint] = node
        if seen and sorted(seen) != list(range(1, len(seen) + 1)):
            missing = sorted(set(range(1, max(seen) + 1)) - set(seen))
            raise self.fail("nodes", f"joints {sorted(seen)}: joint {missing[0]} is missing; "
                            "expected joints 1..N without gaps")
        mounts: dict[str, NodeSpec] = {}
        for node in topology.nodes:
            if node.mount is None:
                continue
            if node.mount in mounts:
                raise self.fail(f"{key(node)}.mount", f"mount {node.mount!r} is also node "
                                f"{mounts[node.mount].name!r}; expected unique mounts")
            mounts[node.mount] = node

    def check_node_ids(self, topology: Topology, node: NodeSpec, option: NodeOption,
                       where: str) -> None:
        bus = node.options.get(option.on_bus) if option.on_bus else node.bus
        by_id = {n.node_id: n for n in topology.nodes_on(bus)} if bus else {}
        which = f"its {option.on_bus}" if option.on_bus else "its own bus"
        for node_id in node.options[option.name]:
            target = by_id.get(node_id)
            if target is None:
                elsewhere = [n for n in topology.nodes if n.node_id == node_id]
                if elsewhere:
                    problem = (f"node {node_id} ({elsewhere[0].name}) is on bus "
                               f"{elsewhere[0].bus!r}")
                else:
                    problem = f"no node {node_id} in the topology"
                raise self.fail(where, f"{problem}; expected nodes on bus {bus!r} ({which})")
            if option.kinds and target.kind not in option.kinds:
                raise self.fail(where, f"node {node_id} ({target.name}) is a {target.kind!r}; "
                                f"expected {' or '.join(repr(k) for k in option.kinds)}")


def _range(low: float | None, high: float | None) -> str:
    if low is not None and high is not None:
        return f" in {low:g}..{high:g}"
    if low is not None:
        return f" ≥ {low:g}"
    if high is not None:
        return f" ≤ {high:g}"
    return ""


def _kind(value: Any) -> str:
    if value is None:
        return "nothing"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, list):
        return "a list" if value else "an empty list"
    return f"{type(value).__name__} {value!r}"
