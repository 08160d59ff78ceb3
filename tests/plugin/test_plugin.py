"""The sra-hil pytest plugin, run in inner pytest sessions (pytester) with a fake runner.

No bench runs here: the inner conftest puts a fake in ``hil.pytest_plugin.RUNNER`` that
writes a record with two measurements (one PASS, one FAIL) and a 1×1 plot.png, so these
tests check the plugin's own work (options, markers, directories, reports) in seconds.
"""

from __future__ import annotations

import base64
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

# Imported here, before any inner session: pytester's in-process runs drop the modules a run
# imported, and numpy (under hil.scenario) cannot be imported twice in one process.
import hil.canopen.busconfig
import hil.scenario  # noqa: F401
from hil.pytest_plugin import ENV, run_directory_name

pytest_plugins = ["pytester"]

PNG_B64 = ("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk+M9QDwADhgGAWjR9a"
           "wAAAABJRU5ErkJggg==")

FAKE_CONFTEST = f'''
import base64
import json
from pathlib import Path

import pytest

import hil.pytest_plugin as plugin
from hil.scenario import MeasurementResult, RecordWriter, RunRecord

PNG = base64.b64decode("{PNG_B64}")


def fake_run(scenario, directory, *, mode=None, progress=None, plot=True):
    """What run_scenario leaves: record.json, plot.png; call.json says how it was called."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    record = RunRecord(
        scenario={{"name": scenario.name}},
        verdict="FAIL",
        measurements=[
            MeasurementResult("peak_force", 340.0, "N", None, 1200.0, "PASS"),
            MeasurementResult("plateau_force", 250.0, "N", 288.0, 352.0, "FAIL"),
        ],
    )
    if plot:
        (out / "plot.png").write_bytes(PNG)
    RecordWriter(out).write(record)
    call = {{"name": scenario.name, "directory": str(out), "mode": mode,
            "duration": scenario.bench.duration,
            "measurements": len(scenario.measurements)}}
    (out / "call.json").write_text(json.dumps(call))
    return record


@pytest.fixture(autouse=True)
def _fake_runner(monkeypatch):
    monkeypatch.setattr(plugin, "RUNNER", fake_run)
'''

SWEEP_YAML = """\
name: swept
bench: {plant: fig8_bench, duration: 5.0}
sweep: {key: bench.seed, values: [0, 1]}
"""


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    """The inner sessions see no SRA_HIL_* of the caller, and are not xdist workers."""
    for name in (*ENV.values(), "PYTEST_XDIST_WORKER"):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture
def inner(pytester: pytest.Pytester) -> pytest.Pytester:
    pytester.makeconftest(FAKE_CONFTEST)
    return pytester


def calls(root: Path) -> list[dict[str, object]]:
    return [json.loads(p.read_text()) for p in sorted(root.rglob("call.json"))]


# ====================================================================== options


OPTIONS_TEST = """
def test_opts(hil_options):
    print("OPTS", hil_options.mode, hil_options.log_dir, hil_options.keep, hil_options.bus)
"""


@pytest.mark.parametrize(("args", "env", "expected"), [
    ((), {}, ("None", "None", "failed", "bridge")),
    ((), {"SRA_HIL_MODE": "realtime", "SRA_HIL_LOG_DIR": "envlogs", "SRA_HIL_KEEP": "never",
          "SRA_HIL_BUS": "socketcan:vcan0"},
     ("realtime", "<root>/envlogs", "never", "socketcan:vcan0")),
    (("--hil-mode=lockstep", "--hil-log-dir=optlogs", "--hil-keep=always",
      "--hil-bus=virtual:x"),
     {"SRA_HIL_MODE": "realtime", "SRA_HIL_LOG_DIR": "envlogs", "SRA_HIL_KEEP": "never",
      "SRA_HIL_BUS": "socketcan:vcan0"},
     ("lockstep", "<root>/optlogs", "always", "virtual:x")),
    (("--hil-keep=always",), {"SRA_HIL_MODE": "realtime"},
     ("realtime", "None", "always", "bridge")),
], ids=["defaults", "environment", "option-beats-environment", "mixed"])
def test_options_mirror_the_environment(inner: pytest.Pytester, monkeypatch: pytest.MonkeyPatch,
                                        args: tuple[str, ...], env: dict[str, str],
                                        expected: tuple[str, ...]) -> None:
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    inner.makepyfile(OPTIONS_TEST)
    result = inner.runpytest("-s", *args)
    result.assert_outcomes(passed=1)
    root = str(inner.path.resolve())
    mode, log_dir, keep, bus = (e.replace("<root>", root) for e in expected)
    result.stdout.fnmatch_lines([f"*OPTS {mode} {log_dir} {keep} {bus}"])
    shown_mode = "scenario" if mode == "None" else mode
    shown_dir = "tmp_path" if log_dir == "None" else log_dir
    header = f"sra-hil: mode={shown_mode}, log dir={shown_dir}, keep={keep}"
    result.stdout.fnmatch_lines([header if bus == "bridge" else f"{header}, bus={bus}"])


@pytest.mark.parametrize(("args", "env", "message"), [
    ((), {"SRA_HIL_MODE": "fast"}, "*SRA_HIL_MODE: expected one of lockstep, realtime*"),
    ((), {"SRA_HIL_KEEP": "sometimes"}, "*SRA_HIL_KEEP: expected one of always, failed*"),
    (("--hil-bus=vcan0",), {}, "*--hil-bus: expected 'bridge' or a python-can interface*"),
])
def test_bad_option_values_are_usage_errors(inner: pytest.Pytester,
                                            monkeypatch: pytest.MonkeyPatch,
                                            args: tuple[str, ...], env: dict[str, str],
                                            message: str) -> None:
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    inner.makepyfile(OPTIONS_TEST)
    result = inner.runpytest(*args)
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines([message])


def test_help_documents_options_and_variables(inner: pytest.Pytester) -> None:
    text = inner.runpytest("--help").stdout.str()
    assert "sra-hil bench runs (option > environment > default)" in text
    for option, variable in (("--hil-mode", "SRA_HIL_MODE"), ("--hil-log-dir", "SRA_HIL_LOG_DIR"),
                             ("--hil-keep", "SRA_HIL_KEEP"), ("--hil-bus", "SRA_HIL_BUS")):
        assert option in text
        assert variable in text


# ====================================================================== markers, fixtures


def test_markers_pass_strict_markers_and_hil_is_added(inner: pytest.Pytester) -> None:
    inner.makepyfile("""
        import pytest

        @pytest.mark.hil
        @pytest.mark.hil_slow
        @pytest.mark.hil_scenario("fig8_paper")
        def test_marked(hil_scenario):
            assert hil_scenario.name == "fig8_paper"

        @pytest.mark.hil_scenario("fig8_paper")
        def test_auto_marked(hil_record):
            assert hil_record.verdict == "FAIL"

        def test_plain():
            pass
    """)
    inner.runpytest("--strict-markers").assert_outcomes(passed=3)
    inner.runpytest("--strict-markers", "-m", "not hil").assert_outcomes(passed=1, deselected=2)
    inner.runpytest("--strict-markers", "-m", "hil and not hil_slow").assert_outcomes(
        passed=1, deselected=2)


def test_hil_scenario_needs_a_marker_and_refuses_sweeps(inner: pytest.Pytester) -> None:
    (inner.path / "scenarios").mkdir()
    (inner.path / "scenarios" / "swept.yaml").write_text(SWEEP_YAML)
    inner.makepyfile("""
        import pytest
        from hil.scenario import load_scenario

        def test_no_marker(hil_scenario):
            pass

        @pytest.mark.hil_scenario("scenarios/swept.yaml")
        def test_sweep(hil_record):
            pass

        def test_sweep_children(hil_run_scenario, request):
            path = request.path.parent / "scenarios" / "swept.yaml"
            names = [hil_run_scenario(child).name for child in load_scenario(path).expand()]
            assert names == ["swept[bench.seed=0]", "swept[bench.seed=1]"]
    """)
    result = inner.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, errors=2)
    result.stdout.fnmatch_lines([
        "*UsageError: *test_no_marker: the hil_scenario and hil_record fixtures need "
        "@pytest.mark.hil_scenario(name)",
        "*UsageError: scenario swept is a sweep over bench.seed (2 runs)*hil_run_scenario*",
    ])


def test_run_goes_to_tmp_path_and_takes_overrides(inner: pytest.Pytester) -> None:
    inner.makepyfile("""
        import pytest

        import shutil

        def test_runs(hil_run_scenario, tmp_path, request):
            first = hil_run_scenario("fig8_paper", duration=8.0, measurements=())
            again = hil_run_scenario("fig8_paper", mode="realtime")
            assert first.location == tmp_path / "fig8_paper"
            assert again.location == tmp_path / "fig8_paper-2"
            with pytest.raises(TypeError, match="unknown override.*bogus"):
                hil_run_scenario("fig8_paper", bogus=1)
            for record in (first, again):  # for the outer test to read
                shutil.copytree(record.location, request.config.rootpath / "seen"
                                / record.location.name)
    """)
    inner.runpytest("--hil-mode=lockstep", "--hil-keep=always").assert_outcomes(passed=1)
    first, again = calls(inner.path / "seen")
    assert (first["mode"], first["duration"], first["measurements"]) == ("lockstep", 8.0, 0)
    assert (again["mode"], again["duration"], again["measurements"]) == ("realtime", 120.0, 5)


def test_hil_bus_fixture_skips_without_an_external_bus(inner: pytest.Pytester) -> None:
    inner.makepyfile("""
        def test_bus(hil_bus):
            print("BUS", hil_bus.interface, hil_bus.channel)
    """)
    inner.runpytest("-rs").stdout.fnmatch_lines(["*SKIPPED*no external bus*'bridge'*"])
    inner.runpytest("-rs", "--hil-bus=socketcan:nosuchcan7").stdout.fnmatch_lines(
        ["*SKIPPED*no network interface 'nosuchcan7'*"])
    result = inner.runpytest("-s", "--hil-bus=virtual:bench1")
    result.assert_outcomes(passed=1)
    result.stdout.fnmatch_lines(["*BUS virtual bench1"])


# ====================================================================== reports


RECORD_TEST = """
import pytest

@pytest.mark.hil_scenario("fig8_paper")
def test_fig8(hil_record):
    assert hil_record.verdict == "FAIL"
"""


def test_junit_has_a_property_per_measurement_and_the_verdict(inner: pytest.Pytester) -> None:
    inner.makepyfile(RECORD_TEST)
    inner.runpytest("--junitxml=junit.xml").assert_outcomes(passed=1)
    root = ET.parse(inner.path / "junit.xml").getroot()
    props = {p.get("name"): p.get("value") for p in root.iter("property")}
    assert props == {
        "fig8_paper.peak_force": "340 N [-inf, 1200] PASS",
        "fig8_paper.plateau_force": "250 N [288, 352] FAIL",
        "fig8_paper.verdict": "FAIL",
    }


@pytest.mark.parametrize("keep", ["failed", "never"])
def test_html_report_embeds_the_plot(inner: pytest.Pytester, keep: str) -> None:
    pytest.importorskip("pytest_html")
    inner.makepyfile(RECORD_TEST)
    inner.runpytest("--html=report.html", "--self-contained-html",
                    f"--hil-keep={keep}").assert_outcomes(passed=1)
    html = (inner.path / "report.html").read_text(encoding="utf-8")
    assert PNG_B64 in html
    assert "fig8_paper plot" in html
    # The run passed, so its directory is gone: record.json's text, not a link to it.
    assert "fig8_paper record.json" in html
    assert "file://" not in html


def test_html_report_links_a_kept_record(inner: pytest.Pytester) -> None:
    pytest.importorskip("pytest_html")
    inner.makepyfile(RECORD_TEST)
    inner.runpytest("--html=report.html", "--self-contained-html", "--hil-keep=always",
                    "--hil-log-dir=logs").assert_outcomes(passed=1)
    html = (inner.path / "report.html").read_text(encoding="utf-8")
    assert PNG_B64 in html
    link = (inner.path / "logs" / "test_html_report_links_a_kept_record.py__test_fig8"
            / "fig8_paper" / "record.json").resolve().as_uri()
    assert link in html


# ====================================================================== keep policy


KEEP_TEST = """
def test_passes(hil_run_scenario):
    hil_run_scenario("fig8_paper")

def test_fails(hil_run_scenario):
    hil_run_scenario("fig8_paper")
    assert False, "the test failed"
"""


@pytest.mark.parametrize(("keep", "kept"), [
    ("always", {"test_passes", "test_fails"}),
    ("failed", {"test_fails"}),
    ("never", set()),
])
def test_keep_policy(inner: pytest.Pytester, keep: str, kept: set[str]) -> None:
    inner.makepyfile(test_keep=KEEP_TEST)
    inner.runpytest("--hil-log-dir=logs", f"--hil-keep={keep}").assert_outcomes(
        passed=1, failed=1)
    logs = inner.path / "logs"
    for name in ("test_passes", "test_fails"):
        test_dir = logs / run_directory_name(f"test_keep.py::{name}")
        assert (test_dir / "fig8_paper" / "record.json").is_file() == (name in kept), name
        assert test_dir.exists() == (name in kept), "an emptied test directory is removed"


def test_directory_names_are_safe_and_bounded() -> None:
    assert run_directory_name("tests/a.py::test_x[p/1]") == "tests_a.py__test_x_p_1"
    assert run_directory_name("swept[bench.seed=0]") == "swept_bench.seed=0"
    long = run_directory_name("t.py::test_" + "x" * 300)
    assert len(long) == 120 and re.fullmatch(r"[\w.=+-]+-[0-9a-f]{10}", long)
    assert long != run_directory_name("t.py::test_" + "x" * 301)


# ====================================================================== xdist


def test_xdist_workers_get_their_own_directories(inner: pytest.Pytester) -> None:
    pytest.importorskip("xdist")
    inner.makepyfile(test_a=KEEP_TEST.replace("test_fails", "test_second"))
    inner.makepyfile(test_b="def test_b(hil_run_scenario):\n    hil_run_scenario('fig8_paper')\n")
    result = inner.runpytest_subprocess("-n", "2", "-p", "no:cacheprovider",
                                        "--hil-log-dir=logs", "--hil-keep=always")
    result.assert_outcomes(passed=2, failed=1)
    dirs = [Path(str(c["directory"])) for c in calls(inner.path / "logs")]
    assert len(dirs) == len(set(dirs)) == 3
    workers = {re.search(r"--(gw\d+)$", d.parent.name).group(1) for d in dirs}  # type: ignore[union-attr]
    assert workers <= {"gw0", "gw1"} and workers
    assert all(d.name == "fig8_paper" and d.parent.parent == (inner.path / "logs").resolve()
               for d in dirs)


def test_png_constant_is_a_png() -> None:
    assert base64.b64decode(PNG_B64).startswith(b"\x89PNG\r\n\x1a\n")
