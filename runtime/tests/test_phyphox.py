"""The phyphox reader on exports written by the tests: zip and folder, every CSV dialect phyphox offers, a
pause, linear acceleration plus gravity, missing sensors and garbage lines."""
import numpy as np
import pytest
from recorder_exports import PHYPHOX_SYSTEM_T0, expected, write_phyphox

from tinyio_runtime.io import RecordingError, read_raw_recording, read_recording


def _walk_time(rec):
    return rec.t - PHYPHOX_SYSTEM_T0


@pytest.mark.parametrize("delimiter, decimal", [(",", "."), ("\t", "."), (";", "."), ("\t", ","), (";", ",")])
def test_every_csv_dialect_reads_the_same_walk(tmp_path, delimiter, decimal):
    rec = read_raw_recording(write_phyphox(tmp_path / "p.zip", delimiter=delimiter, decimal=decimal))
    assert rec.kind == "phyphox" and rec.game_rv is None and rec.meta["orientation"] is None
    assert rec.meta["clock"].startswith("system time") and rec.meta["device"]["deviceModel"] == "Test"
    assert 1950 < len(rec) <= 2000 and np.all(np.diff(rec.t) > 0)
    accel, gyro, _ = expected(_walk_time(rec))
    np.testing.assert_allclose(rec.accel, accel, atol=1e-3)  # 10 significant digits, jittered clocks
    np.testing.assert_allclose(rec.gyro, gyro, atol=1e-3)
    assert "accel_converted" not in rec.meta  # phyphox writes Android's convention on both platforms


def test_ios_export_is_in_androids_convention_already(tmp_path):
    """phyphox converts CoreMotion's g itself (x -9.81): an iPhone's export is read as it is, not flipped."""
    rec = read_raw_recording(write_phyphox(tmp_path / "ios.zip", base_os="iOS"))
    assert rec.meta["platform"] == "ios" and "accel_converted" not in rec.meta
    accel, _, _ = expected(_walk_time(rec))
    np.testing.assert_allclose(rec.accel, accel, atol=1e-3)


def test_folder_export_and_orientation_from_the_filter(tmp_path):
    (tmp_path / "exp").mkdir()
    path = write_phyphox(tmp_path / "exp", as_zip=False)
    rec = read_recording(path)  # no orientation in phyphox: the 6-axis filter's
    assert rec.kind == "phyphox" and rec.game_rv is not None and rec.meta["orientation"]


def test_a_pause_becomes_a_gap(tmp_path):
    """Experiment time leaves the pause out; meta/time.csv puts the samples back on the system clock."""
    rec = read_raw_recording(write_phyphox(tmp_path / "p.zip", pause=(8.0, 5.0)))
    steps = np.diff(rec.t)
    assert 4.9 < steps.max() < 5.1 and np.count_nonzero(steps > 0.5) == 1
    accel, gyro, _ = expected(_walk_time(rec))  # the walk went on during the pause
    np.testing.assert_allclose(rec.accel, accel, atol=1e-3)


def test_without_time_reference_experiment_time_is_used(tmp_path):
    rec = read_raw_recording(write_phyphox(tmp_path / "p.zip", time_csv=False))
    assert rec.meta["clock"].startswith("experiment time") and rec.t[0] < 1.0
    accel, _, _ = expected(rec.t)
    np.testing.assert_allclose(rec.accel, accel, atol=1e-3)


def test_linear_acceleration_plus_gravity(tmp_path):
    """Gravity.csv's columns are called "Acceleration x": its file name tells the sensor."""
    rec = read_raw_recording(write_phyphox(tmp_path / "p.zip", sets=("Linear Acceleration", "Gravity", "Gyroscope")))
    assert "Linear Acceleration.csv" in rec.meta["accel_source"] and "Gravity.csv" in rec.meta["accel_source"]
    accel, _, _ = expected(_walk_time(rec))
    np.testing.assert_allclose(rec.accel, accel, atol=2e-3)


@pytest.mark.parametrize("kwargs, words", [
    (dict(raw_data=True), "no gyroscope: a phyphox export needs 'Gyroscope x \\(rad/s\\)'"),
    (dict(sets=("Linear Acceleration", "Gyroscope")), "no gravity-included accelerometer"),
])
def test_missing_sensor_is_one_line_naming_what_is_there(tmp_path, kwargs, words):
    with pytest.raises(RecordingError, match=words) as exc:
        read_recording(write_phyphox(tmp_path / "m.zip", **kwargs))
    msg = str(exc.value)
    assert "\n" not in msg and "it has" in msg and "Time (s)" in msg


def test_single_csv_is_recognised(tmp_path):
    """One exported set (here the accelerometer of 'Acceleration with g'): read as phyphox, refused for the
    missing gyroscope, in one line."""
    (tmp_path / "exp").mkdir()
    folder = write_phyphox(tmp_path / "exp", as_zip=False, raw_data=True)
    with pytest.raises(RecordingError, match="no gyroscope") as exc:
        read_recording(folder / "Raw Data.csv")
    assert "Raw Data.csv" in str(exc.value)


def test_garbage_lines_are_counted_not_fatal(tmp_path):
    (tmp_path / "exp").mkdir()
    folder = write_phyphox(tmp_path / "exp", as_zip=False)
    gyro = folder / "Gyroscope.csv"
    lines = gyro.read_text().splitlines()
    lines[500:500] = ["garbage", "1.0,2.0", "x,y,z,w"]
    gyro.write_text("\n".join(lines) + "\n")
    rec = read_raw_recording(folder)
    assert rec.malformed_rows == 2  # the two rows with a wrong field count; "x,y,z,w" parses as NaN, dropped
    assert np.isfinite(rec.gyro).all()
    accel, gyro_expected, _ = expected(_walk_time(rec))
    np.testing.assert_allclose(rec.gyro, gyro_expected, atol=1e-3)
