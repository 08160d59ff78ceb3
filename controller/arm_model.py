"""The arm description file (YAML): load, validate, and hand out numbers in SI units.

The geometry is data, not code (SPEC §2): a bad file fails here, once, with the file, the
key and what was expected, instead of as a wrong pose somewhere downstream.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from controller.yaml_reader import YamlSyntaxError, parse_yaml

DEFAULT_ARM_FILE = "arm_sra7.yaml"
JOINT_COUNT = 7
LENGTH_KEYS = ("d1", "d2", "d3", "d4", "d5", "d6", "dT", "L1", "L2")

# The locked-θ2 closed form (SPEC §2.3) holds only for this joint layout: offsets and
# twists in degrees, and which length each d / a must name.
IK_LAYOUT = (
    # offset, alpha, d, a
    (0.0, -90.0, "d1", None),
    (-90.0, 90.0, "d2", None),
    (90.0, 0.0, "d3", "L1"),
    (0.0, 0.0, "d4", "L2"),
    (-90.0, -90.0, "d5", None),
    (-90.0, 90.0, "d6", None),
    (0.0, 0.0, "dT", None),
)


class ArmModelError(ValueError):
    """A bad arm description: the message names the file, the key and what was expected."""


@dataclass(frozen=True)
class ArmModel:
    """The arm in SI units: DH rows (radians, metres), limits, and the named lengths."""

    name: str
    source_file: str
    joint_names: tuple[str, ...]
    theta_offset: np.ndarray  # (7,) rad
    d: np.ndarray  # (7,) m
    a: np.ndarray  # (7,) m
    alpha: np.ndarray  # (7,) rad
    lengths: Mapping[str, float]  # m, keys LENGTH_KEYS
    base_offset: np.ndarray  # (3,) m
    lower_limit: np.ndarray  # (7,) rad
    upper_limit: np.ndarray  # (7,) rad
    max_rate: np.ndarray  # (7,) rad/s
    d_symbols: tuple[str | None, ...]  # which length key each d names (None: a number)
    a_symbols: tuple[str | None, ...]

    @property
    def dh_table(self) -> np.ndarray:
        """(7, 4) rows of (offset, d, a, alpha): the plain numbers an independent FK needs."""
        return np.column_stack([self.theta_offset, self.d, self.a, self.alpha])

    def ik_layout_error(self) -> str | None:
        """Why the closed-form IK does not apply to this arm, or None when it does."""
        for i, (offset, alpha, d_key, a_key) in enumerate(IK_LAYOUT):
            got_offset = math.degrees(self.theta_offset[i])
            got_alpha = math.degrees(self.alpha[i])
            if abs(got_offset - offset) > 1e-9 or abs(got_alpha - alpha) > 1e-9:
                return (
                    f"{self.source_file}: joints[{i}]: the locked-θ2 IK needs offset {offset:g}° "
                    f"and alpha {alpha:g}°, got {got_offset:g}° and {got_alpha:g}°"
                )
            if self.d_symbols[i] != d_key:
                return f"{self.source_file}: joints[{i}].d: the locked-θ2 IK needs {d_key!r}"
            if a_key is None and self.a[i] != 0.0:
                return f"{self.source_file}: joints[{i}].a: the locked-θ2 IK needs 0"
            if a_key is not None and self.a_symbols[i] != a_key:
                return f"{self.source_file}: joints[{i}].a: the locked-θ2 IK needs {a_key!r}"
        return None


def _finite_number(value: Any, where: str, expected: str = "a finite number") -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ArmModelError(f"{where}: expected {expected}, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ArmModelError(f"{where}: expected {expected}, got {value!r}")
    return number


def _require(mapping: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in mapping:
        raise ArmModelError(f"{where}: missing key {key!r}")
    return mapping[key]


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ArmModelError(f"{where}: expected a mapping, got {type(value).__name__}")
    return value


def _length_ref(value: Any, lengths: Mapping[str, float], where: str) -> tuple[float, str | None]:
    """A DH length: a key of `lengths` or a number."""
    if isinstance(value, str):
        if value not in lengths:
            raise ArmModelError(
                f"{where}: {value!r} is not a key of lengths (known: {', '.join(lengths)})"
            )
        return lengths[value], value
    return _finite_number(value, where, "a number or a key of lengths"), None


def parse_arm_model(document: Any, source: str) -> ArmModel:
    """Validate a parsed arm description; `source` names it in every error."""
    top = _mapping(document, source)
    name = _require(top, "name", source)
    if not isinstance(name, str) or not name:
        raise ArmModelError(f"{source}: name: expected a non-empty string, got {name!r}")

    raw_lengths = _mapping(_require(top, "lengths", source), f"{source}: lengths")
    lengths: dict[str, float] = {}
    for key in LENGTH_KEYS:
        where = f"{source}: lengths.{key}"
        value = _finite_number(_require(raw_lengths, key, f"{source}: lengths"), where)
        if value < 0:
            raise ArmModelError(f"{where}: expected a length >= 0 m, got {value!r}")
        lengths[key] = value
    unknown = sorted(set(raw_lengths) - set(LENGTH_KEYS))
    if unknown:
        raise ArmModelError(f"{source}: lengths: unknown keys {unknown} (known: {LENGTH_KEYS})")

    raw_base = top.get("base_offset", [0.0, 0.0, 0.0])
    if not isinstance(raw_base, list) or len(raw_base) != 3:
        raise ArmModelError(
            f"{source}: base_offset: expected a list of 3 numbers, got {raw_base!r}"
        )
    base = np.array(
        [_finite_number(v, f"{source}: base_offset[{i}]") for i, v in enumerate(raw_base)]
    )

    joints = _require(top, "joints", source)
    if not isinstance(joints, list) or len(joints) != JOINT_COUNT:
        count = len(joints) if isinstance(joints, list) else type(joints).__name__
        raise ArmModelError(
            f"{source}: joints: expected a list of {JOINT_COUNT} joints, got {count}"
        )

    names, offsets, ds, as_, alphas, lows, highs, rates = [], [], [], [], [], [], [], []
    d_syms: list[str | None] = []
    a_syms: list[str | None] = []
    for i, raw_joint in enumerate(joints):
        where = f"{source}: joints[{i}]"
        joint = _mapping(raw_joint, where)
        joint_name = joint.get("name", f"joint{i + 1}")
        if not isinstance(joint_name, str):
            raise ArmModelError(f"{where}.name: expected a string, got {joint_name!r}")
        names.append(joint_name)
        offsets.append(
            math.radians(_finite_number(_require(joint, "offset", where), f"{where}.offset"))
        )
        alphas.append(
            math.radians(_finite_number(_require(joint, "alpha", where), f"{where}.alpha"))
        )
        d_value, d_sym = _length_ref(_require(joint, "d", where), lengths, f"{where}.d")
        a_value, a_sym = _length_ref(_require(joint, "a", where), lengths, f"{where}.a")
        ds.append(d_value)
        as_.append(a_value)
        d_syms.append(d_sym)
        a_syms.append(a_sym)
        limit = _require(joint, "limit", where)
        if not isinstance(limit, list) or len(limit) != 2:
            raise ArmModelError(f"{where}.limit: expected [lower, upper] in degrees, got {limit!r}")
        low = _finite_number(limit[0], f"{where}.limit[0]")
        high = _finite_number(limit[1], f"{where}.limit[1]")
        if not low < high:
            raise ArmModelError(f"{where}.limit: expected lower < upper, got {limit!r}")
        lows.append(math.radians(low))
        highs.append(math.radians(high))
        rate = _finite_number(_require(joint, "max_rate", where), f"{where}.max_rate")
        if rate <= 0:
            raise ArmModelError(f"{where}.max_rate: expected a rate > 0 deg/s, got {rate!r}")
        rates.append(math.radians(rate))

    return ArmModel(
        name=name,
        source_file=source,
        joint_names=tuple(names),
        theta_offset=np.array(offsets),
        d=np.array(ds),
        a=np.array(as_),
        alpha=np.array(alphas),
        lengths=lengths,
        base_offset=base,
        lower_limit=np.array(lows),
        upper_limit=np.array(highs),
        max_rate=np.array(rates),
        d_symbols=tuple(d_syms),
        a_symbols=tuple(a_syms),
    )


def load_arm_model(path: str | Path | None = None) -> ArmModel:
    """Load an arm file; None loads the packaged default (the sra7 arm of SPEC §2)."""
    if path is None:
        resource = resources.files("controller.data").joinpath(DEFAULT_ARM_FILE)
        text = resource.read_text(encoding="utf-8")
        source = f"<packaged {DEFAULT_ARM_FILE}>"
    else:
        source = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise ArmModelError(f"{source}: cannot read the arm file: {exc.strerror}") from exc
    try:
        document = parse_yaml(text, source)
    except YamlSyntaxError as exc:
        raise ArmModelError(str(exc)) from None
    return parse_arm_model(document, source)
