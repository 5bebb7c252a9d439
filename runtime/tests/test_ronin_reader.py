import json
import sys

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from tinyio_runtime import frames as F  # noqa: E402
from tinyio_runtime import ronin as R  # noqa: E402

RATE = 200.0


def make_arrays(n=600, seed=0, start_frame=7):
    """A small self-contained 'simulated' sequence: walker on a circle, phone rotating, known calibration."""
    rng = np.random.default_rng(seed)
    ts = 100.0 + np.arange(n) / RATE
    tt = ts - ts[0]
    pos = np.stack([2 * np.cos(0.3 * tt), 2 * np.sin(0.3 * tt), 1.3 + 0.01 * np.sin(10 * tt)], axis=1)
    truth = F.quat_mul(F.yaw_quat(0.3 * tt + 1.0), F.quat_from_axis_angle([1, 0, 0], 0.4 + 0.1 * np.sin(tt)))
    gyro_true = rng.normal(size=(n, 3))
    accel_true = F.quat_rotate(F.quat_conj(truth), np.tile([0, 0, 9.81], (n, 1))) + rng.normal(0, 0.1, (n, 3))
    gbias = np.array([0.01, -0.02, 0.005])
    scale = np.array([1.01, 0.99, 1.02])
    abias = np.array([0.05, -0.03, 0.1])
    calib = F.quat_normalize(np.array([0.9, 0.1, -0.2, 0.3]))
    # the phone (IMU) has orientation `truth`; game_rv has an arbitrary yaw; the Tango device is
    # mounted with start_calibration: tango_ori * start_calibration = IMU orientation
    game_rv = F.quat_mul(F.yaw_quat(-2.0), truth)
    tango_ori = F.quat_mul(truth, F.quat_conj(calib))
    info = {
        "imu_init_gyro_bias": gbias.tolist(),
        "imu_acce_scale": scale.tolist(),
        "imu_acce_bias": abias.tolist(),
        "start_calibration": calib.tolist(),
        "start_frame": start_frame,
        "device": "test",
    }
    return dict(
        ts=ts,
        gyro_uncalib=gyro_true + gbias,
        acce=accel_true / scale + abias,
        game_rv=game_rv,
        tango_pos=pos,
        tango_ori=tango_ori,
        info=info,
    ), dict(gyro=gyro_true, accel=accel_true)


def test_round_trip_matches_ronin_definitions(tmp_path):
    arrays, true = make_arrays()
    path = R.write_sequence(tmp_path / "seq_a", **arrays)
    assert path == tmp_path / "seq_a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq_a"]  # no temp folders left
    seq = R.load_sequence(path)
    s = arrays["info"]["start_frame"]
    n = len(arrays["ts"]) - s
    assert seq.name == "seq_a" and len(seq) == n
    np.testing.assert_allclose(seq.ts, arrays["ts"][s:])
    np.testing.assert_allclose(seq.gyro, true["gyro"][s:], atol=1e-12)
    np.testing.assert_allclose(seq.accel, true["accel"][s:], atol=1e-12)
    np.testing.assert_allclose(seq.gt_pos, arrays["tango_pos"][s:])
    np.testing.assert_allclose(seq.game_rv, arrays["game_rv"][s:])
    # init rotor from frame 0 (before the start_frame cut), as RoNIN
    rotor = F.quat_mul(F.quat_mul(arrays["tango_ori"][0], arrays["info"]["start_calibration"]),
                       F.quat_conj(arrays["game_rv"][0]))
    np.testing.assert_allclose(seq.init_rotor, rotor, atol=1e-12)
    feats = F.to_global_frame(rotor, arrays["game_rv"], true["gyro"], true["accel"])[s:]
    assert seq.features.shape == (n, 6) and seq.features.dtype == np.float64
    np.testing.assert_allclose(seq.features, feats, atol=1e-9)
    # ori = init_rotor * game_rv recovers the IMU orientation: gravity on +z of the global frame
    np.testing.assert_allclose(seq.features[:, 3:], np.tile([0, 0, 9.81], (n, 1)), atol=0.5)
    assert abs(np.mean(seq.features[:, 5]) - 9.81) < 0.05
    assert seq.info["device"] == "test"


def test_targets_and_windows(tmp_path):
    arrays, _ = make_arrays(n=700, start_frame=0)
    seq = R.load_sequence(R.write_sequence(tmp_path / "s", **arrays))
    w, step = 200, 10
    tg = seq.targets(w)
    assert tg.shape == (700 - w, 2)
    j = 123
    expect = (seq.gt_pos[j + w, :2] - seq.gt_pos[j, :2]) / (seq.ts[j + w] - seq.ts[j])
    np.testing.assert_allclose(tg[j], expect)
    starts = R.window_starts(700, w, step)
    assert starts.tolist() == list(range(0, 700 - w, step))
    X, y, st = R.make_windows(seq, w, step)
    assert X.shape == (len(starts), 6, w) and X.dtype == np.float32
    assert y.shape == (len(starts), 2) and y.dtype == np.float32
    np.testing.assert_array_equal(st, starts)
    m = 17
    np.testing.assert_allclose(X[m], seq.features[starts[m]:starts[m] + w].T.astype(np.float32))
    np.testing.assert_allclose(y[m], tg[starts[m]].astype(np.float32))
    assert R.window_starts(150, 200, 10).size == 0
    X0, y0, s0 = R.make_windows(seq, 800, 10)
    assert X0.shape == (0, 6, 800) and y0.shape == (0, 2) and s0.size == 0


def test_list_and_load_sequences(tmp_path):
    arrays, _ = make_arrays(n=300, start_frame=0)
    for name in ("b", "a", "c"):
        R.write_sequence(tmp_path / name, **arrays)
    (tmp_path / "not_a_sequence").mkdir()
    (tmp_path / "README.txt").write_text("x")
    assert [p.name for p in R.list_sequences(tmp_path)] == ["a", "b", "c"]
    assert R.list_sequences(tmp_path / "b") == [tmp_path / "b"]
    seqs = R.load_sequences(tmp_path)
    assert [s.name for s in seqs] == ["a", "b", "c"]
    with pytest.raises(FileNotFoundError):
        R.load_sequences(tmp_path / "not_a_sequence")
    # load_sequence also accepts the data.hdf5 path
    assert R.load_sequence(tmp_path / "a" / "data.hdf5").name == "a"


def test_write_replaces_existing_atomically(tmp_path):
    arrays, _ = make_arrays(n=300, start_frame=0)
    R.write_sequence(tmp_path / "s", **arrays)
    arrays2 = dict(arrays, tango_pos=arrays["tango_pos"] + 1.0)
    R.write_sequence(tmp_path / "s", **arrays2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]
    np.testing.assert_allclose(R.load_sequence(tmp_path / "s").gt_pos, arrays2["tango_pos"])


def test_writer_validates_before_writing(tmp_path):
    arrays, _ = make_arrays(n=300, start_frame=0)
    bad = dict(arrays, gyro_uncalib=arrays["gyro_uncalib"][:, :2])
    with pytest.raises(R.SequenceFormatError, match="synced/gyro_uncalib"):
        R.write_sequence(tmp_path / "s", **bad)
    assert not any(tmp_path.iterdir())


# ----------------------------------------------------------------------------- malformed files


def write_raw(folder, arrays, info, drop=()):
    folder.mkdir(parents=True, exist_ok=True)
    with h5py.File(folder / "data.hdf5", "w") as f:
        for key, a in arrays.items():
            if key not in drop and key.split("/")[0] not in drop:
                f.create_dataset(key, data=a)
    (folder / "info.json").write_text(json.dumps(info))


def raw_layout(arrays):
    return {
        "synced/time": arrays["ts"],
        "synced/gyro_uncalib": arrays["gyro_uncalib"],
        "synced/acce": arrays["acce"],
        "synced/game_rv": arrays["game_rv"],
        "pose/tango_pos": arrays["tango_pos"],
        "pose/tango_ori": arrays["tango_ori"],
    }


@pytest.fixture
def good():
    arrays, _ = make_arrays(n=10, start_frame=0)
    return raw_layout(arrays), arrays["info"]


def load_error(folder):
    with pytest.raises(R.SequenceFormatError) as e:
        R.load_sequence(folder)
    return str(e.value)


def test_missing_group(tmp_path, good):
    raw, info = good
    write_raw(tmp_path / "s", raw, info, drop=("pose",))
    msg = load_error(tmp_path / "s")
    assert str(tmp_path / "s" / "data.hdf5") in msg and "pose" in msg


def test_missing_dataset(tmp_path, good):
    raw, info = good
    write_raw(tmp_path / "s", raw, info, drop=("synced/game_rv",))
    msg = load_error(tmp_path / "s")
    assert "data.hdf5" in msg and "synced/game_rv" in msg


def test_wrong_shape_message(tmp_path, good):
    raw, info = good
    raw["synced/gyro_uncalib"] = raw["synced/gyro_uncalib"][:, :2]
    write_raw(tmp_path / "s", raw, info)
    msg = load_error(tmp_path / "s")
    assert msg == f"{tmp_path / 's' / 'data.hdf5'}: synced/gyro_uncalib has shape (10, 2), expected (N, 3)"


def test_mismatched_lengths(tmp_path, good):
    raw, info = good
    raw["pose/tango_pos"] = raw["pose/tango_pos"][:9]
    write_raw(tmp_path / "s", raw, info)
    msg = load_error(tmp_path / "s")
    assert "pose/tango_pos" in msg and "9 rows" in msg


def test_nan_values(tmp_path, good):
    # one NaN: that frame is dropped and counted (the CSV rule); only too few finite frames are refused
    raw, info = good
    raw["synced/acce"] = raw["synced/acce"].copy()
    raw["synced/acce"][4, 1] = np.nan
    write_raw(tmp_path / "s", raw, info)
    seq = R.load_sequence(tmp_path / "s")
    assert seq.dropped_nonfinite == 1 and seq.n_frames == 9
    assert not np.isin(raw["synced/time"][4], seq.ts)
    raw["synced/acce"][:9] = np.nan
    write_raw(tmp_path / "s", raw, info)
    msg = load_error(tmp_path / "s")
    assert "data.hdf5" in msg and "only 1 of 10 frames" in msg


def test_non_increasing_time(tmp_path, good):
    raw, info = good
    raw["synced/time"] = raw["synced/time"].copy()
    raw["synced/time"][5] = raw["synced/time"][4]
    write_raw(tmp_path / "s", raw, info)
    msg = load_error(tmp_path / "s")
    assert "data.hdf5" in msg and "synced/time" in msg and "increasing" in msg


def test_missing_info_key(tmp_path, good):
    raw, info = good
    del info["imu_acce_bias"]
    write_raw(tmp_path / "s", raw, info)
    msg = load_error(tmp_path / "s")
    assert str(tmp_path / "s" / "info.json") in msg and "imu_acce_bias" in msg


def test_bad_info_values(tmp_path, good):
    raw, info = good
    write_raw(tmp_path / "s", raw, dict(info, start_calibration=[1, 0, 0]))
    assert "start_calibration" in load_error(tmp_path / "s")
    write_raw(tmp_path / "s", raw, dict(info, start_frame=50))
    assert "start_frame" in load_error(tmp_path / "s")


def test_zero_quaternion(tmp_path, good):
    raw, info = good
    raw["pose/tango_ori"] = raw["pose/tango_ori"].copy()
    raw["pose/tango_ori"][0] = 0.0
    write_raw(tmp_path / "s", raw, info)
    assert "pose/tango_ori" in load_error(tmp_path / "s")


def test_missing_files_and_garbage(tmp_path, good):
    raw, info = good
    write_raw(tmp_path / "s", raw, info)
    (tmp_path / "s" / "info.json").unlink()
    assert "info.json" in load_error(tmp_path / "s")
    (tmp_path / "s" / "info.json").write_text("{not json")
    assert "info.json" in load_error(tmp_path / "s")
    (tmp_path / "s" / "info.json").write_text(json.dumps(info))
    (tmp_path / "s" / "data.hdf5").write_bytes(b"not an hdf5 file")
    assert "data.hdf5" in load_error(tmp_path / "s")
    (tmp_path / "s" / "data.hdf5").unlink()
    assert "data.hdf5" in load_error(tmp_path / "s")
    assert "directory" in load_error(tmp_path / "nowhere")


def test_error_is_value_error():
    assert issubclass(R.SequenceFormatError, ValueError)


def test_clear_error_without_h5py(tmp_path, good, monkeypatch):
    raw, info = good
    write_raw(tmp_path / "s", raw, info)
    monkeypatch.setitem(sys.modules, "h5py", None)  # makes `import h5py` raise ImportError
    with pytest.raises(ImportError, match="h5py"):
        R.load_sequence(tmp_path / "s")


def test_runtime_does_not_import_torch_or_exporter():
    import subprocess

    code = ("import sys, tinyio_runtime, tinyio_runtime.ronin, tinyio_runtime.metrics, tinyio_runtime.frames; "
            "bad = [m for m in ('torch', 'tinyio_export', 'h5py', 'scipy') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
