"""The controller's boot against the emulated sra7 host bus, in this process.

Why this shape: the devices (two Maestros with their drives on private drive buses, two
F/T sensors) run in an EmulationLoop in real-time mode on one python-can virtual channel;
the controller's `Master` opens another instance of the same channel from a configuration
whose bus is replaced, so every controller frame crosses python-can like on a bench. The
tests may import the device packages; controller/master may not (import contract).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from typing import Any

import can
import canopen
import pytest

from controller.config import BusConfig, ControllerConfig, load_config
from controller.master import BootError, BusWatch, Master
from controller.master.boot import OPERATION_ENABLED
from drives.elmo import ElmoDrive
from drives.maestro import EDS_PATH as MAESTRO_EDS
from drives.maestro import Maestro
from hil.canopen.bridge import LoopbackBridge
from hil.canopen.busconfig import unique_virtual_channel
from hil.canopen.loop import EmulationLoop
from sensor.ft_sensor import EDS_PATH as FT_EDS
from sensor.ft_sensor import FtSensorNode

# Real-time rigs: with a bench on the other xdist worker the emulation thread starves and
# drives drop their heartbeats; one real-time rig or bench at a time (tox: loadgroup).
pytestmark = pytest.mark.xdist_group("bench")

PERIOD_US = 50_000
BOOT_TIMEOUT = 2.0


class Bench:
    """The sra7 host bus emulated in-process (module docstring).

    `absent` node ids are not built, `unpowered` are built but never powered on, `vendor`
    gives an F/T sensor node a foreign 0x1018:1; `bridge` puts the devices behind a
    LoopbackBridge and the controller on interface "remote", as in separate processes.
    """

    def __init__(
        self,
        *,
        absent: tuple[int, ...] = (),
        unpowered: tuple[int, ...] = (),
        vendor: dict[int, int] | None = None,
        bridge: bool = False,
    ) -> None:
        self.channel = unique_virtual_channel("master-host")
        self.loop = EmulationLoop()
        self.bridge = LoopbackBridge().start() if bridge else None
        host_bus = (
            self.bridge.open_local_bus()
            if self.bridge is not None
            else can.Bus(interface="virtual", channel=self.channel)
        )
        self.host = self.loop.add_hub("host", host_bus, own_bus=True)
        clock = self.loop.clock
        self.nodes: dict[int, Any] = {}
        self.drives: list[ElmoDrive] = []
        for node_id, drive_ids, producer in ((1, (11, 12, 13, 14), True), (2, (15, 16, 17), False)):
            if node_id in absent:
                continue
            hub = self.loop.add_hub(
                f"drives{node_id}",
                can.Bus(interface="virtual", channel=unique_virtual_channel("master-drives")),
                own_bus=True,
            )
            self.drives += [ElmoDrive(None, i, hub, clock, name=f"elmo{i}") for i in drive_ids]
            self.nodes[node_id] = Maestro(
                MAESTRO_EDS, node_id, self.host, clock, name=f"maestro{node_id}",
                drive_hub=hub, drive_ids=drive_ids, sync_producer=producer,
                sync_period_us=PERIOD_US if producer else None, queue_depth=4,
            )
        for node_id in (20, 21):
            if node_id not in absent:
                od = canopen.import_od(str(FT_EDS), node_id)
                if vendor and node_id in vendor:  # a foreign device on the sensor's id
                    od[0x1018][1].default = vendor[node_id]
                self.nodes[node_id] = FtSensorNode(od, node_id, self.host, clock,
                                                   name=f"ft{node_id}")
        self.unpowered = unpowered

    def start(self) -> Bench:
        def power() -> None:
            for drive in self.drives:
                drive.power_on()
            for node_id, node in self.nodes.items():
                if node_id not in self.unpowered:
                    node.power_on()

        self.loop.start_realtime(tick_us=100)
        self.loop.call(power)
        return self

    def config(self, **node_overrides: dict[str, int]) -> ControllerConfig:
        """The packaged configuration on this bench's channel, with short time-outs."""
        config = load_config()
        nodes = tuple(
            dataclasses.replace(n, **node_overrides.get(n.name, {})) for n in config.nodes
        )
        bus = (
            BusConfig(interface="remote", channel=self.bridge.url, bitrate=None)
            if self.bridge is not None
            else BusConfig(interface="virtual", channel=self.channel, bitrate=None)
        )
        return dataclasses.replace(
            config,
            bus=bus,
            nodes=nodes,
            timeouts=dataclasses.replace(config.timeouts, boot=BOOT_TIMEOUT),
        )

    def close(self) -> None:
        self.loop.close()
        if self.bridge is not None:
            self.bridge.stop()


@pytest.fixture
def bench() -> Iterator[Bench]:
    rig = Bench().start()
    yield rig
    rig.close()


def boot(config: ControllerConfig) -> Master:
    master = Master(config)
    master.connect()
    try:
        master.boot()
    except BaseException:
        master.close()
        raise
    return master


def test_clean_boot_enables_every_axis(bench: Bench) -> None:
    config = bench.config()
    master = boot(config)
    try:
        assert master.sync_period_us == PERIOD_US
        for axis in config.axes:
            node = master.nodes[axis.node]
            statusword = node.sdo.upload(0x6041 + axis.object_offset, 0)
            mask, value = OPERATION_ENABLED
            assert int.from_bytes(statusword, "little") & mask == value, axis
            mode = node.sdo.upload(0x6061 + axis.object_offset, 0)
            assert mode[0] == 7, axis
        # the watch sees SYNC, heartbeats and no EMCY once running
        watch = BusWatch(master.network, config)
        watch.start()
        time.sleep(0.6)
        watch.stop()
        assert 8 <= watch.cycle <= 16
        assert watch.time == pytest.approx(watch.cycle * config.period)
        assert watch.sync_age() is not None and watch.sync_age() < 0.2
        assert watch.silent_nodes() == []
        assert watch.take_emcy() == []
        assert watch.reboots == []
    finally:
        master.close()


def test_clean_boot_across_the_bridge() -> None:
    rig = Bench(bridge=True).start()
    try:
        config = rig.config()
        master = boot(config)
        try:
            for axis in config.axes:
                statusword = master.nodes[axis.node].sdo.upload(0x6041 + axis.object_offset, 0)
                mask, value = OPERATION_ENABLED
                assert int.from_bytes(statusword, "little") & mask == value, axis
        finally:
            master.close()
    finally:
        rig.close()


@pytest.mark.parametrize("bridge", [False, True], ids=["in-process", "bridge"])
def test_wrong_vendor_id_is_refused_by_name(bridge: bool) -> None:
    rig = Bench(bridge=bridge).start()
    try:
        config = rig.config(maestro_b={"vendor_id": 0x1234})
        with pytest.raises(BootError, match=r"maestro_b \(node 2\): vendor id 0x0000009A "
                                            r"expected 0x00001234"):
            boot(config)
    finally:
        rig.close()


@pytest.mark.parametrize("bridge", [False, True], ids=["in-process", "bridge"])
def test_foreign_device_is_refused_by_name(bridge: bool) -> None:
    rig = Bench(vendor={20: 0x000000AB}, bridge=bridge).start()
    try:
        with pytest.raises(BootError, match=r"^ft_tool \(node 20\): vendor id 0x000000AB "
                                            r"expected 0x53524148$"):
            boot(rig.config())
    finally:
        rig.close()


def test_wrong_product_code_is_refused_by_name(bench: Bench) -> None:
    config = bench.config(ft_base={"product_code": 0x46540007})
    with pytest.raises(BootError, match=r"ft_base \(node 21\): product code 0x46540006 "
                                        r"expected 0x46540007"):
        boot(config)


@pytest.mark.parametrize("bridge", [False, True], ids=["in-process", "bridge"])
def test_missing_node_is_refused_by_name(bridge: bool) -> None:
    rig = Bench(absent=(20,), bridge=bridge).start()
    try:
        with pytest.raises(BootError, match=r"^ft_tool \(node 20\): no boot-up within 2 s$"):
            boot(rig.config())
    finally:
        rig.close()


@pytest.mark.parametrize("bridge", [False, True], ids=["in-process", "bridge"])
def test_unpowered_node_is_refused_by_name(bridge: bool) -> None:
    rig = Bench(unpowered=(2,), bridge=bridge).start()
    try:
        with pytest.raises(BootError, match=r"^maestro_b \(node 2\): no boot-up within 2 s$"):
            boot(rig.config())
    finally:
        rig.close()
