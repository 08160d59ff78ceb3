"""The run configuration of `sra-controller run` (YAML): load, validate, hand out SI numbers.

One file says everything the controller process needs before the first frame: the bus, the
nodes it expects (id, identity, EDS), which Maestro axis drives which joint, the arm model,
the control law and its parameters, F/T processing, limits, docking, delays and time-outs.
A bad file fails here, once, with the file, the dotted key and what was expected (the style
of `controller.arm_model`), never as a wrong force later. Every unit is SI: m, rad, s, kg,
N, N·m (the paper's N-mm-s numbers are converted in the file's comments, SPEC §3).

Paths (the arm file, the EDS files) are resolved relative to the configuration file, so the
packaged default points at the EDS files that ship with `drives/` and `sensor/` in the same
distribution instead of keeping twins of them: the controller reads those files, it never
imports those packages (DESIGN.md). Format: docs/control.md.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.arm_model import JOINT_COUNT, ArmModel, ArmModelError, parse_arm_model
from controller.eds_check import eds_problem
from controller.yaml_reader import YamlSyntaxError, parse_yaml

DEFAULT_CONFIG_FILE = "controller_sra7.yaml"
AXIS_COUNT = 6  # Cartesian axes x, y, z, rx, ry, rz of the tool frame
LAWS = ("paper", "improved")
NODE_KINDS = ("maestro", "ft_sensor")
# What the F/T sensor reports: the wrench the arm applies to the end effector through it
# (minus the environment's), or the environment's wrench on the end effector.
READINGS = ("arm_on_effector", "environment_on_effector")
ORTHONORMAL_TOL = 1e-9
MAESTRO_AXES = 4  # axes per Maestro (SPEC §5: objects at 0x6000 + (k−1)·0x800, k = 1..4)
# Position counts per joint revolution when an axis does not say: a 4096-count motor
# encoder behind the 16000:1 two-stage reduction of the emulated Elmo axes (docs/control.md).
DEFAULT_COUNTS_PER_REV = 4096 * 16000
REBOOT_REACTIONS = ("abort", "reconfigure")
U32_MAX = 2**32 - 1

_MISSING: Any = object()


class ConfigError(ValueError):
    """A bad configuration: the message names the file, the key and what was expected."""


_DOTTED_KEY = re.compile(r"^[A-Za-z_][\w-]*(?:\.[\w-]+|\[\d+\])*$")


def error_location(message: str, source: str) -> tuple[str, str]:
    """(dotted key, problem) of a ConfigError message of the file named `source`: the key is
    "" for a problem of the file or its top level (`check-config --json`, for callers that
    map the key onto their own files, e.g. a scenario's `controller.overrides`)."""
    rest = message[len(source) + 2:] if message.startswith(f"{source}: ") else message
    key, sep, problem = rest.partition(": ")
    if sep and _DOTTED_KEY.match(key):
        return key, problem
    return "", rest


# --- the configuration -----------------------------------------------------------------


@dataclass(frozen=True)
class BusConfig:
    """python-can's own three settings; None leaves it to python-can (can.conf, CAN_*)."""

    interface: str | None
    channel: str | int | None
    bitrate: int | None


@dataclass(frozen=True)
class SyncConfig:
    period: float  # s: the host SYNC period, which is the control period T
    producer: str  # the node expected to produce SYNC


@dataclass(frozen=True)
class NodeConfig:
    """One node the controller expects on its bus, and how to recognise it."""

    name: str
    kind: str  # one of NODE_KINDS
    node_id: int
    vendor_id: int  # 0x1018:1
    product_code: int  # 0x1018:2
    eds: Path  # resolved, exists


@dataclass(frozen=True)
class AxisMapping:
    """Joint `joint` (1–7) is axis `axis` (1–4) of Maestro `node`."""

    joint: int
    node: str
    axis: int
    counts_per_rev: int = DEFAULT_COUNTS_PER_REV  # position counts per joint revolution

    @property
    def object_offset(self) -> int:
        """The CiA 402 object offset of this axis in the Maestro: (axis − 1)·0x800."""
        return (self.axis - 1) * 0x800

    def to_counts(self, angle: float) -> int:
        """Joint angle (rad) → the axis's position counts (rounded to the nearest count)."""
        return round(angle * self.counts_per_rev / (2.0 * math.pi))

    def to_angle(self, counts: int) -> float:
        """The axis's position counts → joint angle (rad)."""
        return counts * 2.0 * math.pi / self.counts_per_rev


@dataclass(frozen=True)
class ImpedanceParameters:
    """Target impedance per tool-frame axis x, y, z (kg, N·s/m, N/m), rx, ry, rz (kg·m², …)."""

    mass: tuple[float, ...]
    damping: tuple[float, ...]
    stiffness: tuple[float, ...]

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array(self.mass), np.array(self.damping), np.array(self.stiffness)


@dataclass(frozen=True)
class ImprovedParameters:
    """The `improved` law's switches and numbers (SPEC §4, end; docs/control.md)."""

    feed_forward: bool  # lead the reel to the seat band, crawl through it (control.md)
    seat_limit: bool  # never command travel past the seat band's far end
    latch_switch: bool  # on latch: hold the pose reached and switch to `latched_impedance`
    latched_impedance: ImpedanceParameters
    smith_predictor: bool
    environment_stiffness: tuple[float, ...]  # k̂ per axis (N/m, N·m/rad), Smith model
    approach_speed: float = 0.1  # m/s: the feed-forward's speed short of the seat band
    crawl_speed: float | None = None  # m/s inside the seat band; None: derived (control.md)


@dataclass(frozen=True)
class ControlConfig:
    law: str  # one of LAWS
    force_reference: tuple[float, ...]  # F_ref per axis (N, N·m)
    impedance: ImpedanceParameters
    improved: ImprovedParameters


@dataclass(frozen=True)
class FtConfig:
    sensor: str  # the node whose wrench the control uses
    bias_samples: int  # N unloaded samples averaged into the zero drift F_b
    stale_cycles: int  # this many consecutive unusable samples trip the supervisor
    contact_side: int  # −1: SPEC's T(L) (contact on the sensor's −z side); +1 the mirror
    sensor_axes: tuple[tuple[float, ...], ...]  # R_TS (3×3): v_tool = R_TS·v_sensor
    reading: str  # one of READINGS: whose wrench the sensor reports


@dataclass(frozen=True)
class LimitsConfig:
    contact_force: float  # N, |F| of the contact force
    contact_torque: float  # N·m, |M| of the contact moment
    joint_rate: tuple[float, ...]  # rad/s per joint
    joint_step: tuple[float, ...]  # rad per cycle per joint
    following_error: float  # rad


@dataclass(frozen=True)
class CaptureConfig:
    force: float  # N: |F_z| at or above this for `cycles` cycles is the capture
    cycles: int
    timeout: float  # s in the capture state before the sequence aborts


@dataclass(frozen=True)
class LatchConfig:
    travel_tolerance: float  # m: the seat band's margin beyond docking.seat_tolerance ...
    push_force: float  # N: ... the pull-in inside the band and the seat pushing F_z ≤ −this ...
    cycles: int  # ... for this many consecutive cycles is the latch
    timeout: float  # s in the tighten state before the sequence aborts


@dataclass(frozen=True)
class DockingConfig:
    pre_dock_joints: tuple[float, ...]  # rad: the approach goal
    approach_rate_scale: float  # fraction of limits.joint_rate the approach uses
    approach_tolerance: float  # rad: measured joints this close to the goal end the approach
    lever_arm_initial: float  # L0, m: sensor to contact point at the start of tightening
    tighten_speed: float  # v, m/s
    seat_travel: float  # m: nominal pull-in from capture to seated (nominal geometry)
    tighten_delay: float  # s from the capture event to the start of the pull-in
    capture: CaptureConfig
    latch: LatchConfig
    settle_time: float  # s from latch to done
    seat_tolerance: float = 0.01  # m: the true seat lies within ± this of seat_travel
    tighten_speed_tolerance: float = 0.25  # fraction: the true speed is v·(1 ± this)

    @property
    def seat_band(self) -> tuple[float, float]:
        """The pull-in travels (m) where the seat may be: seat_travel ± (tolerance + margin)."""
        half = self.seat_tolerance + self.latch.travel_tolerance
        return self.seat_travel - half, self.seat_travel + half

    @property
    def lever_arm_seated(self) -> float:
        """L once fully pulled in: L0 − seat travel."""
        return self.lever_arm_initial - self.seat_travel


@dataclass(frozen=True)
class DelaysConfig:
    communication: float  # s: the estimated command-to-motion delay (the Maestro queue)
    communication_tolerance: float = 1.0  # s: the true delay lies within ± this of it

    @property
    def communication_max(self) -> float:
        return self.communication + self.communication_tolerance


@dataclass(frozen=True)
class TimeoutsConfig:
    boot: float  # s per node, boot-up to configured
    sync_loss: float  # s of wall clock without a SYNC
    heartbeat: float  # s without a node's heartbeat (consumer time)
    heartbeat_period: float  # s: the master's own heartbeat and the nodes' producer time
    pdo: float = 0.02  # s of wall clock after a SYNC to wait for that cycle's TPDOs


@dataclass(frozen=True)
class WatchConfig:
    on_reboot: str = "abort"  # one of REBOOT_REACTIONS: a node rebooted mid-run


@dataclass(frozen=True)
class ControllerConfig:
    """Everything `sra-controller run` needs before the first frame, in SI units."""

    name: str
    source_file: str
    bus: BusConfig
    sync: SyncConfig
    nodes: tuple[NodeConfig, ...]
    axes: tuple[AxisMapping, ...]  # ordered by joint 1–7
    arm_file: Path
    arm: ArmModel
    control: ControlConfig
    ft: FtConfig
    limits: LimitsConfig
    docking: DockingConfig
    delays: DelaysConfig
    timeouts: TimeoutsConfig
    watch: WatchConfig = WatchConfig()

    @property
    def period(self) -> float:
        """The control period T (s) = the SYNC period."""
        return self.sync.period

    def node(self, name: str) -> NodeConfig:
        for node in self.nodes:
            if node.name == name:
                return node
        raise KeyError(name)

    def nodes_of_kind(self, kind: str) -> tuple[NodeConfig, ...]:
        return tuple(node for node in self.nodes if node.kind == kind)

    def joints_of(self, node: str) -> tuple[AxisMapping, ...]:
        """The axes a Maestro drives, in axis order."""
        return tuple(sorted((a for a in self.axes if a.node == node), key=lambda a: a.axis))


# --- validation helpers ------------------------------------------------------------------


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
    return value


def _known(mapping: Mapping[str, Any], known: Sequence[str], where: str) -> None:
    unknown = sorted(str(k) for k in set(mapping) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown} (known: {', '.join(known)})")


def _get(mapping: Mapping[str, Any], key: str, where: str, default: Any = _MISSING) -> Any:
    if key in mapping:
        return mapping[key]
    if default is _MISSING:
        raise ConfigError(f"{where}: missing key {key!r}")
    return default


def _section(
    mapping: Mapping[str, Any], key: str, where: str, known: Sequence[str]
) -> tuple[Mapping[str, Any], str]:
    child_where = _key(where, key)
    child = _mapping(_get(mapping, key, where.rstrip(": ")), child_where)
    _known(child, known, child_where)
    return child, child_where


def _key(where: str, key: str) -> str:
    return f"{where}{key}" if where.endswith(": ") else f"{where}.{key}"


def _looks_numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _check_number(
    value: Any,
    where: str,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    exclusive_minimum: bool = False,
) -> float:
    bound = ""
    if minimum is not None:
        bound = f" {'>' if exclusive_minimum else '>='} {minimum:g}"
    if maximum is not None:
        bound += f"{' and' if bound else ''} <= {maximum:g}"
    expected = f"a finite number{bound}"
    if isinstance(value, bool) or not isinstance(value, int | float):
        hint = ""
        if isinstance(value, str) and _looks_numeric(value):
            hint = " (YAML 1.1 reads an exponent without a sign as text: write 8.0e+4)"
        raise ConfigError(f"{where}: expected {expected}, got {value!r}{hint}")
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(f"{where}: expected {expected}, got {value!r}")
    if minimum is not None and (number < minimum or (exclusive_minimum and number == minimum)):
        raise ConfigError(f"{where}: expected {expected}, got {value!r}")
    if maximum is not None and number > maximum:
        raise ConfigError(f"{where}: expected {expected}, got {value!r}")
    return number


def _number(mapping: Mapping[str, Any], key: str, where: str, **bounds: Any) -> float:
    default = bounds.pop("default", _MISSING)
    return _check_number(_get(mapping, key, where, default), _key(where, key), **bounds)


def _positive(mapping: Mapping[str, Any], key: str, where: str) -> float:
    return _number(mapping, key, where, minimum=0.0, exclusive_minimum=True)


def _integer(
    mapping: Mapping[str, Any],
    key: str,
    where: str,
    minimum: int,
    maximum: int,
    default: Any = _MISSING,
) -> int:
    value = _get(mapping, key, where, default)
    here = _key(where, key)
    if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value <= maximum:
        raise ConfigError(f"{here}: expected an integer in {minimum}..{maximum}, got {value!r}")
    return value


def _boolean(mapping: Mapping[str, Any], key: str, where: str, default: Any = _MISSING) -> bool:
    value = _get(mapping, key, where, default)
    if not isinstance(value, bool):
        raise ConfigError(f"{_key(where, key)}: expected true or false, got {value!r}")
    return value


def _name(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where}: expected a non-empty string, got {value!r}")
    return value


def _vector(
    value: Any,
    where: str,
    count: int,
    *,
    minimum: float | None = None,
    broadcast: bool = False,
    exclusive_minimum: bool = False,
) -> tuple[float, ...]:
    """`count` finite numbers; with `broadcast` one number stands for all of them."""
    if broadcast and not isinstance(value, list):
        number = _check_number(value, where, minimum=minimum, exclusive_minimum=exclusive_minimum)
        return (number,) * count
    if not isinstance(value, list) or len(value) != count:
        one = " (or one number)" if broadcast else ""
        raise ConfigError(f"{where}: expected a list of {count} numbers{one}, got {value!r}")
    return tuple(
        _check_number(v, f"{where}[{i}]", minimum=minimum, exclusive_minimum=exclusive_minimum)
        for i, v in enumerate(value)
    )


def _choice(mapping: Mapping[str, Any], key: str, where: str, choices: Sequence[str]) -> str:
    value = _get(mapping, key, where)
    if value not in choices:
        raise ConfigError(
            f"{_key(where, key)}: expected one of {', '.join(choices)}, got {value!r}"
        )
    return value


def _rotation(value: Any, where: str) -> tuple[tuple[float, ...], ...]:
    """A 3×3 rotation matrix (list of 3 rows): orthonormal, determinant +1."""
    if not isinstance(value, list) or len(value) != 3:
        raise ConfigError(f"{where}: expected a 3×3 rotation matrix (3 rows), got {value!r}")
    rows = tuple(_vector(row, f"{where}[{i}]", 3) for i, row in enumerate(value))
    matrix = np.array(rows)
    if not np.allclose(matrix @ matrix.T, np.eye(3), atol=ORTHONORMAL_TOL, rtol=0.0):
        raise ConfigError(f"{where}: expected an orthonormal matrix, got {value!r}")
    if np.linalg.det(matrix) < 0.0:
        raise ConfigError(f"{where}: expected a rotation (determinant +1), got a reflection")
    return rows


def _path(value: Any, where: str, base: Path) -> Path:
    text = _name(value, where)
    path = Path(text)
    resolved = (path if path.is_absolute() else base / path).resolve()
    if not resolved.is_file():
        raise ConfigError(
            f"{where}: file not found: {resolved} (relative paths are resolved "
            f"against the configuration file's folder {base})"
        )
    return resolved


def _eds(value: Any, where: str, base: Path) -> Path:
    """An EDS file canopen reads, with the CiA 301 mandatory objects (controller/eds_check.py)."""
    path = _path(value, where, base)
    problem = eds_problem(path)
    if problem is not None:
        raise ConfigError(f"{where}: {path}: {problem}")
    return path


# --- the sections ------------------------------------------------------------------------


def _parse_bus(top: Mapping[str, Any], source: str) -> BusConfig:
    bus, where = _section(top, "bus", f"{source}: ", ("interface", "channel", "bitrate"))
    interface = _get(bus, "interface", where, None)
    if interface is not None:
        interface = _name(interface, f"{where}.interface")
    channel = _get(bus, "channel", where, None)
    if channel is not None and (
        isinstance(channel, bool) or not isinstance(channel, str | int) or channel == ""
    ):
        raise ConfigError(
            f"{where}.channel: expected a string, an integer or null, got {channel!r}"
        )
    bitrate = _get(bus, "bitrate", where, None)
    if bitrate is not None:
        bitrate = _integer(bus, "bitrate", where, 1, 1_000_000)
    return BusConfig(interface=interface, channel=channel, bitrate=bitrate)


def _parse_nodes(top: Mapping[str, Any], source: str, base: Path) -> tuple[NodeConfig, ...]:
    eds_where = f"{source}: eds"
    eds_map = _mapping(_get(top, "eds", source), eds_where)
    eds_paths = {str(k): _eds(v, f"{eds_where}.{k}", base) for k, v in eds_map.items()}
    raw = _mapping(_get(top, "nodes", source), f"{source}: nodes")
    if not raw:
        raise ConfigError(f"{source}: nodes: expected at least one node")
    nodes: list[NodeConfig] = []
    seen_ids: dict[int, str] = {}
    known = ("node_id", "kind", "eds", "vendor_id", "product_code")
    for name, raw_node in raw.items():
        where = f"{source}: nodes.{name}"
        node = _mapping(raw_node, where)
        _known(node, known, where)
        kind = _get(node, "kind", where)
        if kind not in NODE_KINDS:
            raise ConfigError(
                f"{where}.kind: expected one of {', '.join(NODE_KINDS)}, got {kind!r}"
            )
        node_id = _integer(node, "node_id", where, 1, 127)
        if node_id in seen_ids:
            raise ConfigError(f"{where}.node_id: {node_id} is already nodes.{seen_ids[node_id]}")
        seen_ids[node_id] = str(name)
        eds_key = _get(node, "eds", where)
        if eds_key not in eds_paths:
            raise ConfigError(
                f"{where}.eds: expected a key of eds "
                f"({', '.join(eds_paths) or 'none defined'}), got {eds_key!r}"
            )
        nodes.append(
            NodeConfig(
                name=str(name),
                kind=kind,
                node_id=node_id,
                vendor_id=_integer(node, "vendor_id", where, 0, U32_MAX),
                product_code=_integer(node, "product_code", where, 0, U32_MAX),
                eds=eds_paths[eds_key],
            )
        )
    return tuple(nodes)


def _parse_axes(
    top: Mapping[str, Any], source: str, nodes: Mapping[str, NodeConfig]
) -> tuple[AxisMapping, ...]:
    raw = _get(top, "axes", source)
    if not isinstance(raw, list) or len(raw) != JOINT_COUNT:
        got = len(raw) if isinstance(raw, list) else type(raw).__name__
        raise ConfigError(f"{source}: axes: expected a list of {JOINT_COUNT} joints, got {got}")
    by_joint: dict[int, AxisMapping] = {}
    used: dict[tuple[str, int], int] = {}
    for i, raw_axis in enumerate(raw):
        where = f"{source}: axes[{i}]"
        axis = _mapping(raw_axis, where)
        _known(axis, ("joint", "node", "axis", "counts_per_rev"), where)
        joint = _integer(axis, "joint", where, 1, JOINT_COUNT)
        if joint in by_joint:
            raise ConfigError(f"{where}.joint: joint {joint} is mapped twice")
        node = _get(axis, "node", where)
        if node not in nodes or nodes[node].kind != "maestro":
            maestros = ", ".join(n for n, c in nodes.items() if c.kind == "maestro")
            raise ConfigError(f"{where}.node: expected a maestro node ({maestros}), got {node!r}")
        number = _integer(axis, "axis", where, 1, MAESTRO_AXES)
        if (node, number) in used:
            raise ConfigError(
                f"{where}.axis: axis {number} of {node} already drives joint {used[(node, number)]}"
            )
        used[(node, number)] = joint
        counts = _integer(axis, "counts_per_rev", where, 1, U32_MAX, DEFAULT_COUNTS_PER_REV)
        by_joint[joint] = AxisMapping(joint=joint, node=node, axis=number, counts_per_rev=counts)
    return tuple(by_joint[j] for j in range(1, JOINT_COUNT + 1))


def _parse_impedance(raw: Any, where: str) -> ImpedanceParameters:
    section = _mapping(raw, where)
    _known(section, ("mass", "damping", "stiffness"), where)
    mass = _vector(
        _get(section, "mass", where),
        f"{where}.mass",
        AXIS_COUNT,
        minimum=0.0,
        exclusive_minimum=True,
    )
    damping = _vector(
        _get(section, "damping", where),
        f"{where}.damping",
        AXIS_COUNT,
        minimum=0.0,
        exclusive_minimum=True,
    )
    stiffness = _vector(
        _get(section, "stiffness", where), f"{where}.stiffness", AXIS_COUNT, minimum=0.0
    )
    return ImpedanceParameters(mass=mass, damping=damping, stiffness=stiffness)


def _parse_control(top: Mapping[str, Any], source: str) -> ControlConfig:
    control, where = _section(
        top, "control", f"{source}: ", ("law", "force_reference", "impedance", "improved")
    )
    law = _get(control, "law", where)
    if law not in LAWS:
        raise ConfigError(f"{where}.law: expected one of {', '.join(LAWS)}, got {law!r}")
    force_reference = _vector(
        _get(control, "force_reference", where, [0.0] * AXIS_COUNT),
        f"{where}.force_reference",
        AXIS_COUNT,
    )
    impedance = _parse_impedance(_get(control, "impedance", where), f"{where}.impedance")
    improved, iwhere = _section(
        control,
        "improved",
        where,
        (
            "feed_forward",
            "seat_limit",
            "latch_switch",
            "latched_impedance",
            "smith_predictor",
            "environment_stiffness",
            "approach_speed",
            "crawl_speed",
        ),
    )
    crawl = _get(improved, "crawl_speed", iwhere, None)
    return ControlConfig(
        law=law,
        force_reference=force_reference,
        impedance=impedance,
        improved=ImprovedParameters(
            feed_forward=_boolean(improved, "feed_forward", iwhere),
            seat_limit=_boolean(improved, "seat_limit", iwhere),
            latch_switch=_boolean(improved, "latch_switch", iwhere),
            latched_impedance=_parse_impedance(
                _get(improved, "latched_impedance", iwhere), f"{iwhere}.latched_impedance"
            ),
            smith_predictor=_boolean(improved, "smith_predictor", iwhere),
            environment_stiffness=_vector(
                _get(improved, "environment_stiffness", iwhere),
                f"{iwhere}.environment_stiffness",
                AXIS_COUNT,
                minimum=0.0,
            ),
            approach_speed=_number(
                improved, "approach_speed", iwhere, minimum=0.0, exclusive_minimum=True,
                default=0.1,
            ),
            crawl_speed=None if crawl is None else _positive(improved, "crawl_speed", iwhere),
        ),
    )


def _parse_limits(
    top: Mapping[str, Any], source: str, arm: ArmModel, period: float
) -> LimitsConfig:
    limits, where = _section(
        top,
        "limits",
        f"{source}: ",
        ("contact_force", "contact_torque", "joint_rate", "joint_step", "following_error"),
    )
    raw_rate = _get(limits, "joint_rate", where, None)
    if raw_rate is None:
        joint_rate = tuple(float(r) for r in arm.max_rate)
    else:
        joint_rate = _vector(
            raw_rate,
            f"{where}.joint_rate",
            JOINT_COUNT,
            minimum=0.0,
            exclusive_minimum=True,
            broadcast=True,
        )
        for j, (rate, arm_rate) in enumerate(zip(joint_rate, arm.max_rate, strict=True)):
            if rate > arm_rate * (1 + 1e-12):
                raise ConfigError(
                    f"{where}.joint_rate[{j}]: expected at most the arm's max_rate "
                    f"{arm_rate:.6g} rad/s ({arm.source_file}), got {rate!r}"
                )
    raw_step = _get(limits, "joint_step", where, None)
    if raw_step is None:
        joint_step = tuple(rate * period for rate in joint_rate)
    else:
        joint_step = _vector(
            raw_step,
            f"{where}.joint_step",
            JOINT_COUNT,
            minimum=0.0,
            exclusive_minimum=True,
            broadcast=True,
        )
    return LimitsConfig(
        contact_force=_positive(limits, "contact_force", where),
        contact_torque=_positive(limits, "contact_torque", where),
        joint_rate=joint_rate,
        joint_step=joint_step,
        following_error=_positive(limits, "following_error", where),
    )


def _parse_docking(top: Mapping[str, Any], source: str, arm: ArmModel) -> DockingConfig:
    docking, where = _section(
        top,
        "docking",
        f"{source}: ",
        (
            "pre_dock_joints",
            "approach_rate_scale",
            "approach_tolerance",
            "lever_arm_initial",
            "tighten_speed",
            "seat_travel",
            "seat_tolerance",
            "tighten_speed_tolerance",
            "tighten_delay",
            "capture",
            "latch",
            "settle_time",
        ),
    )
    pre_dock = _vector(
        _get(docking, "pre_dock_joints", where), f"{where}.pre_dock_joints", JOINT_COUNT
    )
    for j, q in enumerate(pre_dock):
        if not arm.lower_limit[j] <= q <= arm.upper_limit[j]:
            raise ConfigError(
                f"{where}.pre_dock_joints[{j}]: expected a joint angle within the arm's limits "
                f"[{arm.lower_limit[j]:.6g}, {arm.upper_limit[j]:.6g}] rad, got {q!r}"
            )
    lever = _positive(docking, "lever_arm_initial", where)
    seat = _positive(docking, "seat_travel", where)
    if seat > lever:
        raise ConfigError(
            f"{where}.seat_travel: expected at most lever_arm_initial ({lever:g} m:"
            f" the lever arm cannot become negative), got {seat!r}"
        )
    capture, cwhere = _section(docking, "capture", where, ("force", "cycles", "timeout"))
    latch, lwhere = _section(
        docking, "latch", where, ("travel_tolerance", "push_force", "cycles", "timeout")
    )
    return DockingConfig(
        pre_dock_joints=pre_dock,
        approach_rate_scale=_number(
            docking, "approach_rate_scale", where, minimum=0.0, maximum=1.0, exclusive_minimum=True
        ),
        approach_tolerance=_positive(docking, "approach_tolerance", where),
        lever_arm_initial=lever,
        tighten_speed=_positive(docking, "tighten_speed", where),
        seat_travel=seat,
        tighten_delay=_number(docking, "tighten_delay", where, minimum=0.0),
        capture=CaptureConfig(
            force=_positive(capture, "force", cwhere),
            cycles=_integer(capture, "cycles", cwhere, 1, 10_000),
            timeout=_positive(capture, "timeout", cwhere),
        ),
        latch=LatchConfig(
            travel_tolerance=_number(latch, "travel_tolerance", lwhere, minimum=0.0),
            push_force=_positive(latch, "push_force", lwhere),
            cycles=_integer(latch, "cycles", lwhere, 1, 10_000),
            timeout=_positive(latch, "timeout", lwhere),
        ),
        settle_time=_number(docking, "settle_time", where, minimum=0.0),
        seat_tolerance=_number(docking, "seat_tolerance", where, minimum=0.0, default=0.01),
        tighten_speed_tolerance=_number(
            docking, "tighten_speed_tolerance", where, minimum=0.0, maximum=0.9, default=0.25
        ),
    )


TOP_KEYS = (
    "name",
    "source",
    "bus",
    "sync",
    "eds",
    "nodes",
    "axes",
    "arm",
    "control",
    "ft",
    "limits",
    "docking",
    "delays",
    "timeouts",
    "watch",
)


def parse_config(document: Any, source: str, base_dir: str | Path) -> ControllerConfig:
    """Validate a parsed configuration; `source` names it in errors, paths resolve in base_dir."""
    base = Path(base_dir)
    top = _mapping(document, source)
    _known(top, TOP_KEYS, source)
    name = _name(_get(top, "name", source), f"{source}: name")
    bus = _parse_bus(top, source)
    nodes = _parse_nodes(top, source, base)
    by_name = {node.name: node for node in nodes}
    axes = _parse_axes(top, source, by_name)

    sync, swhere = _section(top, "sync", f"{source}: ", ("period", "producer"))
    period = _number(sync, "period", swhere, minimum=0.0, exclusive_minimum=True, maximum=1.0)
    producer = _get(sync, "producer", swhere)
    if producer not in by_name:
        raise ConfigError(
            f"{swhere}.producer: expected a node name ({', '.join(by_name)}), got {producer!r}"
        )

    arm_file = _path(_get(top, "arm", source), f"{source}: arm", base)
    arm = _load_arm(arm_file, source)

    control = _parse_control(top, source)

    ft, fwhere = _section(
        top,
        "ft",
        f"{source}: ",
        ("sensor", "bias_samples", "stale_cycles", "contact_side", "sensor_axes", "reading"),
    )
    sensor = _get(ft, "sensor", fwhere)
    if sensor not in by_name or by_name[sensor].kind != "ft_sensor":
        sensors = ", ".join(n.name for n in nodes if n.kind == "ft_sensor")
        raise ConfigError(
            f"{fwhere}.sensor: expected an ft_sensor node ({sensors}), got {sensor!r}"
        )
    side = _get(ft, "contact_side", fwhere, -1)
    if side not in (-1, 1) or isinstance(side, bool):
        raise ConfigError(f"{fwhere}.contact_side: expected -1 or 1, got {side!r}")
    ft_config = FtConfig(
        sensor=sensor,
        bias_samples=_integer(ft, "bias_samples", fwhere, 1, 100_000),
        stale_cycles=_integer(ft, "stale_cycles", fwhere, 1, 10_000),
        contact_side=side,
        sensor_axes=_rotation(_get(ft, "sensor_axes", fwhere), f"{fwhere}.sensor_axes"),
        reading=_choice(ft, "reading", fwhere, READINGS),
    )

    delays, dwhere = _section(
        top, "delays", f"{source}: ", ("communication", "communication_tolerance")
    )
    timeouts, twhere = _section(
        top,
        "timeouts",
        f"{source}: ",
        ("boot", "sync_loss", "heartbeat", "heartbeat_period", "pdo"),
    )
    timeouts_config = TimeoutsConfig(
        boot=_positive(timeouts, "boot", twhere),
        sync_loss=_positive(timeouts, "sync_loss", twhere),
        heartbeat=_positive(timeouts, "heartbeat", twhere),
        heartbeat_period=_positive(timeouts, "heartbeat_period", twhere),
        pdo=_positive(timeouts, "pdo", twhere) if "pdo" in timeouts else TimeoutsConfig.pdo,
    )
    if timeouts_config.pdo >= period:
        raise ConfigError(
            f"{twhere}.pdo: expected less than sync.period ({period:g} s), "
            f"got {timeouts_config.pdo!r}"
        )
    watch_config = WatchConfig()
    if "watch" in top:
        raw_watch, wwhere = _section(top, "watch", f"{source}: ", ("on_reboot",))
        watch_config = WatchConfig(on_reboot=_choice(raw_watch, "on_reboot", wwhere,
                                                     REBOOT_REACTIONS))
    if timeouts_config.heartbeat <= timeouts_config.heartbeat_period:
        raise ConfigError(
            f"{twhere}.heartbeat: expected more than heartbeat_period "
            f"({timeouts_config.heartbeat_period:g} s), got {timeouts_config.heartbeat!r}"
        )
    if timeouts_config.sync_loss <= period:
        raise ConfigError(
            f"{twhere}.sync_loss: expected more than sync.period ({period:g} s), "
            f"got {timeouts_config.sync_loss!r}"
        )

    return ControllerConfig(
        name=name,
        source_file=source,
        bus=bus,
        sync=SyncConfig(period=period, producer=producer),
        nodes=nodes,
        axes=axes,
        arm_file=arm_file,
        arm=arm,
        control=control,
        ft=ft_config,
        limits=_parse_limits(top, source, arm, period),
        docking=_parse_docking(top, source, arm),
        delays=DelaysConfig(
            communication=_number(delays, "communication", dwhere, minimum=0.0),
            communication_tolerance=_number(
                delays, "communication_tolerance", dwhere, minimum=0.0, default=1.0
            ),
        ),
        timeouts=timeouts_config,
        watch=watch_config,
    )


def _load_arm(path: Path, source: str) -> ArmModel:
    """The arm model the configuration names, its errors prefixed with `source: arm:`."""
    try:
        document = parse_yaml(path.read_text(encoding="utf-8"), str(path))
        return parse_arm_model(document, str(path))
    except OSError as exc:
        raise ConfigError(f"{source}: arm: cannot read {path}: {exc.strerror}") from exc
    except YamlSyntaxError as exc:
        raise ConfigError(f"{source}: arm: {exc}") from None
    except ArmModelError as exc:
        raise ConfigError(f"{source}: arm: {exc}") from exc


def default_config_path() -> Path:
    """The packaged configuration (a real file: its relative paths are resolved from it)."""
    return Path(__file__).resolve().parent / "data" / DEFAULT_CONFIG_FILE


def load_config(path: str | Path | None = None) -> ControllerConfig:
    """Load a configuration file; None loads the packaged default (sra7, the paper's values)."""
    file = default_config_path() if path is None else Path(path)
    source = str(path) if path is not None else f"<packaged {DEFAULT_CONFIG_FILE}>"
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read the configuration: {exc.strerror}") from exc
    try:
        document = parse_yaml(text, source)
    except YamlSyntaxError as exc:
        raise ConfigError(str(exc)) from None
    return parse_config(document, source, file.resolve().parent)
