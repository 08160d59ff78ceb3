"""docs/cli.md "Exit codes": one table for every command, a test for every row.

Each row of the table names its test: a case of `test_exit_code` below (the command run
as a subprocess in that situation, its exit code and its stderr checked), or a test of
another module (the situations that need a whole bench and a controller, which those
modules already set up). `test_every_row_has_its_test` reads the table and fails on a
row without a test and on a case without a row, so table and tests cannot drift apart.

Every case checks the code and that nothing printed a traceback; an error code (other
than a verdict's) also has its one line `PROG: error: …` (or the controller's exit line).
Waits are for conditions with deadlines (tests/cli_process.py).
"""

from __future__ import annotations

import re
import signal
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from cli_process import HIL, SRA_CONTROLLER, Cli, dead_url

ROOT = Path(__file__).resolve().parents[1]
CLI_DOC = ROOT / "docs" / "cli.md"
EXIT_S = 30.0  # wall clock for a command to end once its situation is set up (busy machine)
LOST_S = 5.0  # from the bus's death to the command's exit: 0.5 s of failing receives
# (hil/canopen/bus_loss.py) + the 0.2 s wake of the command, with room for a busy machine


@dataclass(frozen=True)
class Outcome:
    code: int
    stderr: str


Case = Callable[[Path], Outcome]
CASES: dict[tuple[str, str], tuple[int, Case]] = {}


def case(command: str, situation: str, code: int) -> Callable[[Case], Case]:
    def register(fn: Case) -> Case:
        CASES[(command, situation)] = (code, fn)
        return fn
    return register


def _run(argv: list[str], timeout: float = EXIT_S) -> Outcome:
    with Cli(argv) as cli:
        code = cli.wait(timeout)
        return Outcome(code, cli.stderr)


def _bridge() -> tuple[Cli, str]:
    bridge = Cli([*HIL, "bridge"])
    return bridge, bridge.wait_for(r"channel: (ws://\S+)").group(1)


def _killed_under(argv: Callable[[str], list[str]], ready: str, stream: str = "stdout"
                  ) -> Outcome:
    """`argv(url)` on a bridge of its own, which is SIGKILLed once `ready` is printed."""
    bridge, url = _bridge()
    with bridge, Cli(argv(url)) as cli:
        cli.wait_for(ready, stream=stream)
        bridge.kill()
        killed = time.monotonic()
        code = cli.wait(EXIT_S)
        assert time.monotonic() - killed < LOST_S, cli.stderr
        return Outcome(code, cli.stderr)


def _signalled(argv: Callable[[str], list[str]], ready: str, stream: str = "stdout",
               with_bridge: bool = True) -> Outcome:
    """`argv(url)` (on a bridge of its own) SIGTERMed once `ready` is printed."""
    bridge, url = _bridge() if with_bridge else (None, "")
    try:
        with Cli(argv(url)) as cli:
            cli.wait_for(ready, stream=stream)
            cli.signal(signal.SIGTERM)
            return Outcome(cli.wait(EXIT_S), cli.stderr)
    finally:
        if bridge is not None:
            bridge.close()


# -- sra-controller ---------------------------------------------------------------------------

CONTROLLER_RUN = "sra-controller run"


@case("sra-controller fk / ik", "answered", 0)
def _fk(tmp: Path) -> Outcome:
    return _run([*SRA_CONTROLLER, "fk", "0", "0", "0", "0", "0", "0", "0"])


@case("sra-controller fk / ik", "no answer (ik: no valid branch)", 1)
def _ik_none(tmp: Path) -> Outcome:
    return _run([*SRA_CONTROLLER, "ik", "100", "0", "0", "0", "0", "0", "--theta2", "0"])


@case("sra-controller fk / ik", "bad input", 2)
def _ik_bad(tmp: Path) -> Outcome:
    return _run([*SRA_CONTROLLER, "ik", "nan", "0", "0", "0", "0", "0"])


@case("sra-controller check-config", "valid", 0)
def _check_ok(tmp: Path) -> Outcome:
    return _run([*SRA_CONTROLLER, "check-config"])


@case("sra-controller check-config", "invalid", 2)
def _check_bad(tmp: Path) -> Outcome:
    bad = tmp / "bad.yaml"
    bad.write_text("name: x\n", encoding="utf-8")
    return _run([*SRA_CONTROLLER, "check-config", str(bad)])


def _config_with_truncated_eds(tmp: Path) -> Path:
    """The packaged controller configuration with `eds.maestro` cut to its first 400 bytes."""
    import yaml

    from controller.config import default_config_path

    base = default_config_path()
    document = yaml.safe_load(base.read_text(encoding="utf-8"))
    paths = {k: (base.parent / v).resolve() for k, v in document["eds"].items()}
    truncated = tmp / "truncated.eds"
    truncated.write_text(paths["maestro"].read_text(encoding="utf-8")[:400], encoding="utf-8")
    document["eds"] = {**{k: str(v) for k, v in paths.items()}, "maestro": str(truncated)}
    document["arm"] = str(base.parent / document["arm"])
    config = tmp / "truncated_eds.yaml"
    config.write_text(yaml.safe_dump(document), encoding="utf-8")
    return config


@case("sra-controller check-config", "an EDS canopen cannot read or without the CiA 301 "
      "objects (names `eds.KEY`, the file, the problem)", 2)
def _check_bad_eds(tmp: Path) -> Outcome:
    return _run([*SRA_CONTROLLER, "check-config", str(_config_with_truncated_eds(tmp))])


@case("sra-controller check-config", "a YAML syntax error (one line `FILE:LINE:COLUMN: …`)", 2)
def _check_yaml_syntax(tmp: Path) -> Outcome:
    bad = tmp / "syntax.yaml"
    bad.write_text("name: x\nbus: {interface: [\n", encoding="utf-8")
    outcome = _run([*SRA_CONTROLLER, "check-config", str(bad)])
    assert f"error: {bad}:3:1: not valid YAML: " in outcome.stderr, outcome.stderr
    return outcome


@case(CONTROLLER_RUN, "an EDS canopen cannot read or without the CiA 301 objects (found "
      "before the bus is opened)", 2)
def _run_bad_eds(tmp: Path) -> Outcome:
    config = _config_with_truncated_eds(tmp)
    return _run([*SRA_CONTROLLER, "run", "--config", str(config), "-i", "remote", "-c",
                 dead_url()])


@case(CONTROLLER_RUN, "bad command line or configuration", 2)
def _run_bad(tmp: Path) -> Outcome:
    return _run([*SRA_CONTROLLER, "run", "--max-time", "-1"])


@case(CONTROLLER_RUN, "boot failed (no device answers)", 3)
def _run_no_devices(tmp: Path) -> Outcome:
    bridge, url = _bridge()
    with bridge:
        return _run([*SRA_CONTROLLER, "run", "-i", "remote", "-c", url])


@case(CONTROLLER_RUN, "no bridge at the URL", 5)
def _run_no_bridge(tmp: Path) -> Outcome:
    return _run([*SRA_CONTROLLER, "run", "-i", "remote", "-c", dead_url()])


@case(CONTROLLER_RUN, "SIGINT / SIGTERM", 130)
def _run_sigterm(tmp: Path) -> Outcome:
    return _signalled(lambda url: [*SRA_CONTROLLER, "run", "-i", "remote", "-c", url],
                      "booting", stream="stderr")


# -- hil device -------------------------------------------------------------------------------

DEVICE = "hil device"


def _device(url: str) -> list[str]:
    return [*HIL, "device", "generic", "--node-id", "5", "--heartbeat", "20",
            "-i", "remote", "-c", url]


@case(DEVICE, "stopped (Ctrl-C / SIGTERM)", 0)
def _device_stopped(tmp: Path) -> Outcome:
    return _signalled(_device, "Ctrl-C to stop")


@case(DEVICE, "bad input", 2)
def _device_bad(tmp: Path) -> Outcome:
    return _run([*HIL, "device", "generic", "--node-id", "200", "-i", "remote", "-c",
                 dead_url()])


@case(DEVICE, "no bridge at the URL", 5)
def _device_no_bridge(tmp: Path) -> Outcome:
    return _run(_device(dead_url()))


@case(DEVICE, "bus lost (bridge killed)", 5)
def _device_lost(tmp: Path) -> Outcome:
    return _killed_under(_device, "Ctrl-C to stop")


# -- hil monitor ------------------------------------------------------------------------------

MONITOR = "hil monitor"


def _monitor(url: str, *extra: str) -> list[str]:
    return [*HIL, "monitor", "-i", "remote", "-c", url, "--refresh", "0.1", *extra]


@case(MONITOR, "stopped (--duration, Ctrl-C, SIGTERM)", 0)
def _monitor_done(tmp: Path) -> Outcome:
    bridge, url = _bridge()
    with bridge:
        return _run(_monitor(url, "--duration", "0.5"))


@case(MONITOR, "bad input", 2)
def _monitor_bad(tmp: Path) -> Outcome:
    return _run([*HIL, "monitor", "-i", "remote", "-c", dead_url(), "--refresh", "0"])


@case(MONITOR, "no bridge at the URL", 5)
def _monitor_no_bridge(tmp: Path) -> Outcome:
    return _run(_monitor(dead_url()))


@case(MONITOR, "bus lost (bridge killed)", 5)
def _monitor_lost(tmp: Path) -> Outcome:
    return _killed_under(_monitor, r"\S")  # its first screen: it is reading the bus


# -- hil bridge -------------------------------------------------------------------------------

BRIDGE = "hil bridge"


@case(BRIDGE, "stopped (Ctrl-C / SIGTERM)", 0)
def _bridge_stopped(tmp: Path) -> Outcome:
    return _signalled(lambda url: [*HIL, "bridge"], "client flags", with_bridge=False)


@case(BRIDGE, "bad input (a non-loopback --host without --allow-non-loopback)", 2)
def _bridge_public(tmp: Path) -> Outcome:
    return _run([*HIL, "bridge", "--host", "0.0.0.0"])


@case(BRIDGE, "the port is taken", 5)
def _bridge_port_taken(tmp: Path) -> Outcome:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        return _run([*HIL, "bridge", "--port", str(taken.getsockname()[1])])


# -- hil bench --------------------------------------------------------------------------------

BENCH = "hil bench"


def _bench(tmp: Path, *bus: str) -> list[str]:
    return [*HIL, "bench", "--no-view", "--log-dir", str(tmp / "bench"), *bus]


@case(BENCH, "stopped (quit, end of input, Ctrl-C, SIGTERM, --duration)", 0)
def _bench_done(tmp: Path) -> Outcome:
    with Cli(_bench(tmp, "--bridge")) as bench:
        bench.wait_for("start your controller")
        assert bench.proc.stdin is not None
        bench.proc.stdin.write("quit\n")
        bench.proc.stdin.flush()
        return Outcome(bench.wait(EXIT_S), bench.stderr)


@case(BENCH, "bad input", 2)
def _bench_bad(tmp: Path) -> Outcome:
    return _run([*HIL, "bench", "--refresh", "0"])


@case(BENCH, "no bridge at the URL", 5)
def _bench_no_bridge(tmp: Path) -> Outcome:
    return _run(_bench(tmp, "-i", "remote", "-c", dead_url()))


@case(BENCH, "host bus lost (bridge killed)", 5)
def _bench_lost(tmp: Path) -> Outcome:
    return _killed_under(lambda url: _bench(tmp, "-i", "remote", "-c", url),
                         "start your controller")


# -- hil run / hil accept ---------------------------------------------------------------------


@case("hil run / hil accept", "bad input (hil run: no such scenario)", 2)
def _run_bad_scenario(tmp: Path) -> Outcome:
    return _run([*HIL, "run", str(tmp / "missing.yaml"), "-o", str(tmp / "out")])


@case("hil run / hil accept", "bad input (hil accept: no such suite)", 2)
def _accept_bad_suite(tmp: Path) -> Outcome:
    return _run([*HIL, "accept", str(tmp / "missing.yaml"), "-o", str(tmp / "out")])


@case("hil run / hil accept", "bad input found at load, before any bench (an unknown series "
      "column, a fault argument out of range, the arm-coupling limit, a controller override "
      "the controller's check-config refuses)", 2)
def _run_bad_override(tmp: Path) -> Outcome:
    scenario = tmp / "law.yaml"
    scenario.write_text("name: law\nbench: {plant: fig8_bench, duration: 5.0}\n"
                        "controller: {overrides: {control: {law: magic}}}\n", encoding="utf-8")
    outcome = _run([*HIL, "run", str(scenario), "-o", str(tmp / "out")])
    assert "law.yaml: controller.overrides.control.law: " in outcome.stderr, outcome.stderr
    assert not (tmp / "out").exists()
    return outcome


# -- hil report -------------------------------------------------------------------------------

REPORT = "hil report"


def _killed_run_dir(tmp: Path) -> Path:
    """A run directory as a SIGKILLed bench leaves it: a record stream without its end."""
    from types import SimpleNamespace

    from hil.bench.record_stream import RecordStream
    from hil.bench.runner import BenchResult
    from hil.scenario import Event, load_scenario
    from hil.scenario.stream import STREAM_FILE

    directory = tmp / "run"
    directory.mkdir()
    result = BenchResult(events=[Event("control_start", 0.0, 0)])
    result.rows += [{"t": 0.05 * c, "cycle": float(c), "contact_fz": 3.0 * c}
                    for c in range(100)]
    stream = RecordStream(directory / STREAM_FILE,
                          {"scenario": load_scenario("fig8_paper").to_mapping()})
    stream.follow(SimpleNamespace(result=result, controller=None))
    stream.close()
    return directory


@case(REPORT, "report written (whatever the run's verdict)", 0)
def _report_done(tmp: Path) -> Outcome:
    return _run([*HIL, "report", str(_killed_run_dir(tmp))])


@case(REPORT, "the report cannot be written", 1)
def _report_not_written(tmp: Path) -> Outcome:
    directory = _killed_run_dir(tmp)
    (directory / "plot.png").mkdir()  # a directory where the plot goes (root ignores modes)
    return _run([*HIL, "report", str(directory)])


@case(REPORT, "bad input: no run in RUN_DIR, or not a record stream", 2)
def _report_no_run(tmp: Path) -> Outcome:
    return _run([*HIL, "report", str(tmp)])


# -- the tests --------------------------------------------------------------------------------


@pytest.mark.xdist_group("bench")
@pytest.mark.parametrize(("command", "situation"), list(CASES), ids=lambda v: str(v))
def test_exit_code(command: str, situation: str, tmp_path: Path) -> None:
    code, run = CASES[(command, situation)]
    outcome = run(tmp_path)
    assert outcome.code == code, outcome.stderr
    assert "Traceback" not in outcome.stderr, outcome.stderr
    if code in (2, 3, 5):  # one line says why (the controller's is its exit line)
        errors = [line for line in outcome.stderr.splitlines()
                  if re.match(r"(hil \w+: error: |sra-controller: (error: |exit \d))", line)]
        assert len(errors) == 1, outcome.stderr


def _table() -> list[tuple[str, str, int, str]]:
    """(command, situation, code, test) of every row of docs/cli.md's exit-code table."""
    text = CLI_DOC.read_text(encoding="utf-8")
    section = text.split("## Exit codes", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[2].isdigit():
            command, situation, code, test = cells
            rows.append((command.strip("`"), situation, int(code), test.strip("`")))
    return rows


def test_every_row_has_its_test() -> None:
    rows = _table()
    assert len(rows) >= len(CASES)
    here = {(command, situation) for command, situation, _, test in rows if test == "case"}
    assert here == set(CASES), "rows and cases differ: " + repr(here ^ set(CASES))
    for command, situation, code, test in rows:
        if test == "case":
            assert CASES[(command, situation)][0] == code, (command, situation)
            continue
        path, _, name = test.partition("::")
        source = (ROOT / path).read_text(encoding="utf-8")
        assert re.search(rf"^def {re.escape(name)}\(", source, re.M), test
