import math

import numpy as np
import pytest

from tinyio_runtime import metrics as M

GT = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
EST = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0], [3.0, 2.0]])


def test_ate_hand_computed():
    gt = np.zeros((3, 2))
    est = np.array([[1.0, 0.0], [0.0, 2.0], [2.0, 2.0]])
    # squares 1, 0, 0, 4, 4, 4 -> mean 13/6 (over all N x 2 entries, no alignment)
    assert M.ate(est, gt) == pytest.approx(math.sqrt(13 / 6))
    assert M.ate(gt, gt) == 0.0
    # no alignment: a constant offset counts fully
    assert M.ate(gt + [3.0, 4.0], gt) == pytest.approx(math.sqrt((9 + 16) / 2))


def test_rte_short_sequence_rule():
    # N = 4 < 8 frames/min: delta = N - 1 = 3, one window: err = (est[3]-est[0]) - (gt[3]-gt[0]) = (0, 2)
    # rte = sqrt(mean(0, 4)) * 8 / 4
    assert M.rte(EST, GT, frames_per_minute=8) == pytest.approx(math.sqrt(2) * 2)
    # default 12000 frames per minute
    assert M.rte(EST, GT) == pytest.approx(math.sqrt(2) * 12000 / 4)


def test_rte_long_sequence_fixed_delta():
    # frames_per_minute = 2 <= N: delta = 2, windows k=0: (0, 1), k=1: (0, 2) -> sqrt((1 + 4) / 4)
    assert M.rte(EST, GT, frames_per_minute=2) == pytest.approx(math.sqrt(5 / 4))
    # delta = 1: diffs of err (0,0), (0,1), (0,1) -> sqrt(2 / 6)
    assert M.rte(EST, GT, frames_per_minute=1) == pytest.approx(math.sqrt(2 / 6))


def test_rte_at_exactly_one_minute_uses_short_rule():
    assert M.rte(EST, GT, frames_per_minute=4) == pytest.approx(math.sqrt(2))


def test_rte_invariant_to_constant_offset_and_needs_two_points():
    assert M.rte(GT + 5.0, GT, frames_per_minute=2) == pytest.approx(0.0)
    with pytest.raises(ValueError):
        M.rte(GT[:1], GT[:1])


def test_pde_hand_computed_and_zero_length():
    gt = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])  # path length 7
    est = np.array([[0.0, 0.0], [1.0, 1.0], [6.0, 8.0]])  # final error (3, 4) -> 5
    assert M.pde(est, gt) == pytest.approx(5 / 7)
    with pytest.raises(ValueError, match="path length"):
        M.pde(est, np.ones((3, 2)))


def test_shape_mismatch_raises():
    with pytest.raises(ValueError):
        M.ate(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError):
        M.trajectory_metrics(np.zeros((0, 2)), np.zeros((0, 2)))


def test_trajectory_metrics_dict():
    gt = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    est = np.array([[0.0, 0.0], [1.0, 1.0], [6.0, 8.0]])
    m = M.trajectory_metrics(est, gt)
    assert set(m) == {"ate", "rte", "pde"}
    assert m["ate"] == pytest.approx(M.ate(est, gt))
    assert m["rte"] == pytest.approx(M.rte(est, gt))
    assert m["pde"] == pytest.approx(5 / 7)


def test_ronin_trajectory_hand_computed():
    ts = np.arange(10.0)
    starts = np.array([0, 2, 4])
    v = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    # dts = 2; knots (origin, then cumsum(v*dts)+origin, last repeated) at [-1e-6, 0, 2, 4, 9+1e-6]
    pos = M.ronin_trajectory(ts, starts, v, (10.0, 20.0))
    expected = np.array([
        [12, 20], [12, 21], [12, 22], [13, 23], [14, 24],
        [14, 24], [14, 24], [14, 24], [14, 24], [14, 24],
    ], dtype=float)
    assert pos.shape == (10, 2)
    np.testing.assert_allclose(pos, expected, atol=1e-5)


def test_ronin_trajectory_uses_mean_spacing_and_validates():
    ts = np.array([0.0, 0.5, 1.0, 2.0, 3.0])
    # mean spacing of ts[[0, 2, 4]] is 1.5
    pos = M.ronin_trajectory(ts, [0, 2, 4], np.ones((3, 2)), (0.0, 0.0))
    np.testing.assert_allclose(pos[-1], [4.5, 4.5], atol=1e-5)
    np.testing.assert_allclose(pos[0], [1.5, 1.5], atol=1e-5)
    with pytest.raises(ValueError):
        M.ronin_trajectory(ts, [0], np.ones((1, 2)), (0.0, 0.0))
    with pytest.raises(ValueError):
        M.ronin_trajectory(ts, [0, 2], np.ones((3, 2)), (0.0, 0.0))


def test_stream_trajectory_hand_computed():
    v = np.array([[1.0, 0.0], [0.0, 2.0]])
    out = M.stream_trajectory(v, 0.5, (1.0, 1.0))
    np.testing.assert_allclose(out, [[1.0, 1.0], [1.5, 1.0], [1.5, 2.0]])
    assert M.stream_trajectory(np.zeros((0, 2)), 0.05, (2.0, 3.0)).tolist() == [[2.0, 3.0]]


def test_interpolate_positions_clamped():
    t = np.array([0.0, 1.0, 2.0])
    p = np.array([[0.0, 0.0], [1.0, 2.0], [2.0, 4.0]])
    out = M.interpolate_positions(t, p, [-1.0, 0.5, 1.5, 3.0])
    np.testing.assert_allclose(out, [[0, 0], [0.5, 1], [1.5, 3], [2, 4]])


def test_stream_and_ronin_agree_on_constant_velocity():
    # 200 Hz, windows of 200 frames every 10 frames, constant velocity (1, -0.5)
    n, w, step = 2000, 200, 10
    ts = np.arange(n) / 200.0
    gt = np.stack([ts * 1.0, ts * -0.5], axis=1)
    starts = np.arange(0, n - w, step)
    v = np.tile([1.0, -0.5], (len(starts), 1))
    stream = M.stream_trajectory(v, step / 200.0, gt[starts[0] + w - step])
    t_stream = ts[starts[0] + w - step] + np.arange(len(starts) + 1) * step / 200.0
    np.testing.assert_allclose(stream, np.stack([t_stream, -0.5 * t_stream], 1), atol=1e-12)
    est = M.interpolate_positions(t_stream, stream, ts[w:starts[-1] + w])
    assert M.ate(est, gt[w:starts[-1] + w]) < 1e-9


# ------------------------------------------------------------------------------------ waypoints
def _rot(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def test_align_2d_recovers_a_rotation_and_shift_and_never_reflects():
    rng = np.random.default_rng(3)
    est = rng.normal(size=(12, 2)) * 5
    R_true, t_true = _rot(-130.0), np.array([200.0, 52.0])
    R, t = M.align_2d(est, est @ R_true.T + t_true)
    np.testing.assert_allclose(R, R_true, atol=1e-12)
    np.testing.assert_allclose(t, t_true, atol=1e-10)
    mirrored = est * [1.0, -1.0]  # the best fit of a mirror image is still a proper rotation
    R, _ = M.align_2d(est, mirrored)
    assert np.linalg.det(R) == pytest.approx(1.0)
    R, t = M.align_2d(np.zeros((3, 2)), np.array([[0.0, 0], [3, 0], [0, 3]]))
    np.testing.assert_array_equal(R, np.eye(2))
    np.testing.assert_allclose(t, [1.0, 1.0])


def test_align_2d_least_squares_by_hand():
    # est: (-1, 0), (1, 0); gt: (0, -1), (0, 1) plus noise-free shift (5, 5): a 90 degree turn exactly
    R, t = M.align_2d([[-1.0, 0.0], [1.0, 0.0]], [[5.0, 4.0], [5.0, 6.0]])
    np.testing.assert_allclose(R, _rot(90.0), atol=1e-12)
    np.testing.assert_allclose(t, [5.0, 5.0], atol=1e-12)


def _square_walk():
    wp_t = np.array([0.0, 5.0, 10.0, 15.0, 20.0])
    wp = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]])
    t = np.linspace(-1.0, 21.0, 221)
    pos = np.stack([np.interp(t, wp_t, wp[:, 0]), np.interp(t, wp_t, wp[:, 1])], axis=1)
    return t, pos, wp_t, wp


def test_waypoint_metrics_of_a_rotated_shifted_copy_is_zero():
    t, pos, wp_t, wp = _square_walk()
    m = M.waypoint_metrics(t, pos @ _rot(37.0).T + [100.0, -3.0], wp_t, wp @ _rot(-20.0).T)
    assert m["waypoint_error"] == pytest.approx(0.0, abs=1e-9)
    assert m["path_length_ratio"] == pytest.approx(1.0) and m["path_length_ratio_full"] == pytest.approx(1.0)
    assert m["waypoints"] == 5 and m["path_length_m"] == pytest.approx(40.0)
    assert m["rotation_deg"] == pytest.approx(-57.0)
    # zero velocity, aligned the same way, stands at the waypoints' centroid (4, 4) in the map frame:
    # distances 4*sqrt(2) (x2: the start and end corner), sqrt(6^2 + 4^2) (x2), 6*sqrt(2), over 5 waypoints
    zero = (2 * 4 * np.sqrt(2) + 2 * np.sqrt(52) + 6 * np.sqrt(2)) / 5
    assert m["zero_velocity_error"] == pytest.approx(zero)
    assert m["error_ratio"] == pytest.approx(0.0, abs=1e-9)


def test_waypoint_metrics_known_offset_and_half_length():
    t, pos, wp_t, wp = _square_walk()
    # a half-size square (the walker took half steps): ratio 0.5; best alignment centres it on the big one
    m = M.waypoint_metrics(t, pos * 0.5, wp_t, wp)
    assert m["path_length_ratio"] == pytest.approx(0.5) and m["path_length_ratio_full"] == pytest.approx(0.5)
    # no turn helps; the shift (2, 2) puts the half square's centroid 0.5 * (4, 4) on (4, 4):
    # the error vectors 0.5 wp + 2 - wp by hand: (2,2), (-3,2), (-3,-3), (2,-3), (2,2)
    errors = np.array([np.sqrt(8), np.sqrt(13), np.sqrt(18), np.sqrt(13), np.sqrt(8)])
    np.testing.assert_allclose(np.linalg.norm(0.5 * wp + 2.0 - wp, axis=1), errors)
    assert m["waypoint_error"] == pytest.approx(np.mean(errors))
    assert m["waypoint_error_rms"] == pytest.approx(np.sqrt(np.mean(errors**2)))
    assert m["waypoint_error_median"] == pytest.approx(np.median(errors))
    # an estimate that lags one waypoint behind at the last one only: error there, none elsewhere
    bent = pos.copy()
    bent[t >= 15.0] = wp[3]  # stops at the 4th waypoint: 10 m short of the last one
    m = M.waypoint_metrics(t, bent, wp_t, wp)
    assert m["path_length_ratio"] == pytest.approx(0.75)
    assert 0 < m["waypoint_error"] < 10.0 and m["error_ratio"] < 1.0


def test_waypoint_metrics_uses_only_covered_waypoints_and_full_path_sway():
    t, pos, wp_t, wp = _square_walk()
    m = M.waypoint_metrics(t[t <= 16.0], pos[t <= 16.0], wp_t, wp)
    assert m["waypoints"] == 4 and m["path_length_m"] == pytest.approx(30.0)
    sway = pos + np.stack([np.zeros_like(t), 0.5 * np.sin(2 * np.pi * t)], axis=1)  # 1 Hz side to side
    m = M.waypoint_metrics(t, sway, wp_t, wp)
    assert m["path_length_ratio"] == pytest.approx(1.0, abs=1e-6)  # sampled at the waypoints: sway unseen
    assert m["path_length_ratio_full"] > 1.1  # the full estimate counts the sway
    with pytest.raises(ValueError, match="need 2"):
        M.waypoint_metrics(t[t < 4.0], pos[t < 4.0], wp_t, wp)
