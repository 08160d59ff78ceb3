"""The run configuration: the packaged defaults in SI, and an error naming the key for each
kind of mistake."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from controller.config import (
    ConfigError,
    ControllerConfig,
    default_config_path,
    load_config,
    parse_config,
)

DEFAULT_PATH = default_config_path()
BASE = DEFAULT_PATH.parent
DOCUMENT = yaml.safe_load(DEFAULT_PATH.read_text(encoding="utf-8"))
ROOT = Path(__file__).resolve().parents[2]


def _parse(document) -> ControllerConfig:
    return parse_config(document, "test.yaml", BASE)


def _set(document, path: str, value):
    """Set a dotted path with [i] indices, e.g. control.impedance.mass[2]."""
    target = document
    parts = path.replace("]", "").replace("[", ".").split(".")
    for part in parts[:-1]:
        target = target[int(part)] if isinstance(target, list) else target[part]
    last = parts[-1]
    if isinstance(target, list):
        target[int(last)] = value
    else:
        target[last] = value


def _delete(document, path: str) -> None:
    target = document
    parts = path.split(".")
    for part in parts[:-1]:
        target = target[part]
    del target[parts[-1]]


def test_packaged_defaults_are_the_papers_values_in_si() -> None:
    config = load_config()
    assert config.period == 0.05
    imp = config.control.impedance
    assert imp.mass[:3] == (100.0, 100.0, 500.0)  # 0.1 and 0.5 N·s²/mm
    assert imp.damping[:3] == (8.0e4,) * 3  # 80 N·s/mm
    assert imp.stiffness[:3] == (1.0e6, 1.0e6, 0.0)  # 1000 N/mm, Z a pure damper
    assert imp.mass[3:] == (25.0,) * 3 and imp.damping[3:] == (2.0e4,) * 3
    assert imp.stiffness[3:] == (2.5e5,) * 3  # the lateral values × (0.5 m)²
    assert config.control.law == "paper"
    assert config.delays.communication == 2.0
    assert config.docking.tighten_speed == 0.004 and config.docking.seat_travel == 0.2
    assert config.docking.lever_arm_seated == pytest.approx(0.5)
    assert config.limits.joint_rate == pytest.approx((math.radians(4.0),) * 7)
    assert config.limits.joint_step == pytest.approx((math.radians(4.0) * 0.05,) * 7)
    assert config.bus.interface == "socketcan" and config.bus.bitrate == 1_000_000
    assert config.arm.name == "sra7"


def test_nodes_identities_eds_and_axis_mapping() -> None:
    config = load_config()
    ids = {n.name: (n.node_id, n.kind, n.vendor_id, n.product_code) for n in config.nodes}
    assert ids == {
        "maestro_a": (1, "maestro", 0x9A, 0x00040001),
        "maestro_b": (2, "maestro", 0x9A, 0x00040001),
        "ft_tool": (20, "ft_sensor", 0x53524148, 0x46540006),
        "ft_base": (21, "ft_sensor", 0x53524148, 0x46540006),
    }
    # The EDS files are the devices' own, found through the config, not copies.
    assert config.node("maestro_a").eds == ROOT / "drives" / "data" / "maestro.eds"
    assert config.node("ft_tool").eds == ROOT / "sensor" / "data" / "ft_sensor.eds"
    # The identities in the config agree with those EDS files.
    for node in config.nodes:
        text = node.eds.read_text(encoding="utf-8", errors="replace")
        assert f"VendorNumber=0x{node.vendor_id:08X}" in text
        assert f"ProductNumber=0x{node.product_code:08X}" in text
    assert [(a.joint, a.node, a.axis) for a in config.axes] == [
        (1, "maestro_a", 1),
        (2, "maestro_a", 2),
        (3, "maestro_a", 3),
        (4, "maestro_a", 4),
        (5, "maestro_b", 1),
        (6, "maestro_b", 2),
        (7, "maestro_b", 3),
    ]
    assert config.axes[5].object_offset == 0x800
    assert [a.joint for a in config.joints_of("maestro_b")] == [5, 6, 7]
    assert config.ft.sensor == "ft_tool" and config.ft.contact_side == -1
    assert config.ft.sensor_axes == ((1, 0, 0), (0, -1, 0), (0, 0, -1))  # Rx(π), docs/plant.md
    assert config.ft.reading == "arm_on_effector"
    with pytest.raises(KeyError):
        config.node("nope")


def test_relative_paths_resolve_against_the_config_file(tmp_path: Path) -> None:
    moved = tmp_path / "run.yaml"
    moved.write_text(DEFAULT_PATH.read_text(encoding="utf-8"), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"run\.yaml: eds\.maestro: file not found"):
        load_config(moved)
    document = copy.deepcopy(DOCUMENT)
    document["eds"] = {k: str((BASE / v).resolve()) for k, v in DOCUMENT["eds"].items()}
    document["arm"] = str(BASE / "arm_sra7.yaml")
    moved.write_text(yaml.safe_dump(document), encoding="utf-8")
    assert load_config(moved).source_file == str(moved)


ERRORS = [
    (lambda d: _delete(d, "control"), "test.yaml: missing key 'control'"),
    (lambda d: _set(d, "colour", "red"), "unknown keys ['colour']"),
    (lambda d: _set(d, "control.law", "pid"), "control.law: expected one of paper, improved"),
    (
        lambda d: _set(d, "control.impedance.mass", [1.0] * 5),
        "control.impedance.mass: expected a list of 6",
    ),
    (lambda d: _set(d, "control.impedance.damping[1]", "8.0e4"), "write 8.0e+4"),
    (
        lambda d: _set(d, "control.impedance.stiffness[0]", -1.0),
        "stiffness[0]: expected a finite number >= 0",
    ),
    (
        lambda d: _set(d, "control.improved.smith_predictor", "yes please"),
        "smith_predictor: expected true or false",
    ),
    (lambda d: _set(d, "nodes.maestro_b.node_id", 1), "nodes.maestro_b.node_id: 1 is already"),
    (lambda d: _set(d, "nodes.maestro_b.node_id", 128), "expected an integer in 1..127"),
    (lambda d: _set(d, "nodes.ft_tool.kind", "camera"), "nodes.ft_tool.kind: expected one of"),
    (lambda d: _set(d, "nodes.ft_tool.eds", "camera"), "nodes.ft_tool.eds: expected a key of"),
    (lambda d: _set(d, "nodes.ft_tool.vendor_id", -5), "vendor_id: expected an integer"),
    (lambda d: _set(d, "eds.maestro", "nowhere.eds"), "eds.maestro: file not found"),
    (lambda d: _set(d, "axes[6].joint", 6), "axes[6].joint: joint 6 is mapped twice"),
    (lambda d: _set(d, "axes[6].node", "ft_tool"), "axes[6].node: expected a maestro node"),
    (lambda d: _set(d, "axes[6].axis", 2), "axes[6].axis: axis 2 of maestro_b already"),
    (lambda d: _set(d, "axes[0].axis", 5), "axes[0].axis: expected an integer in 1..4"),
    (lambda d: d["axes"].pop(), "axes: expected a list of 7 joints, got 6"),
    (lambda d: _set(d, "ft.sensor", "maestro_a"), "ft.sensor: expected an ft_sensor node"),
    (lambda d: _set(d, "ft.contact_side", 0), "ft.contact_side: expected -1 or 1"),
    (lambda d: _set(d, "ft.bias_samples", 0), "ft.bias_samples: expected an integer"),
    (lambda d: _set(d, "ft.reading", "both"), "ft.reading: expected one of arm_on_effector"),
    (
        lambda d: _set(d, "ft.sensor_axes", [[1, 0, 0], [0, 1, 0]]),
        "ft.sensor_axes: expected a 3×3 rotation matrix",
    ),
    (
        lambda d: _set(d, "ft.sensor_axes[1]", [0, 1, 0.1]),
        "ft.sensor_axes: expected an orthonormal matrix",
    ),
    (
        lambda d: _set(d, "ft.sensor_axes[2]", [0, 0, 1]),
        "ft.sensor_axes: expected a rotation (determinant +1)",
    ),
    (lambda d: _set(d, "ft.sensor_axes[0][1]", "x"), "ft.sensor_axes[0][1]: expected a finite"),
    (lambda d: _set(d, "sync.producer", "maestro_c"), "sync.producer: expected a node name"),
    (
        lambda d: _set(d, "limits.joint_rate", 0.1),
        "limits.joint_rate[0]: expected at most the arm's max_rate",
    ),
    (lambda d: _set(d, "limits.joint_step", [0.01] * 3), "limits.joint_step: expected a list of 7"),
    (
        lambda d: _set(d, "docking.pre_dock_joints[3]", 5.0),
        "pre_dock_joints[3]: expected a joint angle within",
    ),
    (
        lambda d: _set(d, "docking.seat_travel", 0.9),
        "docking.seat_travel: expected at most lever_arm_initial",
    ),
    (
        lambda d: _set(d, "docking.approach_rate_scale", 1.5),
        "approach_rate_scale: expected a finite number > 0 and <= 1",
    ),
    (lambda d: _set(d, "docking.capture", 3), "docking.capture: expected a mapping"),
    (
        lambda d: _set(d, "timeouts.heartbeat", 0.05),
        "timeouts.heartbeat: expected more than heartbeat_period",
    ),
    (lambda d: _set(d, "timeouts.sync_loss", 0.01), "timeouts.sync_loss: expected more than"),
    (lambda d: _set(d, "bus.channel", True), "bus.channel: expected a string"),
    (lambda d: _set(d, "bus.bitrate", 2_000_000), "bus.bitrate: expected an integer"),
    (lambda d: _set(d, "arm", "missing_arm.yaml"), "test.yaml: arm: file not found"),
]


@pytest.mark.parametrize(("mutate", "message"), ERRORS)
def test_each_mistake_names_the_key(mutate, message: str) -> None:
    document = copy.deepcopy(DOCUMENT)
    mutate(document)
    with pytest.raises(ConfigError) as error:
        _parse(document)
    assert message in str(error.value)
    assert str(error.value).startswith("test.yaml")


def test_null_bus_settings_are_left_to_python_can() -> None:
    document = copy.deepcopy(DOCUMENT)
    document["bus"] = {"interface": None, "channel": None, "bitrate": None}
    bus = _parse(document).bus
    assert (bus.interface, bus.channel, bus.bitrate) == (None, None, None)


def test_a_bad_arm_file_is_reported_through_the_config(tmp_path: Path) -> None:
    arm = tmp_path / "arm.yaml"
    arm.write_text("name: broken\n", encoding="utf-8")
    document = copy.deepcopy(DOCUMENT)
    document["arm"] = str(arm)
    with pytest.raises(ConfigError, match=r"test\.yaml: arm: .*arm\.yaml: missing key"):
        _parse(document)


def test_unreadable_and_invalid_yaml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "absent.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("bus: [unclosed\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    bad.write_text("- just a list\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_config(bad)


POSITIVE_KEYS = [
    "sync.period",
    "limits.contact_force",
    "limits.contact_torque",
    "limits.following_error",
    "docking.lever_arm_initial",
    "docking.tighten_speed",
    "docking.approach_tolerance",
    "docking.capture.force",
    "docking.capture.timeout",
    "docking.latch.push_force",
    "docking.latch.timeout",
    "timeouts.boot",
    *[f"control.impedance.mass[{i}]" for i in range(6)],
    *[f"control.impedance.damping[{i}]" for i in range(6)],
    *[f"control.improved.latched_impedance.damping[{i}]" for i in range(6)],
]
BAD_POSITIVE = st.one_of(
    st.floats(max_value=0.0),
    st.just(math.inf),
    st.just(-math.inf),
    st.booleans(),
    st.none(),
    st.text(max_size=5),
    st.lists(st.integers(), max_size=2),
)


@given(st.sampled_from(POSITIVE_KEYS), BAD_POSITIVE)
def test_any_bad_value_of_a_positive_number_names_its_key(key: str, value) -> None:
    document = copy.deepcopy(DOCUMENT)
    _set(document, key, value)
    with pytest.raises(ConfigError) as error:
        _parse(document)
    assert f"test.yaml: {key}: expected" in str(error.value)


def test_the_tolerances_the_improved_law_knows() -> None:
    """The nominal set-up and its tolerances (docs/control.md "The improved law
    off-nominal"); a file written before them loads with the same defaults."""
    config = load_config()
    d = config.docking
    assert (d.seat_tolerance, d.tighten_speed_tolerance) == (0.010, 0.25)
    assert d.seat_band == pytest.approx((0.1895, 0.2105))
    assert config.delays.communication_max == pytest.approx(3.0)
    assert config.control.improved.approach_speed == 0.1
    assert config.control.improved.crawl_speed is None
    document = copy.deepcopy(DOCUMENT)
    for key in ("docking.seat_tolerance", "docking.tighten_speed_tolerance",
                "delays.communication_tolerance", "control.improved.approach_speed",
                "control.improved.crawl_speed"):
        _delete(document, key)
    older = _parse(document)
    assert older.docking.seat_band == d.seat_band
    assert older.delays.communication_max == config.delays.communication_max
    assert older.control.improved.approach_speed == 0.1


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("docking.seat_tolerance", -0.001, "docking.seat_tolerance: expected a finite number >= 0"),
        ("docking.tighten_speed_tolerance", 1.5,
         "docking.tighten_speed_tolerance: expected a finite number >= 0 and <= 0.9"),
        ("delays.communication_tolerance", "1", "delays.communication_tolerance: expected"),
        ("control.improved.crawl_speed", 0.0, "control.improved.crawl_speed: expected"),
        ("control.improved.approach_speed", -1.0, "control.improved.approach_speed: expected"),
        ("docking.latch.push_force", 0.0, "docking.latch.push_force: expected"),
    ],
)
def test_bad_tolerances_name_their_key(key: str, value, message: str) -> None:
    document = copy.deepcopy(DOCUMENT)
    _set(document, key, value)
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        _parse(document)
