"""Small signal-processing routines in NumPy: a second-order Butterworth low-pass, its
zero-phase application, and a peak finder.

They give the results of ``scipy.signal.butter(2, wn)``, ``scipy.signal.filtfilt(b, a, x)``
(its defaults: odd extension of ``3 max(len(a), len(b))`` samples at each end, initial
conditions ``lfilter_zi`` times the first sample) and ``scipy.signal.find_peaks`` with the
``height``, ``prominence`` and ``distance`` options (tests compare them with scipy to
1e-12), without importing ``scipy.signal``: that import alone costs a fresh process more
than half a second of CPU (it pulls in ``scipy.stats``, ``scipy.interpolate``,
``scipy.optimize`` and ``scipy.spatial``), against milliseconds for the filtering itself.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["butter2_lowpass", "lfilter_zi", "lfilter", "filtfilt", "find_peaks"]


def butter2_lowpass(wn: float) -> tuple[np.ndarray, np.ndarray]:
    """Second-order digital Butterworth low-pass, ``scipy.signal.butter(2, wn)``.

    The analog prototype (poles ``exp(+-3j pi / 4)``), pre-warped to ``K = tan(pi wn / 2)``
    and mapped by the bilinear transform: ``b = K^2 [1, 2, 1] / d``, ``a = [1, 2 (K^2 - 1),
    1 - sqrt(2) K + K^2] / d`` with ``d = 1 + sqrt(2) K + K^2``.

    Parameters
    ----------
    wn : float
        Cut-off as a fraction of the Nyquist frequency, ``0 < wn < 1``.

    Returns
    -------
    b, a : ndarray (3,)
        Numerator and denominator (``a[0] = 1``).
    """
    wn = float(wn)
    if not 0.0 < wn < 1.0:
        raise ValueError(f"the cut-off must be between 0 and 1 (a fraction of Nyquist), got {wn}")
    k = math.tan(0.5 * math.pi * wn)
    kk = k * k
    r2k = math.sqrt(2.0) * k
    d = 1.0 + r2k + kk
    b0 = kk / d
    return np.array([b0, 2.0 * b0, b0]), np.array([1.0, 2.0 * (kk - 1.0) / d, (1.0 - r2k + kk) / d])


def _normalized(b, a) -> tuple[np.ndarray, np.ndarray]:
    b = np.atleast_1d(np.asarray(b, float))
    a = np.atleast_1d(np.asarray(a, float))
    if a[0] == 0.0:
        raise ValueError("the first denominator coefficient must not be zero")
    n = max(b.shape[0], a.shape[0])
    bb, aa = np.zeros(n), np.zeros(n)
    bb[:b.shape[0]], aa[:a.shape[0]] = b / a[0], a / a[0]
    return bb, aa


def lfilter_zi(b, a) -> np.ndarray:
    """Initial state of :func:`lfilter` for the step response's steady state,
    ``scipy.signal.lfilter_zi``: ``(n - 1,)`` for ``n = max(len(a), len(b))``."""
    b, a = _normalized(b, a)
    n = b.shape[0]
    if n == 1:
        return np.zeros(0)
    comp = np.zeros((n - 1, n - 1))          # the companion matrix of a (scipy.linalg.companion)
    comp[0] = -a[1:]
    comp[1:, :-1] += np.eye(n - 2)
    return np.linalg.solve(np.eye(n - 1) - comp.T, b[1:] - a[1:] * b[0])


def lfilter(b, a, x, zi) -> tuple[np.ndarray, np.ndarray]:
    """Direct form II transposed along a 1-D ``x`` (``scipy.signal.lfilter(b, a, x,
    zi=zi)``): returns ``(y, zf)``."""
    b, a = _normalized(b, a)
    xs = np.asarray(x, float).tolist()
    z = [float(v) for v in np.asarray(zi, float)]
    n = b.shape[0]
    y = [0.0] * len(xs)
    if n == 3:                               # the second-order sections of this package
        b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
        a1, a2 = float(a[1]), float(a[2])
        z0, z1 = z
        for i, xi in enumerate(xs):
            yi = b0 * xi + z0
            z0 = b1 * xi - a1 * yi + z1
            z1 = b2 * xi - a2 * yi
            y[i] = yi
        return np.array(y), np.array([z0, z1])
    bl, al = b.tolist(), a.tolist()
    for i, xi in enumerate(xs):
        yi = bl[0] * xi + (z[0] if n > 1 else 0.0)
        for k in range(n - 2):
            z[k] = bl[k + 1] * xi - al[k + 1] * yi + z[k + 1]
        if n > 1:
            z[n - 2] = bl[n - 1] * xi - al[n - 1] * yi
        y[i] = yi
    return np.array(y), np.array(z)


def filtfilt(b, a, x, axis: int = -1) -> np.ndarray:
    """Zero-phase filtering, forward then backward: ``scipy.signal.filtfilt(b, a, x,
    axis=axis)`` with its defaults (``padtype="odd"``, ``padlen = 3 max(len(a), len(b))``,
    ``method="pad"``).

    Parameters
    ----------
    b, a : array_like
        Numerator and denominator.
    x : array_like
        Signal; filtered along ``axis``, which must be longer than ``padlen``.

    Returns
    -------
    ndarray, the shape of ``x``
    """
    b, a = _normalized(b, a)
    x = np.asarray(x, float)
    edge = 3 * b.shape[0]
    if x.shape[axis] <= edge:
        raise ValueError(f"the signal must be longer than padlen = {edge} samples along axis {axis}, "
                         f"got {x.shape[axis]}")
    xm = np.moveaxis(x, axis, -1)
    flat = xm.reshape(-1, xm.shape[-1])
    out = np.empty_like(flat)
    zi = lfilter_zi(b, a)
    for r, v in enumerate(flat):
        ext = np.concatenate([2.0 * v[0] - v[edge:0:-1], v, 2.0 * v[-1] - v[-2:-(edge + 2):-1]])
        y, _ = lfilter(b, a, ext, zi * ext[0])
        y, _ = lfilter(b, a, y[::-1], zi * y[-1])
        out[r] = y[::-1][edge:-edge]
    return np.moveaxis(out.reshape(xm.shape), -1, axis)


def _local_maxima(x: np.ndarray) -> np.ndarray:
    """Indices of the local maxima of ``x`` (a flat top: its middle sample, rounded down);
    the first and last samples are never maxima (``scipy.signal``'s rule)."""
    if x.shape[0] < 3:
        return np.zeros(0, np.intp)
    start = np.flatnonzero(np.concatenate([[True], x[1:] != x[:-1]]))     # runs of equal samples
    end = np.concatenate([start[1:], [x.shape[0]]]) - 1
    v = x[start]
    k = np.flatnonzero((v[1:-1] > v[:-2]) & (v[1:-1] > v[2:])) + 1
    return ((start[k] + end[k]) // 2).astype(np.intp)


def _prominences(x: np.ndarray, peaks: np.ndarray) -> np.ndarray:
    """Topographic prominence of each peak (``scipy.signal.peak_prominences``, no window):
    the peak's height above the higher of the lowest points on each side before a higher
    sample (or the end)."""
    out = np.empty(peaks.shape[0])
    for r, p in enumerate(peaks):
        higher_left = np.flatnonzero(x[:p] > x[p])
        lo = higher_left[-1] + 1 if higher_left.shape[0] else 0
        higher_right = np.flatnonzero(x[p + 1:] > x[p])
        hi = p + 1 + higher_right[0] if higher_right.shape[0] else x.shape[0]
        out[r] = x[p] - max(np.min(x[lo:p + 1]), np.min(x[p:hi]))
    return out


def _by_distance(peaks: np.ndarray, priority: np.ndarray, distance: float) -> np.ndarray:
    """Keep mask: higher peaks first, each removing its neighbours closer than ``distance``
    samples (rounded up)."""
    d = math.ceil(distance)
    keep = np.ones(peaks.shape[0], bool)
    order = np.argsort(priority)
    pl = peaks.tolist()
    for j in order[::-1].tolist():
        if not keep[j]:
            continue
        k = j - 1
        while k >= 0 and pl[j] - pl[k] < d:
            keep[k] = False
            k -= 1
        k = j + 1
        while k < len(pl) and pl[k] - pl[j] < d:
            keep[k] = False
            k += 1
    return keep


def find_peaks(x, height: float | None = None, prominence: float | None = None,
               distance: float | None = None) -> np.ndarray:
    """Peaks of a 1-D signal, ``scipy.signal.find_peaks(x, height=, prominence=,
    distance=)[0]`` (scalar minimum height and prominence; filters applied in scipy's
    order: height, distance, prominence).

    Parameters
    ----------
    x : array_like (N,)
    height : float, optional
        Minimum peak value.
    prominence : float, optional
        Minimum prominence (:func:`_prominences`).
    distance : float, optional
        Minimum distance between peaks (samples, >= 1): lower peaks closer than this to a
        higher one are dropped.

    Returns
    -------
    ndarray (K,) of int
        Indices of the peaks, increasing.
    """
    x = np.asarray(x, float)
    if x.ndim != 1:
        raise ValueError(f"find_peaks takes a 1-D signal, got shape {x.shape}")
    if distance is not None and distance < 1:
        raise ValueError(f"distance must be at least 1 sample, got {distance}")
    peaks = _local_maxima(x)
    if height is not None:
        peaks = peaks[x[peaks] >= height]
    if distance is not None and peaks.shape[0] > 1:
        peaks = peaks[_by_distance(peaks, x[peaks], distance)]
    if prominence is not None:
        peaks = peaks[_prominences(x, peaks) >= prominence]
    return peaks
