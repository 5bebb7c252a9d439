"""`conformance check` judges a port by the project's bounds, whatever the kit or the port's file says.

Fault class "conformance input" (issue 21): +-Infinity in int8 edge windows conformed (an infinite tolerance
"contains" infinity); an int8 port at half speed conformed (int8's per-window maximum and the trajectory's
growing bound were loose enough); kit tolerances set to 1e9 accepted 123 m/s; a 400-digit integer gave a
traceback; a BOM in a JSON port file was refused where a CSV BOM is accepted; duplicate JSON keys were read
last-wins. A small kit of the export's layout is written here (8 edge-case windows, 16 stream windows, a
300-row trajectory), so nothing is exported.
"""
import json

import numpy as np
import pytest

from tinyio_runtime.conformance import main

EDGE, STREAM, ROWS, STEP_S = 8, 16, 300, 0.05


def _velocities(seed: int) -> np.ndarray:
    """Edge-case outputs (large), then walking-speed stream outputs (about 1.2 m/s)."""
    rng = np.random.default_rng(seed)
    edge = rng.normal(0, 5, (EDGE, 2))
    angle = rng.uniform(0, 2 * np.pi, STREAM)
    stream = np.stack([np.cos(angle), np.sin(angle)], axis=1) * rng.uniform(1.0, 1.4, (STREAM, 1))
    return np.concatenate([edge, stream])


def _trajectory() -> np.ndarray:
    t = 10.0 + STEP_S * np.arange(ROWS)
    heading = np.linspace(0, 3, ROWS)
    v = 1.2 * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    return np.column_stack([t, np.cumsum(v * STEP_S, axis=0)])


def _write_kit(root, fp32_tol=None, int8_tol=None, traj_tol=None, edge_cases=EDGE, int8_max=0.3):
    """A kit as the exporter writes it: fp32 and int8 window outputs with their tolerances, two trajectories."""
    kit = root / "conformance"
    kit.mkdir(parents=True)
    fp32, int8 = _velocities(0), _velocities(0) + 0.01
    names = [f"edge case: {i}" for i in range(EDGE)] + [f"stream window {i}" for i in range(STREAM)]
    outputs = {
        "fp32": {"velocity": fp32.tolist(), "tolerance": fp32_tol or {"max_abs": 1e-4, "edge_cases": {
            "rule": "scaled"}}},
        "int8": {"velocity": int8.tolist(), "tolerance": int8_tol or {
            "max_abs": int8_max, "p50_abs": 0.04, "p90_abs": 0.08, "edge_cases": {"rule": "not_judged"}}},
    }
    (kit / "windows.json").write_text(json.dumps({"schema": 1, "edge_cases": edge_cases, "names": names,
                                                  "outputs": outputs}))
    trajectory = {}
    for precision in ("fp32", "int8"):
        name = f"trajectory_{precision}.csv"
        rows = _trajectory()
        (kit / name).write_text("t,x,y\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
        per_estimate = 1e-4 * STEP_S if precision == "fp32" else int8_max * STEP_S
        trajectory[precision] = {"file": name, "tolerance": traj_tol or {
            "time_s": 1e-6, "position_m_floor": 1e-6, "position_m_per_estimate": per_estimate}}
    (kit / "kit.json").write_text(json.dumps({"schema": 1, "windows": {"file": "windows.json"},
                                              "trajectory": trajectory}))
    return kit, {"fp32": fp32, "int8": int8}


def _check(capsys, kit, port_path):
    code = main(["check", str(port_path), "--kit", str(kit)])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, out, err


def _port(tmp_path, payload, name="port.json", encoding="utf-8"):
    path = tmp_path / name
    path.write_bytes((payload if isinstance(payload, str) else json.dumps(payload)).encode(encoding))
    return path


def test_the_kits_own_outputs_conform(tmp_path, capsys):
    kit, v = _write_kit(tmp_path)
    port = _port(tmp_path, {"windows": {p: a.tolist() for p, a in v.items()},
                            "trajectory": {"int8": _trajectory().tolist()}})
    code, out, _ = _check(capsys, kit, port)
    assert code == 0 and "CONFORMS" in out


@pytest.mark.parametrize("value", ["Infinity", "-Infinity", "NaN"])
def test_a_non_finite_int8_edge_output_differs(tmp_path, capsys, value):
    kit, v = _write_kit(tmp_path)
    rows = [[repr(float(a)), repr(float(b))] for a, b in v["int8"]]
    rows[2][1] = value  # an edge-case window: its value is not judged, its finiteness is
    text = '{"windows": {"int8": [' + ", ".join(f"[{a}, {b}]" for a, b in rows) + "]}}"
    code, out, _ = _check(capsys, kit, _port(tmp_path, text))
    assert code == 1 and "windows int8: window 2 (edge case: 2) vy" in out and "not a finite number" in out, out


def test_an_int8_port_at_half_speed_differs(tmp_path, capsys):
    """With the int8 maximum at 0.8 m/s (within the project's cap, the typical speed) no window's error exceeds it
    and no trajectory row leaves its growing bound: the median error and the path length are what differ."""
    kit, v = _write_kit(tmp_path, int8_max=0.8)
    half = v["int8"] * 0.5
    code, out, _ = _check(capsys, kit, _port(tmp_path, {"windows": {"int8": half.tolist()}}))
    assert code == 1 and "windows int8: median per-window |dv|" in out, out
    trajectory = _trajectory()
    trajectory[:, 1:] *= 0.5
    code, out, _ = _check(capsys, kit, _port(tmp_path, {"trajectory": {"int8": trajectory.tolist()}}, "t.json"))
    assert code == 1 and "trajectory int8: path length" in out and "beyond ±5 %" in out, out


def test_kit_tolerances_cannot_loosen_the_projects_bounds(tmp_path, capsys):
    loose = {"max_abs": 1e9, "p50_abs": 1e9, "p90_abs": 1e9, "edge_cases": {"rule": "not_judged"}}
    kit, v = _write_kit(tmp_path, fp32_tol=loose, int8_tol=loose,
                        traj_tol={"time_s": 1e9, "position_m_floor": 1e9, "position_m_per_estimate": 1e9})
    off = v["int8"].copy()
    off[EDGE + 3, 0] += 123.0
    code, out, _ = _check(capsys, kit, _port(tmp_path, {"windows": {"int8": off.tolist()}}))
    assert code == 1 and f"window {EDGE + 3} " in out, out
    fp32 = v["fp32"].copy()
    fp32[1, 0] += 1.0  # an edge case: fp32's are judged (scaled) whatever rule the kit claims
    code, out, _ = _check(capsys, kit, _port(tmp_path, {"windows": {"fp32": fp32.tolist()}}, "f.json"))
    assert code == 1 and "windows fp32: window 1 " in out, out
    trajectory = _trajectory()
    trajectory[5, 0] += 0.01
    code, out, _ = _check(capsys, kit, _port(tmp_path, {"trajectory": {"fp32": trajectory.tolist()}}, "t.json"))
    assert code == 1 and "trajectory fp32: row 5 " in out and " t: " in out, out


def test_a_kit_claiming_every_window_is_an_edge_case_is_refused(tmp_path, capsys):
    kit, v = _write_kit(tmp_path, edge_cases=EDGE + STREAM)
    code, _, err = _check(capsys, kit, _port(tmp_path, {"windows": {"int8": v["int8"].tolist()}}))
    assert code == 2 and "edge_cases" in err and len(err.strip().splitlines()) == 1, err


def test_a_400_digit_integer_is_a_difference_not_a_traceback(tmp_path, capsys):
    kit, v = _write_kit(tmp_path)
    rows = [[repr(float(a)), repr(float(b))] for a, b in v["fp32"]]
    rows[EDGE][0] = "1" * 400
    text = '{"windows": {"fp32": [' + ", ".join(f"[{a}, {b}]" for a, b in rows) + "]}}"
    code, out, _ = _check(capsys, kit, _port(tmp_path, text))
    assert code == 1 and f"window {EDGE} " in out and "not a finite number" in out, out
    windows = json.loads((kit / "windows.json").read_text())
    text = json.dumps(windows).replace(json.dumps(windows["outputs"]["fp32"]["velocity"][EDGE][0]), "9" * 400, 1)
    (kit / "windows.json").write_text(text)  # in the kit itself: an unusable kit
    code, _, err = _check(capsys, kit, _port(tmp_path, {"windows": {"fp32": v["fp32"].tolist()}}, "ok.json"))
    assert code == 2 and "not a finite number" in err and len(err.strip().splitlines()) == 1, err


def test_a_bom_is_read_in_json_as_in_csv(tmp_path, capsys):
    kit, v = _write_kit(tmp_path)
    port = _port(tmp_path, {"windows": {"fp32": v["fp32"].tolist()}}, encoding="utf-8-sig")
    assert port.read_bytes().startswith(b"\xef\xbb\xbf")
    code, out, err = _check(capsys, kit, port)
    assert code == 0 and "CONFORMS" in out, err
    rows = [f"fp32,{i},{float(a)!r},{float(b)!r}\n" for i, (a, b) in enumerate(v["fp32"])]
    csv = "precision,window,vx,vy\n" + "".join(rows)
    code, out, err = _check(capsys, kit, _port(tmp_path, csv, "port.csv", encoding="utf-8-sig"))
    assert code == 0, err


def test_duplicate_json_keys_are_refused(tmp_path, capsys):
    kit, v = _write_kit(tmp_path)
    good, bad = json.dumps(v["fp32"].tolist()), json.dumps((v["fp32"] + 5).tolist())
    text = '{"windows": {"fp32": ' + bad + ', "fp32": ' + good + "}}"
    code, _, err = _check(capsys, kit, _port(tmp_path, text))
    assert code == 2 and "the key 'fp32' appears twice" in err and len(err.strip().splitlines()) == 1, err
