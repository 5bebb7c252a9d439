"""tinyio_runtime.conformance: the port check on a small hand-made kit, without torch or tinyio_export."""

import json
import re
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
    assert "windows fp32: window 1 (walk) vx: expected 1.0, got 1.0002 (|diff| 0.0002 > tolerance 0.0001)" \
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


# ------------------------------------------------------------------------------------------ inputs, counters, long
STEP_S = 0.05
V5 = np.float32([[0.5, -0.25], [1.0, 0.125], [0.25, 0.5]])


def _rows(v, t0=10.0):
    """t, x, y, vx, vy rows: positions the float64 running sum of v x 0.05 (as a correct port integrates)."""
    pos = np.cumsum(v.astype(np.float64) * STEP_S, axis=0)
    return np.column_stack([t0 + STEP_S * np.arange(len(v)), pos, v.astype(np.float64)])


@pytest.fixture
def full_kit(tmp_path):
    """A kit with everything the checker compares: windows with stream inputs, a trajectory with velocities, counters
    and a long segment."""
    d = tmp_path / "full"
    d.mkdir()
    rng = np.random.default_rng(0)
    inputs = rng.normal(size=(3, 6, 4)).astype(np.float32)
    (d / "windows.json").write_text(json.dumps({
        "names": ["edge", "stream window 0", "stream window 2"], "edge_cases": 1, "stream_rows": [0, 2],
        "inputs": inputs.tolist(), "outputs": {"fp32": {"velocity": V5.tolist(), "tolerance": {"max_abs": 1e-4}}}}))
    rows = _rows(V5)
    (d / "trajectory_fp32.csv").write_text("t,x,y,vx,vy\n" + "\n".join(",".join(map(repr, r)) for r in rows.tolist()))
    long_v = np.float32(rng.uniform(0.5, 1.5, size=(400, 2)))
    (d / "long_segment.json").write_text(json.dumps({
        "rows": 400, "checkpoints": [[0, 10.0], [399, 10.0 + 399 * STEP_S]], "counters": {"windows": 400},
        "windows": {"rows": [399], "outputs": {"fp32": [long_v[399].tolist()]}}, "inputs": [inputs[2].tolist()]}))
    (d / "kit.json").write_text(json.dumps({
        "schema": 1, "model": {"step": 10, "sample_rate_hz": 200}, "windows": {"file": "windows.json"},
        "trajectory": {"fp32": {"file": "trajectory_fp32.csv", "tolerance": TRAJ_TOL}},
        "stream": {"samples": {"counters": {"dropped_nonfinite": 2, "gaps": 1}}},
        "long": {"file": "long_segment.json"}}))
    return d, inputs, rows, long_v


def test_rows_with_velocities_must_add_up_in_float64(full_kit, tmp_path):
    d, _, rows, long_v = full_kit
    assert check_outputs(d, [_port(tmp_path, {"trajectory": {"fp32": rows.tolist()},
                                              "long": {"fp32": _rows(long_v).tolist()}})]).passed
    float32 = _rows(long_v)
    x = np.float32(0.0)
    for i, v in enumerate(long_v[:, 0]):  # a port adding up positions in float32
        x = np.float32(x + v * np.float32(STEP_S))
        float32[i, 1] = x
    result = check_outputs(d, [_port(tmp_path, {"long": {"fp32": float32.tolist()}})])
    d0 = result.difference
    assert (d0.section, d0.column) == ("long", "x = x_prev + vx * step / rate") and d0.count > 100
    assert "t at checkpoints" in result.comparisons[0].margins  # the checkpoints were compared, and passed
    short = check_outputs(d, [_port(tmp_path, {"long": {"fp32": _rows(long_v)[:-1].tolist()}})]).difference
    assert (short.column, short.row) == ("rows", 399)


def test_the_windows_a_port_builds_are_compared_value_by_value(full_kit, tmp_path):
    d, inputs, _, _ = full_kit
    one_ulp = np.nextafter(inputs[1], np.float32(np.inf)).astype(np.float64)  # float rounding: within
    assert check_outputs(d, [_port(tmp_path, {"inputs": {"stream": {"0": one_ulp.tolist()}}})]).passed
    off = inputs[2].astype(np.float64)
    off[3, 1] += 1e-5
    off[4, 2] -= 1e-3
    result = check_outputs(d, [_port(tmp_path, {"inputs": {"stream": {"0": inputs[1].tolist(), "2": off.tolist()},
                                                           "long": {"399": inputs[2].tolist()}}})])
    (first,) = result.differences
    assert (first.section, first.precision, first.row, first.column, first.count) == (
        "inputs", "stream", 2, "channel 3 sample 1", 2)
    assert "1 of 2 windows differ" in first.message()
    for payload, message in (({"stream": {"1": inputs[1].tolist()}}, "no window for row 1 (it has rows 0, 2)"),
                             ({"stream": {"0": inputs[1][:, :3].tolist()}}, "shape [6, 3], expected [6, 4]"),
                             ({"phone": {}}, "expected \"stream\" or \"long\"")):
        with pytest.raises(ConformanceInputError, match=re.escape(message)):
            check_outputs(d, [_port(tmp_path, {"inputs": payload})])


def test_counters_are_compared_exactly_and_named(full_kit, tmp_path):
    d, _, _, _ = full_kit
    assert check_outputs(d, [_port(tmp_path, {"counters": {"samples": {"gaps": 1}}})]).passed
    result = check_outputs(d, [_port(tmp_path, {"counters": {"samples": {"gaps": 1, "dropped_nonfinite": 1}}})])
    assert [x.message() for x in result.differences] == ["counters samples: dropped_nonfinite: expected 2, got 1"]
    with pytest.raises(ConformanceInputError, match="unknown counter 'dropped_nan'"):
        check_outputs(d, [_port(tmp_path, {"counters": {"samples": {"dropped_nan": 0}}})])
    with pytest.raises(ConformanceInputError, match="is not an integer"):
        check_outputs(d, [_port(tmp_path, {"counters": {"samples": {"gaps": 1.0}}})])


def test_every_failing_check_is_listed_and_a_pass_shows_its_margins(full_kit, tmp_path, capsys):
    d, _, rows, _ = full_kit
    v = V5.astype(np.float64)
    v[1, 0] += 3e-4
    v[2, 1] += 2e-4
    t = rows.copy()
    t[:, 0] += 0.005  # every time stamp late
    port = _port(tmp_path, {"windows": {"fp32": v.tolist()}, "trajectory": {"fp32": t.tolist()}})
    assert main(["check", str(port), "--kit", str(d)]) == 1
    out = capsys.readouterr().out
    assert "DIFFERS: windows fp32: window 1 (stream window 0) vx: expected 1.0, got 1.0003" in out
    assert "[2 of 6 values outside]" in out  # both windows counted, the first named
    assert "DIFFERS: trajectory fp32: row 0 (t=10.0 s) t: expected 10.0, got 10.005" in out and "[3 of 3" in out
    assert main(["check", str(_port(tmp_path, {"windows": {"fp32": V5.tolist()}}, "ok.json")), "--kit", str(d)]) == 0
    out = capsys.readouterr().out
    assert "windows fp32: 3 rows, conforms; vx/vy worst 0 (tolerance " in out and "CONFORMS to " in out
