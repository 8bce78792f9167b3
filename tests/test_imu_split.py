"""Split orientation filter (legtrack.imu.split): known answers, VQF agreement, disturbance and rest."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from legtrack.fusion.screening import directions_of
from legtrack.imu.metrics import orientation_errors_rad
from legtrack.imu.split import SplitParams, split_orientation
from legtrack.rotations import quat_angle_rad, quat_conj, quat_from_axis_angle, quat_mul, quat_rotate

FIELD = np.array([20.0, 0.0, 44.0])
G = 9.81
RATE = 100.0


def _static(q, n, field=FIELD, gyr_bias=(0.0, 0.0, 0.0), noise=0.0, seed=0):
    """``n`` samples of a resting sensor with orientation ``q`` (4,)."""
    rng = np.random.default_rng(seed)
    acc, mag = directions_of(np.tile(q, (n, 1)), field, G)
    gyr = np.tile(np.asarray(gyr_bias, float), (n, 1))
    if noise:
        gyr = gyr + noise * rng.normal(size=gyr.shape)
        acc = acc + 0.01 * rng.normal(size=acc.shape)
    return np.arange(n) / RATE, gyr, acc, mag


def _scipy_to_ours(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()          # scipy: scalar last
    return np.array([w, x, y, z])


@pytest.mark.parametrize("seed", range(4))
def test_static_sensor_converges_to_the_scipy_orientation(seed):
    rot = Rotation.random(random_state=seed)
    q_true = _scipy_to_ours(rot)
    # our (q, v) -> R(q) v is scipy's apply
    v = np.array([0.3, -1.2, 0.7])
    np.testing.assert_allclose(quat_rotate(q_true, v), rot.apply(v), atol=1e-12)
    t, gyr, acc, mag = _static(q_true, 600)
    r = split_orientation(t, gyr, acc, mag, FIELD)
    err = np.degrees(quat_angle_rad(r.q_world_sensor[-1], q_true))
    assert err < 0.05, err
    # the 6D estimate has the right inclination, whatever its heading
    _, _, incl = orientation_errors_rad(r.q6_world_sensor[-1:], q_true[None])
    assert np.degrees(incl[0]) < 0.05


def test_directions_of_round_trip_through_the_triad_solver():
    from legtrack.fusion.model import triad_measurement
    rng = np.random.default_rng(3)
    q = quat_from_axis_angle(rng.normal(size=(20, 3)), rng.uniform(0, np.pi, 20))
    acc, mag = directions_of(q, FIELD, G)
    np.testing.assert_allclose(np.linalg.norm(acc, axis=1), G)
    for k in range(20):
        q_prior = quat_from_axis_angle(rng.normal(size=3), rng.uniform(0, 2.0))
        qt = triad_measurement(q_prior, acc[k], mag[k], FIELD)
        assert np.degrees(quat_angle_rad(qt, q[k])) < 1e-6


def test_constant_gyro_bias_is_recovered_at_rest():
    bias = np.array([0.01, -0.02, 0.015])        # rad/s (0.6, 1.1, 0.9 deg/s)
    q = _scipy_to_ours(Rotation.from_euler("xyz", [20, -35, 110], degrees=True))
    t, gyr, acc, mag = _static(q, 1500, gyr_bias=bias, noise=0.01)
    r = split_orientation(t, gyr, acc, mag, FIELD)
    assert r.rest[-100:].all() and not r.rest[:50].any()      # a rest needs 0.75 s and the low-pass
    np.testing.assert_allclose(r.bias_rad_s[-1], bias, atol=1e-3)
    assert r.bias_sd_rad_s[-1] < r.bias_sd_rad_s[0]
    # ... and the estimate does not drift (15 s of a 1.3 deg/s bias would be 20 deg; what is
    # left is the heading drifted before the first rest, corrected with tau_mag)
    assert np.degrees(quat_angle_rad(r.q_world_sensor[-1], q)) < 1.0
    # without the rest estimator (and no motion) the bias stays (nearly) unknown
    r0 = split_orientation(t, gyr, acc, mag, FIELD, SplitParams(rest_bias=False))
    assert np.linalg.norm(r0.bias_rad_s[-1] - bias) > 0.5 * np.linalg.norm(bias)


def test_motion_bias_is_recovered_while_turning():
    """A sensor turning about a horizontal axis with a constant bias: the bias' component
    along the horizontal earth axes is observable through the inclination correction."""
    n = int(60 * RATE)
    t = np.arange(n) / RATE
    w = np.array([0.0, 0.0, 0.5])       # rad/s about the sensor z axis, which is horizontal (north)
    q0 = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.pi / 2)   # sensor z -> world -x
    q = quat_mul(np.tile(q0, (n, 1)), quat_from_axis_angle(np.tile(w / np.linalg.norm(w), (n, 1)),
                                                            np.linalg.norm(w) * t))
    bias = np.array([0.01, -0.008, 0.006])
    acc, mag = directions_of(q, FIELD, G)
    gyr = np.tile(w + bias, (n, 1))
    r = split_orientation(t, gyr, acc, mag, FIELD, SplitParams(rest_bias=False))
    assert np.linalg.norm(r.bias_rad_s[-1] - bias) < 0.25 * np.linalg.norm(bias), (r.bias_rad_s[-1], bias)
    assert np.degrees(quat_angle_rad(r.q_world_sensor[-1], q[-1])) < 1.0


def _heading_deg(q):
    e = quat_mul(q, quat_conj(np.array([1.0, 0.0, 0.0, 0.0])))
    return np.degrees(2 * np.arctan2(e[..., 3], e[..., 0]))


@pytest.mark.parametrize("kind", ["norm", "dip"])
def test_disturbance_step_is_detected_and_the_heading_kept(kind):
    """A resting sensor; from 10 s on its field changes in norm (x 1.3) or in dip (+20 deg about
    an axis that also turns its horizontal part by 40 deg). The detector flags it within 0.2 s,
    the heading does not follow; when the field returns, it clears within a second."""
    q = np.array([1.0, 0.0, 0.0, 0.0])
    n = int(30 * RATE)
    t, gyr, acc, mag = _static(q, n)
    on = (t >= 10.0) & (t < 20.0)
    if kind == "norm":
        # norm x 1.3 and the horizontal part turned by 40 deg: a heading update would turn 40 deg
        m_dist = 1.3 * quat_rotate(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(40)), FIELD)
    else:
        # same norm, dip 65.6 -> 45.6 deg, horizontal part turned by 40 deg
        dip = np.radians(45.6)
        nf = np.linalg.norm(FIELD)
        m_dist = nf * np.array([np.cos(dip) * np.cos(np.radians(40)), np.cos(dip) * np.sin(np.radians(40)), np.sin(dip)])
        assert abs(np.linalg.norm(m_dist) - nf) < 1e-9
    mag = mag.copy()
    mag[on] = m_dist
    r = split_orientation(t, gyr, acc, mag, FIELD)
    k_on = np.searchsorted(t, 10.0)
    assert not r.mag_disturbed[k_on - 50:k_on].any()
    assert r.mag_disturbed[k_on + 20:np.searchsorted(t, 20.0)].all()
    assert np.abs(_heading_deg(r.q_world_sensor[on])).max() < 0.5
    assert not r.mag_disturbed[np.searchsorted(t, 21.0):].any()
    # without rejection the heading follows the disturbed field (40 deg)
    r0 = split_orientation(t, gyr, acc, mag, FIELD, SplitParams(mag_rejection=False))
    assert np.abs(_heading_deg(r0.q_world_sensor[on])).max() > 20.0


def test_rejection_timeout_follows_a_lasting_change_slowly():
    q = np.array([1.0, 0.0, 0.0, 0.0])
    t, gyr, acc, mag = _static(q, int(20 * RATE))
    mag = mag.copy()
    mag[t >= 2.0] = 1.3 * quat_rotate(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(40)), FIELD)
    p = SplitParams(mag_max_rejection_s=5.0)
    h = _heading_deg(split_orientation(t, gyr, acc, mag, FIELD, p).q_world_sensor)
    # the rejection budget (5 s) starts used up and recovers twice as fast as it is spent: after
    # 1.5 s undisturbed, 3 s of it are left; the few samples before detection move the heading ~1 deg
    held = h[(t > 2.2) & (t < 4.8)]
    assert np.abs(held).max() < 1.5 and np.ptp(held) < 0.1    # held while rejected ...
    assert np.abs(h[-1]) > 5.0                                # ... then followed with a reduced gain
    assert np.abs(h[-1]) < 40.0


def test_missing_samples_hold_the_estimate_and_no_magnetometer_is_6d():
    q = _scipy_to_ours(Rotation.from_euler("xyz", [5, 10, 60], degrees=True))
    t, gyr, acc, mag = _static(q, 500)
    gyr = gyr.copy()
    gyr[200:210] = np.nan
    acc = acc.copy()
    acc[300:320] = np.nan
    r = split_orientation(t, gyr, acc, mag, FIELD)
    assert np.all(np.isfinite(r.q_world_sensor))
    assert np.degrees(quat_angle_rad(r.q_world_sensor[-1], q)) < 0.05
    r6 = split_orientation(t, gyr, acc, None, FIELD)
    np.testing.assert_allclose(r6.q_world_sensor, r6.q6_world_sensor)
    assert r6.mag_disturbed.all()


def test_reproduces_vqf():
    vqf = pytest.importorskip("vqf", reason="vqf (a bench extra) is not installed")
    from legtrack.imu.metrics import Q_ENU_NED
    rng = np.random.default_rng(5)
    n = 3000
    t = np.arange(n) / RATE
    w = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    w -= w.mean(axis=0)
    q = np.empty((n, 4))
    q[0] = [1.0, 0.0, 0.0, 0.0]
    for k in range(1, n):
        q[k] = quat_mul(q[k - 1], quat_from_axis_angle(w[k], np.linalg.norm(w[k]) / RATE))
    acc, mag = directions_of(q, FIELD, G)
    acc = acc + rng.normal(scale=0.5, size=acc.shape)          # accelerations
    gyr = w + np.array([0.01, -0.005, 0.002])
    ours = split_orientation(t, gyr, acc, mag, FIELD, SplitParams.vqf())
    ref = vqf.VQF(1.0 / RATE).updateBatch(np.ascontiguousarray(gyr), np.ascontiguousarray(acc),
                                           np.ascontiguousarray(mag))
    q_enu = quat_mul(np.tile(Q_ENU_NED, (n, 1)), ours.q_world_sensor)
    assert np.degrees(quat_angle_rad(q_enu, ref["quat9D"])).max() < 0.05
    np.testing.assert_allclose(ours.bias_rad_s[-1], ref["bias"][-1], atol=5e-4)   # 0.03 deg/s
    assert np.array_equal(ours.rest, ref["restDetected"])


def test_params_are_checked():
    with pytest.raises(ValueError):
        SplitParams(tau_acc_s=0.0)
    with pytest.raises(ValueError):
        SplitParams(mag_norm_tol=float("nan"))
    with pytest.raises(ValueError):
        split_orientation(np.array([0.0, 0.0]), np.zeros((2, 3)), np.zeros((2, 3)))


def test_instantaneous_gyro_samples_are_integrated_with_the_trapezoidal_rule():
    """A resting-upright sensor spun up about the vertical, rate ``alpha t`` (10 rad/s after 1 s):
    the true heading is ``alpha t^2 / 2``. The trapezoidal strapdown is exact for a linear rate;
    the rate at each interval's end (VQF's) runs ``|omega| dt / 2`` = 2.9 deg ahead at the end."""
    alpha = 10.0                                      # rad/s^2
    n = int(RATE) + 1
    t = np.arange(n) / RATE
    angle = 0.5 * alpha * t ** 2
    q = quat_from_axis_angle(np.tile([0.0, 0.0, 1.0], (n, 1)), angle)
    acc, _ = directions_of(q, FIELD, G)
    gyr = np.zeros((n, 3))
    gyr[:, 2] = alpha * t
    for trapezoid, lo, hi in ((True, 0.0, 1e-6), (False, 2.8, 3.0)):
        r = split_orientation(t, gyr, acc, None, FIELD, SplitParams(gyro_trapezoid=trapezoid, rest_bias=False))
        err = _heading_deg(r.q_world_sensor[-1]) - np.degrees(angle[-1])
        err = (err + 180.0) % 360.0 - 180.0
        assert lo <= abs(err) < hi, (trapezoid, err)


def test_a_local_source_inside_the_old_tolerances_is_rejected():
    """A steel object brought near a resting sensor (1 s ramps): its field turns the horizontal
    part by 25 deg while the norm grows by only 6.5 % and the dip falls by 4 deg, inside the 10 %
    and 10 deg the filter once allowed. With the 5 % norm tolerance it is flagged during the
    ramp and the true heading (0) is kept; with 10 % the heading follows the object."""
    q = np.array([1.0, 0.0, 0.0, 0.0])
    n = int(30 * RATE)
    t, gyr, acc, mag = _static(q, n)
    nf = np.linalg.norm(FIELD)
    dip0 = np.arcsin(FIELD[2] / nf)
    s = np.clip(t - 10.0, 0.0, 1.0) * np.clip(18.0 - t, 0.0, 1.0)     # 0 -> 1 over 10-11 s, back over 17-18 s
    s = s * s * (3.0 - 2.0 * s)
    az, dip, norm = np.radians(25.0) * s, dip0 - np.radians(4.0) * s, nf * (1.0 + 0.065 * s)
    mag = np.column_stack([norm * np.cos(dip) * np.cos(az), norm * np.cos(dip) * np.sin(az), norm * np.sin(dip)])
    on = (t >= 10.0) & (t < 18.0)
    r = split_orientation(t, gyr, acc, mag, FIELD)
    assert r.mag_disturbed[(t >= 11.0) & (t < 17.0)].all()
    assert np.abs(_heading_deg(r.q_world_sensor[on])).max() < 1.5
    assert np.abs(_heading_deg(r.q_world_sensor[-1])) < 1.5
    r10 = split_orientation(t, gyr, acc, mag, FIELD, SplitParams(mag_norm_tol=0.1))
    assert not r10.mag_disturbed[on].any()
    assert np.abs(_heading_deg(r10.q_world_sensor[on])).max() > 4.0


def _spin(rate_fn, n=101, t0=0.0):
    """A resting-upright sensor turning about the vertical with rate ``rate_fn(t)`` from ``t0``
    (no magnetometer): times, gyro, specific force and the true heading, deg."""
    t = t0 + np.arange(n) / RATE
    w = rate_fn(t)
    angle = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t))])   # exact for linear rates
    q = quat_from_axis_angle(np.tile([0.0, 0.0, 1.0], (n, 1)), angle)
    acc, _ = directions_of(q, FIELD, G)
    gyr = np.zeros((n, 3))
    gyr[:, 2] = w
    return t, gyr, acc, np.degrees(angle)


def _heading_err_deg(r, truth_deg, k=-1):
    e = _heading_deg(r.q_world_sensor[k]) - truth_deg[k]
    return abs((e + 180.0) % 360.0 - 180.0)


NO_BIAS = SplitParams(rest_bias=False, motion_bias=False)


def test_the_first_sample_is_not_integrated():
    """Constant 5 rad/s from the first sample: the heading after 1 s is 5 rad exactly; integrating
    the first sample over a nominal interval would put it 5 * 0.01 rad = 2.86 deg ahead."""
    t, gyr, acc, truth = _spin(lambda t: np.full_like(t, 5.0), t0=3.0)
    r = split_orientation(t, gyr, acc, None, FIELD, NO_BIAS)
    assert abs(_heading_deg(r.q_world_sensor[0])) < 1e-9
    assert _heading_err_deg(r, truth) < 1e-6


def test_a_non_finite_gyro_sample_is_bridged():
    """Constant 5 rad/s with one NaN gyro sample: the next sample is integrated with the last
    finite one over both intervals; nothing is lost (dropping the interval loses 2.86 deg)."""
    t, gyr, acc, truth = _spin(lambda t: np.full_like(t, 5.0))
    gyr[50] = np.nan
    r = split_orientation(t, gyr, acc, None, FIELD, NO_BIAS)
    assert _heading_err_deg(r, truth) < 1e-6
    gyr[50:53] = np.nan                              # three in a row
    assert _heading_err_deg(split_orientation(t, gyr, acc, None, FIELD, NO_BIAS), truth) < 1e-6


def test_a_time_gap_with_a_linear_rate_is_integrated_exactly():
    """Rate 10 t rad/s with 6 samples missing from the time stamps: the trapezoid over the gap
    is exact for a linear rate about a fixed axis."""
    t, gyr, acc, truth = _spin(lambda t: 10.0 * t)
    keep = np.ones(t.size, bool)
    keep[40:46] = False
    r = split_orientation(t[keep], gyr[keep], acc[keep], None, FIELD, NO_BIAS)
    assert _heading_err_deg(r, truth[keep]) < 1e-6


def test_a_known_bias_is_removed_by_the_trapezoid():
    """Rate 10 t rad/s about z plus a constant bias given as ``bias0_rad_s`` (not estimated):
    exact; without it the heading is off by the bias' z part over 1 s (0.02 rad = 1.15 deg)."""
    t, gyr, acc, truth = _spin(lambda t: 10.0 * t)
    b = np.array([0.0, 0.0, 0.02])
    r = split_orientation(t, gyr + b, acc, None, FIELD, NO_BIAS, bias0_rad_s=b)
    assert _heading_err_deg(r, truth) < 1e-6
    r0 = split_orientation(t, gyr + b, acc, None, FIELD, NO_BIAS)
    assert 1.1 < _heading_err_deg(r0, truth) < 1.2


def test_gyro_delay_is_undone():
    """Rate 10 t rad/s whose samples lag their stamps by 0.35 samples (3.5 ms): with
    ``gyro_delay_s`` = 3.5 ms the strapdown is exact (up to the last 3.5 ms, held); without, the
    heading trails by the rate error 10 * 3.5 ms integrated: 2.0 deg at 0.99 s."""
    d = 0.0035
    t, _, acc, truth = _spin(lambda t: 10.0 * t)
    gyr = np.zeros((t.size, 3))
    gyr[:, 2] = 10.0 * (t - d)                       # the sample stamped t is the rate at t - d
    r = split_orientation(t, gyr, acc, None, FIELD, NO_BIAS.with_(gyro_delay_s=d))
    assert _heading_err_deg(r, truth, k=-2) < 1e-6
    r0 = split_orientation(t, gyr, acc, None, FIELD, NO_BIAS)
    expected = np.degrees(10.0 * d * (t[-2] - t[0]))      # the lag's rate error 10 d, integrated
    assert abs(_heading_err_deg(r0, truth, k=-2) - expected) < 1e-3 * expected


def test_delay_corrected_interpolates_and_holds_the_end():
    from legtrack.imu.split import delay_corrected
    t = np.array([0.0, 1.0, 2.0, 4.0])
    g = np.column_stack([t * 2.0, np.ones(4), [0.0, 1.0, np.nan, 3.0]])
    out = delay_corrected(t, g, 0.5)
    np.testing.assert_allclose(out[:, 0], [1.0, 3.0, 5.0, 8.0])     # 2 (t + 0.5); the end held
    np.testing.assert_allclose(out[:, 1], 1.0)
    assert np.isnan(out[:3, 2]).all() and out[3, 2] == 3.0           # within two samples of the NaN
    np.testing.assert_array_equal(delay_corrected(t, g, 0.0), g)       # no lag: the samples
    tu = np.arange(50) * 0.01                                          # uniform: a quadratic exactly
    gq = np.column_stack([tu ** 2, -3.0 * tu ** 2 + tu, np.zeros(50)])
    out = delay_corrected(tu, gq, 0.0037)
    x = tu[:-2] + 0.0037
    np.testing.assert_allclose(out[1:-2, 0], x[1:] ** 2, atol=1e-12)
    np.testing.assert_allclose(out[1:-2, 1], -3.0 * x[1:] ** 2 + x[1:], atol=1e-12)


@pytest.mark.parametrize("name", ["gyro_trapezoid", "reference_from_field", "rest_bias"])
@pytest.mark.parametrize("value", [1, 0.0, "yes", None])
def test_bool_parameters_must_be_true_or_false(name, value):
    with pytest.raises(ValueError, match=f"SplitParams.{name} must be True or False"):
        SplitParams(**{name: value})


def test_number_parameters_reject_bools():
    with pytest.raises(ValueError, match="gyro_delay_s must be a number"):
        SplitParams(gyro_delay_s=True)
    with pytest.raises(ValueError, match="gyro_delay_s must be a number"):
        SplitParams(gyro_delay_s=-0.001)
