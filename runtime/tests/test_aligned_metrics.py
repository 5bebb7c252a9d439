"""Aligned whole-walk and 30 s metrics for ground truth in another frame, on hand-computed cases."""

import numpy as np
import pytest

from tinyio_runtime import metrics as M


def _rot(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def _line(seconds, speed=1.0, rate=1.0):
    t = np.arange(int(seconds * rate) + 1) / rate
    return t, np.stack([speed * t, np.zeros_like(t)], axis=1)


def test_sample_truth_every_second_leaving_out_gaps():
    t = np.arange(0.0, 10.01, 0.1)
    xy = np.stack([t * 2.0, -t], axis=1)
    keep = (t < 4.2) | (t > 5.8)  # the capture lost the body for 1.6 s
    st, sxy = M.sample_truth(t[keep], xy[keep], 0.0, 10.0)
    assert st.tolist() == pytest.approx([0, 1, 2, 3, 4, 6, 7, 8, 9, 10])
    assert np.allclose(sxy, np.stack([st * 2.0, -st], axis=1))
    # clipped to the truth's span, and to the asked span
    st, _ = M.sample_truth(t, xy, 2.5, 30.0)
    assert st[0] == 2.5 and st[-1] == 9.5


def test_aligned_error_is_blind_to_the_estimates_frame():
    t, gt = _line(3)  # (0,0) (1,0) (2,0) (3,0)
    est = gt @ _rot(90.0).T + [5.0, -2.0]  # the phone's arbitrary yaw and start
    res = M.aligned_error(t, est, t, gt)
    assert res["error"] == pytest.approx(0.0, abs=1e-12)
    assert res["rotation_deg"] == pytest.approx(-90.0)
    # standing still, aligned the same way, sits at the centroid (1.5, 0): 1.5, 0.5, 0.5, 1.5
    assert res["zero_velocity_error"] == pytest.approx(1.0)
    assert res["points"] == 4 and res["path_length_m"] == pytest.approx(3.0)


def test_aligned_error_of_a_half_length_estimate():
    t, gt = _line(3)
    est = gt @ _rot(30.0).T * 0.5
    res = M.aligned_error(t, est, t, gt)
    # centred offsets -0.75, -0.25, 0.25, 0.75 against -1.5, -0.5, 0.5, 1.5: errors 0.75, 0.25, 0.25, 0.75
    assert res["error"] == pytest.approx(0.5)
    assert res["error_ratio"] == pytest.approx(0.5)
    assert res["path_length_ratio"] == pytest.approx(0.5)


def test_window_pieces_are_whole_non_overlapping_and_need_points():
    t = np.arange(0.0, 91.0)
    pieces = M.window_pieces(t, 30.0)
    assert [(p[0], p[-1]) for p in pieces] == [(0, 29), (30, 59), (60, 90)]  # the last holds its end
    sparse = np.array([0.0, 10.0, 20.0, 35.0, 50.0, 61.0, 70.0, 80.0, 90.0])
    assert [p.tolist() for p in M.window_pieces(sparse, 30.0)] == [[0, 1, 2], [5, 6, 7, 8]]  # 2 points: left out
    assert M.window_pieces(np.arange(0.0, 20.0), 30.0) == []


def test_each_piece_is_aligned_on_its_own():
    t, gt = _line(90)
    est = gt.copy()
    # a 90 deg heading error from t = 30 s on: the whole walk is far off, every 30 s piece is exact
    after = t >= 30
    est[after] = (gt[after] - gt[30]) @ _rot(90.0).T + gt[30]
    whole = M.aligned_error(t, est, t, gt)
    win = M.windowed_error(t, est, t, gt, 30.0)
    assert whole["error"] > 5.0
    assert win["pieces"] == 3 and win["error"] == pytest.approx(0.0, abs=1e-9)
    # standing still in each piece: mean |k - 14.5| over 30 points = 7.5; the last, 31 points: 240 / 31
    assert win["zero_velocity_error"] == pytest.approx((7.5 + 7.5 + 240 / 31) / 3)
    assert win["error_ratio"] == pytest.approx(0.0, abs=1e-9)
    assert win["path_length_ratio"] == pytest.approx(1.0)


def test_windowed_error_of_a_half_speed_estimate():
    t, gt = _line(60)
    win = M.windowed_error(t, gt * 0.5, t, gt, 30.0)
    assert win["pieces"] == 2
    assert win["error_ratio"] == pytest.approx(0.5) and win["error_ratio_median"] == pytest.approx(0.5)
    assert win["path_length_ratio"] == pytest.approx(0.5)
    assert M.windowed_error(t, gt, t[:10], gt[:10], 30.0) is None


def test_compare_trajectories_on_the_same_points():
    t_gt = np.arange(0.0, 60.001, 0.01)
    gt = np.stack([t_gt, np.zeros_like(t_gt)], axis=1)  # dense, 100 Hz, 1 m/s
    t_model = np.arange(1.0, 60.001, 0.05)  # the model's first estimate after one window
    model = np.stack([t_model, np.zeros_like(t_model)], axis=1) @ _rot(45.0).T
    t_pdr = np.arange(0.0, 60.001, 0.5)
    pdr = np.stack([0.5 * t_pdr, np.zeros_like(t_pdr)], axis=1)
    res = M.compare_trajectories({"model": (t_model, model), "pdr": (t_pdr, pdr)}, t_gt, gt, "dense")
    assert res["aligned"] and res["truth"].startswith("dense")
    assert res["points"] == 60 and res["span_s"] == pytest.approx(59.0)  # 1 s .. 60 s, both cover it
    assert res["whole"]["model"]["error"] == pytest.approx(0.0, abs=1e-9)
    assert res["whole"]["pdr"]["error_ratio"] == pytest.approx(0.5)
    # points 0..59 m from the first: standing still aligned at the centroid, mean |k - 29.5| = 15
    assert res["whole"]["standing_still"]["error"] == pytest.approx(15.0)
    w = res["window"]
    assert w["pieces"] == 1 and w["window_s"] == 30.0  # 59 s: one whole 30 s piece, 1 s .. 31 s
    # the last piece holds its end: 31 points, standing still 240 / 31 off
    assert w["pdr"]["error_ratio"] == pytest.approx(0.5) and w["standing_still"]["error"] == pytest.approx(240 / 31)
    assert M.compare_trajectories({"model": (t_model, model)}, t_gt[:50], gt[:50]) is None
