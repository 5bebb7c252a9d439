"""The step-counting PDR baseline on synthetic gaits with a known answer."""

import numpy as np
import pytest
from synthetic_motion import G, gait

from tinyio_runtime import pdr
from tinyio_runtime.frames import quat_from_axis_angle, yaw_quat

RATE = 200.0  # the gait generator's rate


def _turn_deg(a, b):
    """The signed angle from 2-D vector ``a`` to ``b``, degrees."""
    return np.degrees(np.arctan2(a[0] * b[1] - a[1] * b[0], np.dot(a, b)))


def test_counts_the_steps_of_a_synthetic_gait_exactly():
    t, accel, q, _ = gait([(40, 0.0)])
    steps = pdr.detect_steps(t, accel)
    assert steps.size == 40
    # one step a period, 0.5 s apart, all inside the walk (2 s to 22 s)
    assert np.allclose(np.diff(steps), 0.5, atol=0.02)
    assert 2.0 < steps[0] < 2.5 and 21.5 < steps[-1] < 22.0


@pytest.mark.parametrize("cadence", [1.4, 2.8])
def test_counts_slow_and_running_cadences(cadence):
    t, accel, q, _ = gait([(30, 0.0)], cadence_hz=cadence, bounce=4.0 if cadence > 2 else 2.0)
    assert pdr.detect_steps(t, accel).size == 30


def test_a_still_phone_takes_no_steps():
    t = np.arange(int(20 * RATE)) / RATE
    accel = np.random.default_rng(1).normal(0.0, 0.05, (t.size, 3)) + [0.0, 0.0, G]
    assert pdr.detect_steps(t, accel).size == 0


def test_trajectory_distance_and_turn_of_an_l_shaped_walk():
    t, accel, q, _ = gait([(20, 30.0), (12, 120.0)])  # 14 m, a left turn of 90 deg, 8.4 m
    res = pdr.pdr_trajectory(t, accel, q)
    assert res.steps == 32
    assert res.distance == pytest.approx(32 * 0.7)
    corner = res.xy[1 + 20 - 1]
    leg1, leg2 = corner - res.xy[0], res.xy[-1] - corner
    assert np.linalg.norm(leg1) == pytest.approx(14.0, rel=1e-6)
    assert np.linalg.norm(leg2) == pytest.approx(8.4, rel=1e-6)
    turn = _turn_deg(leg1, leg2)
    assert turn == pytest.approx(90.0, abs=1.0)
    # the trajectory spans the recording: origin at its start, the last position held to its end
    assert res.t[0] == t[0] and res.t[-1] == t[-1] and np.all(np.diff(res.t) >= 0)
    assert res.xy.shape == (res.t.shape[0], 2)


def test_the_rotor_turns_the_whole_path():
    t, accel, q, _ = gait([(10, 0.0)])
    plain = pdr.pdr_trajectory(t, accel, q)
    turned = pdr.pdr_trajectory(t, accel, q, rotor=yaw_quat(np.pi / 2))
    assert turned.axis == plain.axis
    assert np.allclose(turned.xy, plain.xy @ np.array([[0.0, 1.0], [-1.0, 0.0]]), atol=1e-9)


def test_heading_axis_in_a_pocket_is_a_horizontal_one():
    # upright in a front pocket: the phone's y axis points down, its screen (z) forward
    pocket = quat_from_axis_angle([1.0, 0.0, 0.0], np.radians(-90.0))
    t, accel, q, _ = gait([(16, 0.0), (16, 90.0)], carry=pocket)
    res = pdr.pdr_trajectory(t, accel, q)
    assert res.axis != 1
    leg1, leg2 = res.xy[16] - res.xy[0], res.xy[-1] - res.xy[16]
    assert _turn_deg(leg1, leg2) == pytest.approx(90.0, abs=1.0)


def test_frequency_step_length_model():
    t, accel, q, _ = gait([(30, 0.0)], cadence_hz=2.5, bounce=3.0)
    res = pdr.pdr_trajectory(t, accel, q, step_length_model="frequency")
    expected = pdr.STEP_LENGTH_M + pdr.FREQUENCY_SLOPE * (2.5 - pdr.REFERENCE_FREQUENCY_HZ)
    assert np.allclose(res.step_length, expected, rtol=0.03)
    assert pdr.step_lengths([0.0, 0.5, 1.0]).tolist() == [0.7, 0.7, 0.7]
    with pytest.raises(ValueError, match="fixed, frequency"):
        pdr.step_lengths([0.0], "weinberg")


def test_shape_errors():
    with pytest.raises(ValueError, match="expected"):
        pdr.pdr_trajectory(np.zeros(4), np.zeros((4, 3)), np.zeros((3, 4)))
