"""EmulatedNode NMT behaviour against canopen's own master: boot-up, states, resets, faults."""

from __future__ import annotations

import time
from collections.abc import Iterator

import canopen
import pytest
from canopen.sdo.exceptions import SdoCommunicationError
from node_rig import NODE_ID, ManualRig, MasterRig, wait_for

from hil.canopen.nmt import NmtState, ResetKind
from hil.canopen.node import EmulatedNode

HB = 0x700 + NODE_ID


@pytest.fixture
def rig() -> Iterator[MasterRig]:
    r = MasterRig(tag="nmt")
    r.boot()
    yield r
    r.close()


def test_boot_up_frame_then_pre_operational(rig: MasterRig) -> None:
    boot = rig.sent_on(HB)
    assert [bytes(m.data) for m in boot] == [b"\x00"]
    assert rig.remote.nmt.state == "PRE-OPERATIONAL"
    assert rig.node.state is NmtState.PRE_OPERATIONAL
    assert rig.remote.sdo[0x1018][2].raw == 0x301  # SDO answers in PRE-OPERATIONAL


def test_addressed_commands_walk_the_states(rig: MasterRig) -> None:
    rig.remote.sdo[0x1017].raw = 20  # heartbeats tell the master the state
    for command, state, expected in [
        ("OPERATIONAL", NmtState.OPERATIONAL, 0x05),
        ("STOPPED", NmtState.STOPPED, 0x04),
        ("PRE-OPERATIONAL", NmtState.PRE_OPERATIONAL, 0x7F),
        ("OPERATIONAL", NmtState.OPERATIONAL, 0x05),
    ]:
        rig.remote.nmt.state = command
        rig.barrier()
        assert rig.node.state is state
        wait_for(lambda e=expected: rig.sent_on(HB) and rig.sent_on(HB)[-1].data[0] == e)
        rig.remote.nmt.wait_for_heartbeat(1)
        assert rig.remote.nmt.state == command


def test_broadcast_and_other_ids(rig: MasterRig) -> None:
    rig.net.send_message(0x000, bytes((0x01, 0)))  # broadcast start
    rig.barrier()
    assert rig.node.state is NmtState.OPERATIONAL
    rig.net.send_message(0x000, bytes((0x02, NODE_ID + 1)))  # stop, for someone else
    rig.net.send_message(0x000, bytes((0x02,)))  # too short
    rig.net.send_message(0x000, bytes((0x02, NODE_ID, 0)))  # too long
    rig.net.send_message(0x000, bytes((0x03, NODE_ID)))  # unknown command
    rig.barrier()
    assert rig.node.state is NmtState.OPERATIONAL
    rig.net.send_message(0x000, bytes((0x80, 0)))
    rig.barrier()
    assert rig.node.state is NmtState.PRE_OPERATIONAL


def test_stopped_gives_no_sdo_answer(rig: MasterRig) -> None:
    rig.remote.nmt.state = "STOPPED"
    rig.barrier()
    before = len(rig.sent)
    with pytest.raises(SdoCommunicationError):
        rig.remote.sdo[0x1000].raw  # noqa: B018 - the read is the test
    assert rig.sent_on(0x580 + NODE_ID, before) == []
    rig.remote.nmt.state = "PRE-OPERATIONAL"
    rig.barrier()
    assert rig.remote.sdo[0x1000].raw == 0


def test_reset_node_boots_again_with_defaults(rig: MasterRig) -> None:
    rig.remote.sdo[0x2001].raw = 0x4321
    rig.remote.sdo[0x1017].raw = 30
    rig.remote.nmt.state = "OPERATIONAL"
    rig.barrier()
    count = len(rig.sent_on(HB))
    rig.remote.nmt.state = "RESET"
    rig.remote.nmt.wait_for_bootup(2)
    assert rig.node.state is NmtState.PRE_OPERATIONAL
    assert bytes(rig.sent_on(HB)[count:][0].data) == b"\x00"
    assert rig.remote.sdo[0x2001].raw == 0x1234
    assert rig.remote.sdo[0x1017].raw == 0


def test_reset_communication_keeps_application_values(rig: MasterRig) -> None:
    rig.remote.sdo[0x2001].raw = 0x4321
    rig.remote.sdo[0x1017].raw = 30
    rig.remote.nmt.state = "RESET COMMUNICATION"
    rig.remote.nmt.wait_for_bootup(2)
    assert rig.node.state is NmtState.PRE_OPERATIONAL
    assert rig.remote.sdo[0x2001].raw == 0x4321  # application area untouched
    assert rig.remote.sdo[0x1017].raw == 0  # communication area back to defaults


class Recorder(EmulatedNode):
    """Logs the hooks a reset and a state change call."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.calls: list[tuple[str, object, object]] = []
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def on_reset(self, kind: ResetKind) -> None:
        self.calls.append(("reset", kind, self.state))

    def on_nmt_state(self, old: NmtState, new: NmtState) -> None:
        self.calls.append(("state", old, new))


def test_hooks_on_power_on_and_resets() -> None:
    rig = ManualRig(Recorder)
    try:
        node = rig.node
        assert isinstance(node, Recorder)
        node.power_on()
        assert node.calls == [
            ("reset", ResetKind.POWER, NmtState.INITIALISING),
            ("state", NmtState.INITIALISING, NmtState.PRE_OPERATIONAL),
        ]
        node.calls.clear()
        rig.nmt(0x01)
        rig.nmt(0x82)
        assert node.calls == [
            ("state", NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL),
            ("state", NmtState.OPERATIONAL, NmtState.INITIALISING),
            ("reset", ResetKind.COMMUNICATION, NmtState.INITIALISING),
            ("state", NmtState.INITIALISING, NmtState.PRE_OPERATIONAL),
        ]
        assert [bytes(m.data) for m in rig.sent if m.arbitration_id == HB] == [b"\x00"] * 2
    finally:
        rig.close()


def test_power_cycle_loses_volatile_state_and_boots_after_off_time() -> None:
    rig = ManualRig()
    try:
        node = rig.node
        node.power_on()
        node.write(0x2001, 0, (0x4321).to_bytes(2, "little"))
        node.write(0x1017, 0, (10).to_bytes(2, "little"))
        rig.nmt(0x01)
        node.power_cycle(off_us=50_000)
        assert not node.online and node.state is NmtState.INITIALISING
        assert rig.advance(49_999) == []  # nothing while off (no heartbeat either)
        assert rig.inject(0x000, bytes((0x01, 0))) == []
        out = rig.advance(1)
        assert [(m.arbitration_id, bytes(m.data)) for m in out] == [(HB, b"\x00")]
        assert node.state is NmtState.PRE_OPERATIONAL
        assert node.od.get(0x2001, 0) == 0x1234
        assert rig.advance(100_000) == []  # heartbeat time back to its default 0
    finally:
        rig.close()


def test_bus_off_is_silent_then_recovers_without_boot_up() -> None:
    rig = ManualRig()
    try:
        node = rig.node
        node.power_on()
        node.write(0x1017, 0, (10).to_bytes(2, "little"))
        rig.nmt(0x01)
        assert [m.data[0] for m in rig.advance(10_000)] == [0x05]
        node.bus_off(35_000)
        assert rig.advance(30_000) == []
        assert rig.inject(0x000, bytes((0x02, 0))) == []  # not received while bus-off
        assert node.state is NmtState.OPERATIONAL
        out = rig.advance(10_000)  # back at 45 ms: the 50 ms heartbeat goes out, no boot-up
        assert [(m.arbitration_id, bytes(m.data)) for m in out] == [(HB, b"\x05")]
        assert node.state is NmtState.OPERATIONAL
    finally:
        rig.close()


def test_canopen_network_scan_finds_the_node(rig: MasterRig) -> None:
    rig.net.scanner.search()
    time.sleep(0.2)
    assert NODE_ID in rig.net.scanner.nodes
    assert isinstance(rig.remote, canopen.RemoteNode)


def test_sdo_block_and_segmented_transfers_reach_the_od(rig: MasterRig) -> None:
    payload = bytes(range(256)) * 3
    with rig.remote.sdo[0x200D].open("wb", size=len(payload), block_transfer=True) as f:
        f.write(payload)
    assert rig.node.od.get_raw(0x200D, 0) == payload
    with rig.remote.sdo[0x200D].open("rb", block_transfer=True) as f:
        assert f.read() == payload
    rig.remote.sdo[0x200C].raw = "segmented text"
    assert rig.remote.sdo[0x200C].raw == "segmented text"
