"""Gradient-descent orientation (paper eqs 7-11), gyro integration, initial orientation."""
import time

import numpy as np
import pytest

from legtrack.imu import gradient_descent as gdm
from legtrack.imu import (GradientDescent, GradientDescentParams, gd_step, gradient_descent_orientation,
                          initial_orientation, integrate_gyro)
from legtrack.imu.gyro import _integrate_gyro_numpy
from legtrack.rotations import (quat_angle_rad, quat_conj, quat_from_axis_angle, quat_mul, quat_positive,
                                quat_rotate)

FIELD = np.array([20.0, 0.0, 44.0])
G = 9.81


def _readings(q_world_sensor, field=FIELD):
    qc = quat_conj(q_world_sensor)
    return quat_rotate(qc, [0.0, 0.0, -G]), quat_rotate(qc, field)


def test_objective_is_rotation_transpose_and_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(size=4)          # non-unit on purpose: the quadratic form must hold anyway
        d = rng.normal(size=3)
        s = rng.normal(size=3)
        qu = q / np.linalg.norm(q)
        # for unit q, f + s = q* d q (Hamilton) = R(q)^T d
        np.testing.assert_allclose(gdm.objective(qu, d, s) + s, quat_rotate(quat_conj(qu), d), atol=1e-12)
        J = gdm.objective_jacobian(q, d)
        h = 1e-6
        Jn = np.empty((3, 4))
        for i in range(4):
            e = np.zeros(4)
            e[i] = h
            Jn[:, i] = (gdm.objective(q + e, d, s) - gdm.objective(q - e, d, s)) / (2 * h)
        np.testing.assert_allclose(J, Jn, atol=1e-7)


def test_madgwick_jacobian_special_case():
    # Madgwick 2010 eq 25 (J_g for d = [0, 0, 1]) with q1..q4 = w, x, y, z
    w, x, y, z = 0.5, 0.1, -0.3, 0.7
    Jg = np.array([[-2 * y, 2 * z, -2 * w, 2 * x], [2 * x, 2 * w, 2 * z, 2 * y], [0, -4 * x, -4 * y, 0]])
    np.testing.assert_allclose(gdm.objective_jacobian([w, x, y, z], [0, 0, 1]), Jg, atol=1e-15)


def test_initial_orientation_recovers_truth_and_handles_missing_mag():
    rng = np.random.default_rng(5)
    for _ in range(10):
        q = quat_from_axis_angle(rng.normal(size=3), rng.uniform(0, np.pi))
        acc, mag = _readings(q)
        q0 = initial_orientation(acc, mag, FIELD)
        np.testing.assert_allclose(q0, quat_positive(q), atol=1e-9)
        # wrong dip in the model field: heading still right, inclination untouched
        q1 = initial_orientation(acc, mag, [30.0, 0.0, 10.0])
        np.testing.assert_allclose(q1, quat_positive(q), atol=1e-9)
        qg = initial_orientation(acc, np.full(3, np.nan), FIELD)
        np.testing.assert_allclose(quat_rotate(quat_conj(qg), [0, 0, -1]), acc / G, atol=1e-9)
        # heading 0: sensor x projected on the horizontal plane points north (no east component)
        xw = quat_rotate(qg, [1.0, 0, 0])
        assert abs(xw[1]) < 1e-9 and xw[0] > 0


def test_initial_orientation_with_heading_weight():
    """The measured-direction variant: truth for a consistent field; with a wrong dip the tilt
    is about heading_weight times the dip error; without a usable magnetometer the shortest
    rotation taking the measured up to world up; the filter's initial state uses it."""
    from legtrack.fusion.params import FusionParams
    from legtrack.fusion.state import INIT_HEADING_WEIGHT, initial_state
    from legtrack.rotations import davenport_q_method, quat_from_two_vectors

    rng = np.random.default_rng(7)
    for _ in range(10):
        q = quat_from_axis_angle(rng.normal(size=3), rng.uniform(0, np.pi))
        acc, mag = _readings(q)
        np.testing.assert_allclose(initial_orientation(acc, mag, FIELD, heading_weight=1e-3), quat_positive(q),
                                   atol=1e-9)
        np.testing.assert_array_equal(initial_orientation(acc, mag, FIELD, heading_weight=1e-3),
                                      davenport_q_method(np.array([[0, 0, -1.0], FIELD]), np.array([acc, mag]),
                                                         weights=np.array([1.0, 1e-3])))
        # a wrong model dip (18.4 deg against 65.6 deg): the two weighted residuals balance,
        # sin(tilt) = w sin(d - tilt), d the mismatch of the up-field angle
        wrong = np.array([30.0, 0.0, 10.0])
        qd = initial_orientation(acc, mag, wrong, heading_weight=1e-3)
        tilt = np.arccos(np.clip(np.dot(quat_rotate(qd, acc / G), [0, 0, -1.0]), -1, 1))
        d = np.arccos(-FIELD[2] / np.linalg.norm(FIELD)) - np.arccos(-wrong[2] / np.linalg.norm(wrong))
        np.testing.assert_allclose(tilt, np.arctan2(1e-3 * np.sin(abs(d)), 1 + 1e-3 * np.cos(d)), rtol=1e-6)
        q_up = quat_from_two_vectors(acc, [0, 0, -1.0])
        np.testing.assert_array_equal(initial_orientation(acc, np.full(3, np.nan), FIELD, heading_weight=1e-3), q_up)
        np.testing.assert_array_equal(initial_orientation(acc, 3.0 * acc, FIELD, heading_weight=1e-3), q_up)
        np.testing.assert_allclose(quat_rotate(q_up, acc / G), [0, 0, -1.0], atol=1e-12)
    assert INIT_HEADING_WEIGHT == 1e-3
    acc2 = np.array([_readings(quat_from_axis_angle([1, 0, 0], a))[0] for a in (0.3, -1.1)])
    mag2 = np.array([_readings(quat_from_axis_angle([1, 0, 0], a))[1] for a in (0.3, -1.1)])
    x, _ = initial_state(FusionParams.default(), np.zeros((2, 3)), acc2, mag2, FIELD)
    for s in range(2):
        np.testing.assert_array_equal(x[10 * s + 6:10 * s + 10],
                                      initial_orientation(acc2[s], mag2[s], FIELD, heading_weight=INIT_HEADING_WEIGHT))


def test_constant_rotation_integrates_to_analytic_quaternion():
    axis = np.array([0.2, -0.5, 1.0]) / np.linalg.norm([0.2, -0.5, 1.0])
    rate = 2.3
    t = np.cumsum(np.r_[0.0, np.random.default_rng(1).uniform(0.002, 0.02, 999)])
    q0 = quat_from_axis_angle([1, 1, 0], 0.4)
    q = integrate_gyro(q0, t, np.tile(axis * rate, (t.size, 1)))
    expected = quat_mul(q0, quat_from_axis_angle(axis, rate * t))
    # (quat_angle_rad's arccos resolves only ~1e-8 rad near zero: compare components)
    np.testing.assert_allclose(quat_positive(q), quat_positive(expected), atol=1e-12)
    qn = _integrate_gyro_numpy(q0, t, np.tile(axis * rate, (t.size, 1)))
    np.testing.assert_allclose(q, qn, atol=1e-12)


def test_resting_sensor_converges_to_gravity_and_field_aligned_orientation():
    q_true = quat_from_axis_angle([0.3, 1.0, -0.2], 0.8)
    acc, mag = _readings(q_true)
    n = 3000
    t = np.arange(n) / 100.0
    q_start = quat_mul(q_true, quat_from_axis_angle([1, 0, 0], np.radians(30)))
    p = GradientDescentParams(alpha=2.0, min_rate_rad_s=0.2)
    q = gradient_descent_orientation(t, np.zeros((n, 3)), np.tile(acc, (n, 1)), np.tile(mag, (n, 1)),
                                     FIELD, q0=q_start, params=p)
    err = np.degrees(quat_angle_rad(q, q_true))
    # converges at alpha * min_rate = 0.4 rad/s = 23 deg/s: 30 deg gone within 2 s, then dithers by one step
    assert err[0] > 29.9 and err[250] < 1.0 and np.max(err[-500:]) < 0.5
    # the paper's mu = 0 at zero rate: the estimate never moves
    q0 = gradient_descent_orientation(t, np.zeros((n, 3)), np.tile(acc, (n, 1)), np.tile(mag, (n, 1)),
                                      FIELD, q0=q_start, params=GradientDescentParams(min_rate_rad_s=0.0))
    assert np.degrees(quat_angle_rad(q0[-1], q_start)) < 1e-9


def test_gravity_only_fixes_inclination_not_heading():
    q_true = quat_from_axis_angle([0.0, 1.0, 0.0], 0.5)
    acc, _ = _readings(q_true)
    n = 2000
    t = np.arange(n) / 100.0
    yaw = quat_from_axis_angle([0, 0, 1], np.radians(40))
    q_start = quat_mul(yaw, quat_mul(q_true, quat_from_axis_angle([1, 0, 0], np.radians(20))))
    q = gradient_descent_orientation(t, np.zeros((n, 3)), np.tile(acc, (n, 1)), np.full((n, 3), np.nan),
                                     FIELD, q0=q_start, params=GradientDescentParams(alpha=2.0, min_rate_rad_s=0.5))
    # the accelerometer direction is matched
    np.testing.assert_allclose(quat_rotate(quat_conj(q[-1]), [0, 0, -G]), acc, atol=0.05)


def test_step_length_is_mu_and_direction_descends():
    q = quat_from_axis_angle([1.0, 2.0, 3.0], 0.3)
    q_true = quat_from_axis_angle([1.0, 2.0, 3.0], 0.5)
    acc, mag = _readings(q_true)
    gyr = np.array([0.1, -0.2, 0.3])
    dt, alpha = 0.01, 3.0
    qn = gd_step(q, gyr, acc, mag, FIELD, dt, alpha)
    mu = alpha * 0.5 * np.linalg.norm(gyr) * dt
    # eq 9 by hand: the un-normalised step has length mu along -grad f, then normalised
    grad = gdm.objective_jacobian(q, [0, 0, -1]).T @ gdm.objective(q, [0, 0, -1], acc / G)
    grad += gdm.objective_jacobian(q, FIELD / np.linalg.norm(FIELD)).T @ gdm.objective(
        q, FIELD / np.linalg.norm(FIELD), mag / np.linalg.norm(mag))
    raw = q - mu * grad / np.linalg.norm(grad)
    np.testing.assert_allclose(qn, raw / np.linalg.norm(raw), atol=1e-14)
    assert quat_angle_rad(qn, q_true) < quat_angle_rad(q, q_true)


@pytest.mark.parametrize("mode", ["field", "measured"])
def test_numba_kernel_equals_numpy_reference(mode):
    rng = np.random.default_rng(11)
    n = 400
    t = np.cumsum(np.r_[0.0, rng.uniform(0.003, 0.012, n - 1)])
    gyr = rng.normal(0, 1.5, (n, 3))
    gyr[50:60] = 0.0
    acc = rng.normal(0, 2.0, (n, 3)) + [0, 0, -G]
    acc[100] = np.nan
    mag = rng.normal(0, 5.0, (n, 3)) + FIELD
    mag[200:230] = np.nan
    p = GradientDescentParams(alpha=2.5, min_rate_rad_s=0.1, mag_reference=mode)
    q0 = quat_from_axis_angle([0.1, 0.2, 1.0], 1.0)
    qk = gradient_descent_orientation(t, gyr, acc, mag, FIELD, q0=q0, params=p)
    qr = gdm._gradient_descent_numpy(q0, t, gyr, acc, mag, FIELD, p.alpha, p.min_rate_rad_s, mode)
    np.testing.assert_allclose(qk, qr, atol=1e-9)
    # streaming class == batch
    s = GradientDescent(FIELD, p, q0=q0)
    qs = np.array([q0 / np.linalg.norm(q0)] + [s.update(gyr[k], acc[k], mag[k], t[k] - t[k - 1])
                                                for k in range(1, n)])
    np.testing.assert_allclose(qs, qk, atol=1e-9)


def test_tracks_a_rotating_sensor():
    # sensor spinning about world down at 1 rad/s, tilted: GD with alpha > 1 keeps up, with a
    # bounded lag (the normalised magnetic gradient rotates about an axis perpendicular to the
    # dipping field, not about the vertical, so the fixed-length steps zigzag: ~2.8 deg here)
    n = 2000
    t = np.arange(n) / 200.0
    tilt = quat_from_axis_angle([1, 0, 0], 0.4)
    q_true = quat_mul(quat_from_axis_angle([0, 0, 1], 1.0 * t), tilt)
    gyr = quat_rotate(quat_conj(q_true), np.tile([0, 0, 1.0], (n, 1)))
    acc, mag = _readings(q_true)
    q = gradient_descent_orientation(t, gyr, acc, mag, FIELD, q0=q_true[0],
                                     params=GradientDescentParams(alpha=3.0))
    err = np.degrees(quat_angle_rad(q, q_true))
    assert np.max(err) < 3.5 and abs(err[-500:].mean() - err[500:1000].mean()) < 0.5
    # alpha < 1 cannot follow the motion: the error grows without bound (tens of degrees)
    q = gradient_descent_orientation(t, gyr, acc, mag, FIELD, q0=q_true[0],
                                     params=GradientDescentParams(alpha=0.5))
    assert np.degrees(quat_angle_rad(q[-1], q_true[-1])) > 60


def test_gd_throughput_reported(capsys):
    n = 200_000
    rng = np.random.default_rng(0)
    t = np.arange(n) / 285.714
    gyr = rng.normal(0, 1, (n, 3))
    acc = rng.normal(0, 1, (n, 3)) + [0, 0, -G]
    mag = rng.normal(0, 1, (n, 3)) + FIELD
    gradient_descent_orientation(t[:10], gyr[:10], acc[:10], mag[:10], FIELD)  # compile / load cache
    t0 = time.perf_counter()
    gradient_descent_orientation(t, gyr, acc, mag, FIELD)
    rate = n / (time.perf_counter() - t0)
    with capsys.disabled():
        print(f"\n  gradient descent: {rate / 1e6:.2f} M samples/s")
    assert rate > 1e5


def test_fusion_package_gd_step_agrees():
    """The fusion package's own copy of eqs 9-11 (inside its EKF) equals this one."""
    model = pytest.importorskip("legtrack.fusion.model")
    rng = np.random.default_rng(8)
    for _ in range(50):
        q = quat_from_axis_angle(rng.normal(size=3), rng.uniform(0, np.pi))
        gyr, acc, mag = rng.normal(size=3), rng.normal(size=3) + [0, 0, -G], rng.normal(size=3) * 5 + FIELD
        dt, alpha, mr = rng.uniform(0.001, 0.02), rng.uniform(1.1, 10), rng.uniform(0, 1)
        ours = gd_step(q, gyr, acc, mag, FIELD, dt, alpha, min_rate_rad_s=mr)
        theirs = model.gd_step(q, gyr, acc, mag, FIELD, dt, alpha, mr)
        np.testing.assert_allclose(ours, theirs, atol=1e-12)
