"""The arm description loader: the packaged file, and a clear error for each kind of bad input."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from controller.arm_model import ArmModelError, load_arm_model, parse_arm_model

PACKAGED = Path(__file__).resolve().parents[1] / "controller" / "data" / "arm_sra7.yaml"


def packaged_document() -> dict[str, Any]:
    return yaml.safe_load(PACKAGED.read_text())


def test_packaged_arm_matches_spec() -> None:
    arm = load_arm_model()
    lengths = arm.lengths
    # SPEC §2: d1 + L1 + L2 + dT = 7.914 m, the stretched length without end effectors.
    assert math.isclose(lengths["d1"] + lengths["L1"] + lengths["L2"] + lengths["dT"], 7.914)
    assert arm.ik_layout_error() is None
    assert all(math.isclose(math.degrees(u), 270.0) for u in arm.upper_limit)
    assert all(math.isclose(math.degrees(r), 4.0) for r in arm.max_rate)


def edit(path: str, value: Any) -> dict[str, Any]:
    """The packaged document with one key replaced (dotted path, list indices as numbers)."""
    doc = copy.deepcopy(packaged_document())
    *parents, last = path.split(".")
    node: Any = doc
    for key in parents:
        node = node[int(key)] if key.isdigit() else node[key]
    if value is KeyError:
        del node[int(last) if last.isdigit() else last]
    else:
        node[int(last) if last.isdigit() else last] = value
    return doc


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        ("lengths.L1", KeyError, "lengths: missing key 'L1'"),
        ("lengths.L1", "long", "lengths.L1: expected a finite number"),
        ("lengths.L1", float("nan"), "lengths.L1: expected a finite number"),
        ("lengths.d2", -1.0, "lengths.d2: expected a length >= 0 m"),
        ("joints.2.alpha", float("inf"), "joints[2].alpha: expected a finite number"),
        ("joints.3.d", "d9", "joints[3].d: 'd9' is not a key of lengths"),
        ("joints.0.limit", [10, -10], "joints[0].limit: expected lower < upper"),
        ("joints.6.max_rate", 0, "joints[6].max_rate: expected a rate > 0"),
        ("joints.6", KeyError, "joints: expected a list of 7 joints, got 6"),
        ("base_offset", [0, 0], "base_offset: expected a list of 3 numbers"),
        ("name", KeyError, "missing key 'name'"),
        ("joints.1.offset", True, "joints[1].offset: expected a finite number"),
    ],
)
def test_bad_input_names_file_key_and_expectation(path: str, value: Any, message: str) -> None:
    with pytest.raises(ArmModelError) as info:
        parse_arm_model(edit(path, value), "arm.yaml")
    assert str(info.value).startswith("arm.yaml: ")
    assert message in str(info.value)


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ArmModelError, match=r"missing\.yaml: cannot read"):
        load_arm_model(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("lengths: [unclosed")
    with pytest.raises(ArmModelError, match=r"bad\.yaml:2:1: not valid YAML: did not find"):
        load_arm_model(bad)


def test_layout_mismatch_is_reported_for_the_closed_form_ik() -> None:
    arm = parse_arm_model(edit("joints.4.alpha", 90), "arm.yaml")
    assert "joints[4]" in (arm.ik_layout_error() or "")
