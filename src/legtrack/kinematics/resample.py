"""Resampling of time series with gaps: linear interpolation that never bridges a NaN.

:func:`interp_gapped` interpolates onto other times; :func:`uniform_times` gives the
evenly spaced times (whole multiples of the period) that formats such as C3D need.
"""
from __future__ import annotations

import math

import numpy as np


def interp_gapped(t_ref: np.ndarray, x_ref: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``x_ref`` (M, ...) at times ``t`` (N,), never across a gap.

    A result is NaN when ``t`` lies outside ``[t_ref[0], t_ref[-1]]`` or when either of
    the two bracketing reference samples is NaN (an exact hit on a finite sample is used
    as is). Each trailing element is treated independently.

    Returns
    -------
    ndarray (N, ...)
    """
    t_ref = np.asarray(t_ref, float)
    t = np.asarray(t, float)
    x = np.asarray(x_ref, float)
    shape = x.shape[1:]
    x2 = x.reshape(len(x), -1)
    out = np.full((len(t), x2.shape[1]), np.nan)
    m = len(t_ref)
    if m == 0:
        return out.reshape((len(t),) + shape)
    i = np.searchsorted(t_ref, t, side="right") - 1
    exact_last = t == t_ref[-1]
    inside = (i >= 0) & (i < m - 1)
    ii = i[inside]
    w = ((t[inside] - t_ref[ii]) / (t_ref[ii + 1] - t_ref[ii]))[:, None]
    x0, x1 = x2[ii], x2[ii + 1]
    v = x0 * (1.0 - w) + x1 * w
    hit = (w == 0.0) & np.isfinite(x0)
    v = np.where(hit, x0, v)
    out[inside] = v
    out[exact_last] = x2[-1]
    return out.reshape((len(t),) + shape)


def uniform_times(time_s: np.ndarray) -> tuple[np.ndarray, float]:
    """Evenly spaced times inside ``[time_s[0], time_s[-1]]`` at the median rate.

    Sample ``k`` is at ``(k0 + k) / rate_hz`` with a whole ``k0 >= 0`` (C3D stores a rate and
    a first frame number, not times).

    Parameters
    ----------
    time_s : ndarray (N,)
        Strictly increasing, N >= 2, non-negative.

    Returns
    -------
    times_s : ndarray (M,)
    rate_hz : float
        ``1 / median(diff(time_s))``.
    """
    t = np.asarray(time_s, float)
    if len(t) < 2 or not np.all(np.diff(t) > 0) or t[0] < 0:
        raise ValueError("need at least 2 strictly increasing non-negative times")
    rate = 1.0 / float(np.median(np.diff(t)))
    k0 = math.ceil(t[0] * rate - 1e-9)
    k1 = math.floor(t[-1] * rate + 1e-9)
    return np.arange(k0, k1 + 1) / rate, rate
