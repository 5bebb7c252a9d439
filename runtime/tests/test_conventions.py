"""iOS CoreMotion conventions told from the samples: g units, the opposite sign, the quaternion's direction;
and the CSV reader converting a file in iOS's conventions to Android's."""
import gzip

import numpy as np
import pytest
from android_logs import sensor_values

from tinyio_runtime import conventions, frames
from tinyio_runtime.io import RecordingError, read_raw_recording, read_recording, write_recording_csv

G = conventions.G


def _walk(seconds=20.0, rate=100.0):
    t = np.arange(int(seconds * rate)) / rate
    accel, gyro, q = sensor_values(t)
    return t, gyro, accel, q


@pytest.mark.parametrize("factor, unit, sign", [(1.0, "m/s^2", "android"), (-1.0, "m/s^2", "ios"),
                                                (1.0 / G, "g", "android"), (-1.0 / G, "g", "ios")])
def test_units_and_sign_from_the_orientation(factor, unit, sign):
    _, _, accel, q = _walk()
    c = conventions.accel_convention(accel * factor, q)
    assert (c.unit, c.sign) == (unit, sign) and c.factor * factor == pytest.approx(1.0)
    assert (c.note is None) == (factor == 1.0)


@pytest.mark.parametrize("glitch", [3e6, -3e6])
def test_one_absurd_sample_does_not_flip_the_convention(glitch):
    _, _, accel, q = _walk()
    accel = accel.copy()
    accel[len(accel) // 2] = (0.0, 0.0, glitch)  # one glitch, along world z as the phone is held
    c = conventions.accel_convention(accel, q)
    assert (c.unit, c.sign, c.factor) == ("m/s^2", "android", 1.0)
    assert conventions.world_vertical(accel, q) == pytest.approx(1.0, abs=0.05)


def test_without_orientation_g_means_coremotion_unless_the_platform_says():
    _, _, accel, _ = _walk()
    assert conventions.accel_convention(-accel / G).factor == pytest.approx(-G)  # g: CoreMotion's sign
    assert conventions.accel_convention(accel / G, platform="android").factor == pytest.approx(G)
    assert conventions.accel_convention(-accel, platform="ios").factor == -1.0
    assert conventions.accel_convention(accel).factor == 1.0


def test_samples_without_gravity_are_left_alone():
    """Random or gravity-free samples of magnitude ~1 are not taken for g."""
    rng = np.random.default_rng(0)
    noise = rng.normal(size=(5000, 3))
    assert conventions.median_norm(noise) == pytest.approx(1.54, abs=0.1)  # in the g range, yet no gravity
    assert conventions.accel_convention(noise).factor == 1.0
    assert conventions.accel_convention(noise, np.tile([1.0, 0, 0, 0], (5000, 1))).factor == 1.0


def test_quaternion_direction_from_the_gyroscope():
    t, gyro, _, q = _walk()
    assert conventions.quaternion_direction(t, q, gyro) is True
    assert conventions.quaternion_direction(t, frames.quat_conj(q), gyro) is False
    still = np.tile([1.0, 0.0, 0.0, 0.0], (t.shape[0], 1))
    assert conventions.quaternion_direction(t, still, np.zeros_like(gyro)) is None  # no rotation: cannot tell


@pytest.mark.parametrize("compress", [False, True])
def test_csv_in_ios_conventions_is_converted(tmp_path, compress):
    """The project's CSV layout with acceleration in g and iOS's sign (CoreMotion; time since boot)."""
    t, gyro, accel, q = _walk()
    path = write_recording_csv(tmp_path / "ios.csv", 345678.0 + t, gyro, -accel / G, q)
    if compress:
        gz = tmp_path / "ios.csv.gz"
        gz.write_bytes(gzip.compress(path.read_bytes()))
        path.unlink()
        path = gz
    rec = read_raw_recording(path)
    assert rec.kind == "csv" and rec.name == "ios"
    np.testing.assert_allclose(rec.accel, accel, atol=1e-9)
    assert rec.meta["accel_converted"].startswith("accel converted from g, iOS sign")
    world_z = frames.quat_rotate(rec.game_rv, rec.accel)[:, 2]
    np.testing.assert_allclose(world_z, G, atol=0.05)


def test_csv_without_orientation_columns(tmp_path):
    t, gyro, accel, _ = _walk()
    path = write_recording_csv(tmp_path / "imu.csv", t, gyro, accel)
    raw = read_raw_recording(path)
    assert raw.game_rv is None and raw.meta["orientation"] is None
    rec = read_recording(path)
    assert rec.game_rv.shape == (len(t), 4) and rec.meta["orientation"]
    np.testing.assert_allclose(frames.quat_rotate(rec.game_rv, rec.accel)[200:, 2].mean(), G, atol=0.1)


def test_csv_with_part_of_the_quaternion_is_refused(tmp_path):
    path = tmp_path / "half.csv"
    path.write_text("t,gx,gy,gz,ax,ay,az,qw,qx\n0,0,0,0,0,0,9.8,1,0\n")
    with pytest.raises(RecordingError, match="has qw,qx but not qy,qz"):
        read_raw_recording(path)
