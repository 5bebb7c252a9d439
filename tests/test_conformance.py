"""The conformance kit every export writes, and `tinyio-export conformance check` on a port's outputs.

One small export (test_export.small_export, every format) is shared; each check runs on a private copy of its
kit when it changes files.
"""
import json
import shutil

import numpy as np
import pytest
from test_export import small_export

from tinyio_export.cli import main
from tinyio_export.export import conformance as kit_writer
from tinyio_export.export import export_artifacts
from tinyio_export.export.conformance import write_conformance_kit
from tinyio_export.verify.manifest import folder_result
from tinyio_runtime import DeadReckoner, read_recording, reckon_offline
from tinyio_runtime.android import read_android_log
from tinyio_runtime.conformance import trajectory_tolerances
from tinyio_runtime.model import load_session, run_windows
from tinyio_runtime.reckoner import model_windows

PRECISIONS = ["fp32", "fp16", "int8"]


@pytest.fixture(scope="module")
def exported():
    return small_export()


@pytest.fixture(scope="module")
def kit(exported):
    out = exported[3]
    index = json.loads((out / "conformance" / "kit.json").read_text())
    windows = json.loads((out / "conformance" / "windows.json").read_text())
    return out, index, windows


def _expected_outputs(kit_dir, windows, precisions=PRECISIONS):
    """The port-output JSON a perfect port would write: the kit's own expected values."""
    trajectories = {p: np.loadtxt(kit_dir / f"trajectory_{p}.csv", delimiter=",", skiprows=1)[:, :3].tolist()
                    for p in precisions}
    return {"windows": {p: windows["outputs"][p]["velocity"] for p in precisions}, "trajectory": trajectories}


def _check(capsys, kit_dir, *files, json_out=False):
    code = main(["conformance", "check", *map(str, files), "--kit", str(kit_dir)] + (["--json"] if json_out else []))
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------------------------------ the kit
def test_every_export_writes_a_kit_the_manifest_hashes(exported, kit):
    _, _, _, out, manifest = exported
    _, index, windows = kit
    entry = manifest["conformance"]
    assert entry["written"] is True and entry["precisions"] == PRECISIONS
    hashed = {f["path"] for f in manifest["files"]}
    listed = {f"conformance/{f['path']}" for f in index["files"]}
    on_disk = {p.relative_to(out).as_posix() for p in (out / "conformance").iterdir()}
    assert set(entry["files"]) == listed == on_disk and listed <= hashed
    assert {"conformance/windows.json", "conformance/stream_events.txt", "conformance/stream_samples.csv",
            "conformance/trajectory_fp32.csv", "conformance/kit.json", "conformance/README.md",
            "conformance/long_segment.json"} <= on_disk
    assert sum((out / f).stat().st_size for f in on_disk) < 2_000_000  # small on disk: the long segment is a rule
    assert folder_result(manifest, out).checks[0].status == "passed"
    # tolerances: the project's fixed bounds for fp32/fp16; int8 the manifest entry's (or the project's cap)
    tol = index["windows"]["tolerance"]
    assert tol["fp32"]["max_abs"] == 1e-4 and 0 < tol["fp16"]["max_abs"] <= 2e-2
    int8 = next(a for a in manifest["artifacts"] if a["name"] == "int8")
    assert 0 < tol["int8"]["max_abs"] <= int8["tolerance"]["max_abs"]
    assert "verify_rules.py FIXED" in tol["fp32"]["source"] and "manifest entry" in tol["int8"]["source"]
    for p in ("fp16", "int8"):  # fp16 and int8: at most twice the runtime noise measured on the very file
        noise = tol[p]["runtime_noise"]
        assert noise["windows"] > 300 and set(noise["configurations"]) == {
            "each window alone", "2 threads", "optimisation off"}
        for key in ("max_abs", "p50_abs", "p90_abs"):
            if key in tol[p]:
                assert tol[p][key] <= max(2.0 * noise["worst"][key], kit_writer.NOISE_FLOOR[p]) * 1.001
    assert windows["shape"] == [index["windows"]["count"], 6, index["model"]["window"]]
    assert index["windows"]["edge_cases"] == 8 and 16 <= index["windows"]["count"] <= 32
    for p in PRECISIONS:
        assert windows["outputs"][p]["tolerance"] == tol[p]
        assert index["artifacts"][p]["sha256"] == next(a["sha256"] for a in manifest["artifacts"]
                                                       if a["path"] == index["artifacts"][p]["file"])


def test_a_changed_kit_file_fails_the_folder_check(exported, tmp_path):
    out, manifest = exported[3], exported[4]
    copy = tmp_path / "art"
    shutil.copytree(out, copy)
    path = copy / "conformance" / "trajectory_fp32.csv"
    path.write_text(path.read_text().replace("1", "2", 1))
    check = folder_result(manifest, copy).checks[0]
    assert check.status == "failed" and "conformance/trajectory_fp32.csv changed after export" in check.message


def test_the_stream_has_its_own_clocks_a_gap_and_bad_samples(kit):
    out, index, _ = kit
    kit_dir = out / "conformance"
    lines = [ln.split("\t") for ln in (kit_dir / "stream_events.txt").read_text().splitlines() if ln[0] != "#"]
    times = {}
    for fields in lines:
        times.setdefault(fields[1], []).append(int(fields[0]))
    accel, gyro = np.array(sorted(set(times["TYPE_ACCELEROMETER"]))), np.array(sorted(set(times["TYPE_GYROSCOPE"])))
    assert len(set(np.diff(accel).tolist())) > 3  # jittered, not a fixed period
    assert not set(accel.tolist()) >= set(gyro.tolist())  # another clock
    assert np.diff(accel).max() > 1000  # the gap, > the reckoner's 0.5 s
    assert any("NaN" in fields for fields in lines)
    events = index["stream"]["events"]
    assert events["reader_counts"]["malformed_lines"] == 3  # NaN, |xyz| > 1, an accelerometer line of 2 numbers
    assert events["reader_counts"]["lines"]["TYPE_MAGNETIC_FIELD"] == 3  # other types: ignored, counted
    assert events["reckoner_stats_fp32"]["gaps"] == 1 and events["reckoner_stats_fp32"]["segments"] == 2
    stats = index["stream"]["samples"]["reckoner_stats"]["fp32"]
    assert {k: stats[k] for k in ("dropped_nonfinite", "dropped_out_of_range", "dropped_bad_quat",
                                  "dropped_time_repeat", "dropped_time_backwards", "gaps")} == {
        "dropped_nonfinite": 2, "dropped_out_of_range": 1, "dropped_bad_quat": 2, "dropped_time_repeat": 1,
        "dropped_time_backwards": 1, "gaps": 1}
    assert stats["estimates"] == index["trajectory"]["fp32"]["rows"] > 200
    # every fault inside the walk, where the model's output moves from window to window
    rows = np.loadtxt(kit_dir / "trajectory_fp32.csv", delimiter=",", skiprows=1)
    t0 = kit_writer.STREAM_EPOCH_MS / 1000.0
    fault_times = [f["t"] for f in index["stream"]["samples"]["faults"]] + [
        f["line_time_ms"] / 1000.0 for f in events["faults"] if f["line_time_ms"]]
    assert min(fault_times) > t0 + 5.0
    assert np.ptp(rows[rows[:, 0] > t0 + 5.0, 3]) > 10 * np.ptp(rows[rows[:, 0] < t0 + 3.0, 3])
    # the long segment: one segment of about 10 minutes, built by a rule, hundreds of metres
    long = json.loads((kit_dir / "long_segment.json").read_text())
    assert long["counters"]["segments"] == 1 and long["counters"]["gaps"] == 0
    assert long["seconds"] > 590 and long["rows"] == long["counters"]["windows"] > 11000
    assert long["counters"]["dropped_time_repeat"] == long["repeats"]  # the bad samples come along
    assert [c[0] for c in long["checkpoints"][:3]] == [0, 100, 200] and long["checkpoints"][-1][0] == long["rows"] - 1


def test_the_kit_is_reproduced_by_the_runtime(kit):
    out, index, windows = kit
    kit_dir = out / "conformance"
    x = np.array(windows["inputs"], np.float64).astype(np.float32)
    npz = np.load(kit_dir / "windows.npz")
    np.testing.assert_array_equal(x, npz["inputs"])  # JSON's short decimals read back to the same float32
    for p in PRECISIONS:
        velocity = run_windows(load_session(out / index["artifacts"][p]["file"]), x, min_batch=2)
        np.testing.assert_array_equal(velocity, np.array(windows["outputs"][p]["velocity"], np.float32))
        np.testing.assert_array_equal(velocity, npz[f"velocity_{p}"])
    # the stream windows among the golden ones are what the reckoner feeds the model, bit for bit
    rec = read_android_log(kit_dir / "stream_events.txt")
    xs, _ = model_windows(rec, index["model"]["window"], index["model"]["step"], index["model"]["sample_rate_hz"])
    for name, window in zip(windows["names"], x):
        if name.startswith("stream window "):
            np.testing.assert_array_equal(window, xs[int(name.split()[2])])
    # the trajectory: from the samples file offline, and from the events file streamed sample by sample
    fp32 = out / index["artifacts"]["fp32"]["file"]
    expected = np.loadtxt(kit_dir / "trajectory_fp32.csv", delimiter=",", skiprows=1)[:, :3]
    samples = read_recording(kit_dir / "stream_samples.csv")
    t_est, pos = reckon_offline(fp32, samples.t, samples.gyro, samples.accel, samples.game_rv)
    np.testing.assert_array_equal(np.column_stack([t_est, pos])[1:], expected)
    reckoner = DeadReckoner(fp32, match_offline=True)
    rows = [r for i in range(len(rec)) for r in reckoner.push(rec.t[i], rec.gyro[i], rec.accel[i], rec.game_rv[i])]
    np.testing.assert_array_equal(np.array(rows), expected)  # dropped samples leave no trace
    assert reckoner.stats.gaps == 1 and reckoner.stats.estimates == expected.shape[0]


def test_no_fp32_onnx_means_no_kit_and_a_reason(exported, tmp_path):
    manifest = export_artifacts(exported[1], tmp_path / "out", formats=["torchscript"], progress=False)
    assert manifest["conformance"]["written"] is False and "no fp32 ONNX" in manifest["conformance"]["reason"]
    assert not (tmp_path / "out" / "conformance").exists() and manifest["failed"] == []


def test_a_kit_that_fails_is_recorded_and_leaves_nothing(exported, tmp_path, monkeypatch):
    staging = tmp_path / "staging"
    shutil.copytree(exported[3], staging)
    shutil.rmtree(staging / "conformance")

    def broken(*args, **kwargs):
        (staging / "conformance" / "half-written").write_text("x")  # the kit folder exists by now
        raise RuntimeError("simulator exploded")

    monkeypatch.setattr(kit_writer, "simulated_event_lines", broken)
    entry = write_conformance_kit(staging, exported[4])
    assert entry == {"written": False, "reason": "RuntimeError: simulator exploded"}
    assert not (staging / "conformance").exists()


# ------------------------------------------------------------------------------------------ the check
def test_the_kits_own_outputs_conform(kit, tmp_path, capsys):
    out, index, windows = kit
    kit_dir = out / "conformance"
    port = tmp_path / "port.json"
    port.write_text(json.dumps(_expected_outputs(kit_dir, windows)))
    code, text, err = _check(capsys, out, port)  # the export folder is accepted for the kit too
    assert code == 0 and err == "" and f"CONFORMS to {kit_dir}" in text
    assert text.count("conforms") == 6
    # the same as CSV files: per-window outputs, and a trajectory with and without the precision column
    rows = ["precision,window,vx,vy"] + [f"{p},{i},{v[0]!r},{v[1]!r}" for p in PRECISIONS
                                         for i, v in enumerate(windows["outputs"][p]["velocity"])]
    (tmp_path / "windows.csv").write_text("\n".join(rows) + "\n")
    shutil.copy(kit_dir / "trajectory_fp32.csv", tmp_path / "traj.csv")
    traj16 = (kit_dir / "trajectory_fp16.csv").read_text().splitlines()
    (tmp_path / "traj16.csv").write_text("\n".join(["precision,t,x,y,vx,vy"] + [f"fp16,{r}" for r in traj16[1:]])
                                         + "\n")
    code, text, _ = _check(capsys, kit_dir, tmp_path / "windows.csv", tmp_path / "traj.csv", tmp_path / "traj16.csv",
                           json_out=True)
    result = json.loads(text)
    assert code == 0 and result["conforms"] is True and result["first_difference"] is None
    assert {(c["section"], c["precision"]) for c in result["compared"]} == {
        ("windows", p) for p in PRECISIONS} | {("trajectory", "fp32"), ("trajectory", "fp16")}


def test_outputs_within_the_tolerance_conform(kit, tmp_path, capsys):
    out, index, windows = kit
    kit_dir = out / "conformance"
    port = _expected_outputs(kit_dir, windows, ["fp32"])
    tol = index["windows"]["tolerance"]["fp32"]["max_abs"]
    port["windows"]["fp32"] = (np.array(port["windows"]["fp32"]) + 0.5 * tol).tolist()
    traj = np.array(port["trajectory"]["fp32"])
    traj[:, 1] += 0.5 * trajectory_tolerances(index["trajectory"]["fp32"]["tolerance"], traj.shape[0])[:, 1]
    port["trajectory"]["fp32"] = traj.tolist()
    (tmp_path / "port.json").write_text(json.dumps(port))
    assert _check(capsys, kit_dir, tmp_path / "port.json")[0] == 0


def test_a_wrong_window_output_names_the_first_differing_window(kit, tmp_path, capsys):
    out, index, windows = kit
    kit_dir = out / "conformance"
    velocity = np.array(windows["outputs"]["int8"]["velocity"])
    tol = index["windows"]["tolerance"]["int8"]["max_abs"]
    velocity[11, 1] += 2 * tol
    velocity[15, 0] += 5 * tol  # a later, larger difference: the first one is named
    (tmp_path / "port.json").write_text(json.dumps({"windows": {"int8": velocity.tolist()}}))
    code, text, err = _check(capsys, kit_dir, tmp_path / "port.json")
    assert code == 1 and err == ""
    expected = windows["outputs"]["int8"]["velocity"][11][1]
    assert f"DIFFERS: windows int8: window 11 ({windows['names'][11]}) vy: expected {expected!r}, " \
           f"got {float(velocity[11, 1])!r}" in text
    assert f"> tolerance {tol:.3g}) [2 of " in text  # both differences counted, the first named
    assert "DIFFERS: windows int8: window 15" not in text
    code, text, _ = _check(capsys, kit_dir, tmp_path / "port.json", json_out=True)
    first = json.loads(text)["first_difference"]
    assert code == 1 and (first["section"], first["row"], first["column"], first["tolerance"]) == (
        "windows", 11, "vy", tol)


def test_edge_case_windows_are_judged_as_verify_judges_them(kit, tmp_path, capsys):
    out, index, windows = kit
    assert windows["edge_cases"] == 8 and windows["names"][3].startswith("edge case: ")
    fp16 = np.array(windows["outputs"]["fp16"]["velocity"])
    bound = index["windows"]["tolerance"]["fp16"]["max_abs"] * (1 + np.abs(fp16[3, 0]))  # scaled by |v_kit|
    fp16[3, 0] += 0.9 * bound
    int8 = np.array(windows["outputs"]["int8"]["velocity"])
    int8[:8] += 100.0  # int8's edge cases are not judged (it clips inputs outside its calibration range)
    (tmp_path / "ok.json").write_text(json.dumps({"windows": {"fp16": fp16.tolist(), "int8": int8.tolist()}}))
    assert _check(capsys, out, tmp_path / "ok.json")[0] == 0
    fp16[3, 0] += 0.2 * bound
    int8[2, 1] = float("nan")  # ... but they must be finite
    (tmp_path / "bad.json").write_text(json.dumps({"windows": {"fp16": fp16.tolist(), "int8": int8.tolist()}}))
    code, text, _ = _check(capsys, out, tmp_path / "bad.json")
    assert code == 1 and f"DIFFERS: windows fp16: window 3 ({windows['names'][3]}) vx:" in text
    assert f"> tolerance {bound:.3g})" in text
    (tmp_path / "nan.json").write_text(json.dumps({"windows": {"int8": int8.tolist()}}))
    code, text, _ = _check(capsys, out, tmp_path / "nan.json")
    assert code == 1 and "DIFFERS: windows int8: window 2 " in text and "got nan" in text


def test_a_wrong_trajectory_names_the_first_differing_row(kit, tmp_path, capsys):
    out, index, windows = kit
    kit_dir = out / "conformance"
    expected = np.loadtxt(kit_dir / "trajectory_fp32.csv", delimiter=",", skiprows=1)[:, :3]
    tol = trajectory_tolerances(index["trajectory"]["fp32"]["tolerance"], expected.shape[0])
    wrong = expected.copy()
    wrong[40:, 2] += 3 * tol[40:, 2]  # a port that integrated one velocity wrongly: every later row is off too
    (tmp_path / "traj.csv").write_text("t,x,y\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in wrong) + "\n")
    code, text, _ = _check(capsys, kit_dir, tmp_path / "traj.csv")
    assert code == 1
    t40, y40 = float(expected[40, 0]), float(expected[40, 2])
    assert f"DIFFERS: trajectory fp32: row 40 (t={t40!r} s) y: expected {y40!r}" in text
    # a port that stamps estimates at the window's start instead of its end
    shifted = expected.copy()
    shifted[:, 0] -= (index["model"]["window"] - 1) / index["model"]["sample_rate_hz"]
    (tmp_path / "shifted.json").write_text(json.dumps({"trajectory": {"fp32": shifted.tolist()}}))
    code, text, _ = _check(capsys, kit_dir, tmp_path / "shifted.json")
    assert code == 1 and "trajectory fp32: row 0 " in text and " t: expected " in text
    # one estimate short (e.g. no restart after the gap), and one too many
    (tmp_path / "short.json").write_text(json.dumps({"trajectory": {"fp32": expected[:-1].tolist()}}))
    code, text, _ = _check(capsys, kit_dir, tmp_path / "short.json")
    n = expected.shape[0]
    assert code == 1 and f"row {n - 1} (t={float(expected[-1, 0])!r} s): expected a row, the port has none" in text
    extra = np.vstack([expected, expected[-1] + [0.05, 0, 0]])
    (tmp_path / "long.json").write_text(json.dumps({"trajectory": {"fp32": extra.tolist()}}))
    code, text, _ = _check(capsys, kit_dir, tmp_path / "long.json")
    assert code == 1 and f"row {n} " in text and "extra row" in text
    nan = expected.copy()
    nan[7, 1] = np.nan
    (tmp_path / "nan.csv").write_text("t,x,y\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in nan) + "\n")
    code, text, _ = _check(capsys, kit_dir, tmp_path / "nan.csv")
    assert code == 1 and "row 7 " in text and "got nan" in text


@pytest.mark.parametrize("name, content, message", [
    ("a.json", "{not json", "not valid JSON"),
    ("b.json", '{"windows": {"fp32": [[1]]}}', "windows fp32: row 0 is [1], expected 2 numbers"),
    ("c.json", '{"windows": {"fp32": [[1, "2"]]}}', "expected 2 numbers"),
    ("d.json", '{"windows": {"fp64": []}}', "unknown precision 'fp64'"),
    ("e.json", '{"windows": {"fp32": [[1, 2]]}}', "windows fp32: 1 windows, the kit has "),
    ("f.json", '{"velocity": []}', 'expected a JSON object with "windows" and/or "trajectory"'),
    ("g.json", '{"windows": {}, "trajectory": {}}', "no window outputs and no trajectory"),
    ("h.csv", "a,b,c\n1,2,3\n", "is neither precision,window,vx,vy nor"),
    ("i.csv", "t,x,y\n1,2\n", "line 2 has 2 fields, the header 3"),
    ("j.csv", "t,x,y\n1,2,abc\n", "line 2: 'abc' is not a number"),
    ("k.csv", "precision,window,vx,vy\nfp32,0,1,2\nfp32,0,1,2\n", "fp32 window indices must be 0..1, each once"),
    ("l.csv", "", "empty file"),
    ("m.csv", "\x00\xff\xfe", "not a readable CSV file"),
])
def test_unusable_outputs_exit_2_with_one_line(kit, tmp_path, capsys, name, content, message):
    path = tmp_path / name
    path.write_bytes(content.encode("latin-1"))
    code, text, err = _check(capsys, kit[0], path)
    assert code == 2 and text == "" and "Traceback" not in err
    assert err.count("\n") == 1 and err.startswith("tinyio-export conformance check: error: ") and message in err


def test_a_missing_kit_or_file_exits_2(kit, tmp_path, capsys):
    port = tmp_path / "port.json"
    port.write_text('{"windows": {"fp32": []}}')
    code, _, err = _check(capsys, tmp_path, port)
    assert code == 2 and "no conformance kit (kit.json not found" in err
    code, _, err = _check(capsys, kit[0], tmp_path / "absent.json")
    assert code == 2 and "absent.json: no such file" in err
    kit_copy = tmp_path / "kit"
    shutil.copytree(kit[0] / "conformance", kit_copy)
    (kit_copy / "windows.json").unlink()
    code, _, err = _check(capsys, kit_copy, port)
    assert code == 2 and "windows.json: cannot read" in err
    code, _, err = _check(capsys, kit[0], port, json_out=True)
    assert code == 2 and f"windows fp32: 0 windows, the kit has {kit[1]['windows']['count']}" in err
