"""A mutation test of the built-in scenario set: every limit can fail, and the verdict with it.

A limit that no physical set-up can violate judges nothing (fig8_paper's old 1200 N peak
limit could only be passed through the unphysical post-trip artefact: the controller's
800 N force limit always came first). For each built-in scenario this file keeps variants
that change the set-up for a physical reason — a faster reel, a stiffer seat, a lighter
adapter, a slower bus, a controller that reacts later — and asserts that the limits the
variant's physics violates are judged FAIL and the run with them. The figures each variant
should give are derived beside it from SPEC §4's linear model (plateau B·v, swing k·v·τ,
stability k·τ/B < π/2) so a variant that passed would be a finding, not a flake.

``test_every_limit_is_shown_to_fail`` holds the variants against the scenario files: a new
limit without a variant that violates it fails here, unless it is listed in ``NOT_YET``
with the reason (each such entry is an open item of the issue, not a pass). A sweep's own
figures (stability_paper's ringing onset) have their variant in test_stability.py.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil.bench.controller_config import deep_merge
from hil.pytest_plugin import verdict_summary
from hil.scenario import RunRecord
from hil.scenario.measurements import results_by_name
from hil.scenario.spec import (
    TOPOLOGY_DIR,
    builtin_scenarios,
    load_scenario,
    parse_scenario,
    thaw,
)

pytestmark = pytest.mark.xdist_group("bench")


@dataclass(frozen=True)
class Variant:
    """A physical change to a built-in scenario and the limits it must violate."""

    scenario: str
    why: str
    overrides: Mapping[str, Any]
    fails: tuple[str, ...]
    topology_bitrate: int | None = None  # a copy of sra7 with every bus at this bitrate
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def id(self) -> str:
        return f"{self.scenario}:{'+'.join(self.fails)}"


V_FAST = 0.005  # m/s: a reel 25 % faster than Fig. 8's 4 mm/s
VARIANTS: tuple[Variant, ...] = (
    Variant("fig8_paper",
            "reel 5 mm/s, seat 50 N/mm: plateau B·v = 400 N (> 352), peak above it (> 391), "
            "swing k·v·τ = 500 N (> 100), k·τ/B = 1.25 near π/2: lightly damped (> 25 s)",
            {"bench": {"plant_overrides": {"tighten_speed": V_FAST, "seat_stiffness": 5.0e4}}},
            ("peak_force", "plateau_force", "post_seat_swing", "post_seat_settling")),
    Variant("fig8_paper",
            "a 300 N adapter: the 320 N plateau pull lifts it off the floor",
            {"bench": {"plant_overrides": {"adapter_weight": 300.0}}},
            ("no_lift_off",)),
    Variant("fig7_paper",
            "reel 7 mm/s: plateau B·v = 385 N (> 316), peak (> 390), swing k·v·τ = 280 N "
            "(> 230)",
            {"bench": {"plant_overrides": {"tighten_speed": 0.007}}},
            ("peak_force", "plateau_force", "post_seat_swing")),
    Variant("fig7_paper",
            "seat 20 N/mm: k·τ/B = 1.45, close to π/2: the swing rings far past 23 s",
            {"bench": {"plant_overrides": {"seat_stiffness": 2.0e4}}},
            ("post_seat_settling",)),
    Variant("seat_sweep",
            "seat 60 N/mm: swing k·v·τ = 480 N (> 400), at the stability limit: never "
            "settles",
            {"bench": {"plant_overrides": {"seat_stiffness": 6.0e4}}},
            ("post_seat_swing", "post_seat_settling")),
    Variant("misalignment",
            "adapter 25 mm off axis: 250 N on the 10 N/mm lateral spring (> 200 N), the "
            "stiff lateral admittance keeps the tip outside the 10 mm latch tolerance",
            {"bench": {"plant_overrides": {"adapter_position": [-0.729, 6.409872782744,
                                                                 -0.7]}}},
            ("peak_lateral_force", "final_lateral_offset")),
    Variant("misalignment",
            "reel 5 mm/s: plateau B·v = 400 N, so the peak passes 391 N",
            {"bench": {"plant_overrides": {"tighten_speed": V_FAST}}},
            ("peak_force",)),
    Variant("misalignment",
            "reel 2 mm/s: the 200 mm pull-in takes 100 s (> 70 s to the latch)",
            {"bench": {"plant_overrides": {"tighten_speed": 0.002}, "duration": 140.0}},
            ("capture_to_latch",)),
    Variant("bus_budget",
            "every bus at 20 kbit/s (a CiA 301 bit rate): 50 x the load at 1 Mbit/s (the host "
            "bus carries ~4.4 % there), so no cycle fits in the 50 ms period",
            {}, ("host_bus_peak_load", "host_bus_mean_load", "drive_a_peak_load",
                 "drive_b_peak_load"),
            topology_bitrate=20_000),
    Variant("fault_ft_dropout",
            "a controller that tolerates 10 stale samples: (10 + 1) x 50 ms = 0.55 s (> 0.2)",
            {"controller": {"overrides": {"ft": {"stale_cycles": 10}}}},
            ("fault_to_safe_stop",)),
    Variant("fault_frame_loss",
            "0.01 % frame loss instead of 5 %: a lost SYNC (a cycle the controller sends "
            "no set-points in, an IP underflow one loop later) comes 1/p = 10,000 cycles = "
            "500 s after the loss starts on average, three stale F/T samples in a row at p³ "
            "per cycle never: no safe stop within 20 s (either a late one or none in the "
            "run, a FAIL both ways)",
            {"timeline": [{"at": {"event": "capture", "offset": 20.0}, "action": "fault",
                           "fault": "frame_loss", "args": {"probability": 0.0001}}]},
            ("fault_to_safe_stop",)),
    Variant("fault_drive",
            "joint 3 seizes (code 0x8611: the joint is blocked) instead of an over-current: "
            "no EMCY at the fault; the drive reports only once its own supervision sees it "
            "(here the stuck-motor check, EMCY 0x7121, 0.6 s later: > 0.1 s)",
            {"timeline": [{"at": {"event": "capture", "offset": 20.0}, "action": "fault",
                           "fault": "drive_fault", "args": {"joint": 3, "code": 0x8611}}]},
            ("fault_to_safe_stop",)),
    Variant("fault_reboot",
            "a controller that reconfigures a rebooted node instead of aborting: the reboot's "
            "SDO work holds its cycle loop ~2 s, the other Maestro's axes run dry and fault",
            {"controller": {"overrides": {"watch": {"on_reboot": "reconfigure"}}}},
            ("fault_to_safe_stop",)),
    Variant("fault_sync",
            "a controller whose SYNC-loss time-out (2 s) is longer than the 1.5 s gap: it "
            "never trips, no safe stop follows the fault in the 0.075 s bound",
            {"controller": {"overrides": {"timeouts": {"sync_loss": 2.0}}},
             "stop": {"on": "duration"}, "bench": {"duration": 30.0},
             "expect": {"exit": "running"}},
            ("fault_to_safe_stop",)),
    Variant("fault_heartbeat",
            "a controller whose heartbeat consumer time is 1 s: about 1.05 s (> 0.4)",
            {"controller": {"overrides": {"timeouts": {"heartbeat": 1.0}}}},
            ("fault_to_safe_stop",)),
)

WORSE_LAW = ("the paper's law on the improved law's set-up with a 40 N/mm seat: the 320 N "
             "plateau (> 100 N), a k·v·τ = 320 N post-seat swing (> 20 N), and at "
             "k·τ/B = 1.0 a lightly damped loop that swings past ±5 N many times (> 2)")
VARIANTS += tuple(
    Variant(name, WORSE_LAW,
            {"controller": {"overrides": {"control": {"law": "paper"}}},
             "bench": {"plant_overrides": {"seat_stiffness": 4.0e4}}},
            ("peak_force", "post_seat_force", "ringing"))
    for name in ("fig8_improved", "improved_seat_error", "improved_delay", "improved_cable",
                 "improved_speed"))
NO_INTERLOCK = ("a docking mechanism without the reel interlock: the reel pulls the braked "
                "arm on, the force climbs at k_cable·v = 80 N/s past 400 N, then the brakes "
                "slip (~670 N) and the effector is dragged tens of mm")
VARIANTS += tuple(
    Variant(name, NO_INTERLOCK, {"bench": {"reel_interlock": False}},
            ("force_after_stop", "arm_holds"))
    for name in ("fault_drive", "fault_frame_loss", "fault_ft_dropout", "fault_heartbeat",
                 "fault_reboot", "fault_sync"))

#: Limits no variant violates yet, each with the reason (open items, not passes).
NOT_YET: dict[tuple[str, str], str] = {}


def _limited(name: str) -> set[str]:
    scenario = load_scenario(name)
    return {m.name for m in scenario.measurements if m.low is not None or m.high is not None}


def test_every_limit_is_shown_to_fail() -> None:
    covered = {(v.scenario, name) for v in VARIANTS for name in v.fails}
    for name in builtin_scenarios():
        if name == "example":  # the format's example, not a reference run
            continue
        for measurement in sorted(_limited(name)):
            key = (name, measurement)
            assert key in covered or key in NOT_YET, (
                f"{name}.{measurement}: no variant of tests/scenarios/test_limits_can_fail.py "
                f"violates this limit")
    for v in VARIANTS:
        assert set(v.fails) <= _limited(v.scenario), v.id


def _variant_scenario(variant: Variant, tmp_path: Path):  # type: ignore[no-untyped-def]
    base = load_scenario(variant.scenario)
    data = copy.deepcopy(thaw(base.to_mapping()))
    data = deep_merge(data, variant.overrides)
    for whole in ("stop", "expect"):  # replaced, not merged: their keys depend on each other
        if whole in variant.overrides:
            data[whole] = copy.deepcopy(dict(variant.overrides[whole]))
    data["bench"]["plant"] = str(base.plant_path())
    data["controller"].setdefault("config", "default")
    if variant.topology_bitrate is not None:
        topo = yaml.safe_load((TOPOLOGY_DIR / "sra7.yaml").read_text(encoding="utf-8"))
        for bus in topo["buses"].values():
            bus["bitrate"] = variant.topology_bitrate
        path = tmp_path / "slow_bus.yaml"
        path.write_text(yaml.safe_dump(topo), encoding="utf-8")
        data["bench"]["topology"] = str(path)
    data.pop("sweep", None)
    return parse_scenario(data, source=tmp_path / f"{variant.scenario}_variant.yaml")


@pytest.mark.hil_slow
@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: v.id)
def test_a_physical_variant_fails_the_limits_it_violates(hil_run_scenario, tmp_path: Path,
                                                        variant: Variant) -> None:
    record: RunRecord = hil_run_scenario(_variant_scenario(variant, tmp_path), plot=False)
    results = results_by_name(record.measurements)
    for name in variant.fails:
        assert results[name].verdict == "FAIL", (
            f"{variant.why}: {name} = {results[name].describe()} ({results[name].note})\n"
            f"{verdict_summary(record)}")
    assert record.verdict == "FAIL", verdict_summary(record)
