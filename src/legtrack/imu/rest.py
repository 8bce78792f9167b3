"""Causal rest detection and gyroscope bias from the rests (an online preprocessing step).

A sample ``k`` counts as *at rest* when, over the trailing window ``(t_k - window_s, t_k]``
(past samples only), every gyro axis and every accelerometer axis varies little (standard
deviation below a threshold), the mean rate is small (it can only be bias) and the mean
specific force has the magnitude of gravity. At rest the bias estimate is the window's mean
rate; between rests the last estimate is held; before the first rest it is zero. The
estimate at ``k`` uses samples ``<= k`` only, so this works online (VQF does the same in its
rest phases). It uses nothing but the IMU's own samples.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import GRAVITY_M_S2

__all__ = ["RestParams", "rest_gyro_bias", "common_rest_window"]


@dataclass(frozen=True)
class RestParams:
    """Thresholds of the rest detector (defaults for a MEMS IMU at 100-300 Hz).

    Attributes
    ----------
    window_s : float
        Trailing window length, s. Default 0.5 s.
    gyr_std_rad_s : float
        Maximum standard deviation of each gyro axis in the window, rad/s. Default 0.006
        (0.34 deg/s; BROAD's resting gyro noise is ~0.1 deg/s).
    gyr_mean_rad_s : float
        Maximum norm of the window's mean rate (a larger one is motion, not bias), rad/s.
        Default 0.035 (2 deg/s).
    acc_std_m_s2 : float
        Maximum standard deviation of each accelerometer axis in the window, m/s^2.
        Default 0.15.
    acc_norm_tol_m_s2 : float
        Maximum ``| |mean acc| - g |``, m/s^2. Default 0.5.
    """

    window_s: float = 0.5
    gyr_std_rad_s: float = 0.006
    gyr_mean_rad_s: float = 0.035
    acc_std_m_s2: float = 0.15
    acc_norm_tol_m_s2: float = 0.5

    def __post_init__(self):
        for name in ("window_s", "gyr_std_rad_s", "gyr_mean_rad_s", "acc_std_m_s2", "acc_norm_tol_m_s2"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"RestParams.{name} must be > 0, got {v}")


def _all_cols(b):
    """(N,) rows of the boolean ``b`` (N, k) true in every column (column by column: several
    times faster than ``np.all(b, axis=1)`` on narrow arrays)."""
    out = b[:, 0].copy()
    for k in range(1, b.shape[1]):
        out &= b[:, k]
    return out


def _trailing(x, lo):
    """Trailing-window mean and std of ``x`` (N, 3) over samples ``lo[k] .. k`` (inclusive)."""
    n, d = x.shape
    c1 = np.empty((n + 1, d))
    c2 = np.empty((n + 1, d))
    c1[0] = c2[0] = 0.0
    np.cumsum(x, axis=0, out=c1[1:])
    np.cumsum(x * x, axis=0, out=c2[1:])
    cnt = (np.arange(1, n + 1) - lo)[:, None].astype(float)
    mean = (c1[1:] - c1[lo]) / cnt
    var = (c2[1:] - c2[lo]) / cnt - mean * mean
    return mean, np.sqrt(np.maximum(var, 0.0, out=var), out=var)


def rest_gyro_bias(time_s, gyr_rad_s, acc_m_s2, gravity_m_s2: float = GRAVITY_M_S2, params: RestParams | None = None):
    """Causal gyroscope bias from the rest phases.

    Parameters
    ----------
    time_s : array_like, shape (N,)
        Sample times, s, strictly increasing.
    gyr_rad_s, acc_m_s2 : array_like, shape (N, 3)
        Gyroscope (rad/s) and accelerometer (m/s^2), sensor frame. Non-finite samples
        are never at rest (and end a rest).
    gravity_m_s2 : float
    params : RestParams, optional

    Returns
    -------
    bias_rad_s : ndarray, shape (N, 3)
        Bias estimate at each sample (from samples up to and including it).
    rest : ndarray of bool, shape (N,)
        Whether the window ending at each sample was at rest (a full window is required).
    """
    p = params or RestParams()
    t = np.asarray(time_s, float)
    g = np.asarray(gyr_rad_s, float)
    a = np.asarray(acc_m_s2, float)
    n = t.shape[0]
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    finite = _all_cols(np.isfinite(g)) & _all_cols(np.isfinite(a))
    g0 = np.where(finite[:, None], g, 0.0)
    a0 = np.where(finite[:, None], a, 0.0)
    lo = np.searchsorted(t, t - p.window_s, side="right")   # first sample inside the window
    full = t - t[0] >= p.window_s * (1 - 1e-9)
    nbad = np.concatenate([[0], np.cumsum(~finite)])
    clean = (nbad[np.arange(n) + 1] - nbad[lo]) == 0
    gm, gs = _trailing(g0, lo)
    am, as_ = _trailing(a0, lo)
    rest = (full & clean & _all_cols(gs < p.gyr_std_rad_s)
            & (np.linalg.norm(gm, axis=1) < p.gyr_mean_rad_s)
            & _all_cols(as_ < p.acc_std_m_s2)
            & (np.abs(np.linalg.norm(am, axis=1) - gravity_m_s2) < p.acc_norm_tol_m_s2))
    # hold the last rest estimate (forward fill); zero before the first rest
    idx = np.where(rest, np.arange(n), -1)
    idx = np.maximum.accumulate(idx)
    bias = np.where((idx >= 0)[:, None], gm[np.maximum(idx, 0)], 0.0)
    return bias, rest


def common_rest_window(thigh, shank, gravity_m_s2: float = GRAVITY_M_S2, params: RestParams | None = None,
                       min_s: float = 1.0) -> tuple:
    """The longest window where both IMUs rest (:func:`rest_gyro_bias`), ``(t0_s, t1_s)``.

    Parameters
    ----------
    thigh, shank : legtrack.io.ImuRecording
    gravity_m_s2 : float
    params : RestParams
    min_s : float
        Shortest window accepted, s.

    Raises
    ------
    ValueError
        No common still window of ``min_s`` or more.
    """
    p = params or RestParams()
    t = thigh.time_s
    _, rest_t = rest_gyro_bias(t, thigh.gyr_rad_s, thigh.acc_m_s2, gravity_m_s2, p)
    _, rest_s = rest_gyro_bias(shank.time_s, shank.gyr_rad_s, shank.acc_m_s2, gravity_m_s2, p)
    rs = np.interp(t, shank.time_s, rest_s.astype(float)) > 0.999
    both = rest_t & rs
    d = np.diff(np.concatenate([[0], both.astype(np.int8), [0]]))
    best = None
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        t0, t1 = t[a] - p.window_s, t[b - 1]    # each rest flag covers its trailing window
        if best is None or t1 - t0 > best[1] - best[0]:
            best = (max(float(t0), float(t[0])), float(t1))
    if best is None or best[1] - best[0] < min_s:
        found = "none" if best is None else f"the longest is {best[1] - best[0]:.2f} s"
        raise ValueError(f"no still window of {min_s:g} s or more where both IMUs rest ({found})")
    return best
