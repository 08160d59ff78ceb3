"""Both laws on every off-nominal variant: the table of docs/control.md "The improved law
off-nominal".

    python scripts/offnominal_table.py [-o DIR] [-k PATTERN]

Runs fig8_improved (the nominal set-up) and every variant of the improved_* sweeps once with
control.law improved and once with paper (the same scenario otherwise: same plant, queue,
capture settings and measurements), in lockstep, and prints one markdown row per variant:
peak |F_z| from the capture, post-seat |F_z| from 1 s after seating (the scenarios'
`peak_force` and `post_seat_force`), the improved law's target or bound, whether it is no
worse than the paper law, and how long after the mechanism's latch the controller reported
"latched" (never before it: negative would be an early latch). Run outputs go to DIR
(default a temporary directory); nothing is written inside the repository.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

from hil.bench.session import run_scenario
from hil.scenario import RunRecord, Scenario
from hil.scenario.measurements import results_by_name
from hil.scenario.spec import load_scenario, parse_scenario

SCENARIOS = ("fig8_improved", "improved_seat_error", "improved_delay", "improved_cable",
             "improved_speed")
LAWS = ("paper", "improved")
PEAK_TARGET, SWING_TARGET = 100.0, 20.0  # N (issue 13)


def with_law(scenario: Scenario, law: str) -> Scenario:
    """The same (expanded) scenario with control.law set to `law`."""
    data = scenario.to_mapping()
    overrides = data["controller"].setdefault("overrides", {}) or {}
    data["controller"]["overrides"] = overrides
    overrides.setdefault("control", {})["law"] = law
    data["name"] = scenario.name.split("[", 1)[0]  # a sweep child's name is not a file's
    child = parse_scenario(data, source=scenario.source, label=scenario.label)
    return dataclasses.replace(child, name=f"{scenario.name}[{law}]")


def controller_latch_time(directory: Path) -> float | None:
    """SYNC time (s) of the controller's first cycle in state 'latched' (its cycle log)."""
    log = directory / "controller.cycles.jsonl"
    if not log.is_file():
        return None
    with log.open() as lines:
        for line in lines:
            entry = json.loads(line)
            if entry.get("state") == "latched" and "t" in entry:
                return float(entry["t"])
    return None


def event_time(record: RunRecord, name: str) -> float | None:
    return next((float(e.t) for e in record.events if e.name == name), None)


def value(record: RunRecord, name: str) -> float:
    result = results_by_name(record.measurements).get(name)
    return float("nan") if result is None or result.value is None else float(result.value)


def variant_label(scenario: Scenario) -> str:
    """'queue_depth=59' for 'improved_delay[bench.queue_depth=59]'; 'nominal' unswept."""
    if "[" not in scenario.name:
        return "nominal"
    key, _, val = scenario.name.split("[", 1)[1].rstrip("]").partition("=")
    return f"{key.rsplit('.', 1)[-1]}={val}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--out", type=Path, default=None, help="run directory")
    parser.add_argument("-k", default="", help="only scenarios whose name contains this")
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="offnominal-"))
    print("| scenario | variant | paper peak N | paper post-seat N | improved peak N "
          "| improved post-seat N | no worse | latched after the latch s |")
    print("|---|---|---|---|---|---|---|---|")
    worse = 0
    for name in SCENARIOS:
        if args.k not in name:
            continue
        for variant in load_scenario(name).expand():
            figures: dict[str, tuple[float, float]] = {}
            lag = float("nan")
            for law in LAWS:
                run = with_law(variant, law)
                directory = out / f"{name}-{variant_label(variant)}-{law}"
                record = run_scenario(run, directory, plot=False)
                figures[law] = (value(record, "peak_force"), value(record, "post_seat_force"))
                if law == "improved":
                    plant, controller = event_time(record, "latch"), controller_latch_time(
                        directory)
                    if plant is not None and controller is not None:
                        lag = controller - plant
            (pp, ps), (ip, is_) = figures["paper"], figures["improved"]
            ok = ip <= pp and is_ <= ps
            worse += not ok
            print(f"| {name} | {variant_label(variant)} | {pp:.1f} | {ps:.1f} | {ip:.1f} "
                  f"| {is_:.1f} | {'yes' if ok else 'NO'} | {lag:+.2f} |", flush=True)
    print(f"\nrun outputs: {out}", file=sys.stderr)
    return 1 if worse else 0


if __name__ == "__main__":
    sys.exit(main())
