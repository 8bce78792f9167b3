"""Orientation of one IMU, any method: the split filter, the single-IMU EKF, the paper's gradient descent, Madgwick.

``estimate_orientation(time_s, gyr, acc, mag, field_world_uT, gravity_m_s2, method, params)``
returns ``q_world_sensor`` (N, 4) in the NED world frame for every method. The default,
``method="split"``, is :mod:`legtrack.imu.split` (inclination from the low-passed
acceleration, heading from the magnetometer with disturbance rejection, its own rest and
motion gyro bias). The other methods run after the causal gyro-bias
(:mod:`legtrack.imu.rest`) and magnetic-disturbance (:mod:`legtrack.imu.magnetic`) steps. The
EKF (``method="ekf"``) is the fusion package's single-IMU filter
(:func:`legtrack.fusion.orientation_ekf`: the one-segment ``[omega, b, q]`` block of the
paper's state with measurement equation 1, whose quaternion is the split filter's estimate or
the gradient-descent step); the gradient descent and Madgwick's filter are the imu package's. This module sits above both packages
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
from .imu.split import SplitParams, split_orientation
from .fusion.screening import directions_of

__all__ = ["METHODS", "DEFAULT_FIELD_NED_UT", "estimate_orientation", "estimate_field_ned", "ekf_available",
           "single_imu_ekf_params", "EKF_PRESET_RATE_HZ", "directions_of", "EKF_MEASUREMENTS"]

METHODS = ("split", "ekf", "gd", "madgwick")
#: What the single-IMU EKF's measurement 1 quaternion is: the split filter's estimate, or the paper's GD step.
EKF_MEASUREMENTS = ("split", "gd")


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


GYRO_BIAS_MODES = ("default", "rest", "none")

#: Magnetometer pre-gate of the split filter when ``mag_gate="default"`` (its own detector runs too).
SPLIT_MAG_GATE = None
#: Split filter preset (``docs/orientation.md``: chosen on BROAD's tuning half).
SPLIT_PRESET = SplitParams()


def _ekf_split_params(params, rate_hz):
    """The EKF preset for ``ekf_measurement="split"``: measurement 1's quaternion is the split
    filter's estimate (an absolute orientation, the kernel's TRIAD solver on
    :func:`directions_of`), never gated, with a fixed variance."""
    base = params if params is not None else single_imu_ekf_params(rate_hz)
    return base.with_(qnabla_mode="triad", acc_gate_m_s2=1e3, quat_nis_gate=float("inf"),
                      quat_var=((EKF_SPLIT_QUAT_VAR,) * 4,) * 2) if params is None else base


#: Variance of each component of the split filter's quaternion as the EKF's measurement 1.
EKF_SPLIT_QUAT_VAR = 1e-5


def estimate_orientation(time_s, gyr, acc, mag, field_world_uT, gravity_m_s2: float = GRAVITY_M_S2,
                         method: str = "split", params=None, *, gyro_bias: str = "default",
                         rest_params: RestParams | None = None,
                         mag_gate: MagGateParams | None | str = "default", ekf_measurement: str = "split",
                         split_params: SplitParams | None = None, return_split: bool = False):
    """Orientation of one IMU over a recording.

    Parameters
    ----------
    time_s : array_like, shape (N,)
        Sample times, s, strictly increasing.
    gyr, acc, mag : array_like, shape (N, 3)
        Gyroscope (rad/s), accelerometer (specific force, m/s^2), magnetometer (uT; all
        NaN for a sensor without one), sensor frame.
    field_world_uT : array_like, shape (3,)
        Earth field in the NED world frame (uT): its azimuth is the heading reference, its
        norm and dip the split filter's magnetic-disturbance reference.
    gravity_m_s2 : float
        Gravity magnitude.
    method : {"split", "ekf", "gd", "madgwick"}
        ``"split"`` (default): :func:`legtrack.imu.split.split_orientation` (inclination from the
        low-passed acceleration, heading from the magnetometer with disturbance rejection, rest
        and motion gyro bias). ``"ekf"``: the fusion package's single-IMU EKF. ``"gd"``: the
        paper's gradient descent. ``"madgwick"``: Madgwick's filter.
    params : optional
        ``SplitParams`` for ``"split"``, ``GradientDescentParams`` for ``"gd"``,
        ``MadgwickParams`` for ``"madgwick"``, the fusion package's parameter object for
        ``"ekf"``; ``None`` = that method's preset.
    gyro_bias : {"default", "rest", "none"}
        ``"rest"``: subtract the causal gyroscope bias estimated in the rest phases
        (:func:`legtrack.imu.rest.rest_gyro_bias`; zero until the first rest) before the method
        runs. ``"none"``: the gyroscope as measured. ``"default"``: ``"none"`` for the split
        filter and the EKF on the split measurement (the split filter estimates the bias
        itself, at rest and in motion, and the EKF is given the gyro with that bias removed),
        ``"rest"`` otherwise.
    rest_params : RestParams, optional
        Thresholds of the rest detector (``gyro_bias="rest"``).
    mag_gate : MagGateParams, None or "default"
        Magnetometer samples that cannot be the earth field ``field_world_uT`` (norm off by
        more than ``norm_tol``, ...) are dropped before the method runs
        (:mod:`legtrack.imu.magnetic`); ``None`` keeps every sample. ``"default"``:
        ``MagGateParams()`` for the GD-step EKF and Madgwick, :data:`SPLIT_MAG_GATE` for the
        split filter (and the EKF on it), ``None`` for the gradient descent.
    ekf_measurement : {"split", "gd"}
        Method ``"ekf"`` only: measurement 1's quaternion is the split filter's estimate
        (default) or the paper's gradient-descent step from the prior (eqs 9-11).
    split_params : SplitParams, optional
        The split filter's parameters when it feeds the EKF.
    return_split : bool
        Also return the :class:`~legtrack.imu.split.SplitResult` (``None`` when no split filter ran).

    Returns
    -------
    q_world_sensor : ndarray, shape (N, 4)
        (and the split result with ``return_split``).

    Raises
    ------
    UsageError
        Unknown method or parameters of the wrong type.
    """
    if method not in METHODS:
        raise UsageError(f"unknown orientation method {method!r}; expected one of {', '.join(METHODS)}")
    if ekf_measurement not in EKF_MEASUREMENTS:
        raise UsageError(f"unknown ekf_measurement {ekf_measurement!r}; expected one of {', '.join(EKF_MEASUREMENTS)}")
    if gyro_bias not in GYRO_BIAS_MODES:
        raise UsageError(f"unknown gyro_bias mode {gyro_bias!r}; expected one of {', '.join(GYRO_BIAS_MODES)}")
    uses_split = method == "split" or (method == "ekf" and ekf_measurement == "split")
    t = np.asarray(time_s, float)
    g = np.asarray(gyr, float)
    if g.shape != (t.shape[0], 3):
        raise ValueError(f"gyr must be ({t.shape[0]}, 3) like time_s; got {g.shape}")
    if mag is None:
        mag = np.full((t.shape[0], 3), np.nan)
    if gyro_bias == "default":
        gyro_bias = "none" if uses_split else "rest"
    if gyro_bias == "rest":
        bias, _ = rest_gyro_bias(t, g, acc, gravity_m_s2, rest_params)
        g = g - bias
    if isinstance(mag_gate, str):
        if mag_gate != "default":
            raise UsageError(f"mag_gate must be MagGateParams, None or 'default'; got {mag_gate!r}")
        mag_gate = SPLIT_MAG_GATE if uses_split else (None if method == "gd" else MagGateParams())
    if mag_gate is not None:
        mag, _ = gate_magnetometer(acc, mag, field_world_uT, gravity_m_s2, mag_gate)
    split = None
    if uses_split:
        sp = params if method == "split" else split_params
        if sp is not None and not isinstance(sp, SplitParams):
            raise UsageError(f"method 'split' takes SplitParams, got {type(sp).__name__}")
        split = split_orientation(t, g, acc, mag, field_world_uT, sp if sp is not None else SPLIT_PRESET)
    if method == "split":
        q = split.q_world_sensor
    elif method == "gd":
        if params is not None and not isinstance(params, GradientDescentParams):
            raise UsageError(f"method 'gd' takes GradientDescentParams, got {type(params).__name__}")
        q = gradient_descent_orientation(time_s, g, acc, mag, field_world_uT, params=params)
    elif method == "madgwick":
        if params is not None and not isinstance(params, MadgwickParams):
            raise UsageError(f"method 'madgwick' takes MadgwickParams, got {type(params).__name__}")
        q = madgwick_orientation(time_s, g, acc, mag, params=params, field_world_uT=field_world_uT)
    else:
        rate = 1.0 / float(np.median(np.diff(t))) if t.shape[0] > 1 else None
        acc_in, mag_in = np.asarray(acc, float), np.asarray(mag, float)
        if split is not None:
            params = _ekf_split_params(params, rate)
            acc_in, mag_in = directions_of(split.q_world_sensor, field_world_uT, gravity_m_s2)
            g = g - split.bias_rad_s
        elif params is None:
            params = single_imu_ekf_params(rate)
        q = np.asarray(orientation_ekf(t, np.asarray(g, float), acc_in, mag_in, np.asarray(field_world_uT, float),
                                       float(gravity_m_s2), params))
    return (q, split) if return_split else q
