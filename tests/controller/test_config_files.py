"""The files a controller configuration names are read before any frame (issue 14, part 4).

Each EDS is read with canopen's own import and must hold the CiA 301 mandatory objects
(controller/eds_check.py); a YAML syntax error is one line `FILE:LINE:COLUMN: problem`.
`check-config` and `run` both refuse a bad file with exit 2 before opening a bus: `run` is
pointed at a bus that does not exist (a dead bridge URL), so reaching the bus would be
exit 5 and reaching the boot exit 3 — exit 2 proves the check came first.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from cli_process import SRA_CONTROLLER, dead_url

from controller.config import ConfigError, default_config_path, load_config

DEFAULT_PATH = default_config_path()
BASE = DEFAULT_PATH.parent
MAESTRO_EDS = (BASE / "../../drives/data/maestro.eds").resolve()
RUN_S = 60.0  # wall clock for a refusing command on a busy machine (it does no waiting)


def _config_with_maestro_eds(tmp_path: Path, eds_text: str) -> Path:
    """A copy of the packaged configuration whose `eds.maestro` is a file with `eds_text`."""
    eds = tmp_path / "maestro_broken.eds"
    eds.write_text(eds_text, encoding="utf-8")
    document = yaml.safe_load(DEFAULT_PATH.read_text(encoding="utf-8"))
    document["eds"] = {k: str((BASE / v).resolve()) for k, v in document["eds"].items()}
    document["eds"]["maestro"] = str(eds)
    document["arm"] = str(BASE / document["arm"])
    config = tmp_path / "run.yaml"
    config.write_text(yaml.safe_dump(document), encoding="utf-8")
    return config


def _without_identity(text: str) -> str:
    """The EDS without its 0x1018 sections (and the list entry naming it)."""
    out, skip = [], False
    for line in text.splitlines():
        if line.startswith("["):
            skip = line.upper().startswith("[1018")
        if not skip and not re.match(r"^\d+=0x1018\s*$", line.strip(), re.IGNORECASE):
            out.append(line)
    return "\n".join(out) + "\n"


BROKEN_EDS = {
    "garbage": ("\x7fELF not an EDS at all\n", r"not an EDS canopen can read"),
    "truncated": (MAESTRO_EDS.read_text(encoding="utf-8")[:400],
                  r"lacks the mandatory CiA 301 object\(s\) 0x1000 \(device type\)"),
    "no_identity": (_without_identity(MAESTRO_EDS.read_text(encoding="utf-8")),
                    r"lacks the mandatory CiA 301 object\(s\) 0x1018 \(identity object\)$"),
}


def _cli(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*SRA_CONTROLLER, *argv], capture_output=True, text=True,
                          timeout=RUN_S, check=False)


def _one_error_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sra-controller: error: "), stderr
    assert "Traceback" not in stderr
    return lines[0]


@pytest.mark.parametrize("kind", sorted(BROKEN_EDS))
def test_check_config_refuses_a_broken_eds_naming_key_file_and_problem(
        tmp_path: Path, kind: str) -> None:
    text, problem = BROKEN_EDS[kind]
    config = _config_with_maestro_eds(tmp_path, text)
    done = _cli("check-config", "--json", str(config))
    assert done.returncode == 2
    line = _one_error_line(done.stderr)
    eds = tmp_path / "maestro_broken.eds"
    assert line.startswith(f"sra-controller: error: {config}: eds.maestro: {eds}: ")
    assert re.search(problem, line), line
    report = json.loads(done.stdout)
    assert report["ok"] is False and report["key"] == "eds.maestro"
    assert report["problem"].startswith(f"{eds}: ")


@pytest.mark.parametrize("kind", sorted(BROKEN_EDS))
def test_run_refuses_a_broken_eds_before_opening_the_bus(tmp_path: Path, kind: str) -> None:
    config = _config_with_maestro_eds(tmp_path, BROKEN_EDS[kind][0])
    done = _cli("run", "--config", str(config), "-i", "remote", "-c", dead_url(), "-q")
    assert done.returncode == 2, done.stderr
    line = _one_error_line(done.stderr)
    assert f"{config}: eds.maestro: {tmp_path / 'maestro_broken.eds'}: " in line
    assert re.search(BROKEN_EDS[kind][1], line), line


def test_the_project_eds_files_pass_the_check() -> None:
    config = load_config()
    assert {node.eds.name for node in config.nodes} == {"maestro.eds", "ft_sensor.eds"}


@pytest.mark.parametrize(("text", "line", "column"), [
    ("name: x\nbus: {interface: [\n", 3, 1),
    ("name: x\n  bad: indent\n", 2, 6),
    ("name: 'unclosed\n", 2, 1),
])
def test_a_yaml_syntax_error_is_one_line_with_file_line_and_column(
        tmp_path: Path, text: str, line: int, column: int) -> None:
    config = tmp_path / "broken.yaml"
    config.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(config)
    assert "\n" not in str(info.value)
    assert str(info.value).startswith(f"{config}:{line}:{column}: not valid YAML: ")
    done = _cli("check-config", str(config))
    assert done.returncode == 2
    assert _one_error_line(done.stderr).startswith(
        f"sra-controller: error: {config}:{line}:{column}: not valid YAML: ")


def test_check_config_json_names_the_dotted_key(tmp_path: Path) -> None:
    document = yaml.safe_load(DEFAULT_PATH.read_text(encoding="utf-8"))
    document["eds"] = {k: str((BASE / v).resolve()) for k, v in document["eds"].items()}
    document["arm"] = str(BASE / document["arm"])
    document["control"]["law"] = "magic"
    config = tmp_path / "law.yaml"
    config.write_text(yaml.safe_dump(document), encoding="utf-8")
    done = _cli("check-config", "--json", str(config))
    assert done.returncode == 2
    report = json.loads(done.stdout)
    assert report["key"] == "control.law"
    assert report["problem"].startswith("expected one of paper, improved, got 'magic'")
    assert json.loads(_cli("check-config", "--json").stdout)["ok"] is True


def test_check_config_does_not_import_the_ik_kernel() -> None:
    """numba's import alone is ~0.1 s and its JIT far more: check-config must stay fast
    (the harness runs it before every scenario)."""
    probe = ("import sys, contextlib, io\nfrom controller.cli import main\n"
             "with contextlib.redirect_stdout(io.StringIO()): main(['check-config'])\n"
             "print(sorted(m for m in ('numba', 'scipy') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=RUN_S, check=True)
    assert done.stdout.strip() == "[]"
