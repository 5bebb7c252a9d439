"""tinyio_runtime.conformance: the port check on a small hand-made kit, without torch or tinyio_export."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tinyio_runtime import conformance
from tinyio_runtime.conformance import (
    ConformanceInputError,
    check_outputs,
    first_exceeding,
    main,
    trajectory_tolerances,
    window_tolerances,
)

VELOCITY = [[0.5, -0.25], [1.0, 0.125], [0.0, 0.0]]
TRAJECTORY = [[10.0, 0.025, -0.0125], [10.05, 0.075, -0.00625], [10.1, 0.075, -0.00625]]
TRAJ_TOL = {"time_s": 1e-6, "position_m_floor": 1e-6, "position_m_per_estimate": 5e-6}


@pytest.fixture
def kit(tmp_path):
    """A kit of 3 windows (fp32 only) and a 3-row trajectory, in the files an export writes."""
    d = tmp_path / "kit"
    d.mkdir()
    (d / "windows.json").write_text(json.dumps({
        "names": ["zeros", "walk", "rest"],
        "outputs": {"fp32": {"velocity": VELOCITY, "tolerance": {"max_abs": 1e-4}}}}))
    (d / "trajectory_fp32.csv").write_text("t,x,y\n" + "\n".join(",".join(map(repr, r)) for r in TRAJECTORY) + "\n")
    (d / "kit.json").write_text(json.dumps({
        "schema": 1, "windows": {"file": "windows.json"},
        "trajectory": {"fp32": {"file": "trajectory_fp32.csv", "tolerance": TRAJ_TOL}}}))
    return d


def _port(tmp_path, payload, name="port.json"):
    path = tmp_path / name
    path.write_text(payload if isinstance(payload, str) else json.dumps(payload))
    return path


def test_first_exceeding_is_in_row_order_and_catches_non_finite():
    expected = np.zeros((4, 2))
    got = expected.copy()
    got[3, 0] = 1.0
    got[2, 1] = 0.5
    assert first_exceeding(expected, got, 0.1) == (2, 1)
    assert first_exceeding(expected, got, 1.0) is None  # |diff| == tolerance is within
    got[1, 0] = np.nan
    assert first_exceeding(expected, got, 10.0) == (1, 0)


def test_position_tolerance_grows_with_every_estimate():
    tol = trajectory_tolerances(TRAJ_TOL, 3)
    np.testing.assert_allclose(tol[:, 0], 1e-6)
    np.testing.assert_allclose(tol[:, 1], [6e-6, 11e-6, 16e-6])
    np.testing.assert_array_equal(tol[:, 1], tol[:, 2])


def test_edge_case_tolerances_scale_or_only_require_finite_outputs():
    expected = np.array([[3.0, -1.0], [0.5, 0.25], [2.0, 2.0]])
    scaled = window_tolerances(expected, {"max_abs": 0.01, "edge_cases": {"rule": "scaled"}}, 2)
    np.testing.assert_allclose(scaled, [[0.04, 0.02], [0.015, 0.0125], [0.01, 0.01]])
    loose = window_tolerances(expected, {"max_abs": 0.01, "edge_cases": {"rule": "not_judged"}}, 1)
    assert np.isinf(loose[0]).all() and (loose[1:] == 0.01).all()
    assert first_exceeding(expected, expected + [[1e9, 0], [0, 0], [0, 0]], loose) is None
    assert first_exceeding(expected, expected + [[np.nan, 0], [0, 0], [0, 0]], loose) == (0, 0)
    assert (window_tolerances(expected, {"max_abs": 0.01}, 2) == 0.01).all()
    with pytest.raises(ConformanceInputError, match="unknown edge-case rule 'relative'"):
        window_tolerances(expected, {"max_abs": 0.01, "edge_cases": {"rule": "relative"}}, 2)


def test_identical_outputs_conform_and_wrong_ones_name_the_first_sample(kit, tmp_path, capsys):
    ok = _port(tmp_path, {"windows": {"fp32": VELOCITY}, "trajectory": {"fp32": TRAJECTORY}})
    assert main(["check", str(ok), "--kit", str(kit)]) == 0
    assert "CONFORMS" in capsys.readouterr().out
    wrong = np.array(VELOCITY)
    wrong[1, 0] += 2e-4
    bad = _port(tmp_path, {"windows": {"fp32": wrong.tolist()}}, "bad.json")
    assert main(["check", str(bad), "--kit", str(kit)]) == 1
    assert "windows fp32: window 1 (walk) vx: expected 1, got 1.0002 (|diff| 0.0002 > tolerance 0.0001)" \
        in capsys.readouterr().out
    result = check_outputs(kit, [bad])
    assert not result.passed and result.to_dict()["first_difference"]["row"] == 1


def test_trajectory_rows_differ_by_value_then_by_count(kit, tmp_path):
    traj = np.array(TRAJECTORY)
    traj[2, 1] += 2e-5  # row 2's position bound is 1e-6 + 3 x 5e-6
    d = check_outputs(kit, [_port(tmp_path, {"trajectory": {"fp32": traj.tolist()}})]).difference
    assert (d.row, d.column) == (2, "x") and d.tolerance == pytest.approx(16e-6)
    d = check_outputs(kit, [_port(tmp_path, {"trajectory": {"fp32": TRAJECTORY[:2]}})]).difference
    assert (d.row, d.column, d.got) == (2, "rows", None) and "expected a row, the port has none" in d.message()
    csv = _port(tmp_path, "t,x,y\n" + "\n".join(",".join(map(repr, r)) for r in TRAJECTORY) + "\n", "t.csv")
    assert check_outputs(kit, [csv]).passed


@pytest.mark.parametrize("payload, message", [
    ({"windows": {"fp16": VELOCITY}}, "the kit has no fp16 outputs (it has fp32)"),
    ({"windows": {"fp32": VELOCITY[:2]}}, "windows fp32: 2 windows, the kit has 3"),
    ({"windows": {"fp32": [[1, True]] * 3}}, "row 0 is [1, true], expected 2 numbers"),
    ("[1, 2]", 'expected a JSON object with "windows" and/or "trajectory"'),
])
def test_unusable_outputs_raise_one_line(kit, tmp_path, payload, message):
    with pytest.raises(ConformanceInputError) as info:
        check_outputs(kit, [_port(tmp_path, payload)])
    assert message in str(info.value) and "\n" not in str(info.value)


def test_the_check_runs_without_torch_or_tinyio_export(kit, tmp_path):
    port = _port(tmp_path, {"windows": {"fp32": VELOCITY}})
    script = ("import sys; sys.modules['torch'] = None; sys.modules['tinyio_export'] = None\n"
              "from tinyio_runtime.conformance import main\n"
              f"sys.exit(main(['check', {str(port)!r}, '--kit', {str(kit)!r}]))\n")
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and "CONFORMS" in run.stdout, run.stderr
    run = subprocess.run([sys.executable, "-m", "tinyio_runtime.conformance", "check", str(tmp_path / "none.json"),
                          "--kit", str(kit)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and run.stderr.strip().endswith("none.json: no such file")
    assert conformance.KIT_DIRNAME == "conformance"
