import numpy as np
import pytest

pytest.importorskip("h5py")

from tinyio_export.data import simulate as S  # noqa: E402
from tinyio_runtime import frames as F  # noqa: E402
from tinyio_runtime import ronin as R  # noqa: E402

RATE = 200.0
H = 1.0 / RATE


@pytest.fixture(scope="module", params=S.ALL_PLACEMENTS)
def clean(request):
    """Noise-free 2-minute sequence per placement (the swinging hand too)."""
    return S.simulate_sequence(11, 2.0, noise=False, placement=request.param)


def cumtrapz(x, x0):
    out = np.empty_like(x)
    out[0] = x0
    out[1:] = x0 + np.cumsum(0.5 * H * (x[1:] + x[:-1]), axis=0)
    return out


def test_double_integration_of_world_accel_recovers_position(clean):
    tr = clean["truth"]
    # the sensor output (noise free: scale 1, bias 0) rotated by the true orientation, minus gravity
    a_world = F.quat_rotate(clean["tango_ori"], clean["acce"]) - [0.0, 0.0, S.GRAVITY]
    np.testing.assert_allclose(a_world, tr["phone_acc"], atol=1e-9)
    vel = cumtrapz(a_world, tr["phone_vel"][0])
    pos = cumtrapz(vel, tr["phone_pos"][0])
    assert np.abs(vel - tr["phone_vel"]).max() < 2e-3
    assert np.abs(pos - tr["phone_pos"]).max() < 0.02  # over 2 minutes of walking
    # the torso (ground truth) velocity is the derivative of tango_pos
    v_fd = (clean["tango_pos"][2:] - clean["tango_pos"][:-2]) / (2 * H)
    assert np.abs(v_fd - tr["body_vel"][1:-1]).max() < 2e-3


def test_gyro_integration_recovers_orientation(clean):
    tr = clean["truth"]
    w = clean["gyro_uncalib"]  # noise free: no bias
    # two-sample (coning-corrected) integrator of body rates: q_{k+1} = q_k * exp(dtheta)
    dth = 0.5 * H * (w[1:] + w[:-1]) + (H * H / 12.0) * np.cross(w[:-1], w[1:])
    dq = F.quat_from_rotvec(dth)
    q = np.empty((len(w), 4))
    q[0] = clean["tango_ori"][0]
    cur = q[0]
    for i in range(len(dq)):
        cur = _qmul(cur, dq[i])
        q[i + 1] = cur
    err = F.quat_mul(F.quat_conj(tr["ori"]), q)
    angle = np.linalg.norm(F.quat_to_rotvec(err), axis=1)
    assert angle.max() < 2e-3  # rad, over 2 minutes


def _qmul(p, q):
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ])


@pytest.mark.parametrize("placement", S.ALL_PLACEMENTS)
def test_gyro_is_body_rate_of_orientation(placement):
    # finite-difference check: conj(q_k) q_{k+1} ~ exp(w_mid * h). Checked at 1 kHz: the midpoint rule's own
    # error (~ h^2 Omega^2 / 8 of the content at Omega) would exceed the tolerance at 200 Hz on the simulated
    # heel-strike vibration (harmonics up to ~25 Hz), which the gyro carries exactly.
    rate = 1000.0
    sim = S.simulate_sequence(11, 0.5, rate, noise=False, placement=placement)
    q = sim["tango_ori"]
    rel = F.quat_mul(F.quat_conj(q[:-1]), q[1:])
    w_fd = F.quat_to_rotvec(rel) * rate
    w_mid = 0.5 * (sim["gyro_uncalib"][1:] + sim["gyro_uncalib"][:-1])
    assert np.abs(sim["gyro_uncalib"]).max() > 0.5  # the phone really turns and shakes
    assert np.abs(w_fd - w_mid).max() < 2e-3


def test_speeds_gait_and_motion_in_range():
    sim = S.simulate_sequence(3, 5.0, noise=False)
    tr = sim["truth"]
    s = tr["speed"]
    walking = s >= 0.4
    assert s.min() >= 0.0 and s.max() <= 1.8
    assert walking.mean() > 0.6  # mostly walking
    assert (s == 0).mean() > 0.005  # there are stops / standstill
    assert ((s > 0) & (s < 0.4)).mean() < 0.1  # only start/stop transitions are slower than 0.4 m/s
    f = tr["step_freq"][walking]
    assert f.min() > 1.25 and f.max() < 2.4
    heading = np.unwrap(tr["heading"])
    assert heading.max() - heading.min() > np.pi / 2  # turns
    # window targets (1 s) stay in a pedestrian range
    v = (sim["tango_pos"][200:, :2] - sim["tango_pos"][:-200, :2]) / 1.0
    assert np.linalg.norm(v, axis=1).max() < 2.0
    # vertical bounce present while walking, absent when standing
    az = tr["phone_acc"][:, 2]
    assert az[walking].std() > 0.5
    assert np.abs(az[s == 0]).max() < 0.05  # only slow placement drift remains when standing


def test_running_is_faster_with_a_runners_cadence_and_exact_like_walking():
    sim = S.simulate_sequence(3, 3.0, noise=False, placement="pocket", gait="run")
    tr = sim["truth"]
    s = tr["speed"]
    running = s >= 1.8
    assert running.mean() > 0.5 and s.max() <= 3.5
    f = tr["step_freq"][running]
    assert f.min() > 2.2 and f.max() < 3.3  # 130-200 steps a minute
    walk = S.simulate_sequence(3, 3.0, noise=False, placement="pocket")["truth"]
    assert tr["phone_acc"][running, 2].std() > 1.5 * walk["phone_acc"][walk["speed"] >= 0.4, 2].std()
    a_world = F.quat_rotate(sim["tango_ori"], sim["acce"]) - [0.0, 0.0, S.GRAVITY]
    np.testing.assert_allclose(a_world, tr["phone_acc"], atol=1e-9)
    assert sim["info"]["gait"] == "run"


def test_a_swinging_hand_turns_at_stride_frequency():
    sim = S.simulate_sequence(5, 2.0, noise=False, placement="swing")
    tr = sim["truth"]
    walking = tr["speed"] >= 0.8
    w = np.linalg.norm(tr["gyro"][walking], axis=1)
    assert 1.0 < w.mean() < 4.0  # rad/s: real swinging hands measure 2-3 (Tyrex, Nexus 5)
    spectrum = np.abs(np.fft.rfft(tr["gyro"][walking, 1] - tr["gyro"][walking, 1].mean()))
    freqs = np.fft.rfftfreq(int(walking.sum()), H)
    stride = np.median(tr["step_freq"][walking]) / 2
    assert abs(freqs[np.argmax(spectrum)] - stride) < 0.15  # one swing per two steps


def test_datasets_cycle_through_the_placements_and_gaits_asked_for(tmp_path):
    paths = S.simulate_dataset(tmp_path, 4, 0.1, seed=0, placements=("swing", "hand"), gaits=("walk", "run"))
    infos = [R.load_sequence(p).info for p in paths]
    assert [(i["placement"], i["gait"]) for i in infos] == [
        ("swing", "walk"), ("hand", "walk"), ("swing", "run"), ("hand", "run")]
    with pytest.raises(ValueError, match="unknown gait"):
        S.simulate_sequence(1, 0.1, gait="crawl")


def test_walking_shakes_the_phone_above_the_gait_band():
    # heel strikes reach the hand-held phone: real walks carry ~1.0 m/s^2 vertical and ~0.5 m/s^2 horizontal
    # acceleration above 4 Hz (docs/simulator-realism.md). Above 5 Hz (clear of the bounce's 2nd harmonic) this
    # walk has 1.19 and 0.64 m/s^2; simulator v3 had 0.03 and 0.01.
    tr = S.simulate_sequence(3, 5.0, noise=False, placement="hand")["truth"]
    acc = tr["phone_acc"]
    spec = np.fft.rfft(acc - acc.mean(0), axis=0)
    spec[np.fft.rfftfreq(acc.shape[0], H) <= 5.0] = 0.0
    high = np.fft.irfft(spec, acc.shape[0], axis=0)[tr["speed"] >= 0.8]
    assert np.sqrt(np.mean(high[:, 2] ** 2)) > 0.5
    assert np.sqrt(np.mean(np.sum(high[:, :2] ** 2, axis=1))) > 0.25


def test_determinism_and_noise_flag():
    a = S.simulate_sequence(5, 0.5)
    b = S.simulate_sequence(5, 0.5)
    for key in S.SEQUENCE_KEYS:
        np.testing.assert_array_equal(a[key], b[key])
    assert a["info"] == b["info"]
    c = S.simulate_sequence(6, 0.5)
    assert not np.allclose(a["tango_pos"], c["tango_pos"])
    # noise=False: same trajectory and orientation, ideal sensors
    clean = S.simulate_sequence(5, 0.5, noise=False)
    np.testing.assert_array_equal(clean["tango_pos"], a["tango_pos"])
    np.testing.assert_array_equal(clean["tango_ori"], a["tango_ori"])
    np.testing.assert_allclose(clean["gyro_uncalib"], a["truth"]["gyro"], atol=1e-12)
    assert clean["info"]["imu_init_gyro_bias"] == [0.0, 0.0, 0.0]


def test_sensor_errors_are_phone_grade_and_calibration_consistent(tmp_path):
    sim = S.simulate_sequence(8, 1.0, noise=True)
    info = sim["info"]
    assert info["simulated"] is True and info["seed"] == 8 and info["placement"] in S.PLACEMENTS
    seq = R.load_sequence(R.write_sequence(tmp_path / "s", info=info, **{k: sim[k] for k in S.SEQUENCE_KEYS}))
    tr = sim["truth"]
    # after the reader removes imu_init_gyro_bias / applies imu_acce_scale & bias: residual = random walk + white
    g_res = seq.gyro - tr["gyro"]
    a_res = seq.accel - tr["accel"]
    assert np.all(np.abs(g_res.mean(0)) < 0.005)
    assert np.all(np.abs(g_res.std(0) - S.PHONE_IMU["gyro_noise"]) < 0.002)
    assert np.all(np.abs(a_res.mean(0)) < 0.03)
    assert np.all(np.abs(a_res.std(0) - S.PHONE_IMU["accel_noise"]) < 0.01)
    # uncalibrated signals really carry the bias
    raw_res = sim["gyro_uncalib"] - tr["gyro"]
    np.testing.assert_allclose(raw_res.mean(0), info["imu_init_gyro_bias"], atol=0.005)
    # game_rv drifts slowly in yaw only (gravity direction preserved)
    ori = F.quat_mul(seq.init_rotor, seq.game_rv)
    err = F.quat_mul(ori, F.quat_conj(tr["ori"]))
    tilt = F.quat_rotate(err, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(tilt, np.tile([0, 0, 1.0], (len(tilt), 1)), atol=1e-9)
    assert np.abs(F.quat_yaw(err)).max() < np.radians(5)


def test_reader_reads_simulated_dataset(tmp_path):
    calls = []
    paths = S.simulate_dataset(tmp_path / "sim", sequences=3, minutes=0.5, seed=4,
                               progress=lambda i, n: calls.append((i, n)))
    assert [p.name for p in paths] == ["seq_000", "seq_001", "seq_002"]
    assert calls == [(1, 3), (2, 3), (3, 3)]
    assert R.list_sequences(tmp_path / "sim") == paths
    seqs = R.load_sequences(tmp_path / "sim")
    assert sorted(s.info["placement"] for s in seqs) == sorted(S.PLACEMENTS)
    for i, seq in enumerate(seqs):
        assert seq.info["simulated"] is True and seq.info["index"] == i and seq.info["dataset_seed"] == 4
        assert seq.info["seed"] == S.sequence_seed(4, i)
        assert len(seq) == 6000 and seq.features.shape == (6000, 6)
        X, y, starts = R.make_windows(seq)
        assert X.shape == (len(R.window_starts(6000)), 6, 200)
        assert np.isfinite(X).all() and np.linalg.norm(y, axis=1).max() < 2.0
    # each sequence equals simulate_sequence with its derived seed
    again = S.simulate_sequence(S.sequence_seed(4, 1), 0.5, placement=seqs[1].info["placement"])
    np.testing.assert_allclose(seqs[1].gt_pos, again["tango_pos"])
    # regenerating gives identical files (deterministic), and replaces folders in place
    S.simulate_dataset(tmp_path / "sim", sequences=3, minutes=0.5, seed=4)
    np.testing.assert_array_equal(R.load_sequence(paths[2]).features, seqs[2].features)
    assert sorted(p.name for p in (tmp_path / "sim").iterdir()) == ["seq_000", "seq_001", "seq_002"]


def test_noise_free_reader_features_are_true_world_frame(tmp_path):
    sim = S.simulate_sequence(9, 0.5, noise=False, placement="pocket")
    seq = R.load_sequence(R.write_sequence(tmp_path / "s", info=sim["info"], **{k: sim[k] for k in S.SEQUENCE_KEYS}))
    tr = sim["truth"]
    np.testing.assert_allclose(seq.features[:, 3:] - [0, 0, S.GRAVITY], tr["phone_acc"], atol=1e-9)
    np.testing.assert_allclose(seq.features[:, :3], F.quat_rotate(tr["ori"], tr["gyro"]), atol=1e-9)
    # standing at the start (only slow placement drift): accelerometer reads ~ +g on the global z axis
    assert tr["speed"][:100].max() == 0.0
    np.testing.assert_allclose(seq.features[:100, 3:], np.tile([0, 0, S.GRAVITY], (100, 1)), atol=0.05)


def test_bad_arguments():
    with pytest.raises(ValueError):
        S.simulate_sequence(0, 0.0)
    with pytest.raises(ValueError):
        S.simulate_sequence(0, 0.1, placement="head")
    with pytest.raises(ValueError):
        S.simulate_sequence(0, 0.1, imu={"nope": 1})
