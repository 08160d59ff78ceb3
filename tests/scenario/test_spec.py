"""Scenario files: the loader, its error messages, the fault registry and sweeps."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil.scenario.spec import (
    ACTIONS,
    FAULTS,
    Scenario,
    ScenarioError,
    builtin_scenarios,
    load_scenario,
    parse_scenario,
)

MINIMAL: dict[str, Any] = {
    "name": "mini",
    "bench": {"plant": "fig8_bench", "duration": 10.0},
}


@pytest.fixture(scope="module")
def example() -> Scenario:
    return load_scenario("example")


def write(tmp_path: Path, data: Any, name: str = "fig8.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return path


def error_of(tmp_path: Path, data: Any) -> str:
    """The message for ``data`` loaded as ``fig8.yaml`` (a path as the user typed it)."""
    write(tmp_path, data)
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(tmp_path)
        with pytest.raises(ScenarioError) as info:
            load_scenario(Path("fig8.yaml"))
    return str(info.value)


def with_(path: str, value: Any, base: dict[str, Any] | None = None) -> dict[str, Any]:
    """A copy of ``base`` (MINIMAL) with the dotted ``path`` set to ``value``."""
    data = copy.deepcopy(base or MINIMAL)
    node = data
    parts = path.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return data


# ====================================================================== the example


def test_the_example_is_built_in_and_exercises_every_section(example: Scenario) -> None:
    assert "example" in builtin_scenarios()
    assert example.bench.plant_overrides == {"seat_stiffness": 20000.0}
    assert example.controller.overrides == {"control": {"law": "paper"}}
    assert example.stop.on == "event" and example.stop.event == "safe_stop"
    assert {e.action for e in example.timeline} == set(ACTIONS)
    assert {e.at.kind for e in example.timeline} == {"time", "cycle", "event"}
    drive = next(e for e in example.timeline if e.fault == "drive_fault")
    assert drive.args == {"joint": 3, "code": 0x8611}  # the default filled in
    kinds = {m.kind for m in example.measurements}
    assert kinds == {"max", "min", "max_abs", "mean", "final", "band", "peak_to_peak",
                     "settling_time", "oscillations", "count", "time_between"}
    assert example.sweep is not None
    assert example.topology_path().name == "sra7.yaml"
    assert example.plant_path().name == "fig8_bench.yaml"
    assert example.controller_config_path() is None


def test_to_mapping_reads_back_to_an_equal_scenario(example: Scenario) -> None:
    mapping = example.to_mapping()
    again = parse_scenario(mapping, source=example.source)
    assert again == example
    assert again.to_mapping() == mapping
    # the mapping is plain data (it goes into the run record as JSON)
    assert yaml.safe_load(yaml.safe_dump(mapping)) == mapping


def test_scenarios_are_frozen(example: Scenario) -> None:
    with pytest.raises(AttributeError):
        example.name = "other"  # type: ignore[misc]
    with pytest.raises(TypeError):
        example.bench.plant_overrides["seat_stiffness"] = 1.0  # type: ignore[index]


def test_sweep_expands_into_named_revalidated_children(example: Scenario) -> None:
    children = example.expand()
    assert [c.name for c in children] == [
        f"example[bench.plant_overrides.seat_stiffness={v}]"
        for v in (10000.0, 20000.0, 40000.0)
    ]
    assert [c.bench.plant_overrides["seat_stiffness"] for c in children] == [
        10000.0, 20000.0, 40000.0]
    assert all(c.sweep is None for c in children)
    assert children[0].measurements == example.measurements
    assert example.expand()[0].expand() == [children[0]]


def test_a_sweep_may_create_the_key_it_sets(tmp_path: Path) -> None:
    data = with_("sweep", {"key": "controller.overrides.control.law",
                           "values": ["paper", "improved"]})
    children = load_scenario(write(tmp_path, data)).expand()
    assert [c.controller.overrides["control"]["law"] for c in children] == ["paper",
                                                                           "improved"]


def test_a_bad_sweep_value_fails_at_load_naming_the_value(tmp_path: Path) -> None:
    data = with_("sweep", {"key": "bench.plant_overrides.seat_stiffness",
                           "values": [1e4, "abc"]})
    assert error_of(tmp_path, data) == (
        "fig8.yaml: sweep.values[1] (bench.plant_overrides.seat_stiffness = 'abc'): "
        "bench.plant_overrides.seat_stiffness: expected a number, got 'abc'")


# ====================================================================== errors


def test_the_error_names_file_dotted_key_and_expectation(tmp_path: Path) -> None:
    measurements = [
        {"name": "a", "kind": "max", "signal": "x"},
        {"name": "b", "kind": "min", "signal": "x"},
        {"name": "c", "kind": "max", "signal": "x", "limits": {"high": "abc"}},
    ]
    assert error_of(tmp_path, with_("measurements", measurements)) == (
        "fig8.yaml: measurements[2].limits.high: expected a number, got 'abc'")


@pytest.mark.parametrize(("path", "value", "message"), [
    ("name", "Fig-8", "name: expected lower-case letters"),
    ("lenght", 3, "lenght: unknown key; expected one of name, description, bench"),
    ("bench.mode", "fast", "bench.mode: expected one of lockstep, realtime, got 'fast'"),
    ("bench.duration", 0, "bench.duration: expected a number > 0, got 0"),
    ("bench.seed", 1.5, "bench.seed: expected an integer, got 1.5"),
    ("bench.queue_depth", 0, "bench.queue_depth: expected an integer ≥ 1, got 0"),
    ("bench.topology", "sra9", "bench.topology: expected a built-in topology (sra7) or an "
                               "existing file"),
    ("bench.plant", "fig9", "bench.plant: expected a built-in plant (fig7_simulink, "
                            "fig8_bench, stability_bench) or an existing file"),
    ("bench.plant_overrides", {"seat_stifness": 1.0},
     "bench.plant_overrides.seat_stifness: unknown key; expected one of adapter_position"),
    ("bench.plant_overrides", {"seat_stiffness": "stiff"},
     "bench.plant_overrides.seat_stiffness: expected a number, got 'stiff'"),
    ("bench.plant_overrides", {"seat_stiffness": -5.0},
     "bench.plant_overrides: with the plant's other values: seat_stiffness: must be > 0"),
    ("bench.plant_overrides", {"release_cable_on_latch": 1},
     "bench.plant_overrides.release_cable_on_latch: expected true or false, got 1"),
    ("controller.config", "nowhere.yaml", "controller.config: expected 'default' or an "
                                          "existing file"),
    ("controller.argv", [], "controller.argv: expected null or a non-empty list"),
    ("controller.argv", ["prog", 3], "controller.argv[1]: expected a non-empty string, got 3"),
    ("controller.overrides", {"control": {1: "x"}},
     "controller.overrides.control: expected string keys, got 1"),
    ("stop", {"on": "never"}, "stop.on: expected one of controller_exit, duration, event"),
    ("stop", {"on": "event"}, "stop.event: required key is missing"),
    ("stop", {"on": "duration", "after": 3}, "stop.after: unknown key; expected one of on"),
    ("stop", {"on": "event", "event": "docked"}, "stop.event: expected one of capture,"),
    ("timeline", {"at": 1}, "timeline: expected a list, got dict"),
    ("sweep", {"key": "name", "values": ["a"]},
     "sweep.key: expected a dotted key under bench, controller, stop or description"),
    ("sweep", {"key": "bench.seed", "values": []}, "sweep.values: expected a non-empty list"),
    ("measurements", [{"name": "a", "kind": "max", "signal": "x"},
                      {"name": "a", "kind": "min", "signal": "x"}],
     "measurements[1].name: expected a unique name, got 'a' (also measurements[0])"),
])
def test_bad_values_are_refused_with_a_clear_message(tmp_path: Path, path: str, value: Any,
                                                     message: str) -> None:
    text = error_of(tmp_path, with_(path, value))
    assert text.startswith(f"fig8.yaml: {message}"), text


@pytest.mark.parametrize(("entry", "message"), [
    ({"at": {"time": 1.0}, "action": "explode"}, "timeline[0].action: expected one of fault,"),
    ({"at": {"time": 1.0}, "action": "fault"}, "timeline[0].fault: required key is missing"),
    ({"at": {"time": 1.0}, "action": "fault", "fault": "cosmic_ray"},
     "timeline[0].fault: expected one of drive_fault, ft_dropout"),
    ({"at": {"time": 1.0}, "action": "fault", "fault": "drive_fault"},
     "timeline[0].args.joint: required key is missing (fault drive_fault)"),
    ({"at": {"time": 1.0}, "action": "fault", "fault": "drive_fault",
      "args": {"joint": 3, "axis": 1}},
     "timeline[0].args.axis: unknown key; expected one of joint, code"),
    ({"at": {"time": 1.0}, "action": "fault", "fault": "drive_fault",
      "args": {"joint": 0}}, "timeline[0].args.joint: expected an integer ≥ 1, got 0"),
    ({"at": {"time": 1.0}, "action": "fault", "fault": "frame_loss",
      "args": {"probability": 1.5}}, "timeline[0].args.probability: expected a number ≤ 1"),
    ({"at": {"time": 1.0}, "action": "fault", "fault": "lost_heartbeat", "args": {"node": 3}},
     "timeline[0].args.node: expected a non-empty string, got 3"),
    ({"at": {"time": 1.0, "cycle": 3}, "action": "release"},
     "timeline[0].at: expected exactly one of time, cycle or event"),
    ({"at": {"event": "capture", "offset": -1.0}, "action": "release"},
     "timeline[0].at.offset: expected a number ≥ 0"),
    ({"at": {"cycle": 2.5}, "action": "release"}, "timeline[0].at.cycle: expected an integer"),
    ({"at": {"time": 1.0}, "action": "fault", "fault": "lost_sync",
      "args": {"duration": 0}}, "timeline[0].args.duration: expected a number > 0, got 0"),
    ({"at": {"time": 1.0}, "action": "release", "fault": "drive_fault"},
     "timeline[0].fault: unknown key; expected one of at, action, args"),
    ({"at": {"time": 1.0}, "action": "release", "args": {"joint": 1}},
     "timeline[0].args.joint: unknown key"),
])
def test_timeline_entries_are_checked_against_the_registries(tmp_path: Path,
                                                             entry: dict[str, Any],
                                                             message: str) -> None:
    text = error_of(tmp_path, with_("timeline", [entry]))
    assert text.startswith(f"fig8.yaml: {message}"), text


def test_every_fault_has_typed_args_and_defaults_fill_in(tmp_path: Path) -> None:
    samples = {"int": 2, "float": 0.5, "str": "maestro_a"}
    timeline = [{"at": {"cycle": i}, "action": "fault", "fault": name,
                 "args": {k: samples[a.type] for k, a in args.items() if a.required}}
                for i, (name, args) in enumerate(FAULTS.items())]
    scenario = load_scenario(write(tmp_path, with_("timeline", timeline)))
    by_fault = {e.fault: e.args for e in scenario.timeline}
    assert by_fault["frame_loss"] == {"probability": 0.5, "duration": None}
    assert by_fault["drive_fault"] == {"joint": 2, "code": 0x8611}
    assert set(by_fault) == set(FAULTS)


def test_duplicate_keys_and_bad_yaml_are_refused(tmp_path: Path) -> None:
    text = "name: mini\nbench: {plant: fig8_bench, duration: 1.0}\nname: again\n"
    assert error_of(tmp_path, text) == (
        "fig8.yaml: line 3: not valid YAML: key 'name' given twice (first on line 1)")
    assert error_of(tmp_path, "name: [unclosed\n").startswith("fig8.yaml: line 2: not valid")
    assert error_of(tmp_path, "- 1\n") == (
        "fig8.yaml: expected a mapping at the top level, got list")
    assert error_of(tmp_path, "name: mini\n") == "fig8.yaml: bench: required key is missing"


def test_on_is_a_key_not_a_boolean(tmp_path: Path) -> None:
    text = ("name: mini\nbench: {plant: fig8_bench, duration: 1.0}\n"
            "stop: {on: duration}\n")
    assert load_scenario(write(tmp_path, text)).stop.on == "duration"
    with pytest.raises(ScenarioError, match="read as the boolean true"):
        parse_scenario(yaml.safe_load(text), label="x.yaml")


def test_messages_name_the_file_as_it_was_given(tmp_path: Path) -> None:
    data = with_("sweep", {"key": "bench.seed", "values": [1, -1]})
    path = write(tmp_path, data)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: sweep.values[1] (bench.seed = -1): bench.seed:")


def test_unknown_files_and_names(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError,
                       match=r"^nope: no such file.*built-in scenario name \(.*example"):
        load_scenario("nope")
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path)


def test_paths_resolve_next_to_the_scenario_file(tmp_path: Path) -> None:
    packaged = (Path(__file__).resolve().parents[2] / "hil" / "data" / "sra7.yaml")
    (tmp_path / "benches").mkdir()
    (tmp_path / "benches" / "mine.yaml").write_text(packaged.read_text())
    (tmp_path / "ctl.yaml").write_text("name: x\n")
    data = with_("bench.topology", "benches/mine.yaml")
    data["controller"] = {"config": "ctl.yaml", "argv": ["python", "-m", "fake"]}
    scenario = load_scenario(write(tmp_path, data, "sub.yaml"))
    assert scenario.topology_path() == (tmp_path / "benches" / "mine.yaml").resolve()
    assert scenario.controller_config_path() == (tmp_path / "ctl.yaml").resolve()
    assert scenario.controller.argv == ("python", "-m", "fake")
    assert scenario.to_mapping()["bench"]["topology"] == "benches/mine.yaml"  # as written


def test_defaults_of_a_minimal_file(tmp_path: Path) -> None:
    scenario = load_scenario(write(tmp_path, MINIMAL))
    assert scenario.bench.topology == "sra7" and scenario.bench.mode == "lockstep"
    assert scenario.bench.seed == 0 and scenario.bench.queue_depth is None
    assert scenario.controller.config == "default" and scenario.controller.argv is None
    assert scenario.stop.on == "controller_exit"
    assert scenario.timeline == () and scenario.measurements == () and scenario.sweep is None
    assert scenario.expand() == [scenario]
