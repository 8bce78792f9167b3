"""estimate_orientation, the NED->ENU rotation, BROAD's error metrics, the `orientation` CLI."""
import numpy as np
import pytest

from legtrack.cli.main import main
from legtrack.errors import UsageError
from legtrack.imu import (DEFAULT_FIELD_NED_UT, Q_ENU_NED, estimate_field_ned, ned_to_enu,
                          orientation_errors_rad, orientation_rmse_deg)
from legtrack.orientation import ekf_available, estimate_orientation
from legtrack.io.csvio import read_numeric_csv
from legtrack.io.model import ImuRecording
from legtrack.io.session_io import write_imu_csv
from legtrack.rotations import quat_conj, quat_from_axis_angle, quat_mul, quat_rotate, quat_to_matrix

G = 9.81


def test_q_enu_ned_maps_north_east_down_to_enu_axes():
    # NED x (north) is ENU y, NED y (east) is ENU x, NED z (down) is ENU -z
    np.testing.assert_allclose(quat_rotate(Q_ENU_NED, [1, 0, 0]), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(quat_rotate(Q_ENU_NED, [0, 1, 0]), [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(quat_rotate(Q_ENU_NED, [0, 0, 1]), [0, 0, -1], atol=1e-15)
    assert np.isclose(np.linalg.det(quat_to_matrix(Q_ENU_NED)), 1.0)
    # a sensor x axis pointing north: in ENU it points along +y
    q_ned = quat_from_axis_angle([0, 0, 1], 0.0)
    np.testing.assert_allclose(quat_rotate(ned_to_enu(q_ned), [1, 0, 0]), [0, 1, 0], atol=1e-15)


def test_metrics_hand_computed_cases():
    q_ref = quat_from_axis_angle([0.3, -0.2, 0.9], 1.2)
    # pure 10 deg heading offset (about the earth vertical, applied on the earth side)
    q_est = quat_mul(quat_from_axis_angle([0, 0, 1], np.radians(10)), q_ref)
    tot, hea, inc = (np.degrees(v) for v in orientation_errors_rad(q_est[None], q_ref[None]))
    np.testing.assert_allclose([tot[0], hea[0], inc[0]], [10, 10, 0], atol=1e-6)
    # pure 7 deg inclination error (horizontal axis)
    q_est = quat_mul(quat_from_axis_angle([1, 1, 0], np.radians(7)), q_ref)
    tot, hea, inc = (np.degrees(v) for v in orientation_errors_rad(q_est[None], q_ref[None]))
    np.testing.assert_allclose([tot[0], hea[0], inc[0]], [7, 0, 7], atol=1e-6)
    # RMSE over a mask, NaN reference skipped: errors 10 and 20 deg heading -> sqrt(250)
    q_ref2 = np.tile(q_ref, (4, 1))
    q_est2 = np.array([quat_mul(quat_from_axis_angle([0, 0, 1], np.radians(a)), q_ref) for a in (10, 20, 30, 40)])
    q_ref2[1] = np.nan
    r = orientation_rmse_deg(q_est2, q_ref2, mask=[True, True, True, False])
    assert r["n_samples"] == 2
    assert np.isclose(r["heading_rmse_deg"], np.sqrt((10 ** 2 + 30 ** 2) / 2))
    assert np.isclose(r["inclination_rmse_deg"], 0.0, atol=1e-6)
    # sign of either quaternion does not matter
    r2 = orientation_rmse_deg(-q_est2, q_ref2, mask=[True, True, True, False])
    assert np.isclose(r2["total_rmse_deg"], r["total_rmse_deg"])


def test_estimate_field_ned_recovers_dip():
    q = quat_from_axis_angle([0.4, 1.0, 0.2], 0.9)
    field = np.array([18.0, 0.0, 45.0])
    acc = quat_rotate(quat_conj(q), [0, 0, -G])
    # a heading (rotation about the vertical) does not change the estimate
    mag = quat_rotate(quat_conj(q), quat_rotate(quat_from_axis_angle([0, 0, 1], 1.0), field))
    np.testing.assert_allclose(estimate_field_ned(acc, mag), field, atol=1e-9)
    np.testing.assert_allclose(estimate_field_ned(acc, np.full(3, np.nan)), DEFAULT_FIELD_NED_UT)


def _session_like_recording(n=1500, rate=100.0, mag=True):
    t = np.arange(n) / rate
    w = np.zeros((n, 3))
    w[200:, 2] = 0.8 * np.sin(0.5 * t[200:])      # rest first (field estimate), then turning
    w[200:, 0] = 0.3
    from legtrack.imu import integrate_gyro
    q0 = quat_from_axis_angle([1, 0, 0], 0.2)
    q = integrate_gyro(q0, t, w)
    qc = quat_conj(q)
    acc = quat_rotate(qc, np.tile([0, 0, -G], (n, 1)))
    m = quat_rotate(qc, np.tile(DEFAULT_FIELD_NED_UT * [1.1, 0, 0.95], (n, 1))) if mag else np.full((n, 3), np.nan)
    return ImuRecording(t, w, acc, m), q


def test_estimate_orientation_dispatch_and_errors():
    rec, q_true = _session_like_recording()
    for method in ("gd", "madgwick"):
        q = estimate_orientation(rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT,
                                 DEFAULT_FIELD_NED_UT * [1.1, 0, 0.95], G, method=method)
        assert q.shape == (len(rec), 4)
        tot = np.degrees(orientation_errors_rad(q, q_true)[0])
        assert np.max(tot) < 5.0, method
    with pytest.raises(UsageError, match="unknown orientation method"):
        estimate_orientation(rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT, DEFAULT_FIELD_NED_UT, G, "kalman")
    from legtrack.imu import MadgwickParams
    with pytest.raises(UsageError, match="GradientDescentParams"):
        estimate_orientation(rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT, DEFAULT_FIELD_NED_UT, G, "gd",
                             MadgwickParams())
    if not ekf_available():
        with pytest.raises(UsageError, match="orientation_ekf"):
            estimate_orientation(rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT, DEFAULT_FIELD_NED_UT, G)
    else:
        q = estimate_orientation(rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT,
                                 DEFAULT_FIELD_NED_UT * [1.1, 0, 0.95], G, method="ekf")
        assert np.max(np.degrees(orientation_errors_rad(q, q_true)[0])) < 5.0


@pytest.mark.parametrize("frame", ["ned", "enu"])
def test_cli_writes_orientation(tmp_path, capsys, frame):
    rec, q_true = _session_like_recording()
    src = tmp_path / "thigh.csv"
    write_imu_csv(src, rec)
    out = tmp_path / "q.csv"
    code = main(["orientation", str(src), "--out", str(out), "--method", "madgwick", "--frame", frame])
    assert code == 0
    err = capsys.readouterr().err
    assert "dip" in err   # the field's dip was estimated from the resting start
    a = read_numeric_csv(out, ("time_s", "qw", "qx", "qy", "qz"))
    np.testing.assert_allclose(a[:, 0], rec.time_s, atol=1e-9)
    ref = q_true if frame == "ned" else ned_to_enu(q_true)
    tot = np.degrees(orientation_errors_rad(a[:, 1:], ref)[0])
    assert np.max(tot) < 3.0 and np.all(a[:, 1] >= 0)


def test_cli_clean_errors(tmp_path, capsys):
    rec, _ = _session_like_recording(n=300, mag=False)
    src = tmp_path / "imu.csv"
    write_imu_csv(src, rec)
    assert main(["orientation", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "o.csv"),
                 "--method", "gd"]) == 2
    assert "missing.csv" in capsys.readouterr().err
    assert main(["orientation", str(src), "--out", str(tmp_path / "o.csv"), "--method", "gd",
                 "--beta", "0.1"]) == 2
    assert "--beta applies" in capsys.readouterr().err
    assert main(["orientation", str(src), "--out", str(tmp_path / "o.csv"), "--method", "gd",
                 "--alpha", "-1"]) == 2
    assert "alpha" in capsys.readouterr().err
    assert main(["orientation", str(src), "--out", str(tmp_path / "o.csv"), "--method", "gd",
                 "--field-uT", "0", "0", "0"]) == 2
    assert main(["orientation", str(src), "--out", str(tmp_path / "o.csv"), "--method", "gd",
                 "--mag-norm-tol", "-1"]) == 2
    # no magnetometer: runs, says heading is not observed
    assert main(["orientation", str(src), "--out", str(tmp_path / "o.csv"), "--method", "gd"]) == 0
    assert "no magnetometer" in capsys.readouterr().err
    assert (tmp_path / "o.csv").is_file()


@pytest.mark.parametrize("method", ["gd", "madgwick", "ekf"])
def test_without_magnetometer_argument(method):
    if method == "ekf" and not ekf_available():
        pytest.skip("legtrack.fusion.orientation_ekf not in this build")
    t = np.arange(300) / 100.0
    q_true = quat_from_axis_angle([1.0, 0.5, 0.0], 0.3)
    acc = np.tile(quat_rotate(quat_conj(q_true), [0, 0, -G]), (t.size, 1))
    q = estimate_orientation(t, np.zeros((t.size, 3)), acc, None, DEFAULT_FIELD_NED_UT, G, method)
    np.testing.assert_allclose(quat_rotate(quat_conj(q[-1]), [0, 0, -G]), acc[-1], atol=0.05)


def test_single_imu_ekf_preset_scales_with_rate():
    if not ekf_available():
        pytest.skip("legtrack.fusion not in this build")
    from legtrack.orientation import EKF_PRESET_RATE_HZ, single_imu_ekf_params
    p0 = single_imu_ekf_params()
    p100 = single_imu_ekf_params(100.0)
    assert p0.quat_var[0][0] == pytest.approx(1e-3)
    assert p100.quat_var[0][0] == pytest.approx(1e-3 * (EKF_PRESET_RATE_HZ / 100.0) ** 3)
    assert single_imu_ekf_params(EKF_PRESET_RATE_HZ).quat_var == p0.quat_var
    assert p0.gd_alpha > 1 and p0.acc_gate_m_s2 > 100      # the paper's alpha > 1; eq-14 gate off
    with pytest.raises(ValueError):
        single_imu_ekf_params(0.0)


def test_cli_ekf(tmp_path):
    if not ekf_available():
        pytest.skip("legtrack.fusion not in this build")
    rec, q_true = _session_like_recording()
    src = tmp_path / "imu.csv"
    write_imu_csv(src, rec)
    out = tmp_path / "q.csv"
    assert main(["orientation", str(src), "--out", str(out), "--method", "ekf"]) == 0
    a = read_numeric_csv(out, ("time_s", "qw", "qx", "qy", "qz"))
    assert np.max(np.degrees(orientation_errors_rad(a[:, 1:], q_true)[0])) < 5.0


def test_cli_split_is_the_default_and_reports(tmp_path, capsys):
    rec, q_true = _session_like_recording()
    src = tmp_path / "imu.csv"
    write_imu_csv(src, rec)
    out, rep = tmp_path / "q.csv", tmp_path / "report.csv"
    assert main(["orientation", str(src), "--out", str(out), "--report", str(rep)]) == 0   # method split
    a = read_numeric_csv(out, ("time_s", "qw", "qx", "qy", "qz"))
    assert np.max(np.degrees(orientation_errors_rad(a[:, 1:], q_true)[0])) < 5.0
    r = read_numeric_csv(rep, ("time_s", "bias_x_rad_s", "bias_y_rad_s", "bias_z_rad_s", "rest", "mag_disturbed"))
    assert r.shape == (len(rec), 6) and set(np.unique(r[:, 4])) <= {0.0, 1.0}
    assert "gyro bias" in capsys.readouterr().err
    assert main(["orientation", str(src), "--out", str(out), "--method", "gd", "--report", str(rep)]) == 2


def _spin_up(rate=100.0, alpha=10.0, n=101):
    """A resting-upright sensor spun up about the vertical, rate ``alpha t``: times, true
    orientation and specific force (no magnetometer)."""
    t = np.arange(n) / rate
    q_true = quat_from_axis_angle(np.tile([0.0, 0.0, 1.0], (n, 1)), 0.5 * alpha * t ** 2)
    acc = quat_rotate(quat_conj(q_true), np.tile([0, 0, -G], (n, 1)))
    return t, q_true, acc


@pytest.mark.parametrize("method", ["split", "ekf"])
def test_cli_gyro_delay(tmp_path, capsys, method):
    """Gyro samples of the spin-up that lag their stamps by 3.5 ms: ``--gyro-delay-s 0.0035``
    moves them onto their stamps for either method (exact up to the last 3.5 ms, where the last
    sample is held); without it the heading trails by 10 rad/s^2 * 3.5 ms * t, 1.99 deg at 0.99 s."""
    if method == "ekf" and not ekf_available():
        pytest.skip("legtrack.fusion not in this build")
    t, q_true, acc = _spin_up()
    gyr = np.zeros((t.size, 3))
    gyr[:, 2] = 10.0 * (t - 0.0035)
    src = tmp_path / "imu.csv"
    write_imu_csv(src, ImuRecording(t, gyr, acc, np.full((t.size, 3), np.nan)))
    errs = {}
    for d in ("0", "0.0035"):
        out = tmp_path / f"q_{d}.csv"
        assert main(["orientation", str(src), "--out", str(out), "--method", method, "--gyro-delay-s", d]) == 0
        a = read_numeric_csv(out, ("time_s", "qw", "qx", "qy", "qz"))
        errs[d] = np.degrees(orientation_errors_rad(a[-2:-1, 1:], q_true[-2:-1])[0][0])
    assert errs["0.0035"] < 1e-3 and 1.95 < errs["0"] < 2.02, errs
    assert main(["orientation", str(src), "--out", str(tmp_path / "o.csv"), "--gyro-delay-s", "-1"]) == 2
    assert "--gyro-delay-s must be" in capsys.readouterr().err


def test_cli_gyro_samples_interval_reaches_the_ekf_through_the_split_filter(tmp_path):
    """``--method ekf --gyro-samples interval`` on interval-mean samples of the spin-up: the split
    filter feeding the EKF integrates them exactly and the EKF follows it (0.04 deg left by its
    own propagation, which takes the samples as instantaneous); read as instantaneous rates both
    trail by half a sample, 2.9 deg."""
    if not ekf_available():
        pytest.skip("legtrack.fusion not in this build")
    t, q_true, acc = _spin_up()
    angle = 5.0 * t ** 2
    gyr = np.zeros((t.size, 3))
    gyr[1:, 2] = np.diff(angle) * 100.0
    src = tmp_path / "imu.csv"
    write_imu_csv(src, ImuRecording(t, gyr, acc, np.full((t.size, 3), np.nan)))
    errs = {}
    for how in ("interval", "instant"):
        out = tmp_path / f"q_{how}.csv"
        assert main(["orientation", str(src), "--out", str(out), "--method", "ekf", "--gyro-samples", how]) == 0
        a = read_numeric_csv(out, ("time_s", "qw", "qx", "qy", "qz"))
        errs[how] = np.degrees(orientation_errors_rad(a[-1:, 1:], q_true[-1:])[0][0])
    assert errs["interval"] < 0.1 and 2.5 < errs["instant"] < 3.2, errs


def test_cli_gyro_samples_interval(tmp_path, capsys):
    """A sensor spun up about the vertical (rate 10 t rad/s, no magnetometer) whose gyro samples
    are the mean rate over the interval ending at each time stamp, as many IMUs output:
    ``--gyro-samples interval`` integrates them exactly; read as instantaneous rates (the
    default) the heading lags half a sample, |omega| dt / 2 = 2.9 deg at the end."""
    rate, alpha = 100.0, 10.0
    t = np.arange(101) / rate
    angle = 0.5 * alpha * t ** 2
    gyr = np.zeros((t.size, 3))
    gyr[1:, 2] = np.diff(angle) * rate
    q_true = quat_from_axis_angle(np.tile([0.0, 0.0, 1.0], (t.size, 1)), angle)
    acc = quat_rotate(quat_conj(q_true), np.tile([0, 0, -G], (t.size, 1)))
    src = tmp_path / "imu.csv"
    write_imu_csv(src, ImuRecording(t, gyr, acc, np.full((t.size, 3), np.nan)))
    errs = {}
    for how in ("interval", "instant"):
        out = tmp_path / f"q_{how}.csv"
        assert main(["orientation", str(src), "--out", str(out), "--gyro-samples", how]) == 0
        a = read_numeric_csv(out, ("time_s", "qw", "qx", "qy", "qz"))
        errs[how] = np.degrees(orientation_errors_rad(a[-1:, 1:], q_true[-1:])[0][0])
    assert errs["interval"] < 0.01 and 2.5 < errs["instant"] < 3.2, errs
    assert main(["orientation", str(src), "--out", str(tmp_path / "o.csv"), "--method", "gd",
                 "--gyro-samples", "interval"]) == 2
    assert "--gyro-samples applies" in capsys.readouterr().err
