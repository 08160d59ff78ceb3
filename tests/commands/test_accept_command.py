"""`hil accept`: the suite, its reports (also after Ctrl-C), -k, --list, suite-file errors.

Every test runs on the fake bench of conftest.py.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from hil.cli import main
from hil.scenario import builtin_scenarios, load_scenario

REPORTS = ("report.html", "junit.xml", "summary.json")
#: The default suite's runs: every built-in but example, sweeps expanded.
SUITE_RUNS = [child.name for name in builtin_scenarios() if name != "example"
              for child in load_scenario(name).expand()]
#: The sweeps' own records (sweep figures), each after its runs.
SWEEP_RECORDS = [f"{name}[sweep]" for name in builtin_scenarios() if name != "example"
                 and (s := load_scenario(name).sweep) is not None and s.figures]


def summary(out: Path) -> dict[str, Any]:
    return json.loads((out / "summary.json").read_text(encoding="utf-8"))


def test_default_suite_writes_the_reports(fake_bench: Any, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    fake_bench.verdicts["fig8_paper"] = "FAIL"
    out = tmp_path / "acc"
    assert main(["accept", "-o", str(out), "-q"]) == 1
    assert [c["name"] for c in fake_bench.calls] == SUITE_RUNS  # every built-in but example
    for call in fake_bench.calls:  # DIR/<name>/, a sweep's runs below that
        base = out / call["name"].split("[")[0]
        assert call["directory"] == base or call["directory"].parent == base
    for name in REPORTS:
        assert (out / name).is_file()
    data = summary(out)
    assert data["outcome"] == "FAIL"
    assert len(data["runs"]) == len(SUITE_RUNS) + len(SWEEP_RECORDS)
    assert {r["scenario"] for r in data["runs"]} >= set(SWEEP_RECORDS)
    suite = ET.parse(out / "junit.xml").getroot().find("testsuite")
    assert suite is not None and suite.get("failures") == "1"
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "data:image/png;base64," in html  # each run's plot, inline
    stdout = capsys.readouterr().out
    assert "scenario" in stdout and "failing" in stdout and "wall s" in stdout
    fig8 = next(line for line in stdout.splitlines() if line.startswith("fig8_paper "))
    assert "FAIL" in fig8 and "plateau_force" in fig8
    passed = len(SUITE_RUNS) - 1 + len(SWEEP_RECORDS)
    assert f"suite builtin: FAIL ({passed} PASS, 1 FAIL)" in stdout
    assert all(str(out / name) in stdout for name in REPORTS)


@pytest.mark.parametrize(("verdicts", "code"),
                         [({}, 0), ({"fig7_paper": "ERROR"}, 3),
                          ({"fig7_paper": "ERROR", "fig8_paper": "FAIL"}, 1)])
def test_exit_code_is_the_suite_verdict(verdicts: dict[str, str], code: int,
                                        fake_bench: Any, tmp_path: Path) -> None:
    fake_bench.verdicts.update(verdicts)
    assert main(["accept", "-o", str(tmp_path / "acc"), "-q", "-k", "_paper"]) == code


def test_k_filters_by_name(fake_bench: Any, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "acc"
    assert main(["accept", "-o", str(out), "-q", "-k", "fig8"]) == 0
    ran = [c["name"] for c in fake_bench.calls]
    assert ran == [n for n in SUITE_RUNS if "fig8" in n] and ran
    assert [r["scenario"] for r in summary(out)["runs"]] == ran
    assert main(["accept", "-o", str(out), "-k", "no_such_thing"]) == 2
    assert "-k no_such_thing: no run" in capsys.readouterr().err


def test_list_prints_and_runs_nothing(fake_bench: Any, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "acc"
    assert main(["accept", "--list", "-o", str(out), "--mode", "realtime"]) == 0
    stdout = capsys.readouterr().out
    listed = [line.split()[0] for line in stdout.splitlines()[1:] if line.strip()][:-1]
    assert listed == SUITE_RUNS and "example" not in listed
    assert "realtime" in stdout and f"{len(SUITE_RUNS)} run(s)" in stdout
    assert fake_bench.calls == [] and not out.exists()


def test_suite_file_with_paths_mode_and_a_sweep(
        fake_bench: Any, make_scenario: Callable[..., Path], tmp_path: Path) -> None:
    make_scenario("swept", extra="sweep: {key: bench.seed, values: [1, 2]}\n")
    (tmp_path / "suite.yaml").write_text(
        "name: nightly\nscenarios: [fig8_paper, swept.yaml]\nmode: realtime\n")
    out = tmp_path / "acc"
    assert main(["accept", str(tmp_path / "suite.yaml"), "-o", str(out), "-q"]) == 0
    assert [(c["directory"], c["mode"]) for c in fake_bench.calls] == [
        (out / "fig8_paper", "realtime"), (out / "swept" / "seed=1", "realtime"),
        (out / "swept" / "seed=2", "realtime")]
    assert [r["scenario"] for r in summary(out)["runs"]] == [
        "fig8_paper", "swept[bench.seed=1]", "swept[bench.seed=2]"]
    fake_bench.calls.clear()
    assert main(["accept", str(tmp_path / "suite.yaml"), "-o", str(out), "-q",
                 "--mode", "lockstep", "-k", "seed=2"]) == 0
    assert [c["mode"] for c in fake_bench.calls] == ["lockstep"]


@pytest.mark.parametrize(("text", "expected"), [
    ("name: s\nscenarios: [fig8_paper]\nmod: realtime\n",
     "mod: unknown key; expected one of name, scenarios, mode"),
    ("name: s\n", "scenarios: required key is missing"),
    ("name: s\nscenarios: fig8_paper\n", "scenarios: expected a list"),
    ("name: s\nscenarios: []\n", "scenarios: expected a non-empty list"),
    ("name: s\nscenarios: [fig8_paper, 3]\n", "scenarios[1]: expected a non-empty string"),
    ("name: s\nscenarios: [fig8_paper, fig8_paper]\n", "scenarios[1]: expected each "
                                                        "scenario once"),
    ("name: s\nscenarios: [fig8_paper]\nmode: fast\n",
     "mode: expected one of lockstep, realtime, got 'fast'"),
    ("name: s\nname: t\nscenarios: [fig8_paper]\n", "key 'name' given twice"),
    ("- fig8_paper\n", "expected a mapping"),
    ("name: s\nscenarios: [missing.yaml]\n", "scenarios[0]: "),
])
def test_bad_suite_file_is_exit_2_naming_file_and_key(
        text: str, expected: str, fake_bench: Any, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    suite = tmp_path / "suite.yaml"
    suite.write_text(text)
    assert main(["accept", str(suite), "-o", str(tmp_path / "acc")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"hil accept: error: {suite}: ") and expected in err
    assert fake_bench.calls == [] and not (tmp_path / "acc").exists()


def test_a_bad_scenario_of_the_suite_names_suite_scenario_and_key(
        fake_bench: Any, make_scenario: Callable[..., Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    bad = make_scenario("bad")
    bad.write_text(bad.read_text().replace("high: 1200.0", "high: lots"))
    (tmp_path / "suite.yaml").write_text("name: s\nscenarios: [fig8_paper, bad.yaml]\n")
    assert main(["accept", str(tmp_path / "suite.yaml")]) == 2
    err = capsys.readouterr().err
    assert "suite.yaml: scenarios[1]: " in err and "bad.yaml" in err
    assert "measurements[0].limits.high: expected a number, got 'lots'" in err


def test_ctrl_c_writes_the_reports_of_what_ran(fake_bench: Any, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    first, second = SUITE_RUNS[:2]
    fake_bench.interrupt = second
    out = tmp_path / "acc"
    assert main(["accept", "-o", str(out)]) == 130
    assert [c["name"] for c in fake_bench.calls] == [first, second]
    for name in REPORTS:
        assert (out / name).is_file()
    runs = summary(out)["runs"]
    assert [(r["scenario"], r["verdict"]) for r in runs] == [(first, "PASS"),
                                                             (second, "ABORTED")]
    record = (fake_bench.calls[1]["directory"] / "record.json").relative_to(out)
    assert runs[1]["record"] == record.as_posix()  # the interrupted run's record, read back
    err = capsys.readouterr().err
    assert f"interrupted; reports of what ran in {out}" in err
    assert f"{len(SUITE_RUNS) - 2} run(s) not started" in err
