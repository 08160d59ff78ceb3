"""`sra-controller run` as a separate process against the emulated sra7 arm across the bridge.

Issue 5's "done when": the controller boots the emulated arm of the devices issue across
the bridge and holds position with the impedance active. The arm runs in real time in
this process (its host bus served by a LoopbackBridge on 127.0.0.1); the controller is a
subprocess given only the bridge URL, `--hold` (bias capture, then the impedance holds the
start pose) and `--max-time`.

Tolerance of the hold: with no contact the law sees only the sensor's noise (0.3–0.6 N
standard deviation) minus its captured bias. The Z axis is a pure damper (B = 8e4 N·s/m),
so a residual bias error ε (≤ 0.6 N/√20 ≈ 0.13 N after 20 averaged samples) drifts it at
ε/B ≈ 1.7 µm/s: 5 µm in 3 s; the X/Y and rotational axes are springs and do not drift.
5 µm at the 7 m reach of the arm is under 1e-6 rad of joint motion; 1e-4 rad (0.7 mm at the
tool) leaves room for the quantisation of one count and the servo's settling while
staying far below any visible motion.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hil.assembly import EmulatedArm, build_emulated_arm
from hil.bench.runner import start_pose_topology
from hil.topology import load_topology

pytestmark = pytest.mark.xdist_group("bench")

START = tuple(math.radians(a) for a in (0.0, 0.0, 30.0, -60.0, 30.0, 0.0, 0.0))
HOLD_S = 3.0
TOLERANCE_RAD = 1e-4


@pytest.fixture
def arm() -> Iterator[EmulatedArm]:
    emulated = build_emulated_arm(start_pose_topology(load_topology(), START), bridge=True)
    emulated.loop.start_realtime()
    try:
        yield emulated
    finally:
        emulated.close()


def _run(
    arm: EmulatedArm, tmp_path: Path, *extra: str
) -> tuple[subprocess.CompletedProcess[str], list[dict]]:
    assert arm.bridge is not None
    log = tmp_path / "cycles.jsonl"
    argv = [sys.executable, "-m", "controller.cli", "run", "-i", "remote", "-c", arm.bridge.url,
            "--cycle-log", str(log), *extra]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    lines = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    return done, lines


def test_run_boots_across_the_bridge_and_holds_position_with_impedance(
    arm: EmulatedArm, tmp_path: Path
) -> None:
    done, lines = _run(arm, tmp_path, "--hold", "--max-time", str(HOLD_S))
    assert done.returncode == 0, done.stderr
    assert "boot complete" in done.stderr and "bias → hold" in done.stderr
    cycles = [line for line in lines if "cycle" in line and "event" not in line]
    held = [line for line in cycles if line["state"] == "hold"]
    assert len(held) >= round((HOLD_S - 1.5) / 0.05)  # 1 s of bias capture before the hold
    assert all(line["law"] and line["ft"]["bias_ready"] for line in held)  # impedance on
    assert all(line["controlword"] == 0x1F and not line["trips"] for line in cycles)
    setpoints = np.array([line["q_setpoint"] for line in held])
    measured = np.array([line["q_measured"] for line in held])
    assert np.max(np.abs(setpoints - np.array(START))) < TOLERANCE_RAD
    assert np.max(np.abs(measured - np.array(START))) < TOLERANCE_RAD
    assert lines[-1] == {"event": "end", "exit_code": 0, "cycle": lines[-1]["cycle"],
                         "reason": f"--max-time {HOLD_S:g} s reached", "state": "hold"}


def test_bad_configuration_is_exit_2_with_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n", encoding="utf-8")
    done = subprocess.run([sys.executable, "-m", "controller.cli", "run", "--config", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert f"{bad}: missing key 'bus'" in done.stderr


def test_check_config_accepts_the_packaged_file_and_names_a_bad_key(tmp_path: Path) -> None:
    ok = subprocess.run([sys.executable, "-m", "controller.cli", "check-config"],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "OK: sra7" in ok.stdout
    packaged = Path(__file__).resolve().parents[2] / "controller" / "data"
    text = (packaged / "controller_sra7.yaml").read_text(encoding="utf-8")
    bad = tmp_path / "controller.yaml"
    bad.write_text(text.replace("  pdo: 0.02", "  pdo: 0.5").replace(
        "../../drives", str(packaged.parent.parent / "drives")).replace(
        "../../sensor", str(packaged.parent.parent / "sensor")).replace(
        "arm: arm_sra7.yaml", f"arm: {packaged / 'arm_sra7.yaml'}"), encoding="utf-8")
    done = subprocess.run([sys.executable, "-m", "controller.cli", "check-config", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "timeouts.pdo: expected less than sync.period" in done.stderr
