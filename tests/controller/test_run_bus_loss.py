"""`sra-controller run` when its bus goes away: exit 5, one line, the cycle log's end line.

Issue 14 part 1. The bench is a real `hil bench` process (its host bus on its own bridge),
the controller a real `sra-controller run` process given the printed bridge URL; the bench
is SIGKILLed at a cycle drawn by a seeded random choice (a few runs, each reproducible by
its seed), after the control loop has run that many cycles by the controller's cycle log.
A SIGKILLed bench closes nothing: the controller's socket just ends, which is the bus loss
of a cable pulled out of a bridge. Expected (docs/cli.md): exit 5, no traceback, exactly
one line naming the bus loss (the exit line, with the quick stop's fate), and the cycle
log's last line `{"event": "end", "exit_code": 5, "reason": "bus lost: …"}`.

The second test loses the bus during the boot (a bare `hil bridge`, no devices: the boot
waits for boot-ups) and checks the same, without a bench.
"""

from __future__ import annotations

import json
import random
import re
from pathlib import Path

import pytest
from cli_process import HIL, SRA_CONTROLLER, Cli, wait_until

pytestmark = pytest.mark.xdist_group("bench")

SEEDS = (14, 1401)  # a few runs; the cycle each kills at is printed on failure
KILL_CYCLES = (1, 80)  # control cycles (50 ms) after the loop started: 0.05 .. 4 s
EXIT_S = 15.0  # wall clock from the kill to the controller's exit, busy machine included
BOOT_S = 60.0  # wall clock for the controller's boot and first cycles on a busy machine


def _cycles(log: Path) -> list[dict]:
    if not log.exists():
        return []
    lines = log.read_text(encoding="utf-8").splitlines()
    return [json.loads(line) for line in lines if line.endswith("}")]


def _check_bus_loss(controller: Cli, code: int, log: Path) -> dict:
    err = controller.stderr
    assert code == 5, err
    assert "Traceback" not in err and "Exception" not in err, err
    lost = [line for line in err.splitlines() if "bus lost" in line]
    assert len(lost) == 1, err
    assert lost[0] == err.splitlines()[-1] and "exit 5 (bus_error): bus lost" in lost[0]
    end = _cycles(log)[-1]
    assert end["event"] == "end" and end["exit_code"] == 5, end
    assert end["reason"].startswith("bus lost: ") and end["reason"] in lost[0], end
    return end


@pytest.mark.parametrize("seed", SEEDS)
def test_killing_the_bench_at_a_random_cycle_is_exit_5_with_the_end_line(
        seed: int, tmp_path: Path) -> None:
    kill_at = random.Random(seed).randint(*KILL_CYCLES)
    log = tmp_path / "cycles.jsonl"
    with Cli([*HIL, "bench", "--no-view", "--bridge", "--log-dir", str(tmp_path / "bench")]
             ) as bench:
        hint = bench.wait_for(r"start your controller: sra-controller run (.*)").group(1)
        with Cli([*SRA_CONTROLLER, "run", *hint.split(), "--cycle-log", str(log)]) as ctl:
            wait_until(lambda: any(c.get("cycle", -1) >= kill_at for c in _cycles(log))
                       or ctl.proc.poll() is not None, BOOT_S,
                       f"cycle {kill_at} in the controller's log (seed {seed})")
            assert ctl.proc.poll() is None, ctl.stderr
            bench.kill()
            end = _check_bus_loss(ctl, ctl.wait(EXIT_S), log)
    assert end["cycle"] >= kill_at
    assert "quick stop" in end["reason"]
    states = {c["state"] for c in _cycles(log) if "event" not in c}
    assert "aborted" not in states  # no trip, no abort: the bus went, nothing else


def test_losing_the_bridge_during_the_boot_is_exit_5(tmp_path: Path) -> None:
    log = tmp_path / "cycles.jsonl"
    with Cli([*HIL, "bridge"]) as bridge:
        url = bridge.wait_for(r"channel: (ws://\S+)").group(1)
        with Cli([*SRA_CONTROLLER, "run", "-i", "remote", "-c", url, "--cycle-log", str(log)]
                 ) as ctl:
            ctl.wait_for(r"booting", BOOT_S, stream="stderr")
            bridge.kill()
            end = _check_bus_loss(ctl, ctl.wait(EXIT_S), log)
    assert re.match(r"bus lost: ", end["reason"]) and end["state"] == "boot"
    assert "(during the boot)" in ctl.stderr
