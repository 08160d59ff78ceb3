"""Scenario files: one YAML file says what a bench run is, what happens in it and how it
is judged.

``load_scenario(path_or_name)`` reads and validates a file (a bare name is a built-in,
``hil/scenario/data/NAME.yaml``) into frozen dataclasses. Every error is a
:class:`ScenarioError` naming the file, the dotted key and what was expected, e.g.
``fig8.yaml: measurements[2].limits.high: expected a number, got 'abc'``; unknown keys and
keys given twice are errors (a typo must not become a silent default).

The schema (defaults in brackets)::

    name: fig8_paper                  # required, [a-z0-9_]+
    description: text                 # [""]
    bench:                            # required
      topology: sra7                  # built-in (hil/data/NAME.yaml) or path [sra7]
      mode: lockstep                  # lockstep | realtime [lockstep]
      plant: fig8_bench               # required: built-in (hil/plant/data/NAME.yaml) or path
      plant_overrides: {}             # keys of the plant file's docking: section
      seed: 0                         # int ≥ 0 [0]
      duration: 130.0                 # required: s of bench time, the longest run (> 0)
      queue_depth: null               # int ≥ 1 overriding the topology's [null]
      reel_interlock: true            # the reel stops at the arm's safe stop [true]
    controller:
      config: default                 # "default" or a path to a controller YAML [default]
      overrides: {}                   # nested mapping deep-merged into the controller YAML
      argv: null                      # list of strings: a program to start instead
    stop: {on: controller_exit}       # controller_exit | duration | event (+ event, after)
                                      # controller_exit: after [1.0] s more without it
    timeline:                         # [[]]
      - at: {time: 30.0}              # or {cycle: 600} or {event: capture, offset: 10.0}
                                      # (times and offsets ≥ 0: an action cannot precede
                                      # the event that schedules it)
        action: fault                 # a name of ACTIONS
        fault: drive_fault            # (action fault) a name of FAULTS
        args: {joint: 3}              # checked against FAULTS / ACTIONS, defaults filled in
    measurements: [...]               # MeasurementSpec mappings (measurements.py)
    expect: {exit: 4, trip: [emcy]}   # the controller's outcome (controller_outcome.py)
                                      # [exit 0 with the docking done; {exit: running}
                                      # when stop.on is duration or event]
    sweep:                            # optional: one run per value
      key: bench.plant_overrides.seat_stiffness
      values: [10000.0, 40000.0]
      figures:                        # [[]] figures of the whole sweep (sweep_figures.py)
        - name: ringing_onset         # the swept value where a measurement crosses a level
          measurement: swing_growth   # a name of measurements
          level: 0.0                  # [0.0]
          unit: N/m
          limits: {low: 5.2e4, high: 7.1e4}

Paths are relative to the scenario file. ``Scenario.expand()`` applies the sweep: each
child is validated again and named ``NAME[key=value]``. Measurement signals are checked
against the series columns, fault arguments against the topology, the plant against the
arm-coupling limit. The controller's own keys are not checked here (hil never imports the
controller): hil/bench/controller_check.py has the controller judge them before any run
(docs/harness.md "Errors at load").
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

from hil.plant.arm_data import load_dh_table
from hil.plant.coupling import check_coupling_limit
from hil.plant.dh_chain import DHChain
from hil.plant.docking import DockingParameters
from hil.plant.reference import DATA_DIR as PLANT_DIR
from hil.plant.reference import load_reference_run
from hil.topology import Topology, TopologyError, load_topology
from hil.yaml_file import read_yaml_file

from . import _check as c
from ._check import FieldError
from .columns import series_columns
from .controller_outcome import Expectation
from .events import EVENT_NAMES
from .measurements import SERIES_KINDS, MeasurementSpec
from .sweep_figures import CrossingSpec

__all__ = [
    "ACTIONS",
    "FAULTS",
    "SCENARIO_DIR",
    "BenchSpec",
    "ControllerSpec",
    "FaultArg",
    "Scenario",
    "ScenarioError",
    "StopSpec",
    "SweepSpec",
    "TimelineEntry",
    "Trigger",
    "builtin_scenarios",
    "load_scenario",
    "parse_scenario",
]

#: The packaged scenarios.
SCENARIO_DIR = Path(__file__).resolve().parent / "data"
#: The packaged topologies (hil/data/NAME.yaml, as hil/topology.py reads them).
#: s of bench time a run goes on after the controller exits, unless ``stop.after`` says.
AFTER_EXIT_S = 1.0
TOPOLOGY_DIR = Path(__file__).resolve().parent.parent / "data"
MODES = ("lockstep", "realtime")
STOP_ON = ("controller_exit", "duration", "event")
_NAME = re.compile(r"^[a-z0-9_]+$")
_BUILTIN = re.compile(r"^[A-Za-z0-9_]+$")


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names file, key and expectation."""


# ====================================================================== registries


@dataclass(frozen=True)
class FaultArg:
    """One argument of a fault: its type, whether it is required, default and range."""

    type: Literal["int", "float", "str"]
    required: bool = True
    default: Any = None
    low: float | None = None
    high: float | None = None
    nullable: bool = False
    low_open: bool = False  # a float that must be > low, not ≥

    def parse(self, value: Any, path: str) -> Any:
        """The checked value."""
        if value is None and self.nullable:
            return None
        if self.type == "int":
            low = None if self.low is None else int(self.low)
            high = None if self.high is None else int(self.high)
            return c.integer(value, path, low=low, high=high)
        if self.type == "float":
            return c.number(value, path, low=self.low, high=self.high, low_open=self.low_open)
        return c.string(value, path)


#: Fault name → its argument keys (the bench maps each fault onto its hooks).
FAULTS: dict[str, dict[str, FaultArg]] = {
    "drive_fault": {"joint": FaultArg("int", low=1),
                    "code": FaultArg("int", required=False, default=0x8611, low=0,
                                     high=0xFFFF)},
    "ft_dropout": {"cycles": FaultArg("int", low=1)},
    "lost_heartbeat": {"node": FaultArg("str")},
    "lost_sync": {"duration": FaultArg("float", low=0.0, low_open=True)},
    "frame_loss": {"probability": FaultArg("float", low=0.0, high=1.0),
                   "duration": FaultArg("float", required=False, default=None, low=0.0,
                                        low_open=True, nullable=True)},
    "node_reboot": {"node": FaultArg("str")},
    "ft_bias_step": {"force": FaultArg("float")},
}

#: Timeline action → the ``args`` keys it allows (``fault``: those of the chosen fault).
ACTIONS: dict[str, frozenset[str]] = {
    "fault": frozenset(key for args in FAULTS.values() for key in args),
    "release": frozenset(),
}


# ====================================================================== dataclasses


def _freeze(value: Any) -> Any:
    """Read-only nested mappings (tuples for lists), so a frozen spec stays frozen."""
    if isinstance(value, Mapping):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    return value


def thaw(value: Any) -> Any:
    """The plain dict/list form of :func:`_freeze` (YAML- and JSON-ready)."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [thaw(v) for v in value]
    return value


@dataclass(frozen=True)
class BenchSpec:
    """The bench: topology, time mode, plant and its overrides, seed, longest duration."""

    plant: str
    duration: float
    topology: str = "sra7"
    mode: Literal["lockstep", "realtime"] = "lockstep"
    plant_overrides: Mapping[str, Any] = field(default_factory=dict, hash=False)
    seed: int = 0
    queue_depth: int | None = None
    reel_interlock: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "plant_overrides", _freeze(self.plant_overrides))


@dataclass(frozen=True)
class ControllerSpec:
    """The program under test: its config (``default`` or a path), overrides, argv."""

    config: str = "default"
    overrides: Mapping[str, Any] = field(default_factory=dict, hash=False)
    argv: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "overrides", _freeze(self.overrides))


@dataclass(frozen=True)
class StopSpec:
    """When the run ends (besides ``bench.duration``, which always stops it)."""

    on: Literal["controller_exit", "duration", "event"] = "controller_exit"
    event: str | None = None
    after: float = 0.0  # s after the event, or (controller_exit) after the exit

    def __post_init__(self) -> None:
        if self.on == "controller_exit" and self.after == 0.0:
            object.__setattr__(self, "after", AFTER_EXIT_S)


@dataclass(frozen=True)
class Trigger:
    """When a timeline action fires: at a time, a cycle, or an event plus an offset."""

    kind: Literal["time", "cycle", "event"]
    time: float = 0.0
    cycle: int = 0
    event: str = ""
    offset: float = 0.0

    def to_mapping(self) -> dict[str, Any]:
        """The YAML form."""
        if self.kind == "time":
            return {"time": self.time}
        if self.kind == "cycle":
            return {"cycle": self.cycle}
        return {"event": self.event, "offset": self.offset}


@dataclass(frozen=True)
class TimelineEntry:
    """One scheduled action; ``args`` checked and completed with defaults."""

    at: Trigger
    action: str
    fault: str | None = None
    args: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "args", _freeze(self.args))

    def to_mapping(self) -> dict[str, Any]:
        """The YAML form."""
        out: dict[str, Any] = {"at": self.at.to_mapping(), "action": self.action}
        if self.fault is not None:
            out["fault"] = self.fault
        out["args"] = thaw(self.args)
        return out


@dataclass(frozen=True)
class SweepSpec:
    """One run per value of a dotted key."""

    key: str
    values: tuple[Any, ...]
    figures: tuple[CrossingSpec, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "values", _freeze(tuple(self.values)))


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (the module docstring gives the schema)."""

    name: str
    bench: BenchSpec
    description: str = ""
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    stop: StopSpec = field(default_factory=StopSpec)
    timeline: tuple[TimelineEntry, ...] = ()
    measurements: tuple[MeasurementSpec, ...] = ()
    sweep: SweepSpec | None = None
    expect: Expectation | None = None  # None: Expectation.default(stop.on)
    source: Path | None = field(default=None, compare=False)
    shown_as: str | None = field(default=None, compare=False, repr=False)

    @property
    def expectation(self) -> Expectation:
        """The controller outcome the run is judged on (the file's, or the default)."""
        return self.expect if self.expect is not None else Expectation.default(self.stop.on)

    # ------------------------------------------------------------------ paths
    @property
    def base_dir(self) -> Path:
        """Where relative paths of the file are resolved."""
        return self.source.parent if self.source is not None else Path.cwd()

    @property
    def label(self) -> str:
        """The file as messages name it (as the user gave it, when loaded from a file)."""
        if self.shown_as is not None:
            return self.shown_as
        return self.source.name if self.source is not None else f"{self.name}.yaml"

    def topology_path(self) -> Path:
        """The topology file (a built-in name resolved to hil/data/)."""
        return _resolve(self.bench.topology, TOPOLOGY_DIR, self.base_dir)

    def plant_path(self) -> Path:
        """The plant reference file (a built-in name resolved to hil/plant/data/)."""
        return _resolve(self.bench.plant, PLANT_DIR, self.base_dir)

    def controller_config_path(self) -> Path | None:
        """The controller YAML, or None for the controller's default."""
        if self.controller.config == "default":
            return None
        return (self.base_dir / self.controller.config).resolve()

    # ------------------------------------------------------------------ forms
    def to_mapping(self) -> dict[str, Any]:
        """The complete YAML form, defaults filled in (for the run record)."""
        bench = self.bench
        out: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "bench": {
                "topology": bench.topology,
                "mode": bench.mode,
                "plant": bench.plant,
                "plant_overrides": thaw(bench.plant_overrides),
                "seed": bench.seed,
                "duration": bench.duration,
                "queue_depth": bench.queue_depth,
                "reel_interlock": bench.reel_interlock,
            },
            "controller": {
                "config": self.controller.config,
                "overrides": thaw(self.controller.overrides),
                "argv": None if self.controller.argv is None else list(self.controller.argv),
            },
            "stop": {"on": self.stop.on},
            "timeline": [entry.to_mapping() for entry in self.timeline],
            "measurements": [m.to_mapping() for m in self.measurements],
            "expect": self.expectation.to_mapping(),
        }
        if self.stop.on == "event":
            out["stop"].update(event=self.stop.event, after=self.stop.after)
        elif self.stop.on == "controller_exit" and self.stop.after != AFTER_EXIT_S:
            out["stop"]["after"] = self.stop.after
        if self.sweep is not None:
            out["sweep"] = {"key": self.sweep.key, "values": thaw(self.sweep.values)}
            if self.sweep.figures:
                out["sweep"]["figures"] = [f.to_mapping() for f in self.sweep.figures]
        return out

    def expand(self) -> list[Scenario]:
        """One scenario per sweep value (itself if there is no sweep), each re-validated."""
        if self.sweep is None:
            return [self]
        base = self.to_mapping()
        del base["sweep"]
        if self.expect is None:
            del base["expect"]  # each child's default follows its own stop
        key = self.sweep.key
        children = []
        for index, value in enumerate(self.sweep.values):
            data = copy.deepcopy(base)
            plain = thaw(value)
            where = f"sweep.values[{index}] ({key} = {plain!r})"
            try:
                _set_dotted(data, key)[key.rsplit(".", 1)[-1]] = plain
                child = _Parser(self.source, self.shown_as).scenario(data)
            except FieldError as exc:
                raise ScenarioError(f"{self.label}: {where}: {exc}") from None
            children.append(dataclasses.replace(child, name=f"{self.name}[{key}={plain}]"))
        return children


def _set_dotted(data: dict[str, Any], key: str) -> dict[str, Any]:
    """The mapping holding the last part of dotted ``key`` (missing mappings created)."""
    parts = key.split(".")
    node = data
    for depth, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, dict):
            raise FieldError("sweep.key", f"{'.'.join(parts[:depth + 1])} is not a mapping; "
                                          f"expected a dotted key into mappings, got {key!r}")
        node = nxt
    return node


def _injectable_drive_codes() -> dict[int, str]:
    """drive_fault codes: 0x8611 (blocked joint) and the drive's injectable faults."""
    from drives.elmo import FAULTS as DRIVE_FAULTS  # the device package (hil may import it)

    return {0x8611: "following error", **{f.code: n for n, f in DRIVE_FAULTS.items()}}


def _check_on_topology(fault: str, args: Mapping[str, Any], path: str,
                       topology: Topology) -> None:
    """Fault arguments the topology bounds: a joint it has, a node it names, a drive code."""
    if fault == "drive_fault":
        joints = len(topology.joints)
        if not 1 <= args["joint"] <= joints:
            raise FieldError(c.join(path, "joint"), f"expected a joint 1..{joints} of topology "
                                                    f"{topology.name}, got {args['joint']}")
        codes = _injectable_drive_codes()
        if args["code"] not in codes:
            known = ", ".join(f"0x{code:04X} {name}" for code, name in codes.items())
            raise FieldError(c.join(path, "code"), f"expected a code the drive can raise "
                                                   f"({known}), got 0x{args['code']:04X}")
    if "node" in args:
        names = [node.name for node in topology.nodes]
        if args["node"] not in names:
            raise FieldError(c.join(path, "node"), f"expected a node of topology "
                                                   f"{topology.name} ({', '.join(names)}), "
                                                   f"got {args['node']!r}")


def _check_coupling(docking: DockingParameters, path: str) -> None:
    """The contact springs a free arm can be stepped with (hil/plant/coupling.py), with
    the arm's DH chain and the drives' joint inertias: refused here, not when the bench
    builds the world."""
    from drives.elmo import default_joint_inertia  # the device package (hil may import it)

    chain = DHChain.from_table(*load_dh_table())
    inertias = [default_joint_inertia()] * chain.joint_count
    try:
        check_coupling_limit(docking, chain.reaches(docking.effector_length), inertias,
                             where=path)
    except ValueError as exc:
        raise FieldError("", str(exc)) from None


def _resolve(value: str, builtin_dir: Path, base_dir: Path) -> Path:
    if _BUILTIN.match(value) and (builtin_dir / f"{value}.yaml").is_file():
        return builtin_dir / f"{value}.yaml"
    return (base_dir / value).resolve()


def _builtins(directory: Path) -> list[str]:
    return sorted(p.stem for p in directory.glob("*.yaml"))


def builtin_scenarios() -> list[str]:
    """Names of the packaged scenarios (``load_scenario(name)`` loads one)."""
    return _builtins(SCENARIO_DIR)


# ====================================================================== loading




def load_scenario(path_or_name: str | Path) -> Scenario:
    """Read and validate a scenario file, or a built-in by name."""
    text_name = str(path_or_name)
    candidate = SCENARIO_DIR / f"{text_name}.yaml"
    if isinstance(path_or_name, str) and _BUILTIN.match(text_name) and candidate.is_file():
        file, label = candidate, candidate.name
    else:
        file, label = Path(path_or_name), text_name
    data = read_yaml_file(
        file, label, ScenarioError,
        missing="expected a scenario file (YAML) or a built-in scenario name "
        f"({', '.join(builtin_scenarios()) or 'none'})",
        directory="expected a scenario file",
    )
    return parse_scenario(data, source=file.resolve(), label=label)


def parse_scenario(data: Any, *, source: Path | None = None,
                   label: str | None = None) -> Scenario:
    """Validate already-parsed YAML (a mapping); relative paths resolve next to ``source``."""
    shown = label or (source.name if source is not None else "<scenario>")
    if not isinstance(data, Mapping):
        raise ScenarioError(f"{shown}: expected a mapping at the top level, got "
                            f"{type(data).__name__}")
    try:
        scenario = _Parser(source, shown).scenario(data)
    except FieldError as exc:
        raise ScenarioError(f"{shown}: {exc}") from None
    scenario.expand()  # a sweep's values are checked at load time, not at run time
    return scenario


class _Parser:
    """Turns a mapping into a :class:`Scenario`, raising FieldError with dotted keys."""

    def __init__(self, source: Path | None, shown: str | None = None) -> None:
        self.source = source
        self.shown = shown
        self.base_dir = source.parent if source is not None else Path.cwd()

    def scenario(self, data: Mapping[str, Any]) -> Scenario:
        c.known_keys(data, "", ("name", "description", "bench", "controller", "stop",
                                "timeline", "measurements", "sweep", "expect"),
                     ("name", "bench"))
        name = c.string(data["name"], "name")
        if not _NAME.match(name):
            raise FieldError("name", f"expected lower-case letters, digits and _ "
                                     f"([a-z0-9_]+), got {name!r}")
        bench = self.bench(data["bench"])
        topology = self.topology(bench)
        measurements = self.measurements(data.get("measurements", []), topology)
        return Scenario(
            name=name,
            description=c.string(data.get("description", ""), "description", nonempty=False),
            bench=bench,
            controller=self.controller(data.get("controller", {})),
            stop=self.stop(data.get("stop", {"on": "controller_exit"})),
            timeline=tuple(self.entry(item, f"timeline[{i}]", topology)
                           for i, item in enumerate(c.sequence(data.get("timeline", []),
                                                               "timeline"))),
            measurements=measurements,
            sweep=(None if data.get("sweep") is None
                   else self.sweep(data["sweep"], [m.name for m in measurements])),
            expect=None if "expect" not in data else Expectation.from_mapping(data["expect"]),
            source=self.source,
            shown_as=self.shown,
        )

    # ------------------------------------------------------------------ bench
    def bench(self, value: Any) -> BenchSpec:
        data = c.mapping(value, "bench")
        c.known_keys(data, "bench", ("topology", "mode", "plant", "plant_overrides", "seed",
                                     "duration", "queue_depth", "reel_interlock"),
                     ("plant", "duration"))
        topology = self.reference(data.get("topology", "sra7"), "bench.topology", TOPOLOGY_DIR,
                                  "topology")
        plant = self.reference(data["plant"], "bench.plant", PLANT_DIR, "plant")
        overrides = self.plant_overrides(data.get("plant_overrides", {}),
                                         _resolve(plant, PLANT_DIR, self.base_dir))
        queue = data.get("queue_depth")
        return BenchSpec(
            plant=plant,
            duration=c.number(data["duration"], "bench.duration", low=0.0, low_open=True),
            topology=topology,
            mode=c.string(data.get("mode", "lockstep"), "bench.mode", choices=MODES),  # type: ignore[arg-type]
            plant_overrides=overrides,
            seed=c.integer(data.get("seed", 0), "bench.seed", low=0),
            queue_depth=None if queue is None else c.integer(queue, "bench.queue_depth", low=1),
            reel_interlock=c.boolean(data.get("reel_interlock", True), "bench.reel_interlock"),
        )

    def topology(self, bench: BenchSpec) -> Topology:
        """The bench's topology: its joints and nodes bound fault arguments and columns."""
        try:
            return load_topology(_resolve(bench.topology, TOPOLOGY_DIR, self.base_dir))
        except TopologyError as exc:
            raise FieldError("bench.topology", f"expected a valid topology: {exc}") from None

    def reference(self, value: Any, path: str, builtin_dir: Path, what: str) -> str:
        """A built-in name or an existing file, kept as written."""
        text = c.string(value, path)
        if not _resolve(text, builtin_dir, self.base_dir).is_file():
            known = ", ".join(_builtins(builtin_dir))
            raise FieldError(path, f"expected a built-in {what} ({known}) or an existing "
                                   f"file (relative to the scenario), got {text!r}")
        return text

    def plant_overrides(self, value: Any, plant_file: Path) -> dict[str, Any]:
        path = "bench.plant_overrides"
        data = c.mapping(value, path)
        defaults = {f.name: f.default for f in fields(DockingParameters)}
        c.known_keys(data, path, tuple(defaults))
        out: dict[str, Any] = {}
        for key, raw in data.items():
            where = c.join(path, key)
            default = defaults[key]
            if isinstance(default, bool):
                if not isinstance(raw, bool):
                    raise FieldError(where, f"expected true or false, got {c.show(raw)}")
                out[key] = raw
            elif isinstance(default, int):
                out[key] = c.integer(raw, where, low=0)
            elif isinstance(default, str):
                out[key] = c.string(raw, where)
            elif isinstance(default, tuple):
                items = c.sequence(raw, where)
                if len(items) != len(default):
                    raise FieldError(where, f"expected {len(default)} numbers, got {c.show(raw)}")
                out[key] = [c.number(v, c.join(where, i)) for i, v in enumerate(items)]
            elif default is None:
                out[key] = c.optional_number(raw, where)
            else:
                out[key] = c.number(raw, where)
        try:
            docking = load_reference_run(plant_file).docking
        except (ValueError, OSError) as exc:
            raise FieldError("bench.plant", f"expected a valid plant file: {exc}") from None
        if out:
            converted = {k: tuple(v) if isinstance(v, list) else v for k, v in out.items()}
            try:
                docking = dataclasses.replace(docking, **converted)
            except ValueError as exc:
                raise FieldError(path, f"with the plant's other values: {exc}") from None
        _check_coupling(docking, path if out else "bench.plant")
        return out

    # ------------------------------------------------------------------ controller, stop
    def controller(self, value: Any) -> ControllerSpec:
        data = c.mapping(value, "controller")
        c.known_keys(data, "controller", ("config", "overrides", "argv"))
        config = c.string(data.get("config", "default"), "controller.config")
        if config != "default" and not (self.base_dir / config).is_file():
            raise FieldError("controller.config", f"expected 'default' or an existing file "
                                                  f"(relative to the scenario), got {config!r}")
        overrides = self.nested(data.get("overrides", {}), "controller.overrides")
        argv = data.get("argv")
        if argv is not None:
            items = c.sequence(argv, "controller.argv")
            if not items:
                raise FieldError("controller.argv", "expected null or a non-empty list of "
                                                    "strings, got []")
            argv = tuple(c.string(v, f"controller.argv[{i}]") for i, v in enumerate(items))
        return ControllerSpec(config=config, overrides=overrides, argv=argv)

    def nested(self, value: Any, path: str) -> dict[str, Any]:
        """A mapping with string keys all the way down."""
        data = c.mapping(value, path)
        return {k: self.nested(v, c.join(path, k)) if isinstance(v, Mapping) else v
                for k, v in data.items()}

    def stop(self, value: Any) -> StopSpec:
        if isinstance(value, Mapping) and True in value:
            raise FieldError("stop", "key 'on' was read as the boolean true (a YAML 1.1 "
                                     "loader); load with load_scenario or quote it: 'on'")
        data = c.mapping(value, "stop")
        on = c.string(data.get("on"), "stop.on", choices=STOP_ON)
        if on == "controller_exit":
            c.known_keys(data, "stop", ("on", "after"), ("on",))
            return StopSpec(on=on, after=c.number(data.get("after", AFTER_EXIT_S),
                                                  "stop.after", low=0.0, low_open=True))
        if on != "event":
            c.known_keys(data, "stop", ("on",), ("on",))
            return StopSpec(on=on)  # type: ignore[arg-type]
        c.known_keys(data, "stop", ("on", "event", "after"), ("on", "event"))
        return StopSpec(on="event",
                        event=c.string(data["event"], "stop.event", choices=EVENT_NAMES),
                        after=c.number(data.get("after", 0.0), "stop.after", low=0.0))

    # ------------------------------------------------------------------ timeline
    def entry(self, value: Any, path: str, topology: Topology) -> TimelineEntry:
        data = c.mapping(value, path)
        action = c.string(data.get("action"), c.join(path, "action"), choices=tuple(ACTIONS))
        keys = ("at", "action", "fault", "args") if action == "fault" else ("at", "action",
                                                                             "args")
        c.known_keys(data, path, keys, ("at", "fault") if action == "fault" else ("at",))
        trigger = self.trigger(data["at"], c.join(path, "at"))
        args_path = c.join(path, "args")
        raw_args = c.mapping(data.get("args", {}), args_path)
        fault = None
        if action == "fault":
            fault = c.string(data["fault"], c.join(path, "fault"), choices=tuple(FAULTS))
            allowed = FAULTS[fault]
        else:
            allowed = {k: FaultArg("str") for k in ACTIONS[action]}
        c.known_keys(raw_args, args_path, tuple(allowed))
        args: dict[str, Any] = {}
        for key, spec in allowed.items():
            if key in raw_args:
                args[key] = spec.parse(raw_args[key], c.join(args_path, key))
            elif spec.required:
                raise FieldError(c.join(args_path, key),
                                 f"required key is missing (fault {fault})")
            else:
                args[key] = spec.default
        if fault is not None:
            _check_on_topology(fault, args, args_path, topology)
        return TimelineEntry(at=trigger, action=action, fault=fault, args=args)

    def trigger(self, value: Any, path: str) -> Trigger:
        data = c.mapping(value, path)
        given = [k for k in ("time", "cycle", "event") if k in data]
        if len(given) != 1:
            raise FieldError(path, f"expected exactly one of time, cycle or event, got "
                                   f"{', '.join(sorted(data)) or 'none'}")
        kind = given[0]
        if kind == "time":
            c.known_keys(data, path, ("time",))
            return Trigger("time", time=c.number(data["time"], c.join(path, "time"), low=0.0))
        if kind == "cycle":
            c.known_keys(data, path, ("cycle",))
            return Trigger("cycle", cycle=c.integer(data["cycle"], c.join(path, "cycle"), low=0))
        c.known_keys(data, path, ("event", "offset"))
        return Trigger("event",
                       event=c.string(data["event"], c.join(path, "event"), choices=EVENT_NAMES),
                       offset=c.number(data.get("offset", 0.0), c.join(path, "offset"), low=0.0))

    # ------------------------------------------------------------------ measurements, sweep
    def measurements(self, value: Any, topology: Topology) -> tuple[MeasurementSpec, ...]:
        out: list[MeasurementSpec] = []
        first: dict[str, int] = {}
        columns = series_columns(len(topology.joints), (bus.name for bus in topology.buses))
        for i, item in enumerate(c.sequence(value, "measurements")):
            spec = MeasurementSpec.from_mapping(item, f"measurements[{i}]")
            if spec.name in first:
                raise FieldError(f"measurements[{i}].name",
                                 f"expected a unique name, got {spec.name!r} (also "
                                 f"measurements[{first[spec.name]}])")
            first[spec.name] = i
            out.append(spec)
        for i, spec in enumerate(out):  # once every measurement parses: its own errors first
            if spec.kind in SERIES_KINDS and spec.signal not in columns:
                close = difflib.get_close_matches(str(spec.signal), columns, n=1)
                hint = f" (did you mean {close[0]}?)" if close else ""
                raise FieldError(f"measurements[{i}].signal",
                                 f"expected a series column (docs/harness.md \"Series "
                                 f"columns\"), got {spec.signal!r}{hint}")
        return tuple(out)

    def sweep(self, value: Any, measurements: list[str]) -> SweepSpec:
        data = c.mapping(value, "sweep")
        c.known_keys(data, "sweep", ("key", "values", "figures"), ("key", "values"))
        key = c.string(data["key"], "sweep.key")
        parts = key.split(".")
        if not all(parts) or parts[0] not in ("description", "bench", "controller", "stop"):
            raise FieldError("sweep.key", f"expected a dotted key under bench, controller, stop "
                                          f"or description, got {key!r}")
        values = c.sequence(data["values"], "sweep.values")
        if not values:
            raise FieldError("sweep.values", "expected a non-empty list, got []")
        figures = tuple(
            CrossingSpec.from_mapping(item, f"sweep.figures[{i}]", measurements)
            for i, item in enumerate(c.sequence(data.get("figures", []), "sweep.figures")))
        if figures:
            for i, v in enumerate(values):
                c.number(v, f"sweep.values[{i}]")  # a crossing interpolates numbers
        return SweepSpec(key=key, values=tuple(values), figures=figures)
