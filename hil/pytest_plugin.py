"""The sra-hil pytest plugin: scenario runs as fixtures, their results in JUnit and HTML.

Registered through the ``pytest11`` entry point ``sra_hil`` (installing the package is
enough; ``-p no:sra_hil`` turns it off). A test names its scenario with a marker and gets
the run record from a fixture::

    import pytest

    from hil.pytest_plugin import verdict_summary

    @pytest.mark.hil
    @pytest.mark.hil_scenario("fig8_paper")
    def test_fig8(hil_record):
        assert hil_record.verdict == "PASS", verdict_summary(hil_record)

    def test_short_runs(hil_run_scenario):
        for seed in (0, 1):  # cut to 8 s: the controller is still docking when it ends
            record = hil_run_scenario("fig8_paper", seed=seed, duration=8.0, measurements=(),
                                      expect={"exit": "running"})
            assert record.verdict == "PASS"

Options (group "sra-hil"; each has an environment variable; the option wins over the
variable, the variable over the default):

``--hil-mode {lockstep,realtime}`` / ``SRA_HIL_MODE``
    the bench's time mode for every run; default: each scenario's own ``bench.mode``.
``--hil-log-dir DIR`` / ``SRA_HIL_LOG_DIR``
    where runs are written: ``DIR/<test node id>/<scenario>/`` (with ``--<worker>`` after
    the node id under pytest-xdist); default: the test's ``tmp_path/<scenario>/``.
``--hil-keep {always,failed,never}`` / ``SRA_HIL_KEEP``
    which run directories survive the test's teardown; default ``failed`` (only those of
    a test that failed in setup or call).
``--hil-bus BUS`` / ``SRA_HIL_BUS``
    ``bridge`` (default) or a python-can ``interface:channel`` such as ``socketcan:vcan0``.
    Scenario runs always serve the host bus on a loopback bridge (the bench starts the
    controller itself); the value is for tests of a controller running elsewhere, which
    take it from the ``hil_bus`` fixture (like ``hil bench``).

Markers: ``hil`` (the test runs a bench; added to every test that uses ``hil_record`` or
``hil_run_scenario``, so ``-m "not hil"`` leaves the benches out), ``hil_scenario(name)``
(a built-in scenario name or a scenario file, relative paths first tried next to the test
file) and ``hil_slow`` (a long scenario: ``-m "hil and not hil_slow"`` for a quick pass).

Fixtures: ``hil_options`` (session: the resolved options), ``hil_scenario`` (the marker's
Scenario), ``hil_run_scenario`` (run any scenario into the test's directory), ``hil_record``
(the marker's scenario run once), ``hil_bus`` (the ``--hil-bus`` bus; skips when there is
none). Each run adds JUnit properties ``<scenario>.<measurement>`` = ``value unit [low,
high] VERDICT`` and ``<scenario>.verdict`` (``--junitxml``), and with pytest-html
(``--html``) the run's plot and a link to its record.json (its text when the directory is
deleted by the keep policy). The properties are the test's ``user_properties`` (what
``record_property`` adds); the xunit2 schema has no testcase properties, so a CI that
validates it wants ``-o junit_family=legacy``. The fixtures do not fail a test on a
non-PASS verdict: the test asserts what it means (``verdict_summary`` says what went wrong).

Parallel and distributed runs (pytest-xdist): every bench owns its buses (ephemeral bridge
ports, unique virtual channel names), and the run directories are per test and per worker,
so workers share nothing but ``--hil-log-dir``::

    pytest -n 4 --dist loadfile                  # 4 local workers, one test file each
    pytest --dist loadfile --tx 2*ssh=user@rig1//python=python3 \\
        --tx ssh=user@rig2//python=python3 --rsyncdir hil --rsyncdir controller \\
        --rsyncdir drives --rsyncdir sensor --rsyncdir tests tests

On remote machines the dependencies must already be installed (``pip install -e
'.[test]'`` once, same Python), the rsynced copy is what runs (xdist puts its directory
first on the worker's sys.path), and a relative ``--hil-log-dir`` is relative to each worker's
directory: collect the artefacts from there (``--hil-keep failed`` keeps that small).
xdist's rsync support is deprecated (removal planned for xdist 4): the alternative is a
checkout on each machine and ``--tx ssh=...//chdir=path/to/checkout``. Realtime runs need
a quiet machine: give them fewer workers than cores.

Tests may replace :data:`RUNNER` (a callable with the signature of
``hil.bench.session.run_scenario``) to exercise the plugin without a bench.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import logging
import os
import re
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:  # the bench and scenario packages are imported on first use only
    from hil.canopen.busconfig import BusConfig
    from hil.scenario import RunRecord, Scenario

__all__ = [
    "ENV",
    "KEEP",
    "MODES",
    "RUNNER",
    "HilOptions",
    "ScenarioRunner",
    "resolve_options",
    "run_directory_name",
    "verdict_summary",
]

MODES = ("lockstep", "realtime")
KEEP = ("always", "failed", "never")
#: Option destination → its environment variable.
ENV = {
    "hil_mode": "SRA_HIL_MODE",
    "hil_log_dir": "SRA_HIL_LOG_DIR",
    "hil_keep": "SRA_HIL_KEEP",
    "hil_bus": "SRA_HIL_BUS",
}
#: Keyword arguments of ``hil_run_scenario`` passed to the runner, not to the scenario.
RUN_KEYWORDS = ("mode", "plot", "progress")

#: The scenario runner the fixtures call; None: ``hil.bench.session.run_scenario`` (looked
#: up at each call, so patching that works too). Tests put a fake here.
RUNNER: Callable[..., RunRecord] | None = None

_log = logging.getLogger("hil.pytest")
_UNSAFE = re.compile(r"[^A-Za-z0-9_.=+-]+")
_MAX_NAME = 120

_OPTIONS = pytest.StashKey["HilOptions"]()
_REPORTS = pytest.StashKey[dict[str, pytest.TestReport]]()
_RUNS = pytest.StashKey[list["_Run"]]()


# ====================================================================== options


@dataclass(frozen=True)
class HilOptions:
    """The resolved ``--hil-*`` options (option, else environment variable, else default)."""

    mode: str | None = None  # None: each scenario's own bench.mode
    log_dir: Path | None = None  # None: each test's tmp_path
    keep: str = "failed"
    bus: str = "bridge"

    @property
    def bus_interface(self) -> str | None:
        """The python-can interface of ``bus`` (None for the bridge)."""
        return None if self.bus == "bridge" else self.bus.split(":", 1)[0]

    @property
    def bus_channel(self) -> str | None:
        """The python-can channel of ``bus`` (None for the bridge)."""
        return None if self.bus == "bridge" else self.bus.split(":", 1)[1]

    def header(self) -> str:
        """The line pytest prints at the top of a session."""
        line = (f"sra-hil: mode={self.mode or 'scenario'}, "
                f"log dir={self.log_dir or 'tmp_path'}, keep={self.keep}")
        return line if self.bus == "bridge" else f"{line}, bus={self.bus}"


def _choice(value: str, choices: tuple[str, ...], where: str) -> str:
    if value not in choices:
        raise pytest.UsageError(f"{where}: expected one of {', '.join(choices)}, got {value!r}")
    return value


def _bus(value: str, where: str) -> str:
    interface, sep, channel = value.partition(":")
    if value != "bridge" and not (sep and interface and channel):
        raise pytest.UsageError(f"{where}: expected 'bridge' or a python-can "
                                f"interface:channel such as socketcan:vcan0, got {value!r}")
    return value


def resolve_options(config: pytest.Config) -> HilOptions:
    """The options of a session: the command line, else the environment, else defaults."""

    def given(dest: str) -> tuple[str | None, str]:
        value = config.getoption(dest, None)
        if value is not None:
            return str(value), "--" + dest.replace("_", "-")
        env = os.environ.get(ENV[dest], "").strip()
        return (env or None), ENV[dest]

    mode, where = given("hil_mode")
    if mode is not None:
        _choice(mode, MODES, where)
    log_dir, _ = given("hil_log_dir")
    keep, where = given("hil_keep")
    bus, where_bus = given("hil_bus")
    return HilOptions(
        mode=mode,
        log_dir=None if log_dir is None else (config.invocation_params.dir / log_dir).resolve(),
        keep="failed" if keep is None else _choice(keep, KEEP, where),
        bus="bridge" if bus is None else _bus(bus, where_bus),
    )


def pytest_addoption(parser: pytest.Parser) -> None:
    """The ``--hil-*`` options; defaults are None so an unset option falls back to env."""
    group = parser.getgroup("sra-hil", "sra-hil bench runs (option > environment > default)")
    group.addoption("--hil-mode", dest="hil_mode", choices=MODES, default=None,
                    help="bench time mode of every scenario run [env SRA_HIL_MODE; "
                         "default: each scenario's own bench.mode]")
    group.addoption("--hil-log-dir", dest="hil_log_dir", metavar="DIR", default=None,
                    help="write runs to DIR/<test id>/<scenario>/ [env SRA_HIL_LOG_DIR; "
                         "default: the test's tmp_path/<scenario>/]")
    group.addoption("--hil-keep", dest="hil_keep", choices=KEEP, default=None,
                    help="which run directories survive teardown [env SRA_HIL_KEEP; "
                         "default: failed, those of failed tests]")
    group.addoption("--hil-bus", dest="hil_bus", metavar="BUS", default=None,
                    help="'bridge' or a python-can interface:channel (socketcan:vcan0) for "
                         "tests using the hil_bus fixture; scenario runs always use a "
                         "bridge [env SRA_HIL_BUS; default: bridge]")


def pytest_configure(config: pytest.Config) -> None:
    """Register the markers (--strict-markers) and resolve the options once."""
    config.addinivalue_line("markers", "hil: the test runs an HIL bench (sra-hil)")
    config.addinivalue_line("markers", "hil_scenario(name): the built-in scenario or scenario "
                                       "file the hil_scenario/hil_record fixtures use")
    config.addinivalue_line("markers", "hil_slow: a long HIL scenario")
    config.stash[_OPTIONS] = resolve_options(config)


def pytest_report_header(config: pytest.Config) -> str:
    """One line with the options in effect, so a log says how its runs were made."""
    return config.stash[_OPTIONS].header()


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark tests that run benches ``hil``, so ``-m "not hil"`` leaves them out."""
    for item in items:
        names = getattr(item, "fixturenames", ())
        if ("hil_record" in names or "hil_run_scenario" in names) \
                and item.get_closest_marker("hil") is None:
            item.add_marker(pytest.mark.hil)


# ====================================================================== reports


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item,
                              call: pytest.CallInfo[None]) -> Iterator[None]:
    """Keep each phase's report (for the keep policy); add the runs' HTML extras at teardown.

    Extras go on the teardown report: by then the keep policy has run, so a link is only
    given to a directory that still exists. pytest-html shows every phase's extras.
    """
    outcome = yield
    report: pytest.TestReport = outcome.get_result()
    item.stash.setdefault(_REPORTS, {})[report.when] = report
    runs = item.stash.get(_RUNS, [])
    if report.when == "teardown" and runs and _html_active(item.config):
        report.extras = [*getattr(report, "extras", []), *_html_extras(runs)]  # type: ignore[attr-defined]


def _html_active(config: pytest.Config) -> bool:
    return config.pluginmanager.hasplugin("html") and bool(config.getoption("htmlpath", None))


def _html_extras(runs: list[_Run]) -> list[dict[str, Any]]:
    from pytest_html import extras

    out: list[dict[str, Any]] = []
    for run in runs:
        if run.png_b64 is not None:
            out.append(extras.png(run.png_b64, name=f"{run.name} plot"))
        record = run.directory / "record.json"
        if record.is_file():
            out.append(extras.url(record.as_uri(), name=f"{run.name} record.json"))
        elif run.record_json is not None:
            out.append(extras.text(run.record_json, name=f"{run.name} record.json"))
    return out


def _failed(item: pytest.Item) -> bool:
    return any(r.failed for r in item.stash.get(_REPORTS, {}).values())


# ====================================================================== fixtures


@dataclass
class _Run:
    """One run of a test: where it went, and what the HTML report shows of it."""

    name: str
    directory: Path
    png_b64: str | None = None
    record_json: str | None = None


def run_directory_name(text: str) -> str:
    """``text`` (a node id, a sweep child's name) as one safe, bounded path component."""
    safe = _UNSAFE.sub("_", text.replace("::", "__")).strip("._") or "run"
    if len(safe) <= _MAX_NAME:
        return safe
    import hashlib

    digest = hashlib.sha1(text.encode("utf-8")).hexdigest()[:10]
    return f"{safe[:_MAX_NAME - 11]}-{digest}"


def _test_directory(options: HilOptions, item: pytest.Item, tmp_path: Path) -> Path:
    if options.log_dir is None:
        return tmp_path  # already per test and per xdist worker
    name = run_directory_name(item.nodeid)
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker:
        name = f"{name}--{run_directory_name(worker)}"
    return options.log_dir / name


def _load(name: str | os.PathLike[str], near: Path | None = None) -> Scenario:
    """A built-in name, else a file (a relative path first looked for next to ``near``)."""
    from hil.scenario import builtin_scenarios, load_scenario

    if isinstance(name, str) and name in builtin_scenarios():
        return load_scenario(name)
    path = Path(name)
    if near is not None and not path.is_absolute() and (near / path).is_file():
        path = near / path
    return load_scenario(path)


def _refuse_sweep(scenario: Scenario) -> None:
    if scenario.sweep is not None:
        raise pytest.UsageError(
            f"scenario {scenario.name} is a sweep over {scenario.sweep.key} "
            f"({len(scenario.sweep.values)} runs): a fixture runs one scenario; run each "
            f"child with hil_run_scenario (for child in scenario.expand(): ...)")


def _with_overrides(scenario: Scenario, overrides: dict[str, Any]) -> Scenario:
    """Scenario fields, else bench fields, replaced (not re-validated: a test's own values)."""
    from hil.scenario.spec import BenchSpec, Scenario

    top = {f.name for f in dataclasses.fields(Scenario)}
    bench = {f.name for f in dataclasses.fields(BenchSpec)} - {"mode"}
    unknown = sorted(set(overrides) - top - bench)
    if unknown:
        raise TypeError(f"hil_run_scenario: unknown override(s) {', '.join(unknown)}; "
                        f"expected {', '.join(RUN_KEYWORDS)}, a Scenario field or a "
                        f"bench field ({', '.join(sorted(bench))})")
    if isinstance(overrides.get("expect"), dict):  # expect={"exit": "running"}, checked
        from hil.scenario.controller_outcome import Expectation

        overrides = {**overrides, "expect": Expectation.from_mapping(overrides["expect"])}
    bench_changes = {k: v for k, v in overrides.items() if k in bench and k not in top}
    if bench_changes:
        scenario = dataclasses.replace(
            scenario, bench=dataclasses.replace(scenario.bench, **bench_changes))
    top_changes = {k: v for k, v in overrides.items() if k in top}
    return dataclasses.replace(scenario, **top_changes) if top_changes else scenario


def verdict_summary(record: RunRecord) -> str:
    """What a run's verdict rests on, one line per measurement and note (assert messages)."""
    lines = [f"{record.name}: {record.verdict}"]
    lines += [f"  {m.name} = {m.describe()}" + (f" ({m.note})" if m.note else "")
              for m in record.measurements]
    lines += [f"  note: {n}" for n in record.notes]
    if record.location is not None:
        lines.append(f"  record: {record.location / 'record.json'}")
    return "\n".join(lines)


@dataclass
class ScenarioRunner:
    """``hil_run_scenario``: runs scenarios into the test's directory and reports them."""

    options: HilOptions
    directory: Path
    record_property: Callable[[str, object], None]
    near: Path | None = None
    runs: list[_Run] = field(default_factory=list)

    def __call__(self, scenario: Scenario | str | os.PathLike[str],
                 **overrides: Any) -> RunRecord:
        """Run one scenario; ``mode``/``plot``/``progress`` go to the runner, other keywords
        replace Scenario fields (``measurements=()``) or bench fields (``duration=8.0``)."""
        run_args = {k: overrides.pop(k) for k in RUN_KEYWORDS if k in overrides}
        if not hasattr(scenario, "bench"):
            scenario = _load(scenario, self.near)  # type: ignore[arg-type]
        scenario = _with_overrides(scenario, overrides)  # type: ignore[arg-type]
        _refuse_sweep(scenario)
        name = run_directory_name(scenario.name)
        used = {run.directory.name for run in self.runs}
        unique, n = name, 1
        while unique in used:  # the same scenario twice in one test: name-2, name-3, ...
            n += 1
            unique = f"{name}-{n}"
        out = self.directory / unique
        run_args.setdefault("mode", self.options.mode)
        run_args.setdefault("progress", _log.info)
        if RUNNER is None:  # the real bench: the controller judges its configuration first
            from hil.bench.controller_check import check_controller_configs

            check_controller_configs([scenario])
        run = _Run(scenario.name, out)
        self.runs.append(run)  # before the run: a crashed run's directory is still managed
        record = _runner()(scenario, out, **run_args)
        self._report(record, run)
        return record

    def _report(self, record: RunRecord, run: _Run) -> None:
        for m in record.measurements:
            self.record_property(f"{record.name}.{m.name}", m.describe())
        self.record_property(f"{record.name}.verdict", record.verdict)
        plot = run.directory / "plot.png"
        if plot.is_file():
            run.png_b64 = base64.b64encode(plot.read_bytes()).decode("ascii")
        record_file = run.directory / "record.json"
        if record_file.is_file():
            run.record_json = record_file.read_text(encoding="utf-8")
        _log.info("%s", verdict_summary(record))

    def cleanup(self, failed: bool) -> None:
        """Apply the keep policy to this test's runs."""
        keep = self.options.keep == "always" or (self.options.keep == "failed" and failed)
        if keep:
            return
        for run in self.runs:
            shutil.rmtree(run.directory, ignore_errors=True)
        if self.options.log_dir is not None and self.directory.is_dir():
            with contextlib.suppress(OSError):  # the per-test directory, if now empty
                self.directory.rmdir()


def _runner() -> Callable[..., RunRecord]:
    if RUNNER is not None:
        return RUNNER
    from hil.bench import session

    return session.run_scenario


@pytest.fixture(scope="session")
def hil_options(pytestconfig: pytest.Config) -> HilOptions:
    """The resolved ``--hil-*`` options (module docstring)."""
    return pytestconfig.stash[_OPTIONS]


@pytest.fixture
def hil_scenario(request: pytest.FixtureRequest) -> Scenario:
    """The Scenario the test's ``hil_scenario(name)`` marker names (not a sweep)."""
    marker = request.node.get_closest_marker("hil_scenario")
    if marker is None or len(marker.args) != 1:
        raise pytest.UsageError(f"{request.node.nodeid}: the hil_scenario and hil_record "
                                f"fixtures need @pytest.mark.hil_scenario(name)")
    scenario = _load(marker.args[0], request.node.path.parent)
    _refuse_sweep(scenario)
    return scenario


@pytest.fixture
def hil_run_scenario(request: pytest.FixtureRequest, hil_options: HilOptions,
                     tmp_path: Path) -> Iterator[ScenarioRunner]:
    """Run scenarios into ``<log dir>/<test>/<scenario>/``; applies the keep policy after."""
    item = request.node

    def record_property(name: str, value: object) -> None:
        # What the record_property fixture does, without its warning under the default
        # junit_family (xunit2) on every test that runs a bench.
        item.user_properties.append((name, value))

    runner = ScenarioRunner(hil_options, _test_directory(hil_options, item, tmp_path),
                            record_property, near=item.path.parent)
    item.stash[_RUNS] = runner.runs
    yield runner
    runner.cleanup(_failed(item))


@pytest.fixture
def hil_record(hil_scenario: Scenario, hil_run_scenario: ScenarioRunner) -> RunRecord:
    """The marker's scenario, run once."""
    return hil_run_scenario(hil_scenario)


@pytest.fixture
def hil_bus(hil_options: HilOptions) -> BusConfig:
    """The ``--hil-bus`` bus, for a bench serving a controller that runs elsewhere.

    Skips when there is none (``bridge``) or when a socketcan channel does not exist, so
    the suite runs on machines without the interface.
    """
    from hil.canopen.busconfig import BusConfig

    if hil_options.bus_interface is None:
        pytest.skip("no external bus: --hil-bus / SRA_HIL_BUS is 'bridge'")
    channel = hil_options.bus_channel or ""
    if hil_options.bus_interface == "socketcan" and not Path("/sys/class/net", channel).exists():
        pytest.skip(f"--hil-bus {hil_options.bus}: no network interface {channel!r} "
                    f"(e.g. sudo ip link add dev {channel} type vcan; "
                    f"sudo ip link set up {channel})")
    return BusConfig(hil_options.bus_interface, channel)


@pytest.fixture
def hil_bench(request: pytest.FixtureRequest, hil_options: HilOptions,
              tmp_path: Path) -> Iterator[Any]:
    """A running real-time bench with no controller: the test brings its own.

    The set-up (topology, plant, start pose) is the test's ``hil_scenario`` marker's, or
    ``fig8_paper``'s; the host bus is a bridge (``bench.arm.bridge.url``), or the
    ``--hil-bus`` bus when one is given. The bench records to the test's directory and is
    stopped and closed (logs complete) at teardown.
    """
    import math
    import threading

    from hil.bench.runner import Bench
    from hil.bench.session import build_settings
    from hil.canopen.busconfig import BusConfig

    marker = request.node.get_closest_marker("hil_scenario")
    scenario = _load(marker.args[0] if marker else "fig8_paper", request.node.path.parent)
    _refuse_sweep(scenario)
    directory = _test_directory(hil_options, request.node, tmp_path) / scenario.name
    settings, _ref, _topology = build_settings(scenario, directory, "realtime")
    host_bus = (BusConfig(hil_options.bus_interface, hil_options.bus_channel)
                if hil_options.bus_interface is not None else None)
    up = threading.Event()
    settings = dataclasses.replace(settings, start_controller=False, duration_s=math.inf,
                                   host_bus=host_bus, on_ready=lambda _bench: up.set())
    bench = Bench(settings, directory)
    thread = threading.Thread(target=bench.run, name="hil-bench", daemon=True)
    thread.start()
    while not (up.is_set() and bench.arm is not None and bench.arm.loop.running):
        if not thread.is_alive():
            raise RuntimeError(f"the bench did not come up: {bench.result.errors}")
        thread.join(0.02)
    try:
        yield bench
    finally:
        bench.request_stop("test finished")
        thread.join(30.0)
