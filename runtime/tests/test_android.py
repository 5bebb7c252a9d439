"""The Android sensor-log reader (Indoor Location Competition 2.0 format) on logs written by the tests."""
import gzip
import os
from pathlib import Path

import numpy as np
import pytest
from android_logs import T0_MS, G, sensor_values, walk, write_log

from tinyio_runtime import android, frames
from tinyio_runtime.io import RecordingError, read_recording, write_recording_csv

SHARED = Path(os.environ.get("TINYIO_INDOOR_DATA", Path(__file__).resolve().parents[3] / "shared" / "data"
                             / "indoor-location-2020"))


@pytest.mark.parametrize("name", ["walk.txt", "walk.txt.gz", "walk.log", "no_suffix"])
def test_plain_and_gzip_logs_read_onto_one_timeline(tmp_path, name):
    path = write_log(tmp_path / name, seconds=20.0, duplicates=25, out_of_order=40)
    rec = read_recording(path)
    assert rec.kind == "android" and rec.name == ("no_suffix" if name == "no_suffix" else "walk")
    assert rec.gt_kind == "waypoints" and rec.meta["orientation"] == "TYPE_ROTATION_VECTOR"
    assert np.all(np.diff(rec.t) > 0)  # sorted, no repeats, although the file has both
    assert sum(rec.meta["duplicate_timestamps"].values()) >= 1
    assert 900 < len(rec) <= 1000  # ~50 Hz for 20 s, inside the span all three sensors cover
    t_rel = rec.t - T0_MS / 1000.0
    accel, gyro, q = sensor_values(t_rel)
    np.testing.assert_allclose(rec.accel, accel, atol=1e-5)  # accel is the timeline: exact up to the %.9g text
    np.testing.assert_allclose(rec.gyro, gyro, atol=1e-4)  # gyro interpolated from its own jittered clock
    dot = np.abs(np.sum(rec.game_rv * q, axis=1))
    assert dot.min() > 1 - 1e-6  # orientation slerped from its own clock
    # waypoints: the sparse ground truth, sorted, at absolute times in seconds
    np.testing.assert_allclose(rec.gt_t - T0_MS / 1000.0, np.arange(0.0, 20.0, 2.0) + 0.1, atol=1e-6)
    np.testing.assert_allclose(rec.gt_xy, walk(rec.gt_t - T0_MS / 1000.0)[0], atol=1e-5)
    assert rec.meta["ignored"] == {"TYPE_ACCELEROMETER_UNCALIBRATED": 1, "TYPE_GYROSCOPE_UNCALIBRATED": 1,
                                   "TYPE_MAGNETIC_FIELD": 1}
    assert rec.malformed_rows == 0


def test_rotation_vector_maps_device_to_world_gravity_up(tmp_path):
    """At rest-like acceleration the rotated accelerometer points along world +z (east-north-up)."""
    rec = read_recording(write_log(tmp_path / "w.txt", seconds=10.0))
    world = frames.quat_rotate(rec.game_rv, rec.accel)
    np.testing.assert_allclose(world[:, 2], G, atol=1e-3)
    assert np.abs(world[:, :2]).max() < 0.2  # the walk's centripetal 0.18 m/s^2, no gravity leak
    assert np.abs(rec.accel[:, 1]).max() > 2.0  # the device is tilted: the test is not of the identity


def test_rotation_vector_fourth_number_is_accuracy_or_w():
    xyz = np.array([[0.1, -0.2, 0.3], [0.5, 0.5, 0.5], [0.0, 0.0, 0.6]])
    w = np.sqrt(1 - np.sum(xyz**2, axis=1))
    as_accuracy = android.rotation_vector_to_quat(np.c_[xyz, [3.0, 2.0, 3.0]])
    np.testing.assert_allclose(as_accuracy, np.c_[w, xyz], atol=1e-12)
    negative_w = android.rotation_vector_to_quat(np.c_[xyz, -w, [3, 3, 3]])  # x, y, z, w, heading accuracy
    np.testing.assert_allclose(negative_w, np.c_[-w, xyz], atol=1e-12)


def test_log_carrying_full_quaternions_reads_the_same(tmp_path):
    a = read_recording(write_log(tmp_path / "a.txt", seconds=8.0))
    b = read_recording(write_log(tmp_path / "b.txt", seconds=8.0, rv_with_w=True))
    np.testing.assert_allclose(np.abs(np.sum(a.game_rv * b.game_rv, axis=1)), 1.0, atol=1e-7)


def test_game_rotation_vector_preferred_and_recorded(tmp_path):
    rec = read_recording(write_log(tmp_path / "g.txt.gz", seconds=8.0, game=True))
    assert rec.meta["orientation"] == "TYPE_GAME_ROTATION_VECTOR"
    _, _, q = walk(rec.t - T0_MS / 1000.0)
    expected = frames.quat_mul(frames.yaw_quat(0.7), q)
    assert np.abs(np.sum(rec.game_rv * expected, axis=1)).min() > 1 - 1e-6


@pytest.mark.parametrize("sensors, missing", [(("acc", "rv"), "TYPE_GYROSCOPE"),
                                              (("gyro", "rv"), "TYPE_ACCELEROMETER")])
def test_missing_sensor_is_one_line_naming_what_is_there(tmp_path, sensors, missing):
    path = write_log(tmp_path / "m.txt", seconds=4.0, sensors=sensors, garbage=["1574655839000\tTYPE_GYROSCOPE\tx"])
    with pytest.raises(RecordingError) as exc:
        read_recording(path)
    msg = str(exc.value)
    assert "\n" not in msg and f"no {missing}" in msg
    assert "TYPE_WAYPOINT x2" in msg and "1 malformed" in msg
    for present in sensors:
        name = {"acc": "TYPE_ACCELEROMETER", "gyro": "TYPE_GYROSCOPE", "rv": "TYPE_ROTATION_VECTOR"}[present]
        assert f"{name} x" in msg


def test_log_without_rotation_vector_is_read_without_orientation(tmp_path):
    """No rotation vector: the reader gives accelerometer and gyroscope with game_rv None (the contract with
    the 6-axis filter), and read_recording fills the orientation and says from what."""
    path = write_log(tmp_path / "m.txt", seconds=6.0, sensors=("acc", "gyro"))
    raw = android.read_android_log(path)
    assert raw.game_rv is None and raw.meta["orientation"] is None
    t_rel = raw.t - T0_MS / 1000.0
    accel, gyro, _ = sensor_values(t_rel)
    np.testing.assert_allclose(raw.accel, accel, atol=1e-5)
    np.testing.assert_allclose(raw.gyro, gyro, atol=1e-4)
    rec = read_recording(path)
    assert rec.game_rv is not None and rec.game_rv.shape == (len(rec), 4)
    assert rec.meta["orientation"] != raw.meta["orientation"] and rec.meta["orientation"]


def test_garbage_lines_are_counted_not_fatal(tmp_path):
    garbage = [
        "1574655840000\tTYPE_ACCELEROMETER\t1.0\t2.0",  # too few numbers
        "1574655840000\tTYPE_GYROSCOPE\t1.0\tabc\t3.0\t3",  # not a number
        "1574655840000\tTYPE_GYROSCOPE\tnan\t0\t0\t3",  # not finite
        "1574655840000\tTYPE_ACCELEROMETER\tinf\t0\t9.8\t3",
        "1574655840000\tTYPE_ROTATION_VECTOR\t0.9\t0.9\t0.9\t3",  # |xyz| > 1: not a rotation vector
        "1574655840000\tTYPE_WAYPOINT\t1.0\t2.0\t3.0\t4.0",
        "hello world",
        "15746x55840000\tTYPE_GYROSCOPE\t0\t0\t0\t3",
    ]
    rec = read_recording(write_log(tmp_path / "g.txt", seconds=6.0, garbage=garbage))
    assert rec.malformed_rows == len(garbage)
    assert np.isfinite(rec.accel).all() and np.isfinite(rec.gyro).all()
    assert rec.gt_xy.shape == (3, 2)


def test_sensor_gap_is_not_interpolated_across(tmp_path):
    path = write_log(tmp_path / "gap.txt", seconds=10.0)
    lines = path.read_text().splitlines()
    # drop the gyroscope for 2 s in the middle
    keep = [ln for ln in lines if not ("TYPE_GYROSCOPE\t" in ln and 4000 < int(ln.split("\t")[0]) - T0_MS < 6000)]
    path.write_text("\n".join(keep) + "\n")
    rec = read_recording(path)
    assert rec.meta["dropped_in_sensor_gaps"] > 90
    assert np.diff(rec.t).max() > 1.9  # the reckoner sees a gap, not invented samples


@pytest.mark.parametrize("content, words", [
    (b"", "empty file"),
    (b"\x00\x01\x02binary\x00" * 50, "not a text file"),
    (b"just some\ntext lines\n", "not an Android sensor log"),
    (gzip.compress(b"#\tstartTime:1\n#\tendTime:2\n"), "not an Android sensor log"),
])
def test_unusable_files_are_one_clear_line(tmp_path, content, words):
    path = tmp_path / "bad.txt.gz" if content[:2] == b"\x1f\x8b" else tmp_path / "bad.txt"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match=words) as exc:
        read_recording(path)
    assert "\n" not in str(exc.value)


def test_truncated_gzip_is_one_clear_line(tmp_path):
    data = write_log(tmp_path / "w.txt.gz", seconds=6.0).read_bytes()
    (tmp_path / "cut.txt.gz").write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path / "cut.txt.gz")


def test_csv_named_txt_is_still_a_csv(tmp_path):
    n = 50
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    path = write_recording_csv(tmp_path / "rec.txt", np.arange(n) / 200.0, np.zeros((n, 3)), np.ones((n, 3)), q)
    assert read_recording(path).kind == "csv"
    assert not android.sniff_android_log(path)


def _first_walk():
    walks = sorted(SHARED.glob("site1/F4/*.txt.gz"))
    if not walks:
        pytest.skip(f"real walks not available ({SHARED}): set TINYIO_INDOOR_DATA to a folder holding "
                    f"site1/F4/<walk>.txt.gz, the Indoor Location Competition 2.0 sample data "
                    f"(github.com/location-competition/indoor-location-competition-20, "
                    f"data/site1/F4/path_data_files/*.txt, each gzipped)")
    return walks[0]


def test_real_walk_reads_with_gravity_up_and_waypoints():
    rec = read_recording(_first_walk())
    assert rec.kind == "android" and rec.malformed_rows == 0 and rec.gt_kind == "waypoints"
    assert 40.0 < 1.0 / np.median(np.diff(rec.t)) < 60.0 and rec.duration > 3.0
    world = frames.quat_rotate(rec.game_rv, rec.accel)
    assert abs(np.mean(world[:, 2]) - G) < 0.3 and np.abs(np.mean(world[:, :2], axis=0)).max() < 0.3
    assert rec.gt_t.shape[0] >= 2 and np.all(np.diff(rec.gt_t) > 0)
    assert rec.gt_t[0] >= rec.t[0] - 5.0 and rec.gt_t[-1] <= rec.t[-1] + 5.0  # same clock
