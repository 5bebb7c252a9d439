import numpy as np
import pytest

from tinyio_runtime import frames as F


def rand_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def sandwich(q, v):
    qv = np.concatenate([np.zeros(v.shape[:-1] + (1,)), v], axis=-1)
    return F.quat_mul(F.quat_mul(q, qv), F.quat_conj(q))[..., 1:]


def test_quat_mul_known_products_and_identity():
    one = np.array([1.0, 0, 0, 0])
    i, j, k = np.eye(4)[1], np.eye(4)[2], np.eye(4)[3]
    np.testing.assert_allclose(F.quat_mul(i, j), k)
    np.testing.assert_allclose(F.quat_mul(j, i), -k)
    np.testing.assert_allclose(F.quat_mul(k, k), -one)
    q = rand_quats(np.random.default_rng(0), 5)
    np.testing.assert_allclose(F.quat_mul(one, q), q)
    np.testing.assert_allclose(F.quat_mul(q, one), q)


def test_quat_mul_matches_matrix_product_and_is_associative():
    rng = np.random.default_rng(1)
    p, q, r = rand_quats(rng, 20), rand_quats(rng, 20), rand_quats(rng, 20)
    np.testing.assert_allclose(F.quat_to_matrix(F.quat_mul(p, q)), F.quat_to_matrix(p) @ F.quat_to_matrix(q),
                               atol=1e-12)
    np.testing.assert_allclose(F.quat_mul(F.quat_mul(p, q), r), F.quat_mul(p, F.quat_mul(q, r)), atol=1e-12)


def test_quat_mul_broadcasts():
    rng = np.random.default_rng(2)
    p = rand_quats(rng, 1)[0]
    q = rand_quats(rng, 6).reshape(2, 3, 4)
    out = F.quat_mul(p, q)
    assert out.shape == (2, 3, 4)
    np.testing.assert_allclose(out[1, 2], F.quat_mul(p, q[1, 2]))


def test_conj_is_inverse_and_normalize():
    q = rand_quats(np.random.default_rng(3), 10)
    np.testing.assert_allclose(F.quat_mul(q, F.quat_conj(q)), np.tile([1.0, 0, 0, 0], (10, 1)), atol=1e-12)
    n = F.quat_normalize(3.0 * q)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    np.testing.assert_allclose(n, q)
    with pytest.raises(ValueError):
        F.quat_normalize(np.zeros(4))
    with pytest.raises(ValueError):
        F.quat_mul(np.zeros(3), np.zeros(4))


def test_quat_rotate_device_to_world():
    # 90 deg about +z maps device x onto world y (v_w = q v q*)
    q = F.yaw_quat(np.pi / 2)
    np.testing.assert_allclose(F.quat_rotate(q, [1.0, 0, 0]), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(F.quat_rotate(q, [0.0, 1, 0]), [-1, 0, 0], atol=1e-15)
    rng = np.random.default_rng(4)
    q = rand_quats(rng, 50)
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(F.quat_rotate(q, v), sandwich(q, v), atol=1e-12)
    np.testing.assert_allclose(F.quat_rotate(q, v), np.einsum("nij,nj->ni", F.quat_to_matrix(q), v), atol=1e-12)
    # exact sandwich also for non-unit quaternions (scaled by |q|^2), like RoNIN's numpy-quaternion code
    np.testing.assert_allclose(F.quat_rotate(2 * q, v), sandwich(2 * q, v), atol=1e-12)
    # inverse rotation
    np.testing.assert_allclose(F.quat_rotate(F.quat_conj(q), F.quat_rotate(q, v)), v, atol=1e-12)


def test_yaw_quat_and_quat_yaw():
    yaws = np.linspace(-3.1, 3.1, 13)
    q = F.yaw_quat(yaws)
    assert q.shape == (13, 4)
    np.testing.assert_allclose(q[:, 1:3], 0.0)
    np.testing.assert_allclose(F.quat_yaw(q), yaws, atol=1e-12)
    # wraps to (-pi, pi]
    np.testing.assert_allclose(F.quat_yaw(F.yaw_quat(2 * np.pi + 0.5)), 0.5, atol=1e-12)
    # yaw of R = Rz(a) Ry(b) Rx(c) is a (Z-Y-X Euler)
    a, b, c = 1.2, 0.3, -0.4
    qq = F.quat_mul(F.quat_mul(F.yaw_quat(a), F.quat_from_axis_angle([0, 1, 0], b)),
                    F.quat_from_axis_angle([1, 0, 0], c))
    np.testing.assert_allclose(F.quat_yaw(qq), a, atol=1e-12)
    # the sign of q does not matter
    np.testing.assert_allclose(F.quat_yaw(-qq), a, atol=1e-12)


def test_slerp_endpoints_midpoint_and_constant_rate():
    q0 = F.yaw_quat(0.2)
    q1 = F.yaw_quat(1.4)
    u = np.linspace(0, 1, 7)
    out = F.quat_slerp(q0, q1, u)
    assert out.shape == (7, 4)
    np.testing.assert_allclose(F.quat_yaw(out), 0.2 + 1.2 * u, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0)


def test_slerp_shortest_path_and_vectorised():
    rng = np.random.default_rng(5)
    q0 = rand_quats(rng, 30)
    q1 = rand_quats(rng, 30)
    u = rng.uniform(size=30)
    a = F.quat_slerp(q0, q1, u)
    b = F.quat_slerp(q0, -q1, u)  # same rotations -> same path
    np.testing.assert_allclose(np.abs(np.sum(a * b, axis=1)), 1.0, atol=1e-12)
    # angle from q0 is u times the (short) angle between q0 and q1

    def angle(p, q):
        return 2 * np.arccos(np.clip(np.abs(np.sum(p * q, axis=-1)), 0, 1))
    np.testing.assert_allclose(angle(q0, a), u * angle(q0, q1), atol=1e-9)
    assert np.all(angle(q0, q1) <= np.pi + 1e-12)
    # row-by-row equals the vectorised result
    np.testing.assert_allclose(F.quat_slerp(q0[3], q1[3], u[3]), a[3], atol=1e-12)
    # (near-)identical quaternions
    np.testing.assert_allclose(F.quat_slerp(q0, q0, u), q0, atol=1e-12)
    tiny = F.quat_normalize(q0 + 1e-9)
    assert np.all(np.isfinite(F.quat_slerp(q0, tiny, u)))


def test_rotvec_round_trip():
    rng = np.random.default_rng(6)
    rv = rng.normal(size=(20, 3))
    rv *= (rng.uniform(0, 3.0, 20) / np.linalg.norm(rv, axis=1))[:, None]
    np.testing.assert_allclose(F.quat_to_rotvec(F.quat_from_rotvec(rv)), rv, atol=1e-10)
    np.testing.assert_allclose(F.quat_from_rotvec(np.zeros(3)), [1, 0, 0, 0])


def test_ronin_init_rotor_definition_and_alignment():
    rng = np.random.default_rng(7)
    t0, c, g0 = rand_quats(rng, 3)
    rotor = F.ronin_init_rotor(t0, c, g0)
    assert rotor.shape == (4,)
    np.testing.assert_allclose(rotor, F.quat_mul(F.quat_mul(t0, c), F.quat_conj(g0)))
    # game_rv = yaw offset * truth, tango = truth, identity calibration -> rotor * game_rv == truth
    truth = rand_quats(rng, 10)
    game_rv = F.quat_mul(F.yaw_quat(0.7), truth)
    rotor = F.ronin_init_rotor(truth[0], [1.0, 0, 0, 0], game_rv[0])
    ori = F.quat_mul(rotor, game_rv)
    np.testing.assert_allclose(np.abs(np.sum(ori * truth, axis=1)), 1.0, atol=1e-12)


def test_to_global_frame_columns_and_gravity():
    rng = np.random.default_rng(8)
    q = rand_quats(rng, 25)
    g_world = np.array([0.0, 0.0, 9.81])
    w_world = rng.normal(size=(25, 3))
    accel_dev = F.quat_rotate(F.quat_conj(q), g_world)  # phone at rest: specific force = R^T g
    gyro_dev = F.quat_rotate(F.quat_conj(q), w_world)
    out = F.to_global_frame([1.0, 0, 0, 0], q, gyro_dev, accel_dev)
    assert out.shape == (25, 6) and out.dtype == np.float64
    np.testing.assert_allclose(out[:, :3], w_world, atol=1e-12)
    np.testing.assert_allclose(out[:, 3:], np.tile(g_world, (25, 1)), atol=1e-12)
    # the rotor is applied on the left
    r = F.yaw_quat(0.5)
    out2 = F.to_global_frame(r, q, gyro_dev, accel_dev)
    np.testing.assert_allclose(out2[:, :3], F.quat_rotate(r, w_world), atol=1e-12)
    np.testing.assert_allclose(out2[:, 3:], np.tile(g_world, (25, 1)), atol=1e-12)
