"""The 6-axis orientation filter against synthetic motion with a known answer, and the orientation modes."""

from pathlib import Path

import numpy as np
import pytest
from synthetic_motion import integrate_body_rates, specific_force, tumbling_rates, walking_accel_world

from tinyio_runtime import orientation as O
from tinyio_runtime.frames import quat_from_axis_angle, quat_mul, quat_yaw, yaw_quat
from tinyio_runtime.recording import Recording, RecordingError

RATE = 200.0
DT = 1.0 / RATE
BIAS = np.array([0.02, -0.015, 0.01])  # rad/s: an uncalibrated phone gyro's order of magnitude
Q0 = quat_from_axis_angle([1.0, 0.5, 0.0], 0.6)  # tilted ~34 deg, not about a frame axis


def _motion(seconds: float, still_seconds: float, seed: int = 0, bias=BIAS):
    """Still for ``still_seconds``, then tumbling while walking; noisy, biased gyro."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * RATE)) * DT
    moving = (t >= still_seconds).astype(float)[:, None]
    rates = tumbling_rates(t - still_seconds) * moving
    q = integrate_body_rates(Q0, rates, DT)
    accel = specific_force(q, walking_accel_world(t) * moving) + rng.normal(0, 0.05, (t.size, 3))
    gyro = rates + np.asarray(bias) + rng.normal(0, 0.003, (t.size, 3))
    return t, gyro, accel, q


def test_still_phone_tilt_is_exact_from_the_first_samples():
    t = np.arange(400) * DT
    q = np.repeat(Q0[None], t.size, axis=0)
    accel = specific_force(q, np.zeros((t.size, 3)))
    est = O.six_axis_orientation(t, np.zeros((t.size, 3)), accel)
    assert np.max(O.tilt_error_deg(est, q)) < 1e-6
    assert np.allclose(np.linalg.norm(est, axis=1), 1.0)


def test_tilt_while_tumbling_and_walking_with_a_biased_gyro():
    t, gyro, accel, q = _motion(90.0, still_seconds=0.0)
    est = O.six_axis_orientation(t, gyro, accel)
    err = O.tilt_error_deg(est, q)[t > 5.0]  # after the warm-up
    # uncorrected, this bias tilts the estimate by ~1 deg/s; the filter holds it to a few degrees
    assert np.sqrt(np.mean(err**2)) < 2.0
    assert np.max(err) < 5.0
    gyro_only = O.six_axis_orientation(t, gyro, accel, kp=0.0, ki=0.0)
    # the control: without the accelerometer the same gyro drifts far off
    assert np.max(O.tilt_error_deg(gyro_only, q)) > 20.0


def test_yaw_drift_per_minute_with_a_biased_gyro_is_small_after_a_still_start():
    t, gyro, accel, q = _motion(70.0, still_seconds=5.0)
    est = O.six_axis_orientation(t, gyro, accel)
    yaw = O.relative_yaw_deg(est, q)
    minute = (t >= 8.0) & (t <= 68.0)
    drift = abs(yaw[minute][-1] - yaw[minute][0])
    # the z bias alone would turn the heading by 0.6 deg/s = 34 deg a minute; the still start measures it
    assert drift < 3.0


def test_yaw_drift_of_an_unbiased_gyro_is_near_zero_and_a_bias_without_still_start_drifts():
    t, gyro, accel, q = _motion(70.0, still_seconds=0.0, bias=[0.0, 0.0, 0.0])
    yaw = O.relative_yaw_deg(O.six_axis_orientation(t, gyro, accel), q)
    assert abs(yaw[-1] - yaw[int(5 * RATE)]) < 2.0
    # a flat phone that never stops: its gyro's bias about gravity is invisible to an accelerometer
    flat = np.repeat(np.array([[1.0, 0.0, 0.0, 0.0]]), t.size, axis=0)
    acc_flat = specific_force(flat, walking_accel_world(t))
    biased = np.zeros((t.size, 3)) + [0.0, 0.0, 0.01]
    drift = O.relative_yaw_deg(O.six_axis_orientation(t, biased, acc_flat), flat)
    assert abs(drift[-1] - drift[0]) == pytest.approx(np.degrees(0.01) * t[-1], rel=0.05)


def test_yaw_is_steady_through_a_known_turn():
    # a flat phone turned by 90 deg about gravity in 2 s, still before and after: the filter turns 90 too
    t = np.arange(int(10 * RATE)) * DT
    rates = np.zeros((t.size, 3))
    rates[(t >= 3.0) & (t < 5.0), 2] = np.pi / 4
    q = integrate_body_rates([1.0, 0.0, 0.0, 0.0], rates, DT)
    est = O.six_axis_orientation(t, rates, specific_force(q, np.zeros((t.size, 3))))
    assert np.degrees(quat_yaw(est[-1]) - quat_yaw(est[0])) == pytest.approx(90.0, abs=0.5)


def test_non_finite_samples_and_gaps_hold_the_orientation():
    t, gyro, accel, q = _motion(20.0, still_seconds=20.0)
    gyro[100:110] = np.nan
    t = t.copy()
    t[1000:] += 5.0  # a 5 s gap: nothing integrated across it
    est = O.six_axis_orientation(t, gyro, accel)
    assert np.all(np.isfinite(est))
    assert np.max(O.tilt_error_deg(est, q)[t > 2.0]) < 0.5  # after the warm-up (the biased gyro's 2 s)


def test_shape_errors_raise_value_error():
    with pytest.raises(ValueError, match="expected"):
        O.six_axis_orientation(np.zeros(3), np.zeros((3, 3)), np.zeros((2, 3)))


def _recording(game_rv, rotor=None, meta=None) -> Recording:
    t, gyro, accel, q = _motion(10.0, still_seconds=3.0)
    return Recording(name="r", path=Path("r.csv"), kind="csv", t=t, gyro=gyro, accel=accel,
                     game_rv=q if game_rv == "truth" else game_rv, rotor=rotor, meta=dict(meta or {}))


def test_auto_fills_a_missing_orientation_and_says_so():
    rec = _recording(None)
    out = O.resolve_orientation(rec)
    assert rec.game_rv is None and out is not rec
    assert out.game_rv.shape == (len(rec), 4)
    assert out.meta["orientation"] == O.SIX_AXIS_SOURCE
    assert "no orientation sensor" in out.meta["orientation_note"]
    truth = _recording("truth").game_rv
    assert np.max(O.tilt_error_deg(out.game_rv, truth)[rec.t > 4.0]) < 3.0


def test_auto_and_phone_keep_the_phones_orientation():
    rec = _recording("truth", meta={"orientation": "TYPE_GAME_ROTATION_VECTOR"})
    for mode in ("auto", "phone"):
        out = O.resolve_orientation(rec, mode)
        assert out.game_rv is rec.game_rv
        assert out.meta["orientation"] == "TYPE_GAME_ROTATION_VECTOR"


def test_phone_mode_without_orientation_is_a_one_line_recording_error():
    with pytest.raises(RecordingError, match="no orientation sensor") as exc:
        O.resolve_orientation(_recording(None), "phone")
    assert "\n" not in str(exc.value)


def test_6axis_replaces_the_phones_orientation_and_carries_the_rotor():
    rotor = yaw_quat(0.7)
    rec = _recording("truth", rotor=rotor, meta={"orientation": "TYPE_GAME_ROTATION_VECTOR"})
    out = O.resolve_orientation(rec, "6axis")
    assert out.meta["orientation"] == O.SIX_AXIS_SOURCE
    assert out.meta["orientation_replaced"] == "TYPE_GAME_ROTATION_VECTOR"
    assert not np.allclose(out.game_rv, rec.game_rv)
    # the rotor puts the filter's first heading where the old rotor put the phone's
    old = quat_yaw(quat_mul(rotor, rec.game_rv[0]))
    new = quat_yaw(quat_mul(out.rotor, out.game_rv[0]))
    assert new == pytest.approx(old, abs=1e-9)


def test_unknown_mode_raises():
    with pytest.raises(ValueError, match="auto, phone, 6axis"):
        O.resolve_orientation(_recording(None), "9axis")


def test_block_wise_correction_matches_the_per_sample_filter():
    t, gyro, accel, q = _motion(40.0, still_seconds=3.0)
    per_sample = O.six_axis_orientation(t, gyro, accel, block=1)
    blocked = O.six_axis_orientation(t, gyro, accel)  # 8 samples a block at 200 Hz
    assert np.max(O.tilt_error_deg(blocked, per_sample)) < 0.3
    assert np.ptp(O.relative_yaw_deg(blocked, per_sample)) < 0.3


def test_a_start_in_motion_takes_gravity_from_the_world_frame_mean():
    # tumbling and walking from the first sample: a device-frame mean of |a| would be tilted
    t, gyro, accel, q = _motion(10.0, still_seconds=0.0, bias=[0.0, 0.0, 0.0])
    est = O.six_axis_orientation(t, gyro, accel, kp=0.0, ki=0.0)  # the initial tilt alone, then the gyro
    naive = O.tilt_quat(accel[: int(RATE)].mean(axis=0))
    assert O.tilt_error_deg(est[:1], q[:1])[0] < 1.0
    assert O.tilt_error_deg(naive[None], q[:1])[0] > 2.0 * O.tilt_error_deg(est[:1], q[:1])[0]
