r"""Split orientation filter: inclination from low-passed acceleration, heading from the magnetometer.

The structure of VQF (Laidig & Seel 2023, *Information Fusion* 91:187, "VQF: highly
accurate IMU orientation estimation with bias estimation and magnetic disturbance
rejection"), written in this package's conventions (``q_world_sensor``, NED world, the
accelerometer reads "up" ``[0, 0, -1]`` at rest, the earth field's horizontal part along
the reference azimuth) with a known earth field as the disturbance reference. Per sample:

1. **Strapdown**: ``q_gyr <- q_gyr (x) exp((omega - b) dt / 2)`` (the bias-corrected gyro
   integrated into an almost inertial frame; ``omega`` the mean of the interval's two samples,
   ``gyro_trapezoid``, the interval running from the last finite sample; the samples first
   moved onto their time stamps when they lag them, ``gyro_delay_s``).
2. **Inclination (6D)**: the specific force is rotated into that frame, ``a_I = R(q_gyr) a``,
   and low-passed there (second-order Butterworth, time constant ``tau_acc_s``): accelerations
   of a body that does not travel far average out, gravity does not. The low-passed
   direction, rotated by the inclination correction ``q_acc``, is turned onto "up" by the
   smallest rotation, which is applied to ``q_acc``. ``q_6D = q_acc (x) q_gyr``.
3. **Heading (9D)**: the magnetometer in the 6D frame, ``m_E = R(q_6D) m``, gives the
   heading error ``atan2(F_y, F_x) - atan2(m_y, m_x) - delta``; the heading offset ``delta``
   follows it with the first-order gain of ``tau_mag_s`` (``1/n`` for the first samples, so
   that the start converges at once; with the reference from the given field, samples judged
   disturbed after the field was first trusted do not count there). ``q_9D = [cos delta/2, 0, 0, sin delta/2] (x) q_6D``:
   the magnetometer never tilts the estimate.
4. **Magnetic disturbance** (``mag_rejection``): the norm and dip of ``m_E`` (low-passed with
   ``mag_current_tau_s``) are compared with a reference, which starts as the given earth
   field (``field_world_uT``: norm and dip; ``reference_from_field``) and follows the
   undisturbed field slowly (``mag_ref_tau_s``). Off by more than ``mag_norm_tol`` or
   ``mag_dip_tol_rad``: disturbed. While disturbed the heading offset is not corrected (the
   gyro and its estimated bias carry the heading; with ``heading_rate_tau_s`` also the drift
   of the heading offset measured before the disturbance), for at most
   ``mag_max_rejection_s``; past that the gain is divided by ``mag_rejection_factor`` (the
   rejection "timeout": a lasting change of the field is followed, slowly). A field that
   stays steady, while the sensor turns, for ``mag_new_time_s`` becomes the new reference.
   The field must be undisturbed for ``mag_min_undisturbed_s`` before the heading is
   corrected again.
5. **Gyro bias**: a three-state Kalman filter. At rest (low-passed gyro and accelerometer
   steady within ``rest_gyr_th_rad_s`` / ``rest_acc_th_m_s2`` for ``rest_min_s``) the
   measurement is the low-passed rate; in motion it is the inclination correction's rate
   (the horizontal, earth-frame part of the bias, through the same low-pass as the
   acceleration); the bias' vertical part is observable at rest only (or over long
   times, through the slow forgetting of ``bias_vertical_forgetting``).

Any sample rate: the filter coefficients are computed from the median sample interval,
the strapdown uses every interval. Non-finite gyro samples are bridged by the strapdown; non-finite
accelerometer or magnetometer samples skip their step. NumPy-free numba kernel
(:func:`_split_kernel`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from .._jit import inner
from ..constants import EARTH_FIELD_NED_UT

__all__ = ["SplitParams", "SplitResult", "delay_corrected", "split_orientation"]

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class SplitParams:
    """Parameters of the split filter (defaults: VQF's, Laidig & Seel 2023, unless stated).

    ``SplitParams.vqf()`` gives VQF's defaults exactly (the reference taken from the data,
    ``tau_mag_s`` 9 s, rests of 1.5 s within 2 deg/s, a 10 % norm tolerance, the strapdown with the
    rate at the end of each interval); with it the filter reproduces ``vqf.VQF`` (tested to 0.02 deg on BROAD).

    Attributes
    ----------
    tau_acc_s : float
        Time constant of the acceleration low-pass in the almost inertial frame, s. Default 3.
    tau_mag_s : float
        Time constant of the heading correction, s. Default 18 (VQF: 9): the best of 4.5-45 s
        on BROAD's tuning half (``docs/orientation.md``).
    motion_bias, rest_bias : bool
        Gyro-bias estimation in motion (from the inclination correction) and at rest.
    mag_rejection : bool
        Magnetic disturbance detection and rejection (step 4).
    bias_sigma_init_rad_s : float
        Initial bias standard deviation, rad/s. Default 0.5 deg/s.
    bias_forgetting_time_s : float
        Time in which the bias variance grows back by (0.1 deg/s)^2, s. Default 100.
    bias_clip_rad_s : float
        Largest bias (and bias-measurement error) accepted, rad/s. Default 2 deg/s.
    bias_sigma_motion_rad_s : float
        Steady bias standard deviation in motion, rad/s. Default 0.1 deg/s.
    bias_vertical_forgetting : float
        Factor on the motion bias measurement's information for the vertical axis. 1e-4.
    bias_sigma_rest_rad_s : float
        Steady bias standard deviation at rest, rad/s. Default 0.03 deg/s.
    rest_min_s : float
        Minimum duration of a rest, s. Default 0.75 (VQF: 1.5).
    rest_filter_tau_s : float
        Low-pass time constant of the rest detector, s. Default 0.5.
    rest_gyr_th_rad_s : float
        Rest: largest deviation of the rate from its low-pass, rad/s. Default 3 deg/s (VQF: 2;
        an MTx-class gyro, 0.1 deg/s/sqrt(Hz) at 100 Hz, exceeds 2 deg/s in some sample of
        almost every second at rest, so that no rest of 1.5 s was ever found on simulated
        sessions; 3 deg/s with 0.75 s took the simulated tuning family's mean orientation
        error from 3.1 to 2.0 deg and left BROAD's tuning half unchanged, docs/orientation.md).
    rest_acc_th_m_s2 : float
        Rest: largest deviation of the specific force from its low-pass, m/s^2. Default 0.5.
    mag_current_tau_s : float
        Low-pass of the field's norm and dip before the disturbance test, s. Default 0.05.
    mag_ref_tau_s : float
        Time constant with which the reference follows the undisturbed field, s. Default 20.
    mag_norm_tol : float
        Largest relative deviation of the norm from the reference. Default 0.05 (VQF: 0.1, a
        documented option). The choice rests on the simulator's model of steel objects, which
        turn the field by 25-33 deg while changing its norm by only 6-7 %: 0.05 took the
        simulated tuning family's mean knee / ankle error from 0.87 / 1.25 to 0.83 / 1.16 cm.
        BROAD does not support it: its tuning half is level (1.693 deg against 1.699 with 0.1)
        and the attached 3 cm magnet (trial 34) costs 1.15 deg (docs/orientation.md).
    mag_dip_tol_rad : float
        Largest deviation of the dip from the reference, rad. Default 10 deg.
    mag_new_time_s : float
        A steady field seen for this long while turning becomes the reference, s. Default 20;
        ``inf``: never.
    mag_new_first_time_s : float
        The same, before any reference exists, s. Default 5.
    mag_new_min_gyr_rad_s : float
        Turning counts for the new-field time above this rate, rad/s. Default 20 deg/s.
    mag_min_undisturbed_s : float
        Undisturbed time before the heading is corrected again, s. Default 0.5.
    mag_max_rejection_s : float
        Longest rejection, s (then the gain is reduced instead). Default 60.
    mag_rejection_factor : float
        Gain divisor past the rejection time; rejection time recovers this much faster.
        Default 2.
    reference_from_field : bool
        Start the disturbance reference from ``field_world_uT`` (norm and dip). Default True
        (legtrack's choice: the session gives the earth field; VQF waits for a steady field).
    heading_rate_tau_s : float
        Drift rate of the heading offset, low-passed with this time constant while the field
        is trusted, carried on through a disturbance, s. Default 0 (off).
    gyro_trapezoid : bool
        Strapdown with the mean of the interval's two gyro samples (the trapezoidal rule; the
        session format's samples are instantaneous rates). Default True. The rule is exact for a
        rate that changes linearly about a fixed axis; a turning axis leaves the coning term
        ``dt^2 / 12 omega_{k-1} x omega_k`` (second order in the step). The first finite sample
        is not integrated (no interval ends there); a non-finite sample is bridged: the next
        finite one is integrated with the last over the whole span. ``False``: VQF's rule, each
        interval integrated with the rate at its end; on instantaneous samples that acts as an
        advance of the gyro by half a sample (``|omega| dt / 2`` ahead of the truth: 2.9 deg at
        10 rad/s and 100 Hz), right only for samples that are the mean rate over the interval
        ending at their time stamp.
    gyro_delay_s : float
        Time by which the gyro samples lag their time stamps, s: a sample stamped ``t`` is the
        rate at ``t - gyro_delay_s``. Default 0. The rates at the stamps are interpolated
        from the later samples before the strapdown (:func:`delay_corrected`: cubic, exact for
        a rate linear in time; the last ``gyro_delay_s`` holds the last sample; a non-finite
        sample makes the rates within two samples of it non-finite). The filter then looks ``gyro_delay_s``
        ahead: online it answers that much later. BROAD's gyro lags its optical reference by
        1.125 samples (3.9 ms at 285.7 Hz) in 14 of 15 trials; ``bench/broad.py`` chooses
        1 sample on its tuning half.
    """

    tau_acc_s: float = 3.0
    tau_mag_s: float = 18.0
    motion_bias: bool = True
    rest_bias: bool = True
    mag_rejection: bool = True
    bias_sigma_init_rad_s: float = 0.5 * _DEG
    bias_forgetting_time_s: float = 100.0
    bias_clip_rad_s: float = 2.0 * _DEG
    bias_sigma_motion_rad_s: float = 0.1 * _DEG
    bias_vertical_forgetting: float = 1e-4
    bias_sigma_rest_rad_s: float = 0.03 * _DEG
    rest_min_s: float = 0.75
    rest_filter_tau_s: float = 0.5
    rest_gyr_th_rad_s: float = 3.0 * _DEG
    rest_acc_th_m_s2: float = 0.5
    mag_current_tau_s: float = 0.05
    mag_ref_tau_s: float = 20.0
    mag_norm_tol: float = 0.05
    mag_dip_tol_rad: float = 10.0 * _DEG
    mag_new_time_s: float = 20.0
    mag_new_first_time_s: float = 5.0
    mag_new_min_gyr_rad_s: float = 20.0 * _DEG
    mag_min_undisturbed_s: float = 0.5
    mag_max_rejection_s: float = 60.0
    mag_rejection_factor: float = 2.0
    reference_from_field: bool = True
    heading_rate_tau_s: float = 0.0
    gyro_trapezoid: bool = True
    gyro_delay_s: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in (bool, "bool"):
                if not isinstance(v, (bool, np.bool_)):
                    raise ValueError(f"SplitParams.{f.name} must be True or False, got {v!r}")
                continue
            if isinstance(v, (bool, np.bool_)):
                raise ValueError(f"SplitParams.{f.name} must be a number >= 0, got {v!r}")
            if not (isinstance(v, (int, float)) and not math.isnan(v) and v >= 0):
                raise ValueError(f"SplitParams.{f.name} must be a number >= 0, got {v!r}")
        for name in ("tau_acc_s", "rest_filter_tau_s", "mag_norm_tol", "mag_dip_tol_rad", "mag_rejection_factor",
                     "bias_vertical_forgetting", "bias_forgetting_time_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SplitParams.{name} must be > 0, got {getattr(self, name)!r}")

    @classmethod
    def vqf(cls) -> "SplitParams":
        """VQF's default parameters (no reference from the given field, ``tau_mag_s`` 9 s)."""
        return cls(tau_mag_s=9.0, reference_from_field=False, rest_min_s=1.5, rest_gyr_th_rad_s=2.0 * _DEG,
                   mag_norm_tol=0.1, gyro_trapezoid=False)

    def with_(self, **kw) -> "SplitParams":
        from dataclasses import replace
        return replace(self, **kw)


@dataclass(frozen=True)
class SplitResult:
    """Output of :func:`split_orientation` (N samples).

    Attributes
    ----------
    q_world_sensor : ndarray, shape (N, 4)
        9D estimate (heading from the magnetometer), NED.
    q6_world_sensor : ndarray, shape (N, 4)
        6D estimate (gyro and accelerometer only; its heading drifts), NED.
    bias_rad_s : ndarray, shape (N, 3)
        Gyro bias estimate, sensor frame, rad/s.
    bias_sd_rad_s : ndarray, shape (N,)
        Largest standard deviation of the bias estimate, rad/s.
    rest : ndarray of bool, shape (N,)
        Rest detected.
    mag_disturbed : ndarray of bool, shape (N,)
        The field was judged disturbed (no heading correction; ``True`` without a magnetometer).
    heading_offset_rad : ndarray, shape (N,)
        ``delta``: heading of the 9D estimate minus that of the 6D one, rad.
    """

    q_world_sensor: np.ndarray
    q6_world_sensor: np.ndarray
    bias_rad_s: np.ndarray
    bias_sd_rad_s: np.ndarray
    rest: np.ndarray
    mag_disturbed: np.ndarray
    heading_offset_rad: np.ndarray


def _pack(p: SplitParams) -> np.ndarray:
    return np.array([float(getattr(p, f.name)) for f in fields(p)], float)


_IDX = {f.name: i for i, f in enumerate(fields(SplitParams))}


def split_orientation(time_s, gyr_rad_s, acc_m_s2, mag_uT=None, field_world_uT=EARTH_FIELD_NED_UT,
                      params: SplitParams | None = None, *, bias0_rad_s=None) -> SplitResult:
    """Run the split filter over a recording.

    Parameters
    ----------
    time_s : array_like, shape (N,)
        Sample times, s, strictly increasing.
    gyr_rad_s, acc_m_s2 : array_like, shape (N, 3)
        Gyroscope (rad/s) and specific force (m/s^2), sensor frame.
    mag_uT : array_like, shape (N, 3), optional
        Magnetometer (any unit consistent with the field; NaN rows = missing). ``None``:
        no magnetometer (the 9D estimate is the 6D one).
    field_world_uT : array_like, shape (3,)
        Earth field, NED: its azimuth is the heading reference, its norm and dip the
        disturbance reference (``SplitParams.reference_from_field``).
    params : SplitParams, optional
    bias0_rad_s : array_like, shape (3,), optional
        Initial bias estimate (default zero).

    Returns
    -------
    SplitResult
    """
    p = params or SplitParams()
    t = np.ascontiguousarray(time_s, float)
    n = t.shape[0]
    g = np.ascontiguousarray(gyr_rad_s, float)
    a = np.ascontiguousarray(acc_m_s2, float)
    m = np.full((n, 3), np.nan) if mag_uT is None else np.ascontiguousarray(mag_uT, float)
    if g.shape != (n, 3) or a.shape != (n, 3) or m.shape != (n, 3):
        raise ValueError(f"time_s (N,) and gyr, acc, mag (N, 3) expected; got {t.shape}, {g.shape}, {a.shape}, "
                         f"{m.shape}")
    if n > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("time_s must be strictly increasing")
    f = np.array(field_world_uT, float).reshape(3)   # a writeable copy: a read-only array is another numba signature
    if not (np.all(np.isfinite(f)) and np.linalg.norm(f) > 0):
        raise ValueError("field_world_uT must be finite and non-zero")
    ts = float(np.median(np.diff(t))) if n > 1 else 0.01
    if p.gyro_delay_s > 0 and n > 1:
        g = delay_corrected(t, g, p.gyro_delay_s)
    b0 = np.zeros(3) if bias0_rad_s is None else np.array(bias0_rad_s, float).reshape(3)
    q9 = np.empty((n, 4))
    q6 = np.empty((n, 4))
    bias = np.empty((n, 3))
    bsd = np.empty(n)
    rest = np.zeros(n, np.bool_)
    dist = np.zeros(n, np.bool_)
    delta = np.empty(n)
    _split_kernel(t, g, a, m, f, ts, _pack(p), b0, q9, q6, bias, bsd, rest, dist, delta)
    return SplitResult(q9, q6, bias, bsd, rest, dist, delta)


def delay_corrected(time_s, gyr_rad_s, delay_s: float) -> np.ndarray:
    """Gyro rates at their time stamps from samples that lag them by ``delay_s``.

    Parameters
    ----------
    time_s : ndarray, shape (N,)
        Time stamps, s, increasing.
    gyr_rad_s : ndarray, shape (N, 3)
        Samples; the one stamped ``t`` is the rate at ``t - delay_s``.
    delay_s : float
        Lag of the samples behind their stamps, s (>= 0).

    Returns
    -------
    ndarray, shape (N, 3)
        The rate at each stamp, interpolated between the samples taken as measured at
        ``time_s - delay_s`` by the cubic Hermite (Catmull-Rom) curve whose slopes are the
        central differences: exact for a rate linear in time (and for a quadratic one on
        uniform samples), with no low-pass at a fractional offset (linear interpolation at half
        a sample weighs the trapezoid's rates ``(1, 2, 1) / 4``: -10 % at 10 Hz and 100 Hz).
        Past the last sample: the last. A non-finite sample makes the rates within two samples
        of it non-finite (where they depend on it).
    """
    t = np.asarray(time_s, float)
    g = np.asarray(gyr_rad_s, float)
    n = len(t)
    x = t + float(delay_s)
    j = np.clip(np.searchsorted(t, x, side="right") - 1, 0, n - 1)
    jm, j1, j2 = np.maximum(j - 1, 0), np.minimum(j + 1, n - 1), np.minimum(j + 2, n - 1)

    def slope(lo, hi):
        dt = t[hi] - t[lo]
        return (g[hi] - g[lo]) / np.where(dt > 0, dt, 1.0)[:, None]

    h = t[j1] - t[j]
    u = np.where(h > 0, (x - t[j]) / np.where(h > 0, h, 1.0), 0.0)[:, None]
    m1, m2 = slope(jm, j1) * h[:, None], slope(j, j2) * h[:, None]
    u2, u3 = u * u, u * u * u
    out = (2 * u3 - 3 * u2 + 1) * g[j] + (u3 - 2 * u2 + u) * m1 + (-2 * u3 + 3 * u2) * g[j1] + (u3 - u2) * m2
    exact = u[:, 0] == 0.0
    out[exact] = g[j[exact]]
    return np.ascontiguousarray(out)


# ------------------------------------------------------------------------------------------ kernel

@inner()
def _qmul(a, b, out):
    w = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    x = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    y = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    z = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]
    out[0], out[1], out[2], out[3] = w, x, y, z


@inner()
def _qnorm(q):
    s = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if s > 0.0:
        for i in range(4):
            q[i] /= s


@inner()
def _qrot(q, v, out):
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    x = (1 - 2 * q2 * q2 - 2 * q3 * q3) * v[0] + 2 * v[1] * (q2 * q1 - q0 * q3) + 2 * v[2] * (q0 * q2 + q3 * q1)
    y = 2 * v[0] * (q0 * q3 + q2 * q1) + v[1] * (1 - 2 * q1 * q1 - 2 * q3 * q3) + 2 * v[2] * (q2 * q3 - q1 * q0)
    z = 2 * v[0] * (q3 * q1 - q0 * q2) + 2 * v[1] * (q0 * q1 + q3 * q2) + v[2] * (1 - 2 * q1 * q1 - 2 * q2 * q2)
    out[0], out[1], out[2] = x, y, z


@inner()
def _qdelta(delta, q, out):
    """``[cos d/2, 0, 0, sin d/2] (x) q`` (a heading rotation about the world z axis)."""
    c = math.cos(0.5 * delta)
    s = math.sin(0.5 * delta)
    out[0] = c * q[0] - s * q[3]
    out[1] = c * q[1] - s * q[2]
    out[2] = c * q[2] + s * q[1]
    out[3] = c * q[3] + s * q[0]


@inner()
def _butter(tau, ts, b, a):
    """Second-order Butterworth low-pass (cut-off ``sqrt 2 / (2 pi tau)``); passthrough when
    ``tau < ts / 2``."""
    if tau < ts / 2:
        b[0], b[1], b[2] = 1.0, 0.0, 0.0
        a[0], a[1] = 0.0, 0.0
        return
    fc = math.sqrt(2.0) / (2.0 * math.pi * tau)
    c = math.tan(math.pi * fc * ts)
    d = c * c + math.sqrt(2.0) * c + 1.0
    b[0] = c * c / d
    b[1] = 2.0 * b[0]
    b[2] = b[0]
    a[0] = 2.0 * (c * c - 1.0) / d
    a[1] = (1.0 - math.sqrt(2.0) * c + c * c) / d


@inner()
def _lp(x, tau, ts, b, a, st, out):
    """Low-pass of vector ``x`` (k,) with state ``st`` (2, k): the running mean for the first
    ``tau`` seconds, then the filter started in its steady state at that mean."""
    k = x.shape[0]
    if math.isnan(st[0, 0]):
        if math.isnan(st[0, 1]):
            st[0, 1] = 0.0
            for i in range(k):
                st[1, i] = 0.0
        st[0, 1] += 1.0
        for i in range(k):
            st[1, i] += x[i]
        cnt = st[0, 1]
        for i in range(k):
            out[i] = st[1, i] / cnt
        if cnt * ts >= tau:
            for i in range(k):
                x0 = out[i]
                st[0, i] = x0 * (1.0 - b[0])
                st[1, i] = x0 * (b[2] - a[1])
        return
    for i in range(k):
        y = b[0] * x[i] + st[0, i]
        st[0, i] = b[1] * x[i] - a[0] * y + st[1, i]
        st[1, i] = b[2] * x[i] - a[1] * y
        out[i] = y


@inner()
def _gain(tau, ts):
    if tau <= 0.0:
        return 1.0
    return 1.0 - math.exp(-ts / tau)


@inner()
def _wrap(x):
    if x > math.pi:
        return x - 2.0 * math.pi
    if x < -math.pi:
        return x + 2.0 * math.pi
    return x


@inner()
def _mm3(A, B, out):
    """``out = A B`` of 3x3 matrices, the sum over ``k`` in order."""
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += A[i, k] * B[k, j]
            out[i, j] = s


@inner()
def _mm3t(A, B, out):
    """``out = A B^T`` of 3x3 matrices, the sum over ``k`` in order."""
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                s += A[i, k] * B[j, k]
            out[i, j] = s


@inner()
def _inv3(A, out):
    """Inverse of a 3x3 matrix by its adjugate."""
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 0], A[1, 1], A[1, 2]
    g, h, i = A[2, 0], A[2, 1], A[2, 2]
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b * co1 + c * co2
    out[0, 0] = co0 / det
    out[1, 0] = co1 / det
    out[2, 0] = co2 / det
    out[0, 1] = (c * h - b * i) / det
    out[1, 1] = (a * i - c * g) / det
    out[2, 1] = (b * g - a * h) / det
    out[0, 2] = (b * f - c * e) / det
    out[1, 2] = (c * d - a * f) / det
    out[2, 2] = (a * e - b * d) / det


@njit(cache=True)
def _split_kernel(t, gyr, acc, mag, field, ts, pv, bias0, q9_out, q6_out, bias_out, bsd_out, rest_out, dist_out,
                  delta_out):
    # parameters (order of SplitParams' fields)
    tau_acc, tau_mag = pv[0], pv[1]
    motion_bias, rest_bias, mag_rej = pv[2] != 0.0, pv[3] != 0.0, pv[4] != 0.0
    bias_sigma_init, bias_forget, bias_clip = pv[5], pv[6], pv[7]
    bias_sigma_motion, bias_vert, bias_sigma_rest = pv[8], pv[9], pv[10]
    rest_min, rest_tau, rest_th_gyr, rest_th_acc = pv[11], pv[12], pv[13], pv[14]
    mag_cur_tau, mag_ref_tau, mag_norm_tol, mag_dip_tol = pv[15], pv[16], pv[17], pv[18]
    mag_new_time, mag_new_first, mag_new_min_gyr = pv[19], pv[20], pv[21]
    mag_min_undist, mag_max_rej, mag_rej_factor = pv[22], pv[23], pv[24]
    ref_from_field, hr_tau, trapezoid = pv[25] != 0.0, pv[26], pv[27] != 0.0
    deg100 = 100.0 / (math.pi / 180.0)      # the KF works in units of 0.01 deg/s (as VQF)

    acc_b = np.empty(3)
    acc_a = np.empty(2)
    _butter(tau_acc, ts, acc_b, acc_a)
    rest_b = np.empty(3)
    rest_a = np.empty(2)
    _butter(rest_tau, ts, rest_b, rest_a)
    md_b = np.empty(3)
    md_a = np.empty(2)
    _butter(mag_cur_tau if mag_cur_tau > 0 else ts / 4, ts, md_b, md_a)
    k_mag = _gain(tau_mag, ts)
    k_ref = _gain(mag_ref_tau, ts)
    k_hr = _gain(hr_tau, ts) if hr_tau > 0 else 0.0
    bias_p0 = (bias_sigma_init * deg100) ** 2
    bias_v = (0.1 * 100.0) ** 2 * ts / bias_forget
    p_motion = (bias_sigma_motion * deg100) ** 2
    w_motion = p_motion * p_motion / bias_v + p_motion
    w_vert = w_motion / max(bias_vert, 1e-10)
    p_rest = (bias_sigma_rest * deg100) ** 2
    w_rest = p_rest * p_rest / bias_v + p_rest

    fnorm = math.sqrt(field[0] ** 2 + field[1] ** 2 + field[2] ** 2)
    az_ref = math.atan2(field[1], field[0])

    q_gyr = np.array([1.0, 0.0, 0.0, 0.0])
    q_acc = np.array([1.0, 0.0, 0.0, 0.0])
    q6 = np.empty(4)
    q9 = np.empty(4)
    tmpq = np.empty(4)
    dq = np.empty(4)
    delta = 0.0
    bias = bias0.copy()
    P = np.zeros((3, 3))
    for i in range(3):
        P[i, i] = bias_p0
    acc_st = np.full((2, 3), np.nan)
    r_st = np.full((2, 9), np.nan)
    bl_st = np.full((2, 2), np.nan)
    rg_st = np.full((2, 3), np.nan)
    ra_st = np.full((2, 3), np.nan)
    md_st = np.full((2, 2), np.nan)
    acc_lp = np.zeros(3)
    gyr_lp = np.zeros(3)
    racc_lp = np.zeros(3)
    v3 = np.empty(3)
    aE = np.empty(3)
    mE = np.empty(3)
    Rv = np.empty(9)
    Rlp = np.empty(9)
    bl = np.empty(2)
    bl_lp = np.empty(2)
    nd = np.empty(2)
    nd_lp = np.empty(2)
    e = np.empty(3)
    H = np.empty((3, 3))
    S = np.empty((3, 3))
    Si = np.empty((3, 3))
    K = np.empty((3, 3))
    M1 = np.empty((3, 3))
    M2 = np.empty((3, 3))
    rest_t = 0.0
    rest_det = False
    # magnetic state
    ref_norm = fnorm if ref_from_field else 0.0
    ref_dip = math.asin(field[2] / fnorm) if ref_from_field else 0.0
    undist_t = 0.0
    reject_t = mag_max_rej
    cand_norm = -1.0
    cand_dip = 0.0
    cand_t = 0.0
    disturbed = True
    trusted_once = False
    k_init = 1.0
    delta_rate = 0.0
    t_prev = np.nan
    pgx = pgy = pgz = np.nan        # the last finite gyro sample ...
    t_g = np.nan                    # ... and its time: the strapdown bridges non-finite samples
    have_q = False

    for k in range(t.shape[0]):
        dt = ts if math.isnan(t_prev) else t[k] - t_prev
        t_prev = t[k]
        gx, gy, gz = gyr[k, 0], gyr[k, 1], gyr[k, 2]
        g_ok = math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gz)
        if g_ok:
            # rest detection (gyro part)
            if rest_bias or mag_rej:
                v3[0], v3[1], v3[2] = gx, gy, gz
                _lp(v3, rest_tau, ts, rest_b, rest_a, rg_st, gyr_lp)
                d0, d1, d2 = gx - gyr_lp[0], gy - gyr_lp[1], gz - gyr_lp[2]
                if d0 * d0 + d1 * d1 + d2 * d2 >= rest_th_gyr * rest_th_gyr or \
                        max(abs(gyr_lp[0]), max(abs(gyr_lp[1]), abs(gyr_lp[2]))) > bias_clip:
                    rest_t = 0.0
                    rest_det = False
            if trapezoid:
                # the samples are instantaneous rates: the interval's mean rate is the mean of its
                # ends; the interval runs from the last finite sample (nothing before the first)
                if math.isfinite(pgx):
                    wx, wy, wz = 0.5 * (gx + pgx) - bias[0], 0.5 * (gy + pgy) - bias[1], 0.5 * (gz + pgz) - bias[2]
                    dt_g = t[k] - t_g
                else:
                    wx = wy = wz = 0.0
                    dt_g = 0.0
            else:
                wx, wy, wz = gx - bias[0], gy - bias[1], gz - bias[2]
                dt_g = ts if math.isnan(t_g) else t[k] - t_g
            pgx, pgy, pgz = gx, gy, gz
            t_g = t[k]
            wn = math.sqrt(wx * wx + wy * wy + wz * wz)
            if wn > 1e-15 and dt_g > 0.0:
                ang = wn * dt_g
                c = math.cos(0.5 * ang)
                s = math.sin(0.5 * ang) / wn
                dq[0], dq[1], dq[2], dq[3] = c, s * wx, s * wy, s * wz
                _qmul(q_gyr, dq, tmpq)
                for i in range(4):          # (a slice copy would compile numba's shape-error formatting)
                    q_gyr[i] = tmpq[i]
                _qnorm(q_gyr)
        ax, ay, az = acc[k, 0], acc[k, 1], acc[k, 2]
        a_ok = math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az) and (ax != 0 or ay != 0 or az != 0)
        if a_ok and g_ok:
            if rest_bias:
                v3[0], v3[1], v3[2] = ax, ay, az
                _lp(v3, rest_tau, ts, rest_b, rest_a, ra_st, racc_lp)
                d0, d1, d2 = ax - racc_lp[0], ay - racc_lp[1], az - racc_lp[2]
                if d0 * d0 + d1 * d1 + d2 * d2 >= rest_th_acc * rest_th_acc:
                    rest_t = 0.0
                    rest_det = False
                else:
                    rest_t += dt
                    if rest_t >= rest_min:
                        rest_det = True
            v3[0], v3[1], v3[2] = ax, ay, az
            _qrot(q_gyr, v3, aE)
            _lp(aE, tau_acc, ts, acc_b, acc_a, acc_st, acc_lp)
            _qrot(q_acc, acc_lp, aE)
            an = math.sqrt(aE[0] ** 2 + aE[1] ** 2 + aE[2] ** 2)
            if an > 0:
                for i in range(3):
                    aE[i] /= an
                # smallest rotation taking aE onto up = [0, 0, -1]
                qw = math.sqrt(max((1.0 - aE[2]) / 2.0, 0.0))
                if qw > 1e-6:
                    dq[0], dq[1], dq[2], dq[3] = qw, -0.5 * aE[1] / qw, 0.5 * aE[0] / qw, 0.0
                else:
                    dq[0], dq[1], dq[2], dq[3] = 0.0, 1.0, 0.0, 0.0
                _qmul(dq, q_acc, tmpq)
                for i in range(4):
                    q_acc[i] = tmpq[i]
                _qnorm(q_acc)
                have_q = True
            if (motion_bias or rest_bias) and an > 0:
                _qmul(q_acc, q_gyr, q6)
                w, x, y, z = q6[0], q6[1], q6[2], q6[3]
                Rv[0] = 1 - 2 * y * y - 2 * z * z
                Rv[1] = 2 * (y * x - w * z)
                Rv[2] = 2 * (w * y + z * x)
                Rv[3] = 2 * (w * z + y * x)
                Rv[4] = 1 - 2 * x * x - 2 * z * z
                Rv[5] = 2 * (y * z - x * w)
                Rv[6] = 2 * (z * x - w * y)
                Rv[7] = 2 * (w * x + z * y)
                Rv[8] = 1 - 2 * x * x - 2 * y * y
                bl[0] = Rv[0] * bias[0] + Rv[1] * bias[1] + Rv[2] * bias[2]
                bl[1] = Rv[3] * bias[0] + Rv[4] * bias[1] + Rv[5] * bias[2]
                _lp(Rv, tau_acc, ts, acc_b, acc_a, r_st, Rlp)
                _lp(bl, tau_acc, ts, acc_b, acc_a, bl_st, bl_lp)
                use = False
                wd0 = wd1 = wd2 = 0.0
                if rest_det and rest_bias:
                    for i in range(3):
                        e[i] = gyr_lp[i] - bias[i]
                        for j in range(3):
                            H[i, j] = 1.0 if i == j else 0.0
                    wd0 = wd1 = wd2 = w_rest
                    use = True
                elif motion_bias:
                    # the correction's rotation vector is about [-aE_y, aE_x, 0]: it undoes R b dt
                    e[0] = aE[1] / ts + bl_lp[0] - (Rlp[0] * bias[0] + Rlp[1] * bias[1] + Rlp[2] * bias[2])
                    e[1] = -aE[0] / ts + bl_lp[1] - (Rlp[3] * bias[0] + Rlp[4] * bias[1] + Rlp[5] * bias[2])
                    e[2] = -(Rlp[6] * bias[0] + Rlp[7] * bias[1] + Rlp[8] * bias[2])
                    for i in range(3):
                        for j in range(3):
                            H[i, j] = Rlp[3 * i + j]
                    wd0 = wd1 = w_motion
                    wd2 = w_vert
                    use = True
                for i in range(3):
                    if P[i, i] < bias_p0:
                        P[i, i] += bias_v
                if use:
                    for i in range(3):
                        e[i] = min(max(e[i], -bias_clip), bias_clip) * deg100
                    # K = P H^T (W + H P H^T)^-1 (bias in units of 0.01 deg/s)
                    _mm3(H, P, M1)
                    _mm3t(M1, H, S)                    # S = H P H^T + W
                    S[0, 0] += wd0
                    S[1, 1] += wd1
                    S[2, 2] += wd2
                    _inv3(S, Si)
                    _mm3t(P, H, M1)
                    _mm3(M1, Si, K)                    # K = P H^T S^-1
                    for i in range(3):
                        bias[i] += (K[i, 0] * e[0] + K[i, 1] * e[1] + K[i, 2] * e[2]) / deg100
                    _mm3(K, H, M1)
                    _mm3(M1, P, M2)                    # P = P - K H P
                    for i in range(3):
                        for j in range(3):
                            P[i, j] -= M2[i, j]
                    for i in range(3):
                        bias[i] = min(max(bias[i], -bias_clip), bias_clip)
        _qmul(q_acc, q_gyr, q6)
        mx, my, mz = mag[k, 0], mag[k, 1], mag[k, 2]
        m_ok = math.isfinite(mx) and math.isfinite(my) and math.isfinite(mz) and (mx != 0 or my != 0 or mz != 0)
        if m_ok and have_q:
            v3[0], v3[1], v3[2] = mx, my, mz
            _qrot(q6, v3, mE)
            if mag_rej:
                nd[0] = math.sqrt(mE[0] ** 2 + mE[1] ** 2 + mE[2] ** 2)
                nd[1] = math.asin(max(-1.0, min(1.0, mE[2] / nd[0])))     # dip, positive down (NED)
                if mag_cur_tau > 0:
                    _lp(nd, mag_cur_tau, ts, md_b, md_a, md_st, nd_lp)
                else:
                    nd_lp[0], nd_lp[1] = nd[0], nd[1]
                if abs(nd_lp[0] - ref_norm) < mag_norm_tol * ref_norm and abs(nd_lp[1] - ref_dip) < mag_dip_tol:
                    undist_t += dt
                    if undist_t >= mag_min_undist:
                        disturbed = False
                        trusted_once = True
                        ref_norm += k_ref * (nd_lp[0] - ref_norm)
                        ref_dip += k_ref * (nd_lp[1] - ref_dip)
                else:
                    undist_t = 0.0
                    disturbed = True
                # a new steady field (seen while turning) becomes the reference
                if abs(nd_lp[0] - cand_norm) < mag_norm_tol * cand_norm and abs(nd_lp[1] - cand_dip) < mag_dip_tol:
                    gn = math.sqrt(gyr_lp[0] ** 2 + gyr_lp[1] ** 2 + gyr_lp[2] ** 2)
                    if gn >= mag_new_min_gyr:
                        cand_t += dt
                    cand_norm += k_ref * (nd_lp[0] - cand_norm)
                    cand_dip += k_ref * (nd_lp[1] - cand_dip)
                    if disturbed and (cand_t >= mag_new_time or (ref_norm == 0.0 and cand_t >= mag_new_first)):
                        ref_norm = cand_norm
                        ref_dip = cand_dip
                        disturbed = False
                        undist_t = mag_min_undist
                else:
                    cand_t = 0.0
                    cand_norm = nd_lp[0]
                    cand_dip = nd_lp[1]
            else:
                disturbed = False
            dis = _wrap(az_ref - math.atan2(mE[1], mE[0]) - delta)
            gain = k_mag
            carry = False
            if mag_rej:
                if disturbed:
                    if reject_t <= mag_max_rej:
                        reject_t += dt
                        gain = 0.0
                        carry = True
                    else:
                        gain /= mag_rej_factor
                else:
                    reject_t = max(reject_t - mag_rej_factor * dt, 0.0)
            # fast start: a gain of at least 1/n over the first samples (VQF: always; with the
            # reference from the given field, not over samples judged disturbed once the field
            # has been trusted)
            if k_init != 0.0 and not (ref_from_field and disturbed and trusted_once):
                if gain < k_init:
                    gain = k_init
                k_init = k_init / (k_init + 1.0)
                if k_init * tau_mag < ts:
                    k_init = 0.0
            if carry and k_hr > 0.0:
                delta = _wrap(delta + delta_rate * dt)
            else:
                step = gain * dis
                if k_hr > 0.0 and k_init == 0.0 and not disturbed:
                    delta_rate += k_hr * (step / dt - delta_rate)
                delta = _wrap(delta + step)
        elif not m_ok:
            disturbed = True
            if k_hr > 0.0:
                delta = _wrap(delta + delta_rate * dt)
        _qdelta(delta, q6, q9)
        for i in range(4):
            q9_out[k, i] = q9[i]
            q6_out[k, i] = q6[i]
        for i in range(3):
            bias_out[k, i] = bias[i]
        bsd_out[k] = math.sqrt(max(P[0, 0], max(P[1, 1], P[2, 2]))) / deg100
        rest_out[k] = rest_det
        dist_out[k] = disturbed
        delta_out[k] = delta
