"""`hil run`: exit code = verdict, the summary and JSON, directories, bad files, Ctrl-C.

All but the last test use the fake bench of conftest.py; the last runs a real 6 s bench
in a subprocess, the way a user does.
"""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from hil.cli import main
from hil.commands.scenario_output import Progress, overall_verdict
from hil.scenario import RunRecord, load_record

SWEEP = """\
sweep:
  key: bench.plant_overrides.seat_stiffness
  values: [10000.0, 40000.0]
"""


@pytest.mark.parametrize(("verdict", "code"),
                         [("PASS", 0), ("FAIL", 1), ("ERROR", 3), ("ABORTED", 4)])
def test_exit_code_is_the_verdict(verdict: str, code: int, fake_bench: Any,
                                  make_scenario: Callable[..., Path], tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    fake_bench.verdicts["tiny"] = verdict
    out = tmp_path / "out"
    assert main(["run", str(make_scenario()), "-o", str(out), "-q"]) == code
    stdout, stderr = capsys.readouterr()
    assert stderr == ""  # -q: no progress
    assert f"tiny: {verdict}" in stdout
    assert str(out / "record.json") in stdout
    assert load_record(out).verdict == verdict
    if verdict == "FAIL":
        assert "plateau_force" in stdout and "[288, 352]" in stdout
    if verdict == "ERROR":
        assert "event 'seated' did not occur" in stdout  # why it could not judge


def test_summary_names_measurements_paths_and_timing(
        fake_bench: Any, make_scenario: Callable[..., Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["run", str(make_scenario()), "-o", str(out)]) == 0
    stdout, stderr = capsys.readouterr()
    for text in ("measurement", "peak", "234.3", "[-inf, 1200]", "PASS",
                 str(out / "plot.png"), f"host: {out / 'bus_host.blf'}",
                 "wall 0.0 s, bench 6.0 s, real-time factor 600.00"):
        assert text in stdout
    assert "hil run: [1/1] tiny: bench up" in stderr  # progress: plain lines, not a tty
    assert "\r" not in stderr
    assert fake_bench.calls[0]["mode"] is None and fake_bench.calls[0]["plot"] is True


def test_json_output_parses(fake_bench: Any, make_scenario: Callable[..., Path],
                            tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["run", str(make_scenario()), "-o", str(out), "--json", "-q"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["verdict"] == "PASS"
    assert data["location"] == str(out)
    assert [m["name"] for m in data["measurements"]] == ["peak", "final_gap"]
    assert RunRecord.from_dict(data).verdict == "PASS"  # the record's own JSON form


def test_sweep_runs_in_subdirectories(fake_bench: Any, make_scenario: Callable[..., Path],
                                      tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    fake_bench.verdicts["tiny[bench.plant_overrides.seat_stiffness=40000.0]"] = "FAIL"
    out = tmp_path / "out"
    path = make_scenario(extra=SWEEP)
    assert main(["run", str(path), "-o", str(out), "--json", "-q", "--mode", "realtime",
                 "--no-plot"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert [d["verdict"] for d in data] == ["PASS", "FAIL"]
    dirs = [call["directory"] for call in fake_bench.calls]
    assert dirs == [out / "seat_stiffness=10000.0", out / "seat_stiffness=40000.0"]
    assert all((d / "record.json").is_file() for d in dirs)
    assert {(c["mode"], c["plot"]) for c in fake_bench.calls} == {("realtime", False)}


def test_several_scenarios_and_the_default_directory(
        fake_bench: Any, make_scenario: Callable[..., Path], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    first, second = make_scenario("one"), make_scenario("two")
    fake_bench.verdicts["two"] = "ERROR"
    assert main(["run", str(first), str(second), str(first), "-q"]) == 3
    dirs = [call["directory"] for call in fake_bench.calls]
    assert [d.parent for d in dirs] == [Path("hil-runs")] * 3
    assert dirs[0].name.startswith("one-") and dirs[0].name.endswith("Z")
    assert dirs[2].name == dirs[0].name + "-2"  # the same scenario twice: two directories
    assert "overall: ERROR (2 PASS, 1 ERROR)" in capsys.readouterr().out


def test_bad_scenario_path_is_exit_2_naming_the_file(
        fake_bench: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.yaml"
    assert main(["run", str(missing)]) == 2
    assert f"hil run: error: {missing}: no such file" in capsys.readouterr().err
    assert fake_bench.calls == []


def test_bad_key_is_exit_2_naming_file_and_key(
        fake_bench: Any, make_scenario: Callable[..., Path],
        capsys: pytest.CaptureFixture[str]) -> None:
    good = make_scenario("good")
    bad = make_scenario("bad")
    bad.write_text(bad.read_text().replace("duration", "duratoin"))
    assert main(["run", str(good), str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "bench.duratoin: unknown key" in err
    assert fake_bench.calls == []  # validated before any bench starts


def test_a_bad_expected_outcome_is_exit_2_before_any_bench_starts(
        fake_bench: Any, make_scenario: Callable[..., Path],
        capsys: pytest.CaptureFixture[str]) -> None:
    good = make_scenario("good")
    bad = make_scenario("bad", "expect: {exit: 4, trip: [ft_stal]}\n")
    assert main(["run", str(good), str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"hil run: error: {bad}: expect.trip[0]: expected one of ")
    assert "ft_stale" in err and err.count("\n") == 1  # one line, no traceback
    assert fake_bench.calls == []


def test_ctrl_c_is_exit_130_and_says_where_the_record_is(
        fake_bench: Any, make_scenario: Callable[..., Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    fake_bench.interrupt = "tiny[bench.plant_overrides.seat_stiffness=10000.0]"
    out = tmp_path / "out"
    assert main(["run", str(make_scenario(extra=SWEEP)), "-o", str(out)]) == 130
    stdout, stderr = capsys.readouterr()
    where = out / "seat_stiffness=10000.0" / "record.json"
    assert f"interrupted; record: {where}" in stderr
    assert "1 run(s) not started" in stderr
    assert load_record(where).verdict == "ABORTED"
    assert "ABORTED" in stdout
    assert len(fake_bench.calls) == 1


def test_an_aborted_run_stops_the_rest(fake_bench: Any, make_scenario: Callable[..., Path],
                                       tmp_path: Path) -> None:
    fake_bench.verdicts["tiny[bench.plant_overrides.seat_stiffness=10000.0]"] = "ABORTED"
    assert main(["run", str(make_scenario(extra=SWEEP)), "-o", str(tmp_path / "o"),
                 "-q"]) == 4
    assert len(fake_bench.calls) == 1  # the bench caught a Ctrl-C: nothing else starts


@pytest.mark.parametrize(("verdicts", "folded"), [
    ((), "PASS"), (("PASS", "PASS"), "PASS"), (("ERROR", "FAIL", "ABORTED"), "FAIL"),
    (("PASS", "ERROR", "ABORTED"), "ABORTED"), (("PASS", "ERROR"), "ERROR"),
])
def test_verdicts_fold(verdicts: tuple[str, ...], folded: str) -> None:
    assert overall_verdict([RunRecord(scenario={}, verdict=v) for v in verdicts]) == folded


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_redraws_one_line_on_a_terminal() -> None:
    stream = _Terminal()
    with Progress("hil run", stream, interval=0.005) as progress:
        progress.start(0, 2, "tiny")
        progress.phase("tiny: bench up")
        time.sleep(0.05)  # the thread redraws in the meantime
        progress.finish(RunRecord(scenario={"name": "tiny"}, verdict="PASS"))
    text = stream.getvalue()
    assert text.count("tiny: bench up") > 2  # redrawn, spinner and time moving
    assert "\r| [----------] 1/2 tiny: bench up" in text
    assert "\x1b[K" in text
    assert re.search(r"\r\x1b\[Khil run: \[1/2\] tiny: PASS \(0\.\d s\)\n$", text)


def test_real_bench_end_to_end(tmp_path: Path) -> None:
    """A 6 s lockstep docking start on the real bench, as a user types it (the controller
    still docking when the bench ends the run: the outcome expected is ``running``)."""
    path = tmp_path / "peak.yaml"
    path.write_text(
        "name: e2e_peak\n"
        "bench: {plant: fig8_bench, duration: 6.0}\n"
        "expect: {exit: running}\n"
        "measurements:\n"
        "  - {name: peak, kind: max, signal: contact_fz, window: {from: start, to: end},\n"
        "     unit: N, limits: {high: 1200.0}}\n", encoding="utf-8")
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(path)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=240, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "peak" in done.stdout and "e2e_peak: PASS" in done.stdout
    (run_dir,) = (tmp_path / "hil-runs").iterdir()
    record = load_record(run_dir)
    assert record.verdict == "PASS" and record.timing.bench_s == pytest.approx(6.0, abs=0.1)
    assert (run_dir / "plot.png").is_file() and record.bus_logs


def test_bus_log_format_is_passed_by_suffix_and_a_bad_one_is_refused(
        fake_bench: Any, make_scenario: Callable[..., Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(make_scenario()), "-o", str(tmp_path / "a"), "-q",
                 "--bus-log-format", "asc"]) == 0
    assert fake_bench.calls[-1]["log_suffix"] == ".asc"
    assert main(["run", str(make_scenario()), "-o", str(tmp_path / "b"), "-q",
                 "--bus-log-format", ".xyz"]) == 2
    assert "--bus-log-format: expected one of" in capsys.readouterr().err
