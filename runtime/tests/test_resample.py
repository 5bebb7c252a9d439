"""StreamResampler: chunking invariance, interpolation accuracy, and trajectory bounds for 50 / 100 Hz input."""

import numpy as np
import pytest
from onnx_models import conv_model

from tinyio_runtime import frames
from tinyio_runtime.reckoner import DeadReckoner, to_model_frame
from tinyio_runtime.resample import SLERP_DOT_THRESHOLD, StreamResampler, grid_count, resample, slerp_arrays

X_AXIS = np.array([1.0, 0.0, 0.0])


def motion(t, spin=0.0):
    """Analytic phone motion (as in test_reckoner); ``spin`` adds a fast yaw rate (rad/s)."""
    t = np.asarray(t, np.float64)
    psi = 0.4 * np.sin(0.31 * t) + 0.15 * t + spin * t
    dpsi = 0.4 * 0.31 * np.cos(0.31 * t) + 0.15 + spin
    phi = 0.25 * np.sin(1.3 * t)
    dphi = 0.25 * 1.3 * np.cos(1.3 * t)
    q = frames.quat_mul(frames.yaw_quat(psi), frames.quat_from_axis_angle(X_AXIS, phi))
    gyro = np.stack([dphi, dpsi * np.sin(phi), dpsi * np.cos(phi)], axis=1)
    aw = np.stack([0.8 * np.sin(2 * np.pi * 1.8 * t), 0.6 * np.cos(2 * np.pi * 0.9 * t + 0.3),
                   1.5 * np.sin(2 * np.pi * 1.8 * t + 1.0) + 9.81], axis=1)
    accel = frames.quat_rotate(frames.quat_conj(q), aw)
    return gyro, accel, q


def times(rate, seconds, jitter=0.0, seed=0, t0=0.0):
    n = int(round(seconds * rate)) + 1
    t = np.arange(n) / rate
    if jitter:
        t[1:] += np.random.default_rng(seed).uniform(-jitter, jitter, n - 1) / rate
    return t0 + t


def make_model(path):
    return conv_model(path)


def scalar_run(rs, t, g, a, q):
    rows = []
    for i in range(len(t)):
        rows += rs.push(float(t[i]), *g[i].tolist(), *a[i].tolist(), *q[i].tolist())
    return np.array(rows).reshape(-1, 11)


def as_rows(out):
    tg, g, a, q = out
    return np.column_stack([tg, g, a, q])


# --------------------------------------------------------------------------- bit identity


@pytest.mark.parametrize("rate,jitter,spin", [(50, 0.0, 0.0), (100, 0.45, 0.0), (500, 0.3, 0.0),
                                              (50, 0.3, 12.0), (200, 0.0, 0.0), (73.3, 0.2, 5.0)])
def test_scalar_and_any_chunking_bit_identical(rate, jitter, spin):
    t = times(rate, 8.0, jitter, seed=1, t0=12345.678)
    g, a, q = motion(t - t[0], spin=spin)
    q = q * np.random.default_rng(2).uniform(0.95, 1.05, (len(t), 1))  # non-unit: normalised on arrival
    q[::7] *= -1.0  # sign flips: same rotation, shortest arc
    ref = scalar_run(StreamResampler(200), t, g, a, q)
    assert ref.shape[0] == grid_count(t[-1] - t[0] + 1e-3 / 200, 200)
    whole = as_rows(resample(t, g, a, q, 200))
    assert np.array_equal(whole, ref)
    rng = np.random.default_rng(3)
    for max_chunk in (1, 2, 5, 50, 5000):
        rs = StreamResampler(200)
        parts, i = [], 0
        while i < len(t):
            k = int(rng.integers(1, max_chunk + 1))
            parts.append(as_rows(rs.push_many(t[i:i + k], g[i:i + k], a[i:i + k], q[i:i + k])))
            i += k
        assert np.array_equal(np.concatenate(parts), ref), max_chunk
    if spin:  # the slerp (not nlerp) branch was exercised
        d = np.abs(np.sum(frames.quat_normalize(q[1:]) * frames.quat_normalize(q[:-1]), axis=1))
        assert np.mean(d < SLERP_DOT_THRESHOLD) > 0.5


def test_grid_starts_at_first_sample_and_is_uniform():
    t = times(97.0, 3.0, 0.4, seed=4, t0=1.7e9)  # epoch-like timestamps
    g, a, q = motion(t - t[0])
    tg, gg, aa, qq = resample(t, g, a, q, 200)
    assert tg[0] == t[0] and np.array_equal(gg[0], g[0]) and np.array_equal(aa[0], a[0])
    assert np.allclose(qq[0], q[0] / np.linalg.norm(q[0]), atol=1e-15)
    k = np.arange(len(tg))
    assert np.array_equal(tg, t[0] + k / 200.0)
    assert tg[-1] <= t[-1] + 1e-3 / 200 and tg[-1] + 1 / 200 > t[-1]


def test_nonincreasing_time_raises():
    rs = StreamResampler(200)
    rs.push(1.0, 0, 0, 0, 0, 0, 9.8, 1, 0, 0, 0)
    with pytest.raises(ValueError):
        rs.push(1.0, 0, 0, 0, 0, 0, 9.8, 1, 0, 0, 0)
    with pytest.raises(ValueError):
        rs.push_many([1.1, 1.1], np.zeros((2, 3)), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)))
    with pytest.raises(ValueError):
        StreamResampler(0)


# --------------------------------------------------------------------------- accuracy


def test_linear_signals_are_reproduced():
    t = times(50, 5.0, 0.4, seed=5)
    g = np.stack([1.0 + 2.0 * t, -3.0 * t, 0.5 + 0 * t], axis=1)
    a = np.stack([4.0 * t, 9.81 + 0 * t, -t], axis=1)
    q = np.tile([1.0, 0, 0, 0], (len(t), 1))
    tg, gg, aa, _ = resample(t, g, a, q, 200)
    assert np.abs(gg - np.stack([1 + 2 * tg, -3 * tg, 0.5 + 0 * tg], 1)).max() < 1e-12
    assert np.abs(aa - np.stack([4 * tg, 9.81 + 0 * tg, -tg], 1)).max() < 1e-12


@pytest.mark.parametrize("omega,tol", [(10.0, 1e-12), (1.0, 1e-7)])
def test_slerp_exact_for_constant_rate_rotation(omega, tol):
    # 50 Hz, rotation at omega rad/s about a tilted axis: slerp reproduces it exactly
    # (10 rad/s: 0.2 rad per sample -> slerp branch; 1 rad/s -> nlerp branch, error < 1e-7)
    axis = np.array([0.3, -0.5, 0.8])
    t = times(50, 2.0, 0.3, seed=6)
    q = frames.quat_from_axis_angle(axis, omega * t)
    z = np.zeros((len(t), 3))
    tg, _, _, qq = resample(t, z, z, q, 200)
    truth = frames.quat_from_axis_angle(axis, omega * tg)
    err = np.linalg.norm(qq - truth * np.sign(np.sum(qq * truth, axis=1))[:, None], axis=1)
    assert err.max() < tol
    assert np.abs(np.linalg.norm(qq, axis=1) - 1).max() < 1e-15


def test_slerp_arrays_matches_frames_quat_slerp():
    rng = np.random.default_rng(7)
    q0 = frames.quat_normalize(rng.standard_normal((500, 4)))
    q1 = frames.quat_normalize(q0 + rng.normal(0, 0.3, (500, 4)))
    u = rng.uniform(0, 1, 500)
    ours = slerp_arrays(q0, q1, u)
    ref = frames.quat_slerp(q0, q1, u)
    assert np.abs(ours - ref).max() < 1e-6  # nlerp where within 3.6 deg, identical formula elsewhere
    assert np.abs(ours - ref)[np.abs(np.sum(q0 * q1, 1)) < SLERP_DOT_THRESHOLD].max() < 1e-12


@pytest.mark.parametrize("rate,jitter", [(50, 0.0), (100, 0.3)])
def test_input_error_within_interpolation_bound(rate, jitter):
    """Resampled input vs the exact motion at the grid times.

    Linear interpolation of a C2 signal with sample spacing <= h errs by at
    most h^2/8 * max|f''| per channel (gyro/accel are interpolated in the
    device frame); slerp of game_rv likewise errs by ~h^2/8 * |q''| (slerp is
    exact only for a constant rotation rate); the model-frame vectors are
    rotations of those, so their error is <= sqrt(3) x the per-channel bound
    + 2 x 9.81 x the quaternion error.
    """
    t = times(rate, 20.0, jitter, seed=8)
    g, a, q = motion(t)
    tg, gg, aa, qq = resample(t, g, a, q, 200)
    gt, at, qt = motion(tg)
    fine = np.arange(0, 20.0, 1e-3)
    gf, af, qf = motion(fine)
    d2 = np.abs(np.diff(np.hstack([gf, af]), 2, axis=0)).max(axis=0) / 1e-6  # max |f''| per channel
    h = np.max(np.diff(t))
    bound = h * h / 8 * d2 * 1.001
    err = np.abs(np.hstack([gg, aa]) - np.hstack([gt, at])).max(axis=0)
    assert np.all(err <= bound), (err, bound)
    assert err.max() > 0.5 * bound.max()  # the bound is tight, not vacuous
    qerr = np.linalg.norm(qq - qt * np.sign(np.sum(qq * qt, axis=1))[:, None], axis=1).max()
    q_bound = 2 * 2 * h * h / 8 * np.linalg.norm(np.diff(qf, 2, axis=0), axis=1).max() / 1e-6
    assert qerr <= q_bound, (qerr, q_bound)
    F = to_model_frame(None, gg, aa, qq)
    truth = to_model_frame(None, gt, at, qt)
    assert np.abs(F - truth).max() <= np.sqrt(3) * bound.max() + 2 * 9.81 * qerr


# --------------------------------------------------------------------------- trajectories


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return make_model(tmp_path_factory.mktemp("m") / "resample_model.onnx")


def _trajectory(model, t):
    g, a, q = motion(t - t[0])
    return DeadReckoner(model).push_many(t, g, a, q)


@pytest.mark.parametrize("name,rate,jitter,pos_bound,vel_bound", [
    # measured (60 s, 119 m path, 2.0 m/s mean): max |dp| 4.8e-3 m, max |dv| 1.9e-4 m/s
    ("50Hz", 50, 0.0, 1e-2, 5e-4),
    # measured: max |dp| 1.5e-3 m, max |dv| 7.1e-5 m/s
    ("100Hz_jittered", 100, 0.3, 4e-3, 2e-4),
])
def test_low_rate_trajectories_close_to_200hz(model, name, rate, jitter, pos_bound, vel_bound):
    """Same continuous motion sampled at 200 Hz, 50 Hz and 100 Hz +-30 % jitter.

    The difference comes only from interpolating between input samples:
    per-sample input error <= h^2/8 max|f''| (~1e-2 m/s^2 at 50 Hz for the
    1.8 Hz, 1.5 m/s^2 gait term here, ~4x less at 100 Hz), which changes each
    window's velocity by ~1e-4 m/s; it is systematic, so the position error
    grows ~linearly: ~5 mm after 60 s at 50 Hz (4e-5 of the path length).
    Bounds are ~2x the measured values.
    """
    ref = _trajectory(model, times(200, 60.0))
    out = _trajectory(model, times(rate, 60.0, jitter, seed=9))
    n = min(len(ref), len(out))
    assert n >= len(ref) - 1
    assert np.allclose(out[:n, 0], ref[:n, 0], atol=1e-9)  # same grid, same estimate times
    dp = np.linalg.norm(out[:n, 1:] - ref[:n, 1:], axis=1)
    vr = np.diff(ref[:n, 1:], axis=0) / 0.05
    vo = np.diff(out[:n, 1:], axis=0) / 0.05
    dv = np.linalg.norm(vo - vr, axis=1)
    path = np.sum(np.linalg.norm(np.diff(ref[:, 1:], axis=0), axis=1))
    assert path > 50.0
    assert dp.max() <= pos_bound, dp.max()
    assert dv.max() <= vel_bound, dv.max()
