"""Orientation of one IMU, any method: the single-IMU EKF, the paper's gradient descent, Madgwick.

``estimate_orientation(time_s, gyr, acc, mag, field_world_uT, gravity_m_s2, method, params)``
returns ``q_world_sensor`` (N, 4) in the NED world frame for every method, after the causal
gyro-bias (:mod:`legtrack.imu.rest`) and magnetic-disturbance (:mod:`legtrack.imu.magnetic`)
steps. The EKF (``method="ekf"``) is the fusion package's single-IMU filter
(:func:`legtrack.fusion.orientation_ekf`: the one-segment ``[omega, b, q]`` block of the
paper's state with measurement equation 1, the gradient-descent quaternion); the gradient
descent and Madgwick's filter are the imu package's. This module sits above both packages
(``docs/architecture.md``), beside :mod:`legtrack.pipeline`.
"""
from __future__ import annotations

import numpy as np

from .constants import GRAVITY_M_S2
from .errors import UsageError
from .fusion import orientation_ekf
from .fusion.params import FusionParams
from .imu.gradient_descent import GradientDescentParams, gradient_descent_orientation
from .imu.madgwick import MadgwickParams, madgwick_orientation
from .imu.magnetic import DEFAULT_FIELD_NED_UT, MagGateParams, estimate_field_ned, gate_magnetometer
from .imu.rest import RestParams, rest_gyro_bias

__all__ = ["METHODS", "DEFAULT_FIELD_NED_UT", "estimate_orientation", "estimate_field_ned", "ekf_available",
           "single_imu_ekf_params", "EKF_PRESET_RATE_HZ"]

METHODS = ("ekf", "gd", "madgwick")


#: Sample rate the single-IMU EKF preset was tuned at (BROAD), Hz.
EKF_PRESET_RATE_HZ = 2000.0 / 7.0


def single_imu_ekf_params(sample_rate_hz: float | None = None):
    """The single-IMU EKF preset tuned on BROAD's tuning half (``docs/orientation.md``).

    Every field that the single-IMU filter reads is pinned here (so a change of the fusion
    package's defaults does not silently change this preset). The tuned ones: the gradient
    step is ``alpha = 1.1`` with a rate floor of 20 rad/s (so ``mu = 11 dt``: a constant step,
    as in Madgwick's filter, rather than one proportional to the rate), the quaternion
    measurement variance ``1e-3`` per component at 285.7 Hz, both measurement-1 gates off
    (the paper's eq 14 acceleration gate and the NIS gate: each made BROAD worse), the rate
    PSD 50 rad^2/s^3 and the bias PSD 1e-9 rad^2/s^3 (the rest-bias preprocessing leaves
    little bias to track). The others are the fusion defaults at the time of tuning (bias
    tau 1000 s, gyro variance 3e-5 (rad/s)^2, quaternion PSD 1e-6 1/s, ...), except the
    initial quaternion variance, 1e-4 (about 1 deg: the static start's acc/mag solution), so
    that the first gradient steps (``mu = 11 dt``) do not jump the estimate by ``mu``.

    Parameters
    ----------
    sample_rate_hz : float, optional
        The IMU's rate. The quaternion variance is scaled as ``1e-3 (285.7 / rate)^3`` so
        that the Kalman gain on the fixed-length gradient step, hence the correction per
        second, does not depend on the rate: the prior's quaternion variance grows per step
        as ``rate_psd dt^3`` (the rate random walk integrated into the attitude), and the
        steady gain is about ``sqrt(Q_step / R)``. On BROAD resampled to 100 Hz this took the
        tuning-half mean from 5.0 (unscaled) to 2.4 deg. ``None``: 285.7 Hz.

    Returns
    -------
    legtrack.fusion.params.FusionParams
    """
    scale = 1.0
    if sample_rate_hz is not None:
        if not (np.isfinite(sample_rate_hz) and sample_rate_hz > 0):
            raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
        scale = (EKF_PRESET_RATE_HZ / float(sample_rate_hz)) ** 3
    qv = 1e-3 * scale
    return FusionParams().with_(
        rate_psd_rad2_s3=50.0, bias_psd_rad2_s3=1e-9, bias_tau_s=1000.0, quat_psd_1_s=1e-6,
        gyr_var_rad2_s2=((3e-5,) * 3,) * 2, quat_var=((qv,) * 4,) * 2,
        acc_gate_m_s2=1e3, quat_nis_gate=float("inf"), gd_alpha=1.1, qnabla_mode="gd_step",
        gd_min_rate_rad_s=20.0, init_rate_var_rad2_s2=1e-2, init_bias_var_rad2_s2=4e-4, init_quat_var=1e-4)


def ekf_available() -> bool:
    """Whether ``method="ekf"`` can run: always (the fusion package is part of legtrack)."""
    return True


GYRO_BIAS_MODES = ("rest", "none")


def estimate_orientation(time_s, gyr, acc, mag, field_world_uT, gravity_m_s2: float = GRAVITY_M_S2,
                         method: str = "ekf", params=None, *, gyro_bias: str = "rest",
                         rest_params: RestParams | None = None,
                         mag_gate: MagGateParams | None | str = "default") -> np.ndarray:
    """Orientation of one IMU over a recording.

    Parameters
    ----------
    time_s : array_like, shape (N,)
        Sample times, s, strictly increasing.
    gyr, acc, mag : array_like, shape (N, 3)
        Gyroscope (rad/s), accelerometer (specific force, m/s^2), magnetometer (uT; all
        NaN for a sensor without one), sensor frame.
    field_world_uT : array_like, shape (3,)
        Earth field in the NED world frame (uT); its direction is used (the EKF may use
        the magnitude too).
    gravity_m_s2 : float
        Gravity magnitude (the EKF's acceleration gate, paper eq 14).
    method : {"ekf", "gd", "madgwick"}
    params : optional
        ``GradientDescentParams`` for ``"gd"``, ``MadgwickParams`` for ``"madgwick"``, the
        fusion package's parameter object for ``"ekf"``; ``None`` = that method's defaults
        (for the EKF: :func:`single_imu_ekf_params`, the preset tuned on BROAD).
    gyro_bias : {"rest", "none"}
        ``"rest"`` (default): subtract the causal gyroscope bias estimated in the rest phases
        (:func:`legtrack.imu.rest.rest_gyro_bias`; zero until the first rest) before any
        method runs. ``"none"``: use the gyroscope as measured.
    rest_params : RestParams, optional
        Thresholds of the rest detector.
    mag_gate : MagGateParams, None or "default"
        Magnetometer samples that cannot be the earth field ``field_world_uT`` (norm off by
        more than ``norm_tol``, ...) are dropped before the method runs
        (:mod:`legtrack.imu.magnetic`); ``None`` keeps every sample. ``"default"``:
        ``MagGateParams()`` for the EKF and Madgwick, ``None`` for the gradient descent (which
        does not integrate the gyro, so without a magnetometer its heading freezes).

    Returns
    -------
    q_world_sensor : ndarray, shape (N, 4)

    Raises
    ------
    UsageError
        Unknown method or parameters of the wrong type.
    """
    if method not in METHODS:
        raise UsageError(f"unknown orientation method {method!r}; expected one of {', '.join(METHODS)}")
    if mag is None:
        mag = np.full((np.asarray(time_s).shape[0], 3), np.nan)
    if gyro_bias not in GYRO_BIAS_MODES:
        raise UsageError(f"unknown gyro_bias mode {gyro_bias!r}; expected one of {', '.join(GYRO_BIAS_MODES)}")
    if gyro_bias == "rest":
        t = np.asarray(time_s, float)
        g = np.asarray(gyr, float)
        if g.shape != (t.shape[0], 3):
            raise ValueError(f"gyr must be ({t.shape[0]}, 3) like time_s; got {g.shape}")
        bias, _ = rest_gyro_bias(t, g, acc, gravity_m_s2, rest_params)
        gyr = g - bias
    if isinstance(mag_gate, str):
        if mag_gate != "default":
            raise UsageError(f"mag_gate must be MagGateParams, None or 'default'; got {mag_gate!r}")
        mag_gate = None if method == "gd" else MagGateParams()
    if mag_gate is not None:
        mag, _ = gate_magnetometer(acc, mag, field_world_uT, gravity_m_s2, mag_gate)
    if method == "gd":
        if params is not None and not isinstance(params, GradientDescentParams):
            raise UsageError(f"method 'gd' takes GradientDescentParams, got {type(params).__name__}")
        return gradient_descent_orientation(time_s, gyr, acc, mag, field_world_uT, params=params)
    if method == "madgwick":
        if params is not None and not isinstance(params, MadgwickParams):
            raise UsageError(f"method 'madgwick' takes MadgwickParams, got {type(params).__name__}")
        return madgwick_orientation(time_s, gyr, acc, mag, params=params, field_world_uT=field_world_uT)
    if params is None:
        t = np.asarray(time_s, float)
        rate = 1.0 / float(np.median(np.diff(t))) if t.shape[0] > 1 else None
        params = single_imu_ekf_params(rate)
    return np.asarray(orientation_ekf(np.asarray(time_s, float), np.asarray(gyr, float), np.asarray(acc, float),
                                      np.asarray(mag, float), np.asarray(field_world_uT, float), float(gravity_m_s2),
                                      params))
