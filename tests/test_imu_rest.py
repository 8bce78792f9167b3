"""Causal rest detection and gyro bias (legtrack.imu.rest)."""
import numpy as np
import pytest

from legtrack.imu.rest import RestParams, rest_gyro_bias
from legtrack.orientation import estimate_orientation
from legtrack.errors import UsageError

G = 9.81


def _signal(seed=0):
    rng = np.random.default_rng(seed)
    rate = 200.0
    t = np.arange(int(12 * rate)) / rate
    b1, b2 = np.array([0.008, -0.004, 0.003]), np.array([0.006, -0.002, 0.005])
    gyr = rng.normal(0, 0.0017, (t.size, 3))
    acc = rng.normal(0, 0.04, (t.size, 3)) + [0.0, 0.0, -G]
    gyr[t < 4] += b1
    move = (t >= 4) & (t < 8)
    gyr[move] += np.c_[np.sin(3 * t[move]), np.cos(2 * t[move]), 0.5 * np.sin(t[move])] + b2
    acc[move] += 2.0 * np.c_[np.sin(5 * t[move]), np.zeros(move.sum()), np.cos(5 * t[move])]
    gyr[t >= 8] += b2
    return t, gyr, acc, move, b1, b2


def test_bias_from_rests_and_nothing_during_motion():
    t, gyr, acc, move, b1, b2 = _signal()
    bias, rest = rest_gyro_bias(t, gyr, acc, G)
    assert not rest[t < 0.49].any()               # a full window is needed
    assert rest[(t > 1) & (t < 4)].all()
    assert not rest[move].any()
    np.testing.assert_allclose(bias[np.searchsorted(t, 3.9)], b1, atol=5e-4)
    np.testing.assert_allclose(bias[np.searchsorted(t, 7.9)], b1, atol=5e-4)   # held through the motion
    np.testing.assert_allclose(bias[-1], b2, atol=5e-4)
    assert np.all(bias[t < 0.49] == 0)


def test_causal():
    t, gyr, acc, *_ = _signal()
    bias, rest = rest_gyro_bias(t, gyr, acc, G)
    k = np.searchsorted(t, 6.0)
    gyr2 = gyr.copy()
    gyr2[k + 1:] += 0.01                           # change the future only
    bias2, rest2 = rest_gyro_bias(t, gyr2, acc, G)
    np.testing.assert_array_equal(bias[:k + 1], bias2[:k + 1])
    np.testing.assert_array_equal(rest[:k + 1], rest2[:k + 1])


def test_nan_ends_rest_and_params_validate():
    t, gyr, acc, *_ = _signal()
    gyr[300] = np.nan
    _, rest = rest_gyro_bias(t, gyr, acc, G)
    assert not rest[300:400].any() and rest[500]
    with pytest.raises(ValueError):
        RestParams(window_s=0)


def test_estimate_orientation_removes_the_bias():
    # a resting sensor with a 0.5 deg/s bias and no magnetometer: heading drifts without removal
    rate = 100.0
    t = np.arange(int(60 * rate)) / rate
    rng = np.random.default_rng(1)
    gyr = np.tile(np.radians([0.0, 0.0, 0.5]), (t.size, 1)) + rng.normal(0, 0.001, (t.size, 3))
    acc = np.tile([0.0, 0.0, -G], (t.size, 1)) + rng.normal(0, 0.03, (t.size, 3))
    mag = np.full((t.size, 3), np.nan)
    from legtrack.imu import MadgwickParams
    p = MadgwickParams(beta_rad_s=0.05)
    q_raw = estimate_orientation(t, gyr, acc, mag, [20, 0, 44], G, "madgwick", p, gyro_bias="none")
    q_fix = estimate_orientation(t, gyr, acc, mag, [20, 0, 44], G, "madgwick", p, gyro_bias="rest")
    yaw = lambda q: np.degrees(2 * np.arctan2(q[-1, 3], q[-1, 0]))  # noqa: E731
    assert abs(yaw(q_raw)) > 25                     # 0.5 deg/s for 60 s
    assert abs(yaw(q_fix)) < 1.0
    with pytest.raises(UsageError):
        estimate_orientation(t, gyr, acc, mag, [20, 0, 44], G, "madgwick", p, gyro_bias="vqf")
