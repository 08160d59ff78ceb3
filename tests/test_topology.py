"""Bench topology as data (hil/topology.py, hil/data/sra7.yaml) and its assembly (hil/assembly.py).

Validation: each broken file is the default with one thing changed, written to a file so
the message must name the file, the key and what was expected. Assembly: the default
builds 11 nodes on 3 buses and boots; lockstep on it is deterministic (same seed, same
frames); nothing is left running after ``close()``.
"""

from __future__ import annotations

import copy
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest
import yaml

from hil.assembly import EmulatedArm, build_emulated_arm
from hil.canopen.busconfig import BusConfig
from hil.canopen.loop import EmulationLoop
from hil.devices import DEVICE_KINDS
from hil.topology import DEFAULT_TOPOLOGY, Topology, TopologyError, load_topology

pytestmark = pytest.mark.timeout(120)

RAW: dict[str, Any] = yaml.safe_load(DEFAULT_TOPOLOGY.read_text())


def node(data: dict[str, Any], name: str) -> dict[str, Any]:
    return next(n for n in data["nodes"] if n["name"] == name)


def write(tmp_path: Path, data: Any, name: str = "bench.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# ====================================================================== the default


def test_the_default_loads_as_design_says() -> None:
    t = load_topology()
    assert t.name == "sra7" and t.source == DEFAULT_TOPOLOGY
    assert (t.time_mode, t.sync_period_us, t.queue_depth) == ("lockstep", 50_000, 39)
    assert [b.name for b in t.buses] == ["host", "drive_a", "drive_b"]
    assert all(b.interface == "virtual" and b.auto_channel and b.bitrate == 1_000_000
               for b in t.buses)
    assert t.host_bus == "host"
    assert {n.name: n.node_id for n in t.nodes_on("host")} == {
        "maestro_a": 1, "maestro_b": 2, "ft_tool": 20, "ft_base": 21}
    assert [n.node_id for n in t.nodes_on("drive_a")] == [11, 12, 13, 14]
    assert [n.node_id for n in t.nodes_on("drive_b")] == [15, 16, 17]
    assert [n.node_id for n in t.joints] == list(range(11, 18))
    assert {m: n.node_id for m, n in t.mounts.items()} == {"tool": 20, "base": 21}
    a, b = t.node("maestro_a"), t.node("maestro_b")
    assert a.options["drive_ids"] == (11, 12, 13, 14) and a.options["drive_bus"] == "drive_a"
    assert b.options["drive_ids"] == (15, 16, 17) and b.options["drive_bus"] == "drive_b"
    sync = t.sync_producer("host")
    assert sync is not None and sync.name == "maestro_a"
    assert t.sync_producer("drive_a") is None  # the Maestro's drive SYNC is its own business
    assert t.owned_buses() == {"drive_a": a, "drive_b": b}
    assert t.resolved_options(b)["queue_depth"] == 39  # from the bench
    assert t.resolved_options(b)["sync_period_us"] == 50_000
    assert t.resolved_options(t.node("ft_tool"))["seed"] != t.resolved_options(
        t.node("ft_base"))["seed"]
    assert t.with_seed(7).resolved_options(t.node("ft_tool"))["seed"] == 7 * 128 + 20
    assert all(n.kind in DEVICE_KINDS for n in t.nodes)


def test_the_topology_is_frozen() -> None:
    t = load_topology()
    with pytest.raises(AttributeError):
        t.name = "x"  # type: ignore[misc]
    with pytest.raises(TypeError):
        t.node("maestro_a").options["queue_depth"] = 3  # type: ignore[index]


def test_a_bench_can_map_the_drive_buses_to_vcan(tmp_path: Path) -> None:
    data = copy.deepcopy(RAW)
    data["buses"]["drive_a"] = {"interface": "socketcan", "channel": "vcan1", "bitrate": 500_000}
    data["buses"]["drive_b"] = {"interface": "socketcan", "channel": "vcan2", "bitrate": 500_000}
    t = load_topology(write(tmp_path, data))
    assert t.bus("drive_a").config().channel == "vcan1"
    assert t.bus("drive_b").config().bitrate == 500_000


# ====================================================================== validation


def _node(name: str, key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        node(data, name)[key] = value
    return change


def _option(name: str, key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        node(data, name).setdefault("options", {})[key] = value
    return change


def _drop_option(name: str, key: str) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        del node(data, name)["options"][key]
    return change


def _top(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        data[key] = value
    return change


def _bus(name: str, spec: Any) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        data["buses"][name] = spec
    return change


def _fold(data: dict[str, Any]) -> None:
    for name in ("host", "drive_a"):
        data["buses"][name] = {"interface": "socketcan", "channel": "vcan0", "bitrate": 1_000_000}


def _same_drive_bus(data: dict[str, Any]) -> None:
    node(data, "maestro_b")["options"]["drive_bus"] = "drive_a"
    node(data, "maestro_b")["options"]["drive_ids"] = [11]


def _extra_node(**spec: Any) -> Callable[[dict[str, Any]], None]:
    def change(data: dict[str, Any]) -> None:
        data["nodes"].append(spec)
    return change


CASES = [
    pytest.param(_node("ft_base", "kind", "ft_sensor"), "nodes[3] (ft_base).kind",
                 "unknown device kind 'ft_sensor'; expected one of elmo, ft-sensor",
                 id="unknown-kind"),
    pytest.param(_node("ft_base", "node_id", 20), "nodes[3] (ft_base).node_id",
                 "node id 20 is also node 'ft_tool' on bus 'host'", id="duplicate-node-id"),
    pytest.param(_node("joint1", "node_id", 0), "nodes[4] (joint1).node_id",
                 "expected an integer in 1..127, got 0", id="node-id-0"),
    pytest.param(_node("joint1", "node_id", 128), "nodes[4] (joint1).node_id",
                 "expected an integer in 1..127, got 128", id="node-id-128"),
    pytest.param(_node("joint1", "node_id", "11"), "nodes[4] (joint1).node_id",
                 "expected an integer in 1..127, got '11'", id="node-id-text"),
    pytest.param(_node("joint1", "bus", "drive_c"), "nodes[4] (joint1).bus",
                 "unknown bus 'drive_c'; expected one of host, drive_a, drive_b",
                 id="unknown-bus"),
    pytest.param(_option("maestro_a", "drive_ids", [11, 12, 13, 15]),
                 "nodes[0] (maestro_a).options.drive_ids",
                 "node 15 (joint5) is on bus 'drive_b'; expected nodes on bus 'drive_a' "
                 "(its drive_bus)", id="drive-not-on-the-drive-bus"),
    pytest.param(_option("maestro_a", "drive_ids", [11, 12, 13, 99]),
                 "nodes[0] (maestro_a).options.drive_ids", "no node 99 in the topology",
                 id="drive-id-not-a-node"),
    pytest.param(_option("maestro_a", "drive_ids", [11, 11]),
                 "nodes[0] (maestro_a).options.drive_ids", "expected distinct node ids",
                 id="drive-ids-twice"),
    pytest.param(_option("maestro_a", "drive_ids", [11, 12, 13, 14, 15]),
                 "nodes[0] (maestro_a).options.drive_ids", "expected at most 4 node ids",
                 id="too-many-drives"),
    pytest.param(_option("maestro_a", "drive_bus", "drive_x"),
                 "nodes[0] (maestro_a).options.drive_bus", "unknown bus 'drive_x'",
                 id="unknown-drive-bus"),
    pytest.param(_option("maestro_a", "drive_bus", "host"),
                 "nodes[0] (maestro_a).options.drive_bus", "is the node's own bus",
                 id="drive-bus-is-own-bus"),
    pytest.param(_same_drive_bus, "nodes[1] (maestro_b).options.drive_bus",
                 "bus 'drive_a' is already the drive_bus of node 'maestro_a'",
                 id="two-maestros-one-drive-bus"),
    pytest.param(_drop_option("maestro_a", "drive_bus"), "nodes[0] (maestro_a).options.drive_bus",
                 "missing (required for kind 'maestro'", id="drive-bus-missing"),
    pytest.param(_option("maestro_a", "queue_depth", 1001),
                 "nodes[0] (maestro_a).options.queue_depth",
                 "expected an integer in 0..1000, got 1001", id="queue-depth-range"),
    pytest.param(_option("maestro_a", "sync_producer", "yes"),
                 "nodes[0] (maestro_a).options.sync_producer", "expected true or false",
                 id="bool-option"),
    pytest.param(_option("maestro_a", "queue_dept", 4), "nodes[0] (maestro_a).options.queue_dept",
                 "kind 'maestro' has no such option; expected one of: drive_bus, drive_ids",
                 id="unknown-option"),
    pytest.param(_option("maestro_b", "sync_producer", True),
                 "nodes[1] (maestro_b).options.sync_producer",
                 "node 'maestro_a' already produces the SYNC of bus 'host'",
                 id="two-sync-producers"),
    pytest.param(_option("ft_tool", "seed", -1), "nodes[2] (ft_tool).options.seed",
                 "expected an integer ≥ 0, got -1", id="seed-option"),
    pytest.param(_node("joint7", "joint", 9), "nodes", "joint 7 is missing",
                 id="joint-gap"),
    pytest.param(_node("joint7", "joint", 6), "nodes[10] (joint7).joint",
                 "joint 6 is also node 'joint6'", id="joint-twice"),
    pytest.param(_node("ft_base", "mount", "tool"), "nodes[3] (ft_base).mount",
                 "mount 'tool' is also node 'ft_tool'", id="mount-twice"),
    pytest.param(_node("ft_base", "heartbeat_ms", 70_000), "nodes[3] (ft_base).heartbeat_ms",
                 "expected an integer in 0..65535", id="heartbeat-range"),
    pytest.param(_node("ft_base", "eds", "no/such.eds"), "nodes[3] (ft_base).eds",
                 "no/such.eds: no such file; expected a CiA 306 EDS file", id="eds-missing"),
    pytest.param(_node("ft_base", "nodeid", 5), "nodes[3] (ft_base).nodeid",
                 "unknown key; expected one of name, kind, node_id", id="unknown-node-key"),
    pytest.param(_extra_node(name="ft_base", kind="ft-sensor", node_id=22, bus="host"),
                 "nodes[11] (ft_base).name", "'ft_base' is also nodes[3]", id="name-twice"),
    pytest.param(_extra_node(kind="ft-sensor", node_id=22, bus="host"), "nodes[11].name",
                 "missing (required)", id="name-missing"),
    pytest.param(_top("time_mode", "fast"), "time_mode",
                 "expected one of lockstep, realtime, got 'fast'", id="time-mode"),
    pytest.param(_top("sync_period_us", 0), "sync_period_us", "expected an integer in 1..",
                 id="sync-period"),
    pytest.param(_top("queue_depth", 40.5), "queue_depth", "expected an integer in 0..1000",
                 id="queue-depth"),
    pytest.param(_top("host_bus", "can0"), "host_bus",
                 "no bus 'can0'; expected one of host, drive_a, drive_b", id="host-bus"),
    pytest.param(_top("sync_period", 50_000), "sync_period",
                 "unknown key; expected one of name, description, time_mode", id="typo-key"),
    pytest.param(_top("nodes", []), "nodes", "expected a non-empty list of nodes",
                 id="no-nodes"),
    pytest.param(_bus("drive_a", {"interface": "virtual", "channel": "x", "bitrate": 1}),
                 "buses.drive_a.channel", "a virtual bus gets a fresh channel per bench",
                 id="virtual-with-channel"),
    pytest.param(_bus("drive_a", {"interface": "virtual"}), "buses.drive_a.bitrate",
                 "missing (required; bitrate is the nominal bitrate", id="bitrate-missing"),
    pytest.param(_bus("drive_a", {"interface": "vcan", "bitrate": 1}), "buses.drive_a.interface",
                 "unknown python-can interface 'vcan'; expected one of", id="interface"),
    pytest.param(_bus("drive_a", {"interface": "socketcan", "bitrate": 1}),
                 "buses.drive_a.channel", "missing; expected the socketcan channel",
                 id="channel-missing"),
    pytest.param(_fold, "buses.drive_a.channel",
                 "socketcan channel 'vcan0' is also bus 'host'; expected a channel of its own",
                 id="folded-buses"),
    pytest.param(_top("buses", ["host"]), "buses", "expected a mapping (key: value), got a list",
                 id="buses-not-a-mapping"),
]


@pytest.mark.parametrize(("change", "key", "expect"), CASES)
def test_validation_names_file_key_and_expectation(
    tmp_path: Path, change: Callable[[dict[str, Any]], None], key: str, expect: str
) -> None:
    data = copy.deepcopy(RAW)
    change(data)
    path = write(tmp_path, data)
    with pytest.raises(TopologyError) as err:
        load_topology(path)
    message = str(err.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert expect in message, message


def test_file_level_errors(tmp_path: Path) -> None:
    with pytest.raises(TopologyError, match=r"missing\.yaml: no such file; expected a bench"):
        load_topology(tmp_path / "missing.yaml")
    with pytest.raises(TopologyError, match="is a directory"):
        load_topology(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nbuses: [\n")
    with pytest.raises(TopologyError, match=r"bad\.yaml: line \d+: not valid YAML"):
        load_topology(bad)
    twice = tmp_path / "twice.yaml"
    twice.write_text(DEFAULT_TOPOLOGY.read_text().replace("seed: 0", "seed: 0\nseed: 1"))
    with pytest.raises(TopologyError, match=r"twice\.yaml: line \d+: not valid YAML: key 'seed' "
                       r"given twice \(first on line \d+\)"):
        load_topology(twice)
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("just text\n")
    with pytest.raises(TopologyError, match=r"scalar\.yaml: expected a mapping with name"):
        load_topology(scalar)


# ====================================================================== assembly


def _threads() -> set[threading.Thread]:
    return set(threading.enumerate())


def _wait_no_new_threads(before: set[threading.Thread]) -> None:
    deadline = time.monotonic() + 5
    while _threads() - before and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not _threads() - before, sorted(t.name for t in _threads() - before)


@pytest.fixture
def arm() -> Iterator[EmulatedArm]:
    before = _threads()
    a = build_emulated_arm()
    try:
        yield a
    finally:
        a.close()
    assert not a.loop.errors, [str(e) for e in a.loop.errors]
    _wait_no_new_threads(before)


def test_assembly_builds_eleven_nodes_on_three_buses_and_boots(arm: EmulatedArm) -> None:
    assert list(arm.hubs) == ["host", "drive_a", "drive_b"]
    channels = {str(c.channel) for c in arm.bus_configs.values()}
    assert len(channels) == 3  # each bus its own fresh channel
    assert len(arm.nodes) == 11
    assert [n.node_id for n in arm.drives] == [11, 12, 13, 14, 15, 16, 17]
    assert [type(n).__name__ for n in arm.drives] == ["ElmoDrive"] * 7
    assert {m: n.node_id for m, n in arm.sensors.items()} == {"tool": 20, "base": 21}
    assert arm.sync_hub is arm.hubs["host"]
    assert dict(arm.bitrates) == {"host": 1_000_000, "drive_a": 1_000_000, "drive_b": 1_000_000}
    maestros = [arm.nodes["maestro_a"], arm.nodes["maestro_b"]]
    assert all(getattr(m, "boot_complete", False) for m in maestros)
    for spec in arm.topology.nodes:  # host nodes wait for the controller; drives started
        state = arm.nodes[spec.name].state.name
        assert state == ("PRE_OPERATIONAL" if spec.bus == "host" else "OPERATIONAL"), spec
    for spec in arm.topology.nodes:
        assert arm.nodes[spec.name].hub is arm.hubs[spec.bus]
    assert arm.nodes["maestro_a"].od.get(0x2000) == 39
    assert arm.nodes["maestro_a"].od.get(0x1005) & (1 << 30)  # the host SYNC producer
    assert not arm.nodes["maestro_b"].od.get(0x1005) & (1 << 30)
    assert arm.nodes["ft_tool"].od.get(0x1017) == 100  # heartbeat_ms
    expected = arm.expected_responses(controller_cob_ids={0x201})
    maestro_tpdos = {b + 1 for b in (0x180, 0x280, 0x380, 0x480)} | {
        b + 2 for b in (0x180, 0x280, 0x380)}  # Maestro B has 3 axes: TPDO4 invalid
    sensor_tpdos = {b + i for b in (0x180, 0x280, 0x380, 0x480) for i in (20, 21)}
    assert expected.cob_ids == maestro_tpdos | sensor_tpdos | {0x201}

    arm.nmt()  # start all: what the controller will do
    result = arm.run_lockstep(5)
    assert (result.cycles, result.timeouts) == (5, 0)
    assert result.bench_time_us == 5 * 50_000
    assert all(node.state.name == "OPERATIONAL" for n, node in arm.nodes.items()
               if arm.topology.node(n).bus == "host")


def _record(arm: EmulatedArm) -> list[tuple[str, int, int, bytes]]:
    frames: list[tuple[str, int, int, bytes]] = []
    for name, hub in arm.hubs.items():
        hub.add_tap(lambda msg, d, name=name: frames.append(
            (name, round(msg.timestamp * 1e6), msg.arbitration_id, bytes(msg.data))))
    return frames


def _run(seed: int, cycles: int) -> list[tuple[str, int, int, bytes]]:
    arm = build_emulated_arm(seed=seed)
    try:
        frames = _record(arm)
        arm.nmt()
        result = arm.run_lockstep(cycles)
        assert result.timeouts == 0
        assert not arm.loop.errors, [str(e) for e in arm.loop.errors]
        return frames
    finally:
        arm.close()


def test_lockstep_is_deterministic_same_seed_same_frames() -> None:
    first, second = _run(3, 100), _run(3, 100)
    assert len(first) > 100 * (16 + 13 + 10)  # host TPDOs + SYNC, both drive buses
    assert first == second
    other = _run(4, 100)
    assert other != first  # the seed reaches the sensors' noise
    differ = {f[2] for f, g in zip(first, other, strict=True) if f != g}
    assert differ <= {b + i for b in (0x180, 0x280, 0x380) for i in (20, 21)}


def test_host_bus_served_by_a_bridge_of_the_arms_own() -> None:
    before = _threads()
    arm = build_emulated_arm(bridge=True)
    try:
        assert arm.bridge is not None and arm.bridge.running
        client = can.Bus(interface="remote", channel=arm.bridge.url)
        try:
            arm.nmt()
            arm.run_lockstep(3)
            seen: set[int] = set()
            deadline = time.monotonic() + 5
            while {0x080, 0x194, 0x181} - seen and time.monotonic() < deadline:
                msg = client.recv(0.5)
                if msg is not None:
                    seen.add(msg.arbitration_id)
            assert {0x080, 0x194, 0x181} <= seen  # another process's view of the host bus
        finally:
            client.shutdown()
    finally:
        arm.close()
    assert not arm.bridge.running
    _wait_no_new_threads(before)


def test_assembly_on_a_real_time_loop() -> None:
    before = _threads()
    loop = EmulationLoop()
    loop.start_realtime()
    arm = build_emulated_arm(loop=loop)
    try:
        t0 = loop.call(lambda: arm.sync_hub.sync_count)
        time.sleep(0.3)
        assert loop.call(lambda: arm.sync_hub.sync_count) - t0 >= 3  # Maestro A, 50 ms
    finally:
        arm.close()
    assert not loop.running
    _wait_no_new_threads(before)


def test_a_failed_build_leaves_nothing(tmp_path: Path) -> None:
    data = copy.deepcopy(RAW)
    node(data, "maestro_a")["options"]["drive_ids"] = [11, 12, 13, 14]
    topology: Topology = load_topology(write(tmp_path, data))
    before = _threads()
    with pytest.raises(ValueError, match="bus_configs: no bus 'drive_c'"):
        build_emulated_arm(topology, bus_configs={"drive_c": topology.bus("host").config("x")})
    with pytest.raises(can.CanError):
        build_emulated_arm(topology, bus_configs={
            "drive_b": BusConfig("remote", "ws://127.0.0.1:9/")})  # nobody listens there
    _wait_no_new_threads(before)
