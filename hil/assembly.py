"""Topology → a running emulated arm: ``build_emulated_arm(topology, loop) -> EmulatedArm``.

One job: assembly. It opens the topology's buses (each bench its own channels: a virtual
bus gets a fresh channel; the host bus may instead be served by a LoopbackBridge for
other processes, or be any BusConfig), puts one hub per bus on the emulation loop, builds
every node from the device registry (``DeviceKind.build_node``: no device class is named
here), powers them on (the nodes other nodes name in ``node_ids`` options first: the drives
before their Maestro) and waits, bench time standing still, for each node that has start-up
work of its own (the Maestros' drive-bus boot: ``DeviceKind.ready``) before the next one, so
that a run with the same seed gives the same frames on every bus in the same interleaving.
The plant and the controller process come on top of it, later.

After the boot the host-bus nodes are PRE-OPERATIONAL (the controller is the NMT master of
the host bus) and the drives OPERATIONAL (their Maestro started them). The SYNC producer
(Maestro A) runs in PRE-OPERATIONAL too, so the Maestros cycle their drive buses and the
sensors sample, but host TPDOs go out only once somebody starts the nodes
(:meth:`EmulatedArm.nmt`, a bench without a controller).

Threads: the arm takes the loop over; :meth:`EmulatedArm.close` closes it, with every hub
reader, bus, node thread (the Maestros' boot workers) and the bridge: nothing is left.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import can

from hil.canopen.bridge import LoopbackBridge
from hil.canopen.busconfig import BusConfig, open_bus, unique_virtual_channel
from hil.canopen.clock import Timer
from hil.canopen.eds import load_od
from hil.canopen.hub import FrameHub
from hil.canopen.loop import EmulationLoop, ExpectedResponses, LockstepResult
from hil.canopen.node import EmulatedNode
from hil.canopen.od import set_start_value
from hil.canopen.store import ParameterStore
from hil.devices import DEVICE_KINDS
from hil.topology import NodeSpec, Topology, load_topology

__all__ = ["ArmBootError", "EmulatedArm", "build_emulated_arm", "describe"]

log = logging.getLogger(__name__)

HEARTBEAT_INDEX = 0x1017
NMT_START = 0x01
NMT_SENDER = "bench-nmt"
_JOIN_S = 5.0


class ArmBootError(RuntimeError):
    """The arm did not come up: a node not ready in time, or node code raised during boot."""


@dataclass(eq=False)
class EmulatedArm:
    """The assembled bench (module docstring). Attributes are read-only by convention:

    ``nodes`` by topology name, in file order; ``hubs``, ``bus_configs`` and ``bitrates``
    (nominal, for bus load) by bus name; ``drives`` in joint order (1–7); ``sensors`` by
    mount (``tool``, ``base``); ``sync_hub`` the host bus (its SYNC drives lockstep);
    ``bridge`` the LoopbackBridge serving the host bus, if one was asked for.
    """

    topology: Topology
    loop: EmulationLoop
    hubs: Mapping[str, FrameHub]
    bus_configs: Mapping[str, BusConfig]
    bitrates: Mapping[str, int]
    nodes: Mapping[str, EmulatedNode]
    drives: tuple[EmulatedNode, ...]
    sensors: Mapping[str, EmulatedNode]
    sync_hub: FrameHub
    store: ParameterStore
    bridge: LoopbackBridge | None = None
    boot_wall_s: float = 0.0
    _closed: bool = field(default=False, repr=False)

    # -- lockstep expectations -------------------------------------------------------------

    def cyclic_tpdo_ids(self, bus: str | None = None) -> frozenset[int]:
        """COB-IDs of the TPDOs the nodes of ``bus`` (default: the host bus) send at every
        SYNC when OPERATIONAL: valid, transmission type 1."""
        bus = self.topology.host_bus if bus is None else bus
        names = [n.name for n in self.topology.nodes_on(bus)]

        def collect() -> frozenset[int]:
            return frozenset(
                tpdo.params.cob_id
                for name in names
                for tpdo in self.nodes[name].tpdos.values()
                if tpdo.params.valid and tpdo.params.trans_type == 1
            )

        return self.loop.call(collect)

    def expected_responses(
        self,
        controller_cob_ids: Iterable[int] = (),
        predicates: Iterable[Callable[[can.Message], bool]] = (),
    ) -> ExpectedResponses:
        """What one host SYNC cycle must bring before the next (lockstep), with no controller:
        the Maestros' and sensors' every-SYNC TPDOs (they are sent once the nodes are
        OPERATIONAL); ``controller_cob_ids`` adds the controller's RPDOs (set-points),
        ``predicates`` anything else."""
        return ExpectedResponses(self.cyclic_tpdo_ids() | frozenset(controller_cob_ids),
                                 predicates)

    # -- running ---------------------------------------------------------------------------

    def nmt(self, command: int = NMT_START, node_id: int = 0, bus: str | None = None) -> None:
        """Send one NMT command on ``bus`` (default: the host bus), as its NMT master would:
        what a bench without a controller does to start the nodes (default: start all)."""
        hub = self.hubs[self.topology.host_bus if bus is None else bus]
        msg = can.Message(arbitration_id=0x000, data=bytes((command, node_id)),
                          is_extended_id=False)
        self.loop.call(lambda: hub.send(msg, NMT_SENDER))

    def run_lockstep(
        self,
        cycles: int | None = None,
        *,
        expected: ExpectedResponses | None = None,
        until: Callable[[], bool] | None = None,
        timeout_s: float = 1.0,
        quiet_s: float | None = None,
        before_sync: Callable[[], None] | None = None,
    ) -> LockstepResult:
        """Lockstep on the host SYNC in the calling thread, running ahead to each next SYNC
        (default expectations: :meth:`expected_responses`; ``quiet_s``, ``before_sync``:
        EmulationLoop.run_lockstep)."""
        if expected is None:
            expected = self.expected_responses()
        return self.loop.run_lockstep(self.sync_hub, expected, cycles=cycles, until=until,
                                      timeout_s=timeout_s, quiet_s=quiet_s,
                                      next_sync=self._next_host_sync, before_sync=before_sync)

    def _next_host_sync(self) -> Timer | None:
        """The timer of the next host SYNC (its producer's), for running ahead."""
        for spec in self.topology.nodes_on(self.topology.host_bus):
            timer = self.nodes[spec.name].sync_producer.timer
            if timer is not None:
                return timer
        return None

    # -- shutdown --------------------------------------------------------------------------

    def close(self) -> None:
        """Power everything off and close the loop, its hubs and buses, the node threads and
        the bridge (idempotent)."""
        if self._closed:
            return
        self._closed = True
        _shutdown(self.loop, self.topology, dict(self.nodes), self.bridge)

    def __enter__(self) -> EmulatedArm:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def build_emulated_arm(
    topology: Topology | None = None,
    loop: EmulationLoop | None = None,
    *,
    host_bus_config: BusConfig | None = None,
    bus_configs: Mapping[str, BusConfig] | None = None,
    bridge: bool = False,
    seed: int | None = None,
    boot_timeout_s: float = 30.0,
) -> EmulatedArm:
    """Open the buses, build and boot the nodes of ``topology`` (default: sra7) on ``loop``.

    ``host_bus_config`` replaces the host bus's configuration (e.g. ``bridge.local_config()``
    of a LoopbackBridge the caller runs, or vcan0); ``bus_configs`` replaces any bus by name;
    ``bridge=True`` starts a LoopbackBridge of the arm's own for the host bus (other
    processes open ``arm.bridge.url``). ``seed`` replaces the topology's bench seed. The
    loop (a new one if omitted) must not run lockstep meanwhile; a real-time loop thread
    may run. On failure everything opened so far is closed again, the loop included.
    """
    topology = load_topology() if topology is None else topology
    if seed is not None:
        topology = topology.with_seed(seed)
    overrides = dict(bus_configs or {})
    unknown = sorted(set(overrides) - {b.name for b in topology.buses})
    if unknown:
        raise ValueError(f"bus_configs: no bus {unknown[0]!r} in topology {topology.name!r}")
    if host_bus_config is not None:
        if bridge:
            raise ValueError("host_bus_config and bridge=True both name the host bus")
        overrides[topology.host_bus] = host_bus_config
    loop = EmulationLoop() if loop is None else loop
    own_bridge: LoopbackBridge | None = None
    nodes: dict[str, EmulatedNode] = {}
    try:
        if bridge:
            own_bridge = LoopbackBridge().start()
            overrides[topology.host_bus] = own_bridge.local_config()
        hubs: dict[str, FrameHub] = {}
        configs: dict[str, BusConfig] = {}
        bitrates: dict[str, int] = {}
        for spec in topology.buses:
            config = overrides.get(spec.name)
            if config is None:
                channel = (unique_virtual_channel(f"{topology.name}-{spec.name}")
                           if spec.auto_channel else None)
                config = spec.config(channel)
            configs[spec.name] = config
            bitrates[spec.name] = config.bitrate or spec.bitrate
            bus = (own_bridge.open_attached_bus()
                   if own_bridge is not None and spec.name == topology.host_bus
                   else open_bus(config))
            hubs[spec.name] = loop.add_hub(spec.name, bus, own_bus=True)
        store = ParameterStore()
        for spec in topology.nodes:
            nodes[spec.name] = _build_node(topology, spec, loop, hubs, configs, store)
        t0 = time.perf_counter()
        _power_on(topology, loop, nodes, boot_timeout_s)
        boot_wall_s = time.perf_counter() - t0
        if loop.errors:
            raise ArmBootError(f"{len(loop.errors)} exception(s) in node code during boot; "
                               f"first: {loop.errors[0]}")
    except BaseException:
        _shutdown(loop, topology, nodes, own_bridge)
        raise
    return EmulatedArm(
        topology=topology,
        loop=loop,
        hubs=MappingProxyType(hubs),
        bus_configs=MappingProxyType(configs),
        bitrates=MappingProxyType(bitrates),
        nodes=MappingProxyType(nodes),
        drives=tuple(nodes[n.name] for n in topology.joints),
        sensors=MappingProxyType({mount: nodes[n.name] for mount, n in topology.mounts.items()}),
        sync_hub=hubs[topology.host_bus],
        store=store,
        bridge=own_bridge,
        boot_wall_s=boot_wall_s,
    )


# ====================================================================== internals


def _build_node(
    topology: Topology,
    spec: NodeSpec,
    loop: EmulationLoop,
    hubs: Mapping[str, FrameHub],
    configs: Mapping[str, BusConfig],
    store: ParameterStore,
) -> EmulatedNode:
    kind = DEVICE_KINDS[spec.kind]
    eds = spec.eds if spec.eds is not None else kind.default_eds()
    od = load_od(eds, spec.node_id)
    if spec.heartbeat_ms is not None:
        if HEARTBEAT_INDEX not in od:
            raise ValueError(f"node {spec.name!r}: heartbeat_ms, but {eds} has no 0x1017")
        set_start_value(od[HEARTBEAT_INDEX], spec.heartbeat_ms)
    return kind.build_node(
        od, spec.node_id, hubs[spec.bus], loop.clock, store=store, name=spec.name,
        options=topology.resolved_options(spec), hubs=hubs, bus_configs=configs,
    )


def _power_order(topology: Topology) -> list[str]:
    """Node names, the nodes another node names in a ``node_ids`` option first."""
    named: set[int | tuple[str, int]] = set()
    for spec in topology.nodes:
        for option in spec.device_kind.node_options:
            if option.type == "node_ids" and option.name in spec.options:
                bus = spec.options.get(option.on_bus) if option.on_bus else spec.bus
                named.update((bus, i) for i in spec.options[option.name])
    first = [s.name for s in topology.nodes if (s.bus, s.node_id) in named]
    return first + [s.name for s in topology.nodes if (s.bus, s.node_id) not in named]


def _power_on(topology: Topology, loop: EmulationLoop, nodes: Mapping[str, EmulatedNode],
              timeout_s: float) -> None:
    """Power the nodes on in :func:`_power_order`; after a node with a ``ready`` flag, wait
    for it before the next one. One boot worker at a time: the timers their configuration
    creates (the drives' heartbeats) come in the same order in every run, so the frames of
    all buses interleave the same way too, not only those of each bus."""
    batch: list[EmulatedNode] = []

    def power(group: list[EmulatedNode]) -> None:
        for node in group:
            node.power_on()

    for name in _power_order(topology):
        spec = topology.node(name)
        batch.append(nodes[name])
        if spec.device_kind.ready is not None:
            loop.call(lambda group=list(batch): power(group))
            batch.clear()
            _wait_ready(topology, loop, nodes, [name], timeout_s)
    if batch:
        loop.call(lambda: power(batch))


def _not_ready(topology: Topology, nodes: Mapping[str, EmulatedNode],
               names: list[str]) -> list[str]:
    """Those of ``names`` not ready yet (loop thread)."""
    return [n for n in names if not topology.node(n).device_kind.is_ready(nodes[n])]


def _wait_ready(topology: Topology, loop: EmulationLoop, nodes: Mapping[str, EmulatedNode],
                names: list[str], timeout_s: float) -> None:
    """Until ``names`` are ready: bench time frozen (idle loop) or real time (loop thread)."""
    def waiting() -> list[str]:
        return _not_ready(topology, nodes, names)

    if loop.running:  # a real-time loop thread: ask it
        deadline = time.monotonic() + timeout_s
        while loop.call(waiting) and time.monotonic() < deadline:
            time.sleep(0.01)
        ok = not loop.call(waiting)
    else:
        ok = loop.run_until(lambda: not waiting(), timeout_s)
    if not ok:
        raise ArmBootError(f"topology {topology.name!r}: not ready within {timeout_s:g} s: "
                           f"{', '.join(loop.call(waiting))}")


def _shutdown(loop: EmulationLoop, topology: Topology, nodes: Mapping[str, EmulatedNode],
              bridge: LoopbackBridge | None) -> None:
    """Power off (cancels the Maestros' tasks), close the loop, join node threads, bridge."""
    try:
        try:
            def power_off() -> None:
                for node in reversed(list(nodes.values())):
                    if node.powered:
                        node.power_off()

            if nodes:
                loop.call(power_off)
        except Exception:  # a loop that is stuck or closed already: close it all the same
            log.warning("powering the arm off failed", exc_info=True)
        loop.close()
        for spec in topology.nodes:
            node = nodes.get(spec.name)
            if node is not None and not spec.device_kind.join_node_threads(node, _JOIN_S):
                log.warning("node %s: its threads did not end within %g s", spec.name, _JOIN_S)
    finally:
        if bridge is not None:
            bridge.stop()


def describe(arm: EmulatedArm) -> str:
    """One line per bus: its configuration and its nodes (for banners and logs)."""
    lines: list[str] = []
    for spec in arm.topology.buses:
        names = ", ".join(f"{n.name}({n.node_id})" for n in arm.topology.nodes_on(spec.name))
        lines.append(f"{spec.name}: {arm.bus_configs[spec.name]}: {names}")
    return "\n".join(lines)
