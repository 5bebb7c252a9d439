"""The training augmentations (data/augment.py): each keeps what must stay and changes what it says it changes."""
from __future__ import annotations

import numpy as np
import pytest

from tinyio_export.data.augment import (
    NONE,
    ROBUST,
    Augmentation,
    augment_batch,
    scale_dynamic_acceleration,
    tilt,
    warped_batch,
)
from tinyio_export.data.windows import WindowSet
from tinyio_export.train import TrainInputError, TrainSettings, train

RATE = 200.0


def _walk_set(n: int = 3000, step_hz: float = 2.0, speed: float = 1.2) -> WindowSet:
    """One synthetic walk: a vertical bounce at the step frequency, a forward surge, a constant velocity."""
    t = np.arange(n) / RATE
    f = np.zeros((n, 6), np.float32)
    f[:, 5] = 9.81 + 2.0 * np.sin(2 * np.pi * step_hz * t)
    f[:, 3] = 0.7 * np.sin(2 * np.pi * step_hz * t + 0.3)
    f[:, 2] = 0.2 * np.sin(2 * np.pi * 0.5 * step_hz * t)
    targets = np.tile([[speed, 0.0]], (n - 200, 1)).astype(np.float32)
    index = np.array([[0, s] for s in range(0, n - 600, 10)], np.int64)
    return WindowSet([f], [targets], index, 200, ["walk"])


def _dominant_hz(x: np.ndarray) -> float:
    """The strongest frequency of a window (zero-padded FFT, 0.05 Hz bins)."""
    spectrum = np.abs(np.fft.rfft(x - x.mean(), n=4000))
    return float(np.fft.rfftfreq(4000, 1 / RATE)[np.argmax(spectrum)])


def test_scaling_the_dynamic_acceleration_keeps_the_mean_and_scales_the_rest():
    x, _ = _walk_set().batch(np.arange(4))
    out = scale_dynamic_acceleration(x, np.array([0.25, 0.5, 1.0, 1.5]), np.array([2.0, 1.0, 1.0, 0.5]))
    np.testing.assert_allclose(out[:, 3:6].mean(axis=2), x[:, 3:6].mean(axis=2), atol=1e-4)
    np.testing.assert_allclose(out[:, 5].std(axis=1) / x[:, 5].std(axis=1), [0.25, 0.5, 1.0, 1.5], rtol=1e-4)
    np.testing.assert_allclose(out[:, 3].std(axis=1) / x[:, 3].std(axis=1), [2.0, 1.0, 1.0, 0.5], rtol=1e-4)
    np.testing.assert_array_equal(out[:, :3], x[:, :3])  # the gyro is left alone
    still = np.zeros((1, 6, 200), np.float32)
    still[:, 5] = 9.81
    np.testing.assert_allclose(scale_dynamic_acceleration(still, np.array([0.2]), np.array([1.6])), still)


def test_a_warped_window_is_the_same_walk_faster():
    data = _walk_set()
    rows = np.arange(3)
    plain_x, plain_y = data.batch(rows)
    same_x, same_y = warped_batch(data, rows, np.ones(3))
    np.testing.assert_allclose(same_x, plain_x, atol=1e-5)
    np.testing.assert_allclose(same_y, plain_y, atol=1e-6)
    fast_x, fast_y = warped_batch(data, rows, np.full(3, 1.25))
    np.testing.assert_allclose(fast_y, plain_y * 1.25, rtol=1e-2)  # velocity x r
    # cadence x r: 2 Hz steps become 2.5 Hz
    assert _dominant_hz(plain_x[0, 5]) == pytest.approx(2.0, abs=0.1)
    assert _dominant_hz(fast_x[0, 5]) == pytest.approx(2.5, abs=0.1)
    # the same motion faster: angular rate x r, dynamic acceleration x r^2, gravity kept
    np.testing.assert_allclose(fast_x[:, 2].std(axis=1), 1.25 * plain_x[:, 2].std(axis=1), rtol=0.1)
    np.testing.assert_allclose(fast_x[:, 5].std(axis=1), 1.25**2 * plain_x[:, 5].std(axis=1), rtol=0.1)
    # gravity kept: the window mean is taken for it, which is off by a partial step cycle's share (here <= 0.3)
    np.testing.assert_allclose((fast_x[:, 5].max(axis=1) + fast_x[:, 5].min(axis=1)) / 2, 9.81, atol=0.3)


def test_a_warp_never_reads_past_the_end_of_its_sequence():
    data = _walk_set(n=700)
    data.index = np.array([[0, 490]], np.int64)  # 10 frames of slack after this window
    x, y = warped_batch(data, np.array([0]), np.array([1.3]))
    assert np.isfinite(x).all() and np.isfinite(y).all()
    assert y[0, 0] == pytest.approx(1.2 * (208 / 199), rel=1e-4)  # the rate it could read: 209 frames, 208 steps


def test_tilt_rotates_gravity_by_its_angle_and_keeps_norms():
    x = np.zeros((2, 6, 200), np.float32)
    x[:, 5] = 9.81
    x[:, 0] = 0.3
    out = tilt(x, np.radians([5.0, 0.0]), np.array([0.0, 1.0]))
    angle = np.degrees(np.arccos(out[0, 5, 0] / 9.81))
    assert angle == pytest.approx(5.0, abs=1e-3)
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:6], axis=1), 9.81, rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(out[:, 0:3], axis=1), 0.3, rtol=1e-5)
    np.testing.assert_allclose(out[1], x[1], atol=1e-6)  # no angle, no change


def test_augment_batch_is_seeded_and_off_means_off():
    data = _walk_set()
    rows = np.arange(0, 64)
    a = augment_batch(data, rows, np.random.default_rng(7), ROBUST)
    b = augment_batch(data, rows, np.random.default_rng(7), ROBUST)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    plain = data.batch(rows)
    off = augment_batch(data, rows, np.random.default_rng(7), NONE)
    np.testing.assert_array_equal(off[0], plain[0])
    # most windows are changed, and the bounce amplitude no longer says which label they carry
    changed = np.abs(a[0] - plain[0]).max(axis=(1, 2)) > 1e-3
    assert changed.mean() > 0.7
    ratios = a[0][:, 5].std(axis=1) / plain[0][:, 5].std(axis=1)
    assert ratios.max() / ratios.min() > 3
    every = augment_batch(data, rows, np.random.default_rng(7), Augmentation(probability=1.0))
    assert (np.abs(every[0] - plain[0]).max(axis=(1, 2)) > 1e-3).all()


def test_train_refuses_an_unknown_augmentation(tmp_path):
    data = _walk_set()
    with pytest.raises(TrainInputError, match="unknown augmentation"):
        train(data, data, tmp_path / "m.pt", TrainSettings(augment="wild", epochs=1, max_batches_per_epoch=1))
