"""DeadReckoner / reckon_offline / model loading (no torch: test models built with onnx.helper)."""

import json
import math

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper
from onnx_models import save_model

from tinyio_runtime import frames
from tinyio_runtime.model import ModelMetadataError, load_session, read_model_info, run_windows
from tinyio_runtime.reckoner import DeadReckoner, reckon_offline, to_model_frame

META = {
    "tinyio.window": "200", "tinyio.step": "10", "tinyio.sample_rate_hz": "200",
    "tinyio.channels": "gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z",
    "tinyio.frame": "gravity_aligned_game_rv", "tinyio.units": json.dumps({"velocity": "m/s"}),
    "tinyio.config": json.dumps({"arch": "test"}), "tinyio.source_sha256": "0" * 64, "tinyio.version": "test",
}


def make_model(path, *, metadata=True, batch="batch", window=200, seed=0, bias=None, meta=None):
    """Conv1d(6->8,k5,s2)+ReLU+Conv1d(8->2,k3)+ReduceMean; ``bias=(bx,by)``: output exactly that constant."""
    rng = np.random.default_rng(seed)
    w1 = (rng.standard_normal((8, 6, 5)) * 0.15).astype(np.float32)
    b1 = (rng.standard_normal(8) * 0.1).astype(np.float32)
    w2 = (rng.standard_normal((2, 8, 3)) * 0.15).astype(np.float32)
    b2 = (rng.standard_normal(2) * 0.1).astype(np.float32)
    if bias is not None:
        w2[:] = 0.0
        b2[:] = bias
    inits = [numpy_helper.from_array(a, n) for a, n in ((w1, "w1"), (b1, "b1"), (w2, "w2"), (b2, "b2"))]
    nodes = [
        helper.make_node("Conv", ["imu", "w1", "b1"], ["c1"], kernel_shape=[5], strides=[2], pads=[2, 2]),
        helper.make_node("Relu", ["c1"], ["r1"]),
        helper.make_node("Conv", ["r1", "w2", "b2"], ["c2"], kernel_shape=[3]),
        helper.make_node("ReduceMean", ["c2"], ["velocity"], axes=[2], keepdims=0),
    ]
    g = helper.make_graph(nodes, "tinyio_test", [helper.make_tensor_value_info("imu", TensorProto.FLOAT,
                                                                               [batch, 6, window])],
                          [helper.make_tensor_value_info("velocity", TensorProto.FLOAT, [batch, 2])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    if metadata:
        md = dict(META, **{"tinyio.window": str(window)})
        md.update(meta or {})
        for k, v in md.items():
            p = m.metadata_props.add()
            p.key, p.value = k, v
    onnx.save(m, str(path))
    return str(path)


def make_attention_model(path, *, seed=0):
    """Like TinyIO's DPAA: a sigmoid gate from the mean over *channels* (ReduceMean axis 1), which ONNX
    Runtime's CPU kernel sums in a different order for batch 1 than for batch >= 2."""
    rng = np.random.default_rng(seed)
    arrs = {"w1": rng.standard_normal((16, 6, 5)) * 0.15, "b1": rng.standard_normal(16) * 0.1,
            "w2": rng.standard_normal((2, 16, 3)) * 0.15, "b2": rng.standard_normal(2) * 0.1}
    inits = [numpy_helper.from_array(v.astype(np.float32), k) for k, v in arrs.items()]
    inits.append(numpy_helper.from_array(np.array([1], np.int64), "ax1"))
    inits.append(numpy_helper.from_array(np.array([2], np.int64), "ax2"))
    nodes = [
        helper.make_node("Conv", ["imu", "w1", "b1"], ["c1"], kernel_shape=[5], strides=[2], pads=[2, 2]),
        helper.make_node("Relu", ["c1"], ["r1"]),
        helper.make_node("ReduceMean", ["r1", "ax1"], ["m1"], keepdims=1),
        helper.make_node("Sigmoid", ["m1"], ["s1"]),
        helper.make_node("Mul", ["r1", "s1"], ["g1"]),
        helper.make_node("Conv", ["g1", "w2", "b2"], ["c2"], kernel_shape=[3]),
        helper.make_node("ReduceMean", ["c2", "ax2"], ["velocity"], keepdims=0),
    ]
    return save_model(nodes, inits, path, META, opset=18, name="attn")


def motion(t):
    """Smooth analytic phone motion: consistent gyro / game_rv, accel = R^T (a_world + g)."""
    t = np.asarray(t, np.float64)
    psi = 0.4 * np.sin(0.31 * t) + 0.15 * t
    dpsi = 0.4 * 0.31 * np.cos(0.31 * t) + 0.15
    phi = 0.25 * np.sin(1.3 * t)
    dphi = 0.25 * 1.3 * np.cos(1.3 * t)
    q = frames.quat_mul(frames.yaw_quat(psi), frames.quat_from_axis_angle(np.array([1.0, 0, 0]), phi))
    gyro = np.stack([dphi, dpsi * np.sin(phi), dpsi * np.cos(phi)], axis=1)
    aw = np.stack([0.8 * np.sin(2 * np.pi * 1.8 * t), 0.6 * np.cos(2 * np.pi * 0.9 * t + 0.3),
                   1.5 * np.sin(2 * np.pi * 1.8 * t + 1.0) + 9.81], axis=1)
    accel = frames.quat_rotate(frames.quat_conj(q), aw)
    return gyro, accel, q


def stream_data(seconds=30.0, rate=200.0, jitter=0.3, seed=0, t0=1000.0):
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    t = t0 + np.arange(n) / rate
    t[1:] += rng.uniform(-jitter, jitter, n - 1) / rate
    g, a, q = motion(t - t0)
    g = g + rng.normal(0, 0.01, g.shape)
    a = a + rng.normal(0, 0.05, a.shape)
    return t, g, a, q


def push_all(rk, t, g, a, q):
    rows = [rk.push(t[i], g[i], a[i], q[i]) for i in range(len(t))]
    rows = [r for r in rows if len(r)]
    return np.concatenate(rows) if rows else np.zeros((0, 3))


def push_chunked(rk, t, g, a, q, rng, max_chunk):
    out, i = [], 0
    while i < len(t):
        k = int(rng.integers(1, max_chunk + 1))
        r = rk.push_many(t[i:i + k], g[i:i + k], a[i:i + k], q[i:i + k])
        if len(r):
            out.append(r)
        i += k
    return np.concatenate(out) if out else np.zeros((0, 3))


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return make_model(tmp_path_factory.mktemp("m") / "tinyio_test.onnx")


@pytest.fixture(scope="module")
def model_b1(tmp_path_factory):
    return make_model(tmp_path_factory.mktemp("m") / "tinyio_test_b1.onnx", batch=1)


ROTOR = frames.quat_mul(frames.yaw_quat(0.7), frames.quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.05))


# --------------------------------------------------------------------------- equivalence


@pytest.mark.parametrize("which", ["dynamic", "batch1"])
def test_stream_sample_by_sample_equals_offline(model, model_b1, which):
    path = model if which == "dynamic" else model_b1
    t, g, a, q = stream_data(seconds=120.0, seed=1)
    rk = DeadReckoner(path, rotor=ROTOR)
    S = push_all(rk, t, g, a, q)
    t_est, pos = reckon_offline(path, t, g, a, q, rotor=ROTOR)
    assert S.shape[0] >= 2380 and t_est.shape == (S.shape[0] + 1,)
    assert np.array_equal(t_est[1:], S[:, 0])
    err = np.abs(pos[1:] - S[:, 1:]).max()
    assert err <= 1e-9  # measured: 0.0 (bit-identical) on x86-64, ORT 1.32, 1 thread
    assert np.array_equal(pos[1:], S[:, 1:])
    assert np.array_equal(pos[0], [0.0, 0.0]) and t_est[0] == pytest.approx(S[0, 0] - 0.05)
    assert np.array_equal(rk.position, S[-1, 1:])


def test_push_many_any_chunking_equals_push(model):
    t, g, a, q = stream_data(seconds=40.0, rate=100.0, jitter=0.4, seed=2)
    # sprinkle bad samples: NaN, backwards, repeat, bad quaternion, a gap
    t, g, q = t.copy(), g.copy(), q.copy()
    g[100] = np.nan
    t[200] = t[199] - 0.003
    t[300] = t[299]
    q[400] *= 0.5
    q[500] *= 1.05
    t[2000:] += 2.0
    rk = DeadReckoner(model, rotor=ROTOR)
    assert rk.batches_windows  # the conv model is batch-invariant: push_many runs windows in batches
    ref = push_all(rk, t, g, a, q)
    ref_stats = rk.stats.as_dict()
    ref_stats.pop("inference_seconds")
    assert ref_stats.pop("inference_calls") == ref_stats["inferences"]  # push: one call per window
    assert ref.shape[0] > 300
    rng = np.random.default_rng(0)
    for max_chunk in (1, 7, 64, 1000, 100000):
        rk.reset()
        out = push_chunked(rk, t, g, a, q, rng, max_chunk)
        assert np.array_equal(out, ref), max_chunk
        st = rk.stats.as_dict()
        st.pop("inference_seconds")
        calls = st.pop("inference_calls")
        assert st == ref_stats
        if max_chunk >= 1000:  # chunks that complete many windows run them together
            assert calls < st["inferences"] / 10, (max_chunk, calls)
    # mixing push and push_many on one stream
    rk.reset()
    mixed = [rk.push_many(t[:777], g[:777], a[:777], q[:777])]
    mixed += [rk.push(t[i], g[i], a[i], q[i]) for i in range(777, 1500)]
    mixed += [rk.push_many(t[1500:], g[1500:], a[1500:], q[1500:])]
    assert np.array_equal(np.concatenate(mixed), ref)


def test_offline_matches_stream_with_bad_input_and_gaps(model):
    t, g, a, q = stream_data(seconds=30.0, seed=3)
    t, a = t.copy(), a.copy()
    a[50:60] = np.inf
    t[3000:] += 1.0  # gap
    t[4000] = t[3990]
    rk = DeadReckoner(model)
    S = push_all(rk, t, g, a, q)
    t_est, pos, st = reckon_offline(model, t, g, a, q, return_stats=True)
    assert np.array_equal(t_est[1:], S[:, 0]) and np.array_equal(pos[1:], S[:, 1:])
    for k in ("samples_in", "samples_accepted", "dropped_nonfinite", "dropped_time_backwards", "gaps",
              "gap_events", "segments", "resampled", "inferences", "estimates"):
        assert getattr(st, k) == getattr(rk.stats, k), k
    # offline in several batches (max_batch) gives the same
    t2, p2 = reckon_offline(model, t, g, a, q, max_batch=37)
    assert np.array_equal(p2, pos)


def test_channel_reduction_model_stream_vs_offline(tmp_path):
    """ORT computes ReduceMean over channels differently at batch 1 (streaming) and batch N (offline):
    ~1 float32 ulp on some outputs. Measured here: max |stream - offline| 1.4e-7 m after 2 min at up to
    0.9 m/s (TinyIO, random weights: 3.8e-9 m). match_offline=True (batch of 2) makes it exact."""
    path = make_attention_model(tmp_path / "attn.onnx")
    t, g, a, q = stream_data(seconds=120.0, seed=1)
    t_est, pos = reckon_offline(path, t, g, a, q)
    S = push_all(DeadReckoner(path), t, g, a, q)
    assert np.array_equal(t_est[1:], S[:, 0])
    err = np.abs(pos[1:] - S[:, 1:]).max()
    assert err < 1e-6  # not bit-identical by default (ORT kernel choice), but float32-ulp level
    exact = push_all(DeadReckoner(path, match_offline=True), t, g, a, q)
    assert np.array_equal(exact, np.column_stack([t_est[1:], pos[1:]]))
    # batch 1 vs batch N at the model level, and min_batch=2 padding
    s = load_session(path)
    X = np.random.default_rng(0).standard_normal((40, 6, 200)).astype(np.float32)
    full = run_windows(s, X)
    padded = np.concatenate([run_windows(s, X[i:i + 1], min_batch=2) for i in range(40)])
    assert np.array_equal(padded, full)
    one = np.concatenate([run_windows(s, X[i:i + 1]) for i in range(40)])
    assert np.abs(one - full).max() <= 1e-6 * np.abs(full).max()


def test_batch_invariance_of_run_windows(model, model_b1):
    X = np.random.default_rng(0).standard_normal((53, 6, 200)).astype(np.float32)
    s = load_session(model)
    full = run_windows(s, X)
    one = np.concatenate([run_windows(s, X[i:i + 1]) for i in range(53)])
    assert np.array_equal(full, one)
    s1 = load_session(model_b1)
    assert read_model_info(s1).batch == 1
    assert np.array_equal(run_windows(s1, X), full)
    assert np.array_equal(run_windows(s, X, max_batch=8), full)
    assert run_windows(s, X[:0]).shape == (0, 2)


# --------------------------------------------------------------------------- conventions


def test_model_frame_matches_frames_to_global_frame():
    t, g, a, q = stream_data(seconds=2.0, seed=4)
    rot = tuple(ROTOR / np.linalg.norm(ROTOR))
    ours = to_model_frame(rot, g, a, q)
    ref = frames.to_global_frame(np.array(rot), q, g, a)
    assert np.abs(ours - ref).max() < 1e-12
    assert np.abs(to_model_frame(None, g, a, q) - frames.to_global_frame([1.0, 0, 0, 0], q, g, a)).max() < 1e-12


def test_stream_velocities_match_direct_inference_on_uniform_data(model):
    # input exactly on the 200 Hz grid: windows == global-frame features of the raw samples
    n = 1000
    t = 5.0 + np.arange(n) / 200.0
    g, a, q = motion(t)
    rk = DeadReckoner(model, rotor=ROTOR)
    S = push_all(rk, t, g, a, q)
    F = frames.to_global_frame(ROTOR / np.linalg.norm(ROTOR), q, g, a).astype(np.float32)
    ends = np.arange(199, n, 10)
    X = np.stack([F[e - 199:e + 1].T for e in ends])
    v = run_windows(load_session(model), X).astype(np.float64)
    assert S.shape[0] == len(ends)
    assert np.allclose(S[:, 0], t[ends], atol=1e-12)
    p = np.cumsum(v * 0.05, axis=0)
    assert np.abs(p - S[:, 1:]).max() < 1e-6


def test_timing_and_integration_convention(tmp_path):
    path = make_model(tmp_path / "const.onnx", bias=(0.5, -0.25))
    rk = DeadReckoner(path)
    assert rk.window == 200 and rk.step == 10 and rk.rate == 200.0 and rk.step_seconds == 0.05
    t = 10.0 + np.arange(399) / 200.0
    g, a, q = motion(t)
    outs = [rk.push(t[i], g[i], a[i], q[i]) for i in range(399)]
    n_out = [len(o) for o in outs]
    assert sum(n_out[:199]) == 0 and n_out[199] == 1  # first estimate when the 200th sample arrives
    S = np.concatenate([o for o in outs if len(o)])
    assert S.shape[0] == 1 + (399 - 200) // 10
    assert np.allclose(S[:, 0], t[199::10], atol=1e-12)  # stamped at the window's last sample
    k = np.arange(1, S.shape[0] + 1)
    assert np.allclose(S[:, 1], 0.5 * 0.05 * k, atol=1e-12) and np.allclose(S[:, 2], -0.25 * 0.05 * k, atol=1e-12)
    assert np.array_equal(rk.velocity, [0.5, -0.25])
    assert rk.time == S[-1, 0]
    rk.reset(origin=(3.0, 4.0))
    assert np.array_equal(rk.position, [3.0, 4.0]) and rk.stats.samples_in == 0 and rk.time is None
    S2 = rk.push_many(t, g, a, q)
    assert np.allclose(S2[:, 1:] - [3.0, 4.0], S[:, 1:], atol=1e-12)
    # step override: one estimate every 20 samples, increment v * 20 / 200
    rk = DeadReckoner(path, step=20)
    S3 = rk.push_many(t, g, a, q)
    assert S3.shape[0] == 1 + (399 - 200) // 20 and np.allclose(np.diff(S3[:, 1]), 0.05, atol=1e-12)


# --------------------------------------------------------------------------- bad input


def _clean(model, t, g, a, q, **kw):
    rk = DeadReckoner(model, **kw)
    return push_all(rk, t, g, a, q), rk


def test_nonfinite_samples_dropped_and_counted(model):
    t, g, a, q = stream_data(seconds=5.0, seed=5)
    ref, _ = _clean(model, np.delete(t, [10, 20, 30, 40]), np.delete(g, [10, 20, 30, 40], 0),
                    np.delete(a, [10, 20, 30, 40], 0), np.delete(q, [10, 20, 30, 40], 0))
    t2, g2, a2, q2 = t.copy(), g.copy(), a.copy(), q.copy()
    t2[10] = np.nan
    g2[20, 1] = np.inf
    a2[30, 2] = -np.inf
    q2[40, 0] = np.nan
    out, rk = _clean(model, t2, g2, a2, q2)
    assert np.array_equal(out, ref)  # same as if the samples were never there
    assert rk.stats.dropped_nonfinite == 4 and rk.stats.dropped == 4
    assert rk.stats.samples_in == len(t) and rk.stats.samples_accepted == len(t) - 4
    # an overflowing (but finite) sum is not mistaken for a non-finite value; it is out of range
    rk.push(t[-1] + 0.005, [1e308, 1e308, 0.0], a[0], q[0])
    assert rk.stats.dropped_nonfinite == 4 and rk.stats.dropped_out_of_range == 1
    rk.push(t[-1] + 0.01, [1e308, -1e308, 0.0], a[0], q[0])
    assert rk.stats.dropped_out_of_range == 2


def test_out_of_range_values_dropped(model):
    t, g, a, q = stream_data(seconds=3.0, seed=12)
    a2 = a.copy()
    a2[300:320] = 1e300  # finite in float64, inf in float32
    a2[400] = [1e6, 1.0, 0.0]
    keep = np.ones(len(t), bool)
    keep[300:320] = keep[400] = False
    ref, _ = _clean(model, t[keep], g[keep], a[keep], q[keep])
    out, rk = _clean(model, t, g, a2, q)
    assert np.array_equal(out, ref)
    assert rk.stats.dropped_out_of_range == 21 and rk.stats.dropped == 21
    a2[400] = [999999.0, 0.0, 0.0]  # still in range (a sensor could not produce it, but it is finite)
    _, rk = _clean(model, t, g, a2, q)
    assert rk.stats.dropped_out_of_range == 20


def test_time_backwards_and_repeats_dropped(model):
    t, g, a, q = stream_data(seconds=5.0, seed=6)
    keep = np.ones(len(t), bool)
    t2 = t.copy()
    t2[100] = t[99]  # repeat
    t2[200] = t[150]  # backwards
    t2[300] = t[299] - 1.0  # far backwards
    keep[[100, 200, 300]] = False
    ref, _ = _clean(model, t[keep], g[keep], a[keep], q[keep])
    out, rk = _clean(model, t2, g, a, q)
    assert np.array_equal(out, ref)
    assert rk.stats.dropped_time_repeat == 1 and rk.stats.dropped_time_backwards == 2
    assert rk.stats.gaps == 0


def test_gap_restarts_buffer_and_is_reported(model):
    t, g, a, q = stream_data(seconds=6.0, seed=7, jitter=0.0)
    t2 = t.copy()
    t2[600:] += 0.7  # 0.705 s between samples 599 and 600 > max_gap_s = 0.5
    out, rk = _clean(model, t2, g, a, q)
    st = rk.stats
    assert st.gaps == 1 and st.segments == 2
    assert st.gap_events == [(t2[599], t2[600])]
    # no estimate is made from a window spanning the gap: the first after the gap needs 200 new samples
    assert not np.any((out[:, 0] > t2[599]) & (out[:, 0] < t2[600 + 199] - 1e-9))
    assert np.any(np.isclose(out[:, 0], t2[799], atol=1e-9))
    pre, post = out[out[:, 0] <= t2[599]], out[out[:, 0] > t2[599]]
    assert len(pre) == 1 + (600 - 200) // 10 and len(post) == 1 + (600 - 200) // 10
    # position carries over the gap (one step of the first post-gap velocity)
    d = np.linalg.norm(post[0, 1:] - pre[-1, 1:])
    assert d < 0.05 * 5
    # the post-gap part equals a fresh stream started at the gap, shifted to the pre-gap position
    fresh, _ = _clean(model, t2[600:], g[600:], a[600:], q[600:], origin=tuple(pre[-1, 1:]))
    assert np.allclose(fresh, post, atol=1e-12)
    # a smaller gap does not restart
    _, rk2 = _clean(model, t2, g, a, q, max_gap_s=1.0)
    assert rk2.stats.gaps == 0


def test_quaternion_norm_checks(model):
    t, g, a, q = stream_data(seconds=5.0, seed=8)
    q2 = q.copy()
    q2[50] *= 1.05  # within tolerance: renormalised, used
    q2[60] *= 0.97
    q2[70] *= 1.5  # outside: dropped
    q2[80] = 0.0  # zero quaternion: dropped
    keep = np.ones(len(t), bool)
    keep[[70, 80]] = False
    ref, _ = _clean(model, t[keep], g[keep], a[keep], q[keep])
    out, rk = _clean(model, t, g, a, q2)
    assert rk.stats.dropped_bad_quat == 2 and rk.stats.quat_renormalized == 2
    assert np.allclose(out, ref, atol=1e-9, rtol=0)
    _, rk = _clean(model, t, g, a, q2, quat_norm_tol=0.6)
    assert rk.stats.dropped_bad_quat == 1


def test_nonfinite_model_output_not_integrated(tmp_path):
    # velocity = sqrt(conv_out - 50): NaN for windows whose mean output is below 50, i.e. those with big accel_x
    path = str(tmp_path / "nan.onnx")
    rng = np.random.default_rng(0)
    w = np.zeros((2, 6, 1), np.float32)
    w[:, 3, 0] = 1.0
    inits = [numpy_helper.from_array(w, "w"), numpy_helper.from_array(np.array([50.0], np.float32), "c")]
    nodes = [helper.make_node("Conv", ["imu", "w"], ["c1"], kernel_shape=[1]),
             helper.make_node("ReduceMean", ["c1"], ["m"], axes=[2], keepdims=0),
             helper.make_node("Sub", ["c", "m"], ["d"]),
             helper.make_node("Sqrt", ["d"], ["velocity"])]
    save_model(nodes, inits, path, META, opset=17, name="nan")
    n = 2000
    t = np.arange(n) / 200.0
    gy = rng.normal(0, 0.1, (n, 3))
    ac = np.zeros((n, 3))
    ac[:, 2] = 9.81
    ac[800:1000, 0] = 200.0  # windows covering these samples have mean accel_x > 50
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    rk = DeadReckoner(path)
    out = push_all(rk, t, gy, ac, q)
    st = rk.stats
    assert st.nonfinite_velocity > 0 and st.estimates + st.nonfinite_velocity == st.inferences
    assert out.shape[0] == st.estimates
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(rk.position))
    t_est, pos, st2 = reckon_offline(path, t, gy, ac, q, return_stats=True)
    assert np.array_equal(pos[1:], out[:, 1:]) and st2.nonfinite_velocity == st.nonfinite_velocity


def test_wrong_shapes_raise_and_leave_state(model):
    rk = DeadReckoner(model)
    t, g, a, q = stream_data(seconds=2.0, seed=10)
    rk.push_many(t[:100], g[:100], a[:100], q[:100])
    before = rk.stats.as_dict()
    bad_calls = [
        lambda: rk.push(t[100], g[100][:2], a[100], q[100]),
        lambda: rk.push(t[100], g[100], a[100], q[100][:3]),
        lambda: rk.push(t[100], g[100:102], a[100], q[100]),
        lambda: rk.push(t[100:102], g[100], a[100], q[100]),
        lambda: rk.push(t[100], "abc", a[100], q[100]),
        lambda: rk.push(t[100], [1.0, [2.0], 3.0], a[100], q[100]),
        lambda: rk.push_many(t[100:110], g[100:109], a[100:110], q[100:110]),
        lambda: rk.push_many(t[100:110], g[100:110], a[100:110, :2], q[100:110]),
        lambda: rk.push_many(t[100:110, None], g[100:110], a[100:110], q[100:110]),
        lambda: rk.push_many(t[100:110], g[100:110], a[100:110], q[100:110, :3]),
    ]
    for call in bad_calls:
        with pytest.raises(ValueError):
            call()
    assert rk.stats.as_dict() == before
    assert rk.push_many(t[:0], g[:0], a[:0], q[:0]).shape == (0, 3)
    # lists, tuples and numpy scalars are accepted by push
    assert rk.push(float(t[100]), tuple(g[100]), list(a[100]), q[100]).shape[1] == 3


# --------------------------------------------------------------------------- metadata


def test_model_info_from_metadata(model, model_b1):
    info = read_model_info(load_session(model))
    assert (info.window, info.step, info.sample_rate_hz, info.frame) == (200, 10, 200.0, "gravity_aligned_game_rv")
    assert info.channels == ("gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z")
    assert info.batch is None and not info.fixed_batch and info.units == {"velocity": "m/s"}
    assert info.version == "test" and info.input_name == "imu" and info.output_name == "velocity"
    assert read_model_info(load_session(model_b1)).fixed_batch


def test_missing_metadata_is_a_clear_error(tmp_path):
    path = make_model(tmp_path / "nometa.onnx", metadata=False)
    with pytest.raises(ModelMetadataError, match="step, sample_rate_hz"):
        DeadReckoner(path)
    with pytest.raises(ValueError, match="pass them explicitly"):
        reckon_offline(path, [0.0], [[0, 0, 0]], [[0, 0, 9.8]], [[1, 0, 0, 0]])
    rk = DeadReckoner(path, step=10, sample_rate_hz=200)  # window from the input shape
    assert rk.window == 200
    with pytest.raises(ModelMetadataError, match="fixed time dimension"):
        DeadReckoner(path, step=10, sample_rate_hz=200, window=100)
    dyn = make_model(tmp_path / "nometa_dyn.onnx", metadata=False, window="time")
    with pytest.raises(ModelMetadataError, match="window"):
        DeadReckoner(dyn, step=10, sample_rate_hz=200)
    rk = DeadReckoner(dyn, step=10, sample_rate_hz=200, window=100)
    t, g, a, q = stream_data(seconds=1.0, seed=11)
    assert rk.push_many(t, g, a, q).shape[0] in (10, 11)  # last sample jittered


def test_metadata_mismatch_refused(tmp_path):
    p1 = make_model(tmp_path / "ch.onnx", meta={"tinyio.channels": "accel_x,accel_y,accel_z,gyro_x,gyro_y,gyro_z"})
    with pytest.raises(ModelMetadataError, match="channels"):
        DeadReckoner(p1)
    p2 = make_model(tmp_path / "fr.onnx", meta={"tinyio.frame": "device"})
    with pytest.raises(ModelMetadataError, match="frame"):
        DeadReckoner(p2)
    p3 = make_model(tmp_path / "st.onnx", meta={"tinyio.step": "ten"})
    with pytest.raises(ModelMetadataError, match="not a number"):
        DeadReckoner(p3)
    with pytest.raises(FileNotFoundError):
        DeadReckoner(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="cannot load"):
        DeadReckoner(tmp_path / "junk.onnx")


def test_constructor_argument_checks(model):
    with pytest.raises(ValueError):
        DeadReckoner(model, rotor=[1.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        DeadReckoner(model, rotor=[0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        DeadReckoner(model, max_gap_s=0)
    with pytest.raises(ValueError):
        DeadReckoner(model, threads=0)
    assert DeadReckoner(model, rotor=[2.0, 0, 0, 0]).rotor is None  # identity after normalisation
    assert math.isclose(sum(v * v for v in DeadReckoner(model, rotor=[1.0, 1.0, 0, 0]).rotor), 1.0)


def test_push_many_batches_only_batch_invariant_models(tmp_path):
    """A model that computes a window differently inside a batch is never batched: push_many == push still."""
    t, g, a, q = stream_data(seconds=30.0, seed=5)
    nodes = [  # velocity = window mean + 1e-3 * mean over the whole batch: each row depends on the others
        helper.make_node("ReduceMean", ["imu"], ["m"], axes=[2], keepdims=0),
        helper.make_node("Slice", ["m", "s0", "s2", "ax1"], ["own"]),
        helper.make_node("ReduceMean", ["own"], ["bm"], axes=[0], keepdims=1),
        helper.make_node("Mul", ["bm", "eps"], ["bs"]),
        helper.make_node("Add", ["own", "bs"], ["velocity"]),
    ]
    inits = [numpy_helper.from_array(np.array(v, np.int64), n) for n, v in (("s0", [0]), ("s2", [2]), ("ax1", [1]))]
    inits.append(numpy_helper.from_array(np.array(1e-3, np.float32), "eps"))
    path = save_model(nodes, inits, tmp_path / "batch_dependent.onnx", META)
    rk = DeadReckoner(path, rotor=ROTOR)
    assert not rk.batches_windows
    ref = push_all(rk, t, g, a, q)
    rk.reset()
    out = rk.push_many(t, g, a, q)
    assert ref.shape[0] > 500 and np.array_equal(out, ref)
    assert rk.stats.inference_calls == rk.stats.inferences
    assert DeadReckoner(make_model(tmp_path / "m.onnx"), max_batch=1).batches_windows is False
    with pytest.raises(ValueError, match="max_batch"):
        DeadReckoner(make_model(tmp_path / "m2.onnx"), max_batch=0)
