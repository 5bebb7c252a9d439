"""model_features / model_windows give training exactly the input the streaming reckoner gives the model."""
import numpy as np
import pytest
from android_logs import T0_MS, write_log
from onnx_models import conv_model

from tinyio_runtime import frames
from tinyio_runtime.io import read_recording
from tinyio_runtime.reckoner import DeadReckoner, model_features, model_windows
from tinyio_runtime.resample import resample


class _SpySession:
    """Forwards to an ONNX Runtime session and keeps a copy of every input batch it was given."""

    def __init__(self, session):
        self._session = session
        self.inputs = []

    def run(self, outs, feed):
        (x,) = feed.values()
        self.inputs.append(np.array(x))
        return self._session.run(outs, feed)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return conv_model(tmp_path_factory.mktemp("m") / "conv.onnx")


@pytest.fixture(scope="module")
def walk_with_gap(tmp_path_factory):
    path = write_log(tmp_path_factory.mktemp("w") / "walk.txt", seconds=30.0, duplicates=10, out_of_order=10)
    lines = path.read_text().splitlines()
    # every sensor silent for 1.5 s: the reckoner restarts its window there
    keep = [ln for ln in lines if ln.startswith("#") or not 12000 < int(ln.split("\t")[0]) - T0_MS < 13500]
    path.write_text("\n".join(keep) + "\n")
    rec = read_recording(path)
    rec.rotor = frames.yaw_quat(0.4)  # a non-identity rotor, as RoNIN sequences have
    return rec


@pytest.mark.parametrize("batched", [False, True])
def test_windows_equal_what_the_streaming_reckoner_feeds_the_model(model, walk_with_gap, batched):
    rec = walk_with_gap
    rk = DeadReckoner(model, rotor=rec.rotor, max_batch=32 if batched else 1)
    spy = _SpySession(rk.session)
    rk.session = spy
    est = np.concatenate([r for r in (rk.push_many(rec.t[a:a + 97], rec.gyro[a:a + 97], rec.accel[a:a + 97],
                                                   rec.game_rv[a:a + 97]) for a in range(0, len(rec), 97)) if len(r)])
    assert rk.stats.gaps == 1 and rk.stats.resampled > 5000  # 50 Hz in, 200 Hz grid, one restart
    fed = np.concatenate(spy.inputs)
    X, t_end = model_windows(rec, window=rk.window, step=rk.step, rate_hz=rk.rate)
    assert X.dtype == np.float32 and X.shape == fed.shape and X.shape[0] == est.shape[0] > 100
    np.testing.assert_array_equal(X, fed)
    np.testing.assert_array_equal(t_end, est[:, 0])


def test_features_are_the_resampled_recording_in_the_rotated_frame(walk_with_gap):
    rec = walk_with_gap
    t_grid, F = model_features(rec, rate_hz=200.0)
    assert F.dtype == np.float64 and F.shape == (t_grid.shape[0], 6)
    before = rec.t < T0_MS / 1000.0 + 12.0  # the first segment, before the gap
    tg, g, a, q = resample(rec.t[before], rec.gyro[before], rec.accel[before], rec.game_rv[before], 200.0)
    n = tg.shape[0]
    np.testing.assert_array_equal(t_grid[:n], tg)
    np.testing.assert_allclose(F[:n], frames.to_global_frame(rec.rotor, q, g, a), atol=1e-12)
    assert np.diff(t_grid).max() > 1.4  # the gap
    np.testing.assert_allclose(np.diff(t_grid[:n]), 1 / 200.0, atol=1e-6)  # epoch seconds: 0.2 us resolution
    # the windows are slices of the features (none straddles the gap)
    X, t_end = model_windows(rec, window=200, step=10, rate_hz=200.0)
    k = int(np.searchsorted(t_grid, t_end[3]))
    np.testing.assert_array_equal(X[3], F[k - 199:k + 1].T.astype(np.float32))


def test_identity_rotor_when_none_and_empty_input(walk_with_gap):
    rec = walk_with_gap
    rotor, rec.rotor = rec.rotor, None
    try:
        t_grid, F = model_features(rec, rate_hz=100.0)
        tg, g, a, q = resample(rec.t[:50], rec.gyro[:50], rec.accel[:50], rec.game_rv[:50], 100.0)
        np.testing.assert_allclose(F[:10, 3:], frames.quat_rotate(q[:10], a[:10]), atol=1e-12)
        short = type(rec)(name="s", path=rec.path, kind="csv", t=rec.t[:20], gyro=rec.gyro[:20],
                          accel=rec.accel[:20], game_rv=rec.game_rv[:20])
        X, t_end = model_windows(short)
        assert X.shape == (0, 6, 200) and t_end.shape == (0,)
    finally:
        rec.rotor = rotor
