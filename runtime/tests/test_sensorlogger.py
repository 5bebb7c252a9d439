"""The Sensor Logger reader on exports written by the tests: both platforms' conventions, zip and folder,
missing sensors, garbage lines; every recording must come out in Android's convention."""
import numpy as np
import pytest
from recorder_exports import T0_NS, G, expected, write_sensor_logger

from tinyio_runtime import frames, sensorlogger
from tinyio_runtime.io import RecordingError, read_raw_recording, read_recording


def _walk_time(rec):
    return rec.t - T0_NS * 1e-9


def _assert_android_walk(rec, atol=2e-3):
    """accel and gyro equal the walk's Android-convention values; the orientation, rotating the accelerometer,
    gives +g up (whatever the yaw origin of its world)."""
    accel, gyro, _ = expected(_walk_time(rec))
    np.testing.assert_allclose(rec.accel, accel, atol=atol)
    np.testing.assert_allclose(rec.gyro, gyro, atol=atol)
    if rec.game_rv is not None:
        up = frames.quat_rotate(rec.game_rv, rec.accel)[:, 2]
        np.testing.assert_allclose(up, G, atol=0.05)


@pytest.mark.parametrize("as_zip", [True, False])
def test_android_export_reads_total_acceleration(tmp_path, as_zip):
    dest = tmp_path / ("rec.zip" if as_zip else "rec")
    if not as_zip:
        dest.mkdir()
    rec = read_raw_recording(write_sensor_logger(dest, "android", as_zip=as_zip))
    assert rec.kind == "sensorlogger" and rec.name == "rec"
    assert rec.meta["accel_source"] == "TotalAcceleration.csv" and "accel_converted" not in rec.meta
    assert rec.meta["orientation"] == "Sensor Logger Orientation.csv" and rec.meta["platform"] == "android"
    assert rec.meta["quaternion_direction"] == "device -> world"
    assert 1950 < len(rec) <= 2000 and np.all(np.diff(rec.t) > 0)
    assert abs(rec.t[0] - T0_NS * 1e-9) < 1.0  # seconds since the epoch, from the `time` column (ns)
    _assert_android_walk(rec)


def test_ios_export_gets_gravity_and_android_sign(tmp_path):
    """iOS: Accelerometer.csv (no gravity) + Gravity.csv, both with iOS's opposite sign: summed and flipped."""
    rec = read_raw_recording(write_sensor_logger(tmp_path / "ios.zip", "ios"))
    assert rec.meta["accel_source"] == "Accelerometer.csv + Gravity.csv"
    assert rec.meta["accel_convention"]["sign"] == "ios" and "iOS sign" in rec.meta["accel_converted"]
    assert rec.meta["accel_convention"]["world_vertical"] == pytest.approx(-1.0, abs=0.05)
    _assert_android_walk(rec)


def test_ios_raw_accelerometer_in_g_is_converted(tmp_path):
    """AccelerometerUncalibrated.csv on iOS is in g with iOS's sign: a = -9.80665 a_g, told by the samples."""
    rec = read_raw_recording(write_sensor_logger(tmp_path / "raw.zip", "ios",
                                                 accel_files=("AccelerometerUncalibrated.csv",)))
    assert rec.meta["accel_source"] == "AccelerometerUncalibrated.csv"
    assert rec.meta["accel_converted"].startswith("accel converted from g, iOS sign")
    assert rec.meta["accel_convention"]["factor"] == pytest.approx(-G)
    _assert_android_walk(rec)


def test_standardised_ios_export_is_left_as_it_is(tmp_path):
    rec = read_raw_recording(write_sensor_logger(tmp_path / "std.zip", "ios", standardised=True))
    assert "accel_converted" not in rec.meta and rec.meta["accel_convention"]["sign"] == "android"
    _assert_android_walk(rec)


def test_world_to_device_quaternions_are_turned_around(tmp_path):
    rec = read_raw_recording(write_sensor_logger(tmp_path / "c.zip", "ios", conjugate_orientation=True))
    assert rec.meta["quaternion_direction"].startswith("world -> device")
    _assert_android_walk(rec)


def test_without_orientation_the_platform_tells_the_sign(tmp_path):
    """No Orientation.csv: game_rv None (the 6-axis filter fills it), the sign from Metadata.csv's platform."""
    path = write_sensor_logger(tmp_path / "no_ori.zip", "ios", orientation=False)
    raw = read_raw_recording(path)
    assert raw.game_rv is None and raw.meta["orientation"] is None
    assert "the export says iOS" in raw.meta["accel_converted"]
    _assert_android_walk(raw)
    rec = read_recording(path)
    assert rec.game_rv is not None and rec.meta["orientation"] != raw.meta["orientation"]


def test_export_inside_a_subfolder_of_the_zip(tmp_path):
    rec = read_raw_recording(write_sensor_logger(tmp_path / "sub.zip", "android", subfolder="2023-11-14_22-13-20"))
    _assert_android_walk(rec)


def test_garbage_lines_are_counted_not_fatal(tmp_path):
    garbage = ["1700000010000000000,10.0,abc,0,0", "not,a,row", "1700000010000000000,10.0,1,2"]
    rec = read_raw_recording(write_sensor_logger(tmp_path / "g.zip", "android", garbage_lines=garbage))
    assert rec.malformed_rows == 3  # two wrong field counts, one non-numeric field (dropped, not interpolated)
    assert np.isfinite(rec.gyro).all()
    _assert_android_walk(rec)


@pytest.mark.parametrize("kwargs, words", [
    (dict(gyro=False), "no gyroscope: a Sensor Logger export needs Gyroscope.csv"),
    (dict(accel_files=("Accelerometer.csv",)), "no gravity-included accelerometer"),
])
def test_missing_sensor_is_one_line_naming_what_is_there(tmp_path, kwargs, words):
    path = write_sensor_logger(tmp_path / "m.zip", "android", **kwargs)
    with pytest.raises(RecordingError, match=words) as exc:
        read_recording(path)
    msg = str(exc.value)
    assert "\n" not in msg and "it has" in msg and "Metadata.csv" in msg


def test_recognised_by_content_not_name(tmp_path):
    """A zip named .dat and a folder are both read as Sensor Logger exports (their files say so)."""
    path = write_sensor_logger(tmp_path / "export.dat", "android")
    assert read_raw_recording(path).kind == "sensorlogger"
    files = sensorlogger.tables.FileSet.of(path)
    assert sensorlogger.is_sensor_logger(files)


def test_quantised_time_stamps_are_named(tmp_path):
    (tmp_path / "q").mkdir()
    path = write_sensor_logger(tmp_path / "q", "android", as_zip=False)
    text = (path / "Gyroscope.csv").read_text().splitlines()
    rows = [row.split(",") for row in text[1:]]
    # `time` written as whole seconds in ns: 100 samples share each value
    rounded = [",".join([str(int(r[0]) // 10**9 * 10**9)] + r[1:]) for r in rows]
    (path / "Gyroscope.csv").write_text("\n".join([text[0]] + rounded) + "\n")
    with pytest.raises(RecordingError, match=r"Gyroscope.csv: column time: time stamps look quantised to 1 s") as exc:
        read_raw_recording(path)
    assert "\n" not in str(exc.value)
