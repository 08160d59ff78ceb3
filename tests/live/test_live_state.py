"""LiveBusState: fed synthetic frames, it must say what the bus says."""

from __future__ import annotations

import struct

import pytest
from live_frames import emcy, frame, heartbeat, remap, sdo_download, sdo_upload

from hil.canopen.busload import frame_bits
from hil.canopen.decode import FrameDecoder
from hil.live.state import (
    LiveBusState,
    cia402_state,
    controlword_command,
    ft_status_flags,
)
from hil.topology import load_topology

TOPOLOGY = load_topology()


def host() -> LiveBusState:
    return LiveBusState(TOPOLOGY)


def drive_bus() -> LiveBusState:
    return LiveBusState(TOPOLOGY, bus="drive_a")


# -- tables ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("statusword", "name"), [
    (0x0000, "not ready to switch on"),
    (0x0250, "switch on disabled"),
    (0x0231, "ready to switch on"),
    (0x0233, "switched on"),
    (0x1237, "operation enabled"),
    (0x0217, "quick stop active"),
    (0x021F, "fault reaction active"),
    (0x0218, "fault"),
])
def test_cia402_states_follow_the_spec_table(statusword: int, name: str) -> None:
    assert cia402_state(statusword) == name


@pytest.mark.parametrize(("controlword", "name"), [
    (0x06, "shutdown"), (0x07, "switch on"), (0x0F, "enable op"), (0x1F, "enable op"),
    (0x02, "quick stop"), (0x00, "dis. volt"), (0x80, "fault rst"),
])
def test_controlword_commands(controlword: int, name: str) -> None:
    assert controlword_command(controlword) == name


def test_ft_status_flags() -> None:
    assert ft_status_flags(0) == ()
    assert ft_status_flags((1 << 31) | (1 << 30) | 0b100) == ("error", "range", "over Fz")


# -- nodes and NMT -----------------------------------------------------------------------------


def test_topology_names_the_nodes_of_the_watched_bus() -> None:
    state = host()
    assert {n: (s.name, s.kind) for n, s in state.nodes.items()} == {
        1: ("maestro_a", "maestro"), 2: ("maestro_b", "maestro"),
        20: ("ft_tool", "ft-sensor"), 21: ("ft_base", "ft-sensor"),
    }
    assert state.bitrate == 1_000_000
    assert [a.label for a in state.nodes[1].axes()] == ["J1", "J2", "J3", "J4"]
    assert [a.label for a in state.nodes[2].axes()] == ["J5", "J6", "J7"]


def test_without_topology_nodes_are_node_n() -> None:
    state = LiveBusState(bitrate=500_000)
    state.feed(heartbeat(5, 0x7F), 1.0)
    node = state.nodes[5]
    assert (node.name, node.kind, node.nmt) == ("node 5", None, "pre-operational")
    assert state.bitrate == 500_000


def test_boot_up_then_heartbeats() -> None:
    state = host()
    state.feed(heartbeat(1, 0x00), 0.0)
    node = state.nodes[1]
    assert (node.nmt, node.boots, node.last_heartbeat) == ("pre-operational", 1, 0.0)
    for k in range(1, 6):
        state.feed(heartbeat(1, 0x05), 0.1 * k)
    assert node.nmt == "operational"
    assert node.heartbeat_age(0.55) == pytest.approx(0.05)
    assert node.heartbeat_period == pytest.approx(0.1)
    assert not node.heartbeat_lost(0.75)
    assert node.heartbeat_lost(0.9)  # silenced: more than 3 periods without a heartbeat
    state.feed(heartbeat(1, 0x04), 1.0)
    assert node.nmt == "stopped"


def test_nmt_command_is_recorded() -> None:
    state = host()
    state.feed(frame(0x000, [0x01, 0x00]), 2.0)
    assert state.last_nmt is not None
    assert (state.last_nmt.command, state.last_nmt.target) == ("start", None)
    state.feed(frame(0x000, [0x81, 20]), 3.0)
    assert (state.last_nmt.command, state.last_nmt.target) == ("reset node", 20)


def test_nmt_commands_stand_in_for_missing_heartbeats() -> None:
    state = drive_bus()  # Elmo drives: heartbeat off by default, boot-up only
    state.feed(heartbeat(11, 0x00), 1.0)
    state.feed(heartbeat(12, 0x00), 1.0)
    state.feed(frame(0x000, [0x01, 11]), 2.0)
    assert (state.nodes[11].nmt, state.nodes[12].nmt) == ("operational", "pre-operational")
    state.feed(frame(0x000, [0x02, 0]), 3.0)  # stop all: the nodes seen so far
    assert (state.nodes[11].nmt, state.nodes[12].nmt, state.nodes[13].nmt) == (
        "stopped", "stopped", None)
    state.feed(heartbeat(12, 0x05), 3.5)  # a heartbeat has the last word
    assert state.nodes[12].nmt == "operational"


# -- CiA 402 axes ------------------------------------------------------------------------------


def test_maestro_default_tpdos_and_rpdos_are_decoded() -> None:
    state = host()
    # EDS defaults (the controller's MAESTRO_TPDO / MAESTRO_RPDO layout): TPDO k = axis k
    # statusword, position actual, mode display; RPDO k = controlword, IP position.
    state.feed(frame(0x181, struct.pack("<Hib", 0x1237, -123456, 7)), 1.0)
    state.feed(frame(0x281, struct.pack("<Hib", 0x0218, 99, 7)), 1.0)
    state.feed(frame(0x201, struct.pack("<Hi", 0x000F, -123000)), 1.0)
    axes = state.nodes[1].axes()
    assert (axes[0].state, axes[0].position, axes[0].mode_name, axes[0].controlword) == (
        "operation enabled", -123456, "IP", 0x000F)
    assert axes[0].following_error is None  # neither 0x60F4 nor 0x6062 seen
    assert (axes[1].state, axes[1].position) == ("fault", 99)
    assert axes[2].statusword is None


def test_remap_seen_on_the_bus_is_followed() -> None:
    state = drive_bus()
    node = state.nodes[11]
    assert node.kind == "elmo"
    # Elmo default TPDO1: statusword only.
    state.feed(frame(0x18B, struct.pack("<H", 0x0250)), 0.5)
    assert node.axis(1).state == "switch on disabled"
    # The Maestro remaps TPDO1: statusword, position actual, following error.
    remap(state, 11, True, 1, [0x60410010, 0x60640020, 0x60F40020], 0x18B, 1.0)
    assert [(f.index, f.bit_length) for f in state.layout(0x18B) or []] == [
        (0x6041, 16), (0x6064, 32), (0x60F4, 32)]
    state.feed(frame(0x18B, struct.pack("<Hii", 0x0237, 4000, -7)), 1.1)
    axis = node.axis(1)
    assert (axis.state, axis.position, axis.following_error) == ("operation enabled", 4000, -7)


def test_remap_onto_a_new_cob_id_and_pdo_number() -> None:
    state = drive_bus()
    assert state.layout(0x1A1) is None
    remap(state, 12, True, 4, [0x60620020, 0x60640020], 0x1A1, 1.0)  # TPDO4, off its default
    state.feed(frame(0x1A1, struct.pack("<ii", 1010, 1000)), 1.1)
    axis = state.nodes[12].axis(1)
    assert axis.position == 1000
    assert axis.following_error == 10  # demand − actual when 0x60F4 is not mapped
    # The layout is a LayoutProvider for the stream decoder (logs, recorders).
    decoded = FrameDecoder(state.layout).decode(frame(0x1A1, struct.pack("<ii", 1, 2)))
    assert "Position actual value" in decoded.summary


def test_unconfirmed_or_aborted_downloads_are_not_believed() -> None:
    state = drive_bus()
    sdo_download(state, 11, 0x1A00, 0, 0, 1, 1.0, confirm=False)
    state.feed(frame(0x58B, struct.pack("<BHBI", 0x80, 0x1A00, 0, 0x06040043)), 1.0)
    assert state.layout(0x18B) is not None  # still the default mapping
    sdo_download(state, 11, 0x1A00, 0, 0, 1, 1.0, confirm=False)
    assert state.layout(0x18B) is not None


def test_uploads_of_the_mapping_count_too() -> None:
    state = drive_bus()
    # The device runs a saved mapping the EDS does not know; the master reads it back.
    sdo_upload(state, 13, 0x1A00, 0, 2, 1, 1.0)
    sdo_upload(state, 13, 0x1A00, 2, 0x60640020, 4, 1.0)
    state.feed(frame(0x18D, struct.pack("<Hi", 0x0233, -5)), 1.1)
    axis = state.nodes[13].axis(1)
    assert (axis.state, axis.position) == ("switched on", -5)


def test_boot_up_restores_eds_defaults_unless_saved() -> None:
    state = drive_bus()
    remap(state, 11, True, 1, [0x60640020], 0x18B, 1.0)
    remap(state, 12, True, 1, [0x60640020], 0x18C, 1.0)
    sdo_download(state, 12, 0x1010, 1, 0x65766173, 4, 1.1)  # "save"
    state.feed(heartbeat(11, 0), 2.0)
    state.feed(heartbeat(12, 0), 2.0)
    assert [f.index for f in state.layout(0x18B) or []] == [0x6041]
    assert [f.index for f in state.layout(0x18C) or []] == [0x6064]
    assert state.nodes[11].axis(1).statusword is None  # values are unknown after a reboot


def test_statusword_polled_by_sdo_updates_the_axis() -> None:
    state = drive_bus()
    sdo_upload(state, 14, 0x6041, 0, 0x0231, 2, 1.0)
    sdo_download(state, 14, 0x6040, 0, 0x0007, 2, 1.0)
    axis = state.nodes[14].axis(1)
    assert (axis.state, axis.controlword_name) == ("ready to switch on", "switch on")


def test_kind_recognised_from_identity_without_topology() -> None:
    state = LiveBusState()
    state.feed(frame(0x18B, struct.pack("<H", 0x0237)), 0.9)
    assert state.unmapped_pdos == 1
    sdo_upload(state, 11, 0x1000, 0, 0x00020192, 4, 1.0)
    node = state.nodes[11]
    assert (node.kind, node.kind_guessed) == ("elmo", True)
    state.feed(frame(0x18B, struct.pack("<H", 0x0237)), 1.1)
    assert node.axis(1).state == "operation enabled"
    sdo_upload(state, 20, 0x1018, 2, 0x46540006, 4, 1.2)
    assert state.nodes[20].kind == "ft-sensor"


def test_axes_of_unknown_nodes_come_from_what_is_seen() -> None:
    state = LiveBusState()
    remap(state, 9, True, 2, [0x68410010, 0x68640020], 0x289, 1.0)  # axis 2 objects
    state.feed(frame(0x289, struct.pack("<Hi", 0x0237, 77)), 1.1)
    axes = state.nodes[9].axes()
    assert [(a.axis, a.state, a.position) for a in axes] == [(2, "operation enabled", 77)]


# -- F/T sensors -------------------------------------------------------------------------------


def test_ft_tpdos_in_newtons() -> None:
    state = host()
    state.feed(frame(0x194, struct.pack("<ii", 12_345, -20_000)), 1.0)
    state.feed(frame(0x294, struct.pack("<ii", 5_000_000, 10_000)), 1.0)
    state.feed(frame(0x394, struct.pack("<ii", -2_500, 0)), 1.0)
    state.feed(frame(0x494, struct.pack("<II", (1 << 31) | (1 << 30), 42)), 1.0)
    ft = state.nodes[20].ft()
    assert ft is not None
    assert ft.forces == pytest.approx((1.2345, -2.0, 500.0))
    assert ft.torques == pytest.approx((1.0, -0.25, 0.0))
    assert (ft.counter, ft.flags) == (42, ("error", "range"))
    assert state.nodes[21].ft() is not None and state.nodes[21].ft().counter is None  # type: ignore[union-attr]
    assert state.nodes[1].ft() is None


def test_ft_calibration_read_by_sdo_rescales() -> None:
    state = host()
    sdo_upload(state, 21, 0x2021, 0x37, 1000, 4, 1.0)
    state.feed(frame(0x195, struct.pack("<ii", 1000, 0)), 1.0)
    ft = state.nodes[21].ft()
    assert ft is not None and ft.forces[0] == pytest.approx(1.0)


# -- EMCY, SYNC, load --------------------------------------------------------------------------


def test_last_emcys_are_kept_and_decoded() -> None:
    state = LiveBusState(TOPOLOGY, emcy_history=3)
    state.feed(emcy(1, 0xFF02, 0x80, 0x8A), 1.0)
    for k in range(4):
        state.feed(emcy(20, 0x5000 + k), 2.0 + k)
    assert [e.code for e in state.emcys] == [0x5001, 0x5002, 0x5003]
    state.feed(emcy(11, 0x8611, 0x20), 9.0)
    last = state.emcys[-1]
    assert (last.node, last.name, last.register, last.t) == ("joint1", "following error", 0x20,
                                                              9.0)
    assert state.nodes[1].emcy_code == 0xFF02
    state.feed(emcy(1, 0x0000, 0x00), 10.0)
    assert state.nodes[1].emcy_code is None


def test_sync_count_and_period() -> None:
    state = host()
    for k in range(11):
        state.feed(frame(0x080), 0.05 * k)
    assert state.sync.count == 11
    assert state.sync.period == pytest.approx(0.05)
    state.feed(frame(0x080, [7]), 0.6)
    assert state.sync.counter == 7


def test_bus_load_over_the_last_second() -> None:
    state = LiveBusState(bitrate=125_000)
    frames = [frame(0x181, bytes(range(8))) for _ in range(100)]
    for k, msg in enumerate(frames):
        state.feed(msg, 10.0 + 0.005 * k)  # 100 frames within 0.5 s
    bits = sum(frame_bits(m) for m in frames)
    load = state.load()
    assert load.frames == 100
    assert load.percent == pytest.approx(100.0 * bits / 125_000)
    assert load.frames_per_s == pytest.approx(100.0)
    assert state.load(now=12.0).frames == 0  # the window moves on with the clock


def test_error_and_odd_frames_do_not_break_the_state() -> None:
    state = host()
    state.feed(frame(0x000, [], is_error_frame=True), 1.0)
    state.feed(frame(0x701, [1, 2]), 1.0)  # malformed heartbeat
    state.feed(frame(0x081, [1]), 1.0)  # malformed EMCY
    state.feed(frame(0x123456, [1], is_extended_id=True), 1.0)
    state.feed(frame(0x181, b""), 1.0)  # a PDO shorter than its mapping
    state.feed(frame(0x581, [0x80, 0, 0, 0, 0, 0, 0, 0]), 1.0)  # abort without request
    assert state.error_frames == 1
    assert state.frames_total == 6
