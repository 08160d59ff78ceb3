"""`sra-controller fk` / `ik`: outputs, the documented JSON shapes and exit codes (docs/cli.md)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from controller.arm_model import load_arm_model
from controller.cli import main
from controller.kinematics.fk import forward_kinematics
from controller.kinematics.pose import matrix_to_rpy

ARM = load_arm_model()
# A 4×4 whose rotation part scales y by 2: not orthonormal.
NON_RIGID = ["1", "0", "0", "0", "0", "2", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1"]
SEED_DEG = [10.0, 20.0, -30.0, 60.0, -30.0, 20.0, 10.0]


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_fk_json_is_the_forward_kinematics(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "fk", "--json", "--deg", *map(str, SEED_DEG))
    assert code == 0
    document = json.loads(out)
    expected = forward_kinematics(ARM, np.radians(SEED_DEG))
    assert document["arm"] == "sra7"
    assert document["joints_deg"] == pytest.approx(SEED_DEG)
    np.testing.assert_allclose(document["pose"]["matrix"], expected, atol=1e-12)
    rpy = np.degrees(matrix_to_rpy(expected[:3, :3]))
    assert document["pose"]["rpy_deg"] == pytest.approx(list(rpy))


def test_ik_of_a_forward_pose_selects_the_seed(capsys: pytest.CaptureFixture[str]) -> None:
    pose = forward_kinematics(ARM, np.radians(SEED_DEG))
    matrix = [f"{v:.17g}" for v in pose.ravel()]
    code, out, _ = run(capsys, "ik", "--json", "--deg", "--matrix", *matrix,
                       "--seed", *map(str, SEED_DEG))
    assert code == 0
    document = json.loads(out)
    assert document["theta2_deg"] == pytest.approx(SEED_DEG[1])
    assert len(document["branches"]) == 8
    for branch in document["branches"]:
        assert set(branch) == {"index", "valid", "reason", "joints_deg", "position_residual_m",
                               "orientation_residual_rad", "singularity"}
        if branch["valid"]:
            assert branch["position_residual_m"] <= 1e-9
    selected = document["selected"]
    assert selected["reason"] == "ok"
    assert selected["joints_deg"] == pytest.approx(SEED_DEG, abs=1e-6)


def test_ik_human_table_marks_the_selected_branch(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "ik", "--deg", "--seed", *map(str, SEED_DEG),
                       "-2.0", "6.0", "0.5", "-170", "-40", "175")
    assert code == 0
    rows = [line for line in out.splitlines() if line[:2].strip().isdigit()]
    assert len(rows) == 8
    assert sum("*" in row[:4] for row in rows) == 1
    assert "selected branch" in out


def test_ik_out_of_reach_exits_1_with_null_joints(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "ik", "--json", "100", "0", "0", "0", "0", "0", "--theta2", "0")
    assert code == 1
    document = json.loads(out)  # strict JSON: no NaN
    assert not any(b["valid"] for b in document["branches"])
    # A branch with no real solution has no joint values: written as null, never NaN.
    assert all(None in b["joints_rad"] for b in document["branches"])
    assert all(b["reason"] == "out_of_reach" for b in document["branches"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["ik", "1", "2", "3", "0", "0", "0"], "give the locked θ2"),
        (["ik", "1", "2", "3", "0", "0", "nan", "--theta2", "0"], "pose[5]: expected a finite"),
        (["ik", "1", "2", "3", "--theta2", "0"], "expected 6 numbers"),
        (["ik", "--theta2", "0", "--matrix", *NON_RIGID],
         "not a rigid transform"),
        (["fk", "1", "2", "3", "4", "5", "6", "inf"], "joints[6]: expected a finite"),
        (["fk", "1", "2", "3", "4", "5", "6", "7", "--arm", "/nonexistent/arm.yaml"],
         "/nonexistent/arm.yaml: cannot read"),
    ],
)
def test_bad_input_exits_2_with_a_clear_message(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert err.startswith("sra-controller: error: ") and message in err


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["fk", "1", "2"])
    assert info.value.code == 2
    assert main([]) == 2
    capsys.readouterr()


def test_degrees_and_radians_agree(capsys: pytest.CaptureFixture[str]) -> None:
    _, out_deg, _ = run(capsys, "fk", "--json", "--deg", *map(str, SEED_DEG))
    _, out_rad, _ = run(capsys, "fk", "--json", *(repr(math.radians(v)) for v in SEED_DEG))
    np.testing.assert_allclose(json.loads(out_deg)["pose"]["matrix"],
                               json.loads(out_rad)["pose"]["matrix"], atol=1e-12)


# ---- numbers in every float form (negative ones are not options) ---------------------------


@pytest.mark.parametrize("text", ["-1e-3", "-1E+2", "-2.5e0", "-5.", "-.5", "-1_0.5", "-0"])
def test_fk_reads_every_negative_float_form_as_a_number(
    capsys: pytest.CaptureFixture[str], text: str
) -> None:
    code, out, err = run(capsys, "fk", "--json", "0.1", "0.2", "-0.3", "1", "-0.5", "0.2", text)
    assert (code, err) == (0, "")
    assert json.loads(out)["joints_rad"][6] == float(text)


def test_a_negative_infinity_is_a_number_refused_as_not_finite(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, _, err = run(capsys, "fk", "0", "0", "0", "0", "0", "0", "-inf")
    assert code == 2 and "joints[6]: expected a finite number" in err


@pytest.mark.parametrize("deg", [False, True])
def test_fk_output_fed_to_ik_gives_the_joints_back(
    capsys: pytest.CaptureFixture[str], deg: bool
) -> None:
    """fk's JSON numbers, written as Python writes them (repr: -1e-05, 6.1e-17 …), go
    straight into ik --matrix and --seed; the selected branch is the joints fk was given."""
    unit = ["--deg"] if deg else []
    q = ["0.17", "0.35", "-0.52", "1.05", "-0.52", "0.35", "-1e-05"]
    code, out, _ = run(capsys, "fk", "--json", *unit, *q)
    assert code == 0
    document = json.loads(out)
    matrix = [repr(v) for row in document["pose"]["matrix"] for v in row]
    joints = [repr(v) for v in document["joints_deg" if deg else "joints_rad"]]
    assert any(s.startswith("-") and "e" in s for s in matrix + joints)  # the case is there
    code, out, err = run(capsys, "ik", "--json", *unit, "--matrix", *matrix, "--seed", *joints)
    assert (code, err) == (0, "")
    selected = json.loads(out)["selected"]
    assert selected["reason"] == "ok"
    assert selected["joints_deg" if deg else "joints_rad"] == pytest.approx(
        [float(v) for v in joints], abs=1e-9)
    pose = document["pose"]  # and the X Y Z ROLL PITCH YAW form of the same pose
    xyz_rpy = [repr(v) for v in (*pose["position_m"], *pose["rpy_deg" if deg else "rpy_rad"])]
    code, out, _ = run(capsys, "ik", "--json", *unit, *xyz_rpy, "--seed", *joints)
    assert code == 0 and json.loads(out)["selected"]["reason"] == "ok"


# ---- the reasons docs/cli.md lists are the ones the command prints --------------------------

_CLI_DOC = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


def _documented_reasons(field: str) -> set[str]:
    """The backquoted names in docs/cli.md's reason-table row for ``field``."""
    rows = [line for line in _CLI_DOC.read_text().splitlines()
            if line.startswith(f"| `{field}` |")]
    assert len(rows) == 1, f"docs/cli.md has no single reason row for {field}"
    return set(re.findall(r"`([a-z_]+)`", rows[0].split("|")[2]))


def test_docs_list_every_reason_the_ik_command_can_print() -> None:
    from controller.kinematics.ik import IKReason, SelectionReason

    assert _documented_reasons("branches[].reason") == {r.name.lower() for r in IKReason}
    assert _documented_reasons("selected.reason") == {r.name.lower() for r in SelectionReason}


def test_an_unreachable_seeded_ik_prints_a_documented_reason(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, out, _ = run(capsys, "ik", "--json", "100", "0", "0", "0", "0", "0",
                       "--seed", *map(str, np.radians(SEED_DEG)))
    assert code == 1
    document = json.loads(out)
    assert document["selected"]["reason"] in _documented_reasons("selected.reason")
    assert document["selected"]["reason"] == "no_solution_out_of_reach"
    assert {b["reason"] for b in document["branches"]} <= _documented_reasons("branches[].reason")
    code, out, _ = run(capsys, "ik", "100", "0", "0", "0", "0", "0",
                       "--seed", *map(str, np.radians(SEED_DEG)))
    assert "no branch selected: no_solution_out_of_reach" in out
